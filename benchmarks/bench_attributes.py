"""Collision risk (eq. 2) of a large batch against a numpy loop and one eager elementwise pass.

Run: ``bash scripts/bench.sh`` (or ``python benchmarks/bench_attributes.py`` in the project venv).
10,000 targets x 50 neighbours x 18 steps of float32 random-walk positions, some invalid, with
finite-difference velocities. ``collision_risk`` is compared with

* a numpy loop over the targets, each iteration vectorised over neighbours and time, computing
  the same formula (finite-difference velocities with their validity, the contact-distance floor,
  the pair masks); both results are checked to agree to 1e-4 before any timing;
* one eager elementwise pass over the neighbour tensor (``others - target[:, None]`` in torch),
  the cost of merely touching every neighbour position once.

Prints one line per comparison (medians of interleaved runs).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from _timing import interleaved_medians, report

from longtail_contrast.attributes import collision_risk


def random_scene(
    num: int, neighbours: int, steps: int, dt: float, seed: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random-walk target and neighbour tracks (float32) with ~2 % / ~15 % invalid points."""
    g = torch.Generator().manual_seed(seed)

    def walk(*shape: int, spread: float) -> torch.Tensor:
        start = spread * (2 * torch.rand(*shape, 1, 2, generator=g) - 1)
        vel = 8 * torch.randn(*shape, 1, 2, generator=g)
        vel = vel + 2 * torch.randn(*shape, steps, 2, generator=g)
        return start + torch.cumsum(vel * dt, dim=-2)

    target = walk(num, spread=5.0)
    others = walk(num, neighbours, spread=40.0)
    target_valid = torch.rand(num, steps, generator=g) > 0.02
    others_valid = torch.rand(num, neighbours, steps, generator=g) > 0.15
    # padding is zeros, as the conventions say
    target = target * target_valid[..., None]
    others = others * others_valid[..., None]
    return target, others, target_valid, others_valid


def fd_velocity_np(pos: np.ndarray, valid: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Finite differences along the time axis (-2 for positions, -1 for masks)."""
    vel = np.empty_like(pos)
    vel[..., 1:, :] = (pos[..., 1:, :] - pos[..., :-1, :]) / dt
    vel[..., 0, :] = vel[..., 1, :]  # v_0 = (c_1 - c_0) / dt
    ok = np.empty_like(valid)
    ok[..., 1:] = valid[..., 1:] & valid[..., :-1]
    ok[..., 0] = ok[..., 1]
    return vel, ok


def numpy_loop(
    target: np.ndarray,
    others: np.ndarray,
    target_valid: np.ndarray,
    others_valid: np.ndarray,
    dt: float,
    contact: float,
) -> np.ndarray:
    """Eq. (2) one target at a time, vectorised over neighbours and time."""
    out = np.zeros(target.shape[0], dtype=target.dtype)
    floor = np.asarray(contact * contact, dtype=target.dtype)
    for n in range(target.shape[0]):
        tv, tok = fd_velocity_np(target[n], target_valid[n], dt)  # (T, 2), (T,)
        ov, ook = fd_velocity_np(others[n], others_valid[n], dt)  # (A, T, 2), (A, T)
        dc = others[n] - target[n][None]
        dv = ov - tv[None]
        closing = np.maximum(-(dc * dv).sum(-1), 0)
        dist2 = np.maximum((dc * dc).sum(-1), floor)
        ok = ook & tok[None] & others_valid[n] & target_valid[n][None]
        ratio = np.where(ok, closing / dist2, 0)
        out[n] = ratio.max() if ratio.size else 0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--num", type=int, default=10_000)
    parser.add_argument("--neighbours", type=int, default=50)
    parser.add_argument("--steps", type=int, default=18)
    parser.add_argument("--dt", type=float, default=0.5)
    parser.add_argument("--contact", type=float, default=0.5)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--loop-repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    target, others, target_valid, others_valid = random_scene(
        args.num, args.neighbours, args.steps, args.dt, seed=0
    )
    arrays = [x.numpy() for x in (target, others, target_valid, others_valid)]

    def ours() -> torch.Tensor:
        return collision_risk(
            target, others, args.dt, target_valid, others_valid, contact_distance=args.contact
        )

    def loop() -> np.ndarray:
        return numpy_loop(*arrays, args.dt, args.contact)

    def elementwise() -> torch.Tensor:
        return others - target[:, None]

    result = ours()
    reference = loop()
    assert result.dtype == torch.float32 and result.shape == (args.num,)
    np.testing.assert_allclose(result.numpy(), reference, rtol=1e-4, atol=1e-4)
    print(
        f"collision_risk: {args.num} targets x {args.neighbours} neighbours x {args.steps} steps "
        f"(float32), {int((reference > 0).sum())} targets with a closing neighbour, results agree "
        f"with the numpy loop to 1e-4; torch {torch.__version__}, {torch.get_num_threads()} threads"
    )
    shape = f"{args.num}x{args.neighbours}x{args.steps}"
    t_ours, t_loop = interleaved_medians(ours, loop, args.loop_repeats, 1)
    report(
        f"collision_risk {shape} vs numpy loop over targets",
        t_ours, t_loop, "numpy loop", ">= 10x faster (ratio <= 0.1)",
    )  # fmt: skip
    t_ours, t_pass = interleaved_medians(ours, elementwise, args.repeats, 2)
    report(
        f"collision_risk {shape} vs one eager elementwise pass (others - target[:, None])",
        t_ours, t_pass, "elementwise pass", "<= 4",
    )  # fmt: skip


if __name__ == "__main__":
    main()
