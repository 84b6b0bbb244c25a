"""FDCL forward+backward against pytorch-metric-learning's SupConLoss and the literal loop.

Run: ``bash scripts/bench.sh`` (it installs pytorch-metric-learning in ``.venv-bench``).
Prints one line per comparison: our median, the baseline's median, their ratio.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from _timing import interleaved_medians, report

from longtail_contrast import FDCLLoss

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.oracles import fdcl_oracle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch", type=int, default=512)
    parser.add_argument("--dim", type=int, default=128)
    parser.add_argument("--classes", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--loop-batch", type=int, default=32, help="batch of the literal loop")
    args = parser.parse_args()
    try:
        from pytorch_metric_learning.losses import SupConLoss
    except ImportError as error:  # pragma: no cover - depends on the benchmark environment
        raise SystemExit("pip install pytorch-metric-learning (scripts/bench.sh does)") from error
    torch.manual_seed(0)
    n, d = args.batch, args.dim
    features = torch.randn(n, 2, d, requires_grad=True)
    labels = torch.randint(0, args.classes, (n,))
    fdcl = FDCLLoss()
    supcon = SupConLoss(temperature=0.1)

    def ours() -> None:
        fdcl(features, labels).backward()

    def pml_supcon() -> None:
        embeddings = torch.cat([features[:, 0], features[:, 1]], dim=0)
        supcon(embeddings, torch.cat([labels, labels])).backward()

    print(
        f"FDCL N={n} D={d} classes={args.classes}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads"
    )
    t_ours, t_pml = interleaved_medians(ours, pml_supcon, args.repeats)
    report(
        "FDCL fwd+bwd vs pytorch-metric-learning SupConLoss fwd+bwd", t_ours, t_pml, "pml", "<= 1.0"
    )

    small = torch.randn(args.loop_batch, 2, d, dtype=torch.float64, requires_grad=True)
    small_labels = torch.randint(0, args.classes, (args.loop_batch,))
    options = dict(temperature=0.1, alpha=1 / 7, focusing=1.0, weighting="logit")

    def ours_small() -> None:
        fdcl(small, small_labels).backward()

    def literal_loop() -> None:
        fdcl_oracle(small, small_labels, denominator="decoupled", **options).mean().backward()

    t_small, t_loop = interleaved_medians(ours_small, literal_loop, repeats=5, warmup=1)
    report(
        f"FDCL fwd+bwd vs the literal per-anchor loop (N={args.loop_batch}, float64)",
        t_small,
        t_loop,
        "loop",
        "<= 0.02 (>= 50x faster)",
    )


if __name__ == "__main__":
    main()
