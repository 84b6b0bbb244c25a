"""A fake cache of the ETH/UCY benchmark, shared by its tests."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from examples.sail.studies import eth_ucy_runs as bench
from examples.sail.studies.run_cache import save_result


def fake_cache(out: Path, budget: bench.Budget) -> None:
    """Two scenes of 100 test samples, variants 0 and F, two seeds; errors easy to check.
    F has most-probable-mode errors (twice its best of 20); 0 is cached as before they were
    measured."""
    for scene in ("eth", "hotel"):
        rank = torch.arange(100, dtype=torch.float64)
        (out / scene).mkdir(parents=True)
        baselines = {"cv1": (rank / 50, rank), "cv20": (rank / 200, rank / 2), "tokens": ()}
        torch.save(baselines, out / scene / "baselines.pt")
        for seed in (0, 1):
            for variant, scale in (("0", 1.0), ("F", 0.5)):
                fde = torch.full((100,), scale + seed)
                fde[-1] = 10.0 * scale  # the hardest sample by either ranking
                result = {"ade": fde / 2, "fde": fde, "budget": asdict(budget)}
                if variant == "F":
                    result |= {"ade1": fde, "fde1": 2 * fde}
                save_result(result, out / scene / f"{variant}-s{seed}.pt")
