"""AMCL forward+backward against MoCo's InfoNCE and against one bare similarity matmul.

Run: ``bash scripts/bench.sh`` (or ``python benchmarks/bench_amcl.py`` in the project venv).
Prints one line per comparison: our median, the baseline's median, their ratio.
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F
from _timing import interleaved_medians, report

from longtail_contrast import AMCLLoss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--dim", type=int, default=128)
    parser.add_argument("--queue", type=int, default=65536)
    parser.add_argument("--negatives", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    torch.manual_seed(0)
    n, d, m = args.batch, args.dim, args.queue

    amcl = AMCLLoss(d, queue_size=m, num_negatives=args.negatives)
    amcl.queue.enqueue(F.normalize(torch.randn(m, d), dim=1), torch.arange(m))
    query = torch.randn(n, d, requires_grad=True)
    key = torch.randn(n, d)
    indices = torch.randint(0, 4 * m, (n,))
    queue_keys = amcl.queue.keys.clone()

    def ours() -> None:
        amcl(query, key, indices=indices).backward()

    def moco_infonce() -> None:
        q = F.normalize(query, dim=1)
        k = F.normalize(key, dim=1)
        logits = torch.cat([(q * k).sum(1, keepdim=True), q @ queue_keys.T], dim=1) / 0.07
        F.cross_entropy(logits, torch.zeros(n, dtype=torch.long)).backward()

    def bare_matmul() -> None:
        with torch.no_grad():
            query @ queue_keys.T

    print(
        f"AMCL N={n} D={d} queue={m} negatives={args.negatives}, "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads"
    )
    t_ours, t_moco = interleaved_medians(ours, moco_infonce, args.repeats)
    report("AMCL fwd+bwd vs MoCo InfoNCE fwd+bwd", t_ours, t_moco, "moco", "<= 0.5")
    t_ours, t_bare = interleaved_medians(ours, bare_matmul, args.repeats)
    report("AMCL fwd+bwd vs bare no-grad q @ queue.T", t_ours, t_bare, "matmul", "<= 2.5")


if __name__ == "__main__":
    main()
