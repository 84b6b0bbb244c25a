"""ETH/UCY leave-one-scene-out: SAIL, its Table 8 ablations, the plain predictor, constant velocity.

``python -m examples.sail.eth_ucy_benchmark --root PATH/TO/eth_ucy --out runs/eth_ucy``

For each of the five scenes, every variant trains on the scene's ``train`` split, keeps the
epoch with the lowest best-of-20 minFDE on (a fixed subset of) ``val`` and is evaluated on
``test``: 8 observed → 12 predicted steps at 0.4 s, best-of-20 minADE/minFDE per sample and
minADE_1/minFDE_1 of the most probable mode (after the mode scorer is refitted on the kept
epoch's modes).

Variants (the paper's Table 8 letters): ``F`` full SAIL; ``A`` without AGTA (the augmenter's
policy stays uniform: one random strategy per sample); ``B`` without attribute supervision;
``C`` without AMCL; ``D`` static clustering (EFC once after the warm-up); ``E`` without FDCL;
``0`` the plain predictor (no attribute heads, no augmentation, no contrastive loss); ``H`` a
diagnostic, not in the paper: variant 0 with the attribute heads (the architecture of A–F
without any of their losses); ``cv1`` constant velocity; ``cv20`` sampled constant velocity
(the last velocity turned by an angle drawn from N(0, 25°), 20 samples; Schöller et al. 2020).
The options of `LongTailObjective` are variants too, each ``F`` with one option changed:
``Fw`` FDCL during the warm-up as well, ``Fn`` EFC on L2-normalised embeddings, ``Fp`` a
projection head (hidden width 64) before AMCL and FDCL, ``Fk`` FDCL on the momentum key
(no second online pass); ``--variants`` names them (the default
is the Table 8 set). Every run also keeps its per-window errors on the validation subset, from
which `selection` chooses among the options.

Every trained run is cached under ``OUT/SCENE/VARIANT-sSEED.pt`` (per-sample test and
validation errors, the selected epoch, its validation error, the training time), written
atomically, so an interrupted benchmark resumes where it stopped (``--variants`` and
``--seeds`` choose what to add); ``--report`` then (re)writes the tables from whatever is
cached: ``eth_ucy.csv`` (one row per scene, variant, seed, ranking and subset),
``eth_ucy_tables.md`` and ``eth_ucy_tails.png``. Two rankings define the tails: ``cv``
(constant velocity's FDE) and ``plain`` (variant 0's FDE with the same seed).

The tables end with constant velocity under a second protocol, the one of the constant-velocity
paper's code (`truncated_windows`), because its published figures are measured that way.
"""

from __future__ import annotations

import argparse
import copy
import csv
import math
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from longtail_contrast.metrics import long_tail_table, min_ade, min_fde

from .baselines import constant_velocity
from .eth_ucy import FUTURE, OBSERVED, SCENES, EthUcySource, read_tracks
from .evaluate import sample_errors
from .model import SAILConfig
from .pooled import pooled_changes, pooled_markdown, pooled_rankings
from .run_cache import is_cached, save_result
from .train import Prepared, TrainConfig, Trainer, prepare
from .variants import TABLE8, TRAINED, with_variant

BASELINES = ("cv1", "cv20")
COLUMNS = {"ade": "minADE", "fde": "minFDE", "ade1": "minADE_1", "fde1": "minFDE_1"}
TOP1 = ("minADE_1", "minFDE_1")
SUBSETS = ("Top 1%", "Top 2%", "Top 3%", "Top 4%", "Top 5%", "Rest", "All")
CV_ANGLE_STD = math.radians(25.0)
MODES = 20


@dataclass(frozen=True)
class Budget:
    """What one trained run may spend (the paper: 120 epochs of every window, on a GPU)."""

    epochs: int = 8
    samples_per_epoch: int = 2048
    warmup_epochs: int = 2
    recluster_every: int = 2
    val_samples: int = 2000
    max_neighbours: int = 16
    mode_refit_epochs: int = TrainConfig.mode_refit_epochs


def variant_config(variant: str, seed: int, budget: Budget) -> TrainConfig:
    """The training configuration of one variant: the paper's defaults within the budget."""
    model = SAILConfig(num_modes=MODES, history_steps=OBSERVED, future_steps=FUTURE)
    config = TrainConfig(
        epochs=budget.epochs,
        seed=seed,
        warmup_epochs=budget.warmup_epochs,
        recluster_every=budget.recluster_every,
        samples_per_epoch=budget.samples_per_epoch,
        mode_refit_epochs=0,  # train_variant refits the scorer on the epoch it keeps
        max_simplify=0.2,  # pedestrian scale, see the augmentation docs
        max_shift=0.3,
        model=model,
    )
    return with_variant(config, variant)


def sampled_constant_velocity(history: Tensor, samples: int, seed: int) -> Tensor:
    """``(N, T_obs, 2)`` -> ``(N, samples, 12, 2)``: constant velocity, its last velocity
    turned by angles drawn from N(0, 25°) (the first sample keeps it)."""
    straight = constant_velocity(history, FUTURE)  # (N, 1, T, 2)
    generator = torch.Generator().manual_seed(seed)
    angles = CV_ANGLE_STD * torch.randn(history.shape[0], samples, generator=generator)
    angles[:, 0] = 0.0
    cos, sin = torch.cos(angles)[..., None], torch.sin(angles)[..., None]
    offset = straight - history[:, -1, None, None]
    turned = torch.stack(
        [cos * offset[..., 0] - sin * offset[..., 1], sin * offset[..., 0] + cos * offset[..., 1]],
        dim=-1,
    )
    return history[:, -1, None, None] + turned


def constant_velocity_errors(data: Prepared, samples: int, seed: int) -> tuple[Tensor, Tensor]:
    """``(N,)`` best-of-``samples`` minADE and minFDE of `sampled_constant_velocity`."""
    positions = sampled_constant_velocity(data.samples.history, samples, seed)
    return min_ade(positions, data.samples.future), min_fde(positions, data.samples.future)


def truncated_windows(tracks: list[np.ndarray]) -> tuple[Tensor, Tensor]:
    """The windows of the constant-velocity paper's code: every start along every track,
    20 annotations where the track has them, down to 10 (8 observed + 2 future) at its end.

    Returns ``(W, 20, 2)`` positions (zeros past a track's end) and ``(W, 12)`` bool, True
    on the future steps a window has.
    """
    length, shortest = OBSERVED + FUTURE, OBSERVED + 2
    positions, valid = [], []
    for track in tracks:
        for start in range(len(track) - shortest + 1):
            window = track[start : start + length]
            padded = np.zeros((length, 2))
            padded[: len(window)] = window
            positions.append(padded)
            valid.append(np.arange(FUTURE) < len(window) - OBSERVED)
    if not positions:
        return torch.zeros(0, length, 2), torch.zeros(0, FUTURE, dtype=torch.bool)
    return torch.from_numpy(np.stack(positions)), torch.from_numpy(np.stack(valid))


def truncated_protocol_constant_velocity(
    root: Path, scene: str, seed: int = 0
) -> dict[str, tuple[float, float]]:
    """Mean minADE/minFDE of ``cv1`` and ``cv20`` on a scene's test split under the
    constant-velocity paper's protocol (`truncated_windows`; ADE over the steps a window
    has, FDE at its last one), which is where its published 0.39/0.83 and 0.28/0.56 come
    from. The trained variants are never scored this way."""
    files = EthUcySource(root, scene, "test").files
    tracks = [track for path in files for track in read_tracks(path)]
    positions, valid = truncated_windows(tracks)
    history, future = positions[:, :OBSERVED], positions[:, OBSERVED:]
    errors = {}
    for name, samples in (("cv1", 1), ("cv20", MODES)):
        predicted = sampled_constant_velocity(history, samples, seed)
        errors[name] = (
            float(min_ade(predicted, future, valid).mean()),
            float(min_fde(predicted, future, valid).mean()),
        )
    return errors


def train_variant(
    variant: str, seed: int, train: Prepared, val: Prepared, test: Prepared, budget: Budget
) -> dict[str, object]:
    """Train, keep the epoch with the lowest validation minFDE (best of 20, which the mode
    probabilities do not change), refit its mode scorer, evaluate it on ``test``."""
    start = time.perf_counter()
    trainer = Trainer(variant_config(variant, seed, budget), train)
    best_fde, best_state, best_epoch = math.inf, None, 0
    for _ in range(budget.epochs):
        trainer.train_epoch()
        val_fde = float(sample_errors(trainer.model, val)["fde"].mean())
        if val_fde < best_fde:
            best_fde, best_epoch = val_fde, trainer.epoch
            best_state = copy.deepcopy(trainer.model.state_dict())
    trainer.model.load_state_dict(best_state)
    trainer.refit_mode_scorer(budget.mode_refit_epochs)
    return {
        **sample_errors(trainer.model, test),
        "val": sample_errors(trainer.model, val),
        "val_fde": best_fde,
        "epoch": best_epoch,
        "seconds": time.perf_counter() - start,
        "budget": asdict(budget),
        "log": trainer.log,
    }


def run(
    root: Path,
    out: Path,
    scenes: list[str],
    seeds: list[int],
    budget: Budget,
    variants: tuple[str, ...] = TRAINED,
) -> None:
    """Every missing (scene, variant, seed) run, cached as it finishes."""
    for scene in scenes:
        wanted = [
            (variant, seed)
            for seed in seeds
            for variant in variants
            if not is_cached(out / scene / f"{variant}-s{seed}.pt", budget)
        ]
        baselines = out / scene / "baselines.pt"
        if not wanted and baselines.exists():
            continue
        splits = {
            split: prepare(EthUcySource(root, scene, split).samples(budget.max_neighbours))
            for split in ("train", "val", "test")
        }
        val = splits["val"]
        if len(val) > budget.val_samples:  # a fixed, seed-independent subset
            keep = torch.randperm(len(val), generator=torch.Generator().manual_seed(0))
            val = val.select(keep[: budget.val_samples].sort().values)
        if not baselines.exists() or "val_cv1" not in torch.load(baselines, weights_only=False):
            cv1, cv20 = (constant_velocity_errors(splits["test"], k, 0) for k in (1, MODES))
            result = {"cv1": cv1, "cv20": cv20, "tokens": splits["test"].samples.tokens}
            result["val_cv1"] = constant_velocity_errors(val, 1, 0)  # ranks the val tails
            save_result(result, baselines)
        for variant, seed in wanted:
            print(f"{scene} {variant} seed {seed}: training", flush=True)
            result = train_variant(variant, seed, splits["train"], val, splits["test"], budget)
            save_result(result, out / scene / f"{variant}-s{seed}.pt")
            print(
                f"{scene} {variant} seed {seed}: test {float(result['ade'].mean()):.3f}/"
                f"{float(result['fde'].mean()):.3f} (epoch {result['epoch']}, "
                f"{result['seconds']:.0f} s)",
                flush=True,
            )


def collect(out: Path, scenes: list[str]) -> list[dict[str, object]]:
    """The CSV rows of every cached run: scene, variant, seed, ranking, subset, minADE, minFDE
    (best of 20) and minADE_1, minFDE_1 (the most probable mode; None for ``cv20``, whose
    samples have no probabilities, and for runs cached before they were measured)."""
    rows: list[dict[str, object]] = []
    for scene in scenes:
        folder = out / scene
        if not (folder / "baselines.pt").exists():
            continue
        baselines = torch.load(folder / "baselines.pt", weights_only=False)
        runs: dict[tuple[str, int], dict[str, Tensor]] = {}
        for path in sorted(folder.glob("*-s*.pt")):
            variant, seed = path.stem.rsplit("-s", 1)
            result = torch.load(path, weights_only=False)
            runs[(variant, int(seed))] = {key: result[key] for key in COLUMNS if key in result}
        seeds = sorted({seed for _, seed in runs} | {0})
        for seed in seeds:
            rankings = {"cv": baselines["cv1"][1]}
            if ("0", seed) in runs:
                rankings["plain"] = runs[("0", seed)]["fde"]
            entries = {v: runs[(v, seed)] for v in TRAINED if (v, seed) in runs}
            if seed == seeds[0]:
                cv1_ade, cv1_fde = baselines["cv1"]
                entries["cv1"] = {"ade": cv1_ade, "fde": cv1_fde, "ade1": cv1_ade, "fde1": cv1_fde}
                entries["cv20"] = dict(zip(("ade", "fde"), baselines["cv20"], strict=True))
            for ranking, rank_by in rankings.items():
                for variant, errors in entries.items():
                    columns = {COLUMNS[key]: value for key, value in errors.items()}
                    table = long_tail_table(columns, rank_by)
                    for subset in SUBSETS:
                        row = {
                            "scene": scene,
                            "variant": variant,
                            "seed": seed if variant not in BASELINES else 0,
                            "ranking": ranking,
                            "subset": subset,
                        }
                        rows.append(row | {c: table[subset].get(c) for c in COLUMNS.values()})
    return rows


def write_csv(rows: list[dict[str, object]], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    columns = ["scene", "variant", "seed", "ranking", "subset", *COLUMNS.values()]
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            numbers = {c: "" if row[c] is None else f"{row[c]:.4f}" for c in COLUMNS.values()}
            writer.writerow(row | numbers)


def _cell(values: list[tuple[float, float]]) -> str:
    """``"ADE/FDE"``, with ``± std`` over seeds when there are several."""
    ades, fdes = [v[0] for v in values], [v[1] for v in values]
    if len(values) == 1:
        return f"{ades[0]:.2f}/{fdes[0]:.2f}"
    return (
        f"{statistics.mean(ades):.2f}±{statistics.stdev(ades):.2f}/"
        f"{statistics.mean(fdes):.2f}±{statistics.stdev(fdes):.2f}"
    )


def scenes_present(rows: list[dict[str, object]], scenes: list[str]) -> list[str]:
    """The scenes of ``scenes`` that have rows, in their order."""
    have = {row["scene"] for row in rows}
    return [scene for scene in scenes if scene in have]


def seed_means(
    rows: list[dict[str, object]],
    scenes: list[str],
    scene: str,
    variant: str,
    ranking: str,
    subset: str,
    metrics: tuple[str, str] = ("minADE", "minFDE"),
) -> dict[int, tuple[float, float]]:
    """The (ADE, FDE) ``metrics`` of a table cell per seed; for ``scene="AVG"`` the mean over
    ``scenes``, only for the seeds that have every one of them. Rows without the metrics
    (None) are skipped."""
    per_seed: dict[int, list[tuple[float, float]]] = {}
    wanted = (variant, ranking, subset)
    ade, fde = metrics
    for row in rows:
        if (
            (row["variant"], row["ranking"], row["subset"]) == wanted
            and scene in ("AVG", row["scene"])
            and row.get(ade) is not None
        ):
            per_seed.setdefault(row["seed"], []).append((row[ade], row[fde]))
    return {
        seed: (statistics.mean(a for a, _ in v), statistics.mean(f for _, f in v))
        for seed, v in sorted(per_seed.items())
        if scene != "AVG" or len(v) == len(scenes)
    }


def paired_changes(
    rows: list[dict[str, object]], scenes: list[str], variant: str, ranking: str, subset: str
) -> list[float]:
    """The AVG minFDE change of ``variant`` against variant 0 trained with the same seed, in
    %, one per seed that both have (negative is better)."""
    ours = seed_means(rows, scenes, "AVG", variant, ranking, subset)
    plain = seed_means(rows, scenes, "AVG", "0", ranking, subset)
    return [100 * (ours[s][1] - plain[s][1]) / plain[s][1] for s in ours if s in plain]


def gain_table(rows: list[dict[str, object]], scenes: list[str]) -> str:
    """Each long-tail variant's `paired_changes` on the Top 1 % by either ranking and on All:
    mean ± std over the seeds."""
    present = scenes_present(rows, scenes)
    columns = [("cv", "Top 1%"), ("plain", "Top 1%"), ("cv", "All")]  # All has no ranking
    lines = [
        "AVG minFDE change against variant 0 trained with the same seed (%; negative is "
        "better), mean ± std over the seeds; n is the number of seeds.",
        "",
        "| Variant | n | Top 1% (`cv`) | Top 1% (`plain`) | All |",
        "| --- | --- | --- | --- | --- |",
    ]
    for variant in TRAINED[1:]:
        cells, count = [], 0
        for ranking, subset in columns:
            changes = paired_changes(rows, present, variant, ranking, subset)
            count = max(count, len(changes))
            cells.append(_spread(changes))
        if count:
            lines.append(f"| {variant} | {count} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _spread(values: list[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:+.1f}"
    return f"{statistics.mean(values):+.1f} ± {statistics.stdev(values):.1f}"


def section(name: str, text: str) -> str:
    """``text`` between the markers of a pymdownx.snippets section, so that a docs page can
    include it alone with ``--8<-- "eth_ucy_tables.md:name"``."""
    return f"<!-- --8<-- [start:{name}] -->\n{text}<!-- --8<-- [end:{name}] -->\n"


def report_markdown(
    rows: list[dict[str, object]],
    scenes: list[str],
    truncated: dict[str, dict[str, tuple[float, float]]],
) -> str:
    """``eth_ucy_tables.md``: the sections ``overall`` and ``tails`` (`markdown_tables`),
    ``top1`` (`top1_table`), ``gains`` (`gain_table`) and ``protocol`` (`protocol_table`)."""
    return "\n".join(
        [
            markdown_tables(rows, scenes),
            section("top1", top1_table(rows, scenes)),
            section("gains", gain_table(rows, scenes)),
            section("protocol", protocol_table(rows, truncated)),
        ]
    )


def markdown_tables(rows: list[dict[str, object]], scenes: list[str]) -> str:
    """Two sections: ``overall``, All per scene + AVG; ``tails``, the tails on AVG per
    ranking."""
    present = scenes_present(rows, scenes)
    variants = [v for v in (*BASELINES, *TRAINED) if any(r["variant"] == v for r in rows)]

    def values(scene: str, variant: str, ranking: str, subset: str) -> list[tuple[float, float]]:
        return list(seed_means(rows, present, scene, variant, ranking, subset).values())

    lines = [
        "Best-of-20 minADE/minFDE (m) on each scene's test split, all samples; mean ± standard "
        "deviation over seeds where there are several.",
        "",
        "| Variant | " + " | ".join([*present, "AVG"]) + " |",
        "| --- | " + " | ".join("---" for _ in [*present, "AVG"]) + " |",
    ]
    for variant in variants:
        cells = [values(s, variant, "cv", "All") for s in [*present, "AVG"]]
        lines.append(f"| {variant} | " + " | ".join(_cell(c) if c else "-" for c in cells) + " |")
    overall = "\n".join(lines) + "\n"
    blocks = []
    for ranking, title in (("cv", "constant velocity's FDE"), ("plain", "variant 0's FDE")):
        lines = [
            f"Tails ranked by {title} (`{ranking}`), averaged over the scenes (AVG).",
            "",
            "| Variant | " + " | ".join(SUBSETS) + " |",
            "| --- | " + " | ".join("---" for _ in SUBSETS) + " |",
        ]
        for variant in variants:
            cells = [values("AVG", variant, ranking, subset) for subset in SUBSETS]
            if any(cells):
                lines.append(
                    f"| {variant} | " + " | ".join(_cell(c) if c else "-" for c in cells) + " |"
                )
        blocks.append("\n".join(lines) + "\n")
    tails = "\n".join(blocks)
    return section("overall", overall) + "\n" + section("tails", tails)


def top1_table(rows: list[dict[str, object]], scenes: list[str]) -> str:
    """minADE_1/minFDE_1 (the most probable mode) per scene and AVG, next to best of 20 on
    AVG, all samples, for every run that has them."""
    present = scenes_present(rows, scenes)
    lines = [
        "The most probable mode: minADE_1/minFDE_1 (m) on each scene's test split, all "
        "samples, next to best of 20 on AVG; mean ± std over seeds where there are several.",
        "",
        "| Variant | " + " | ".join([*present, "AVG", "AVG best of 20"]) + " |",
        "| --- | " + " | ".join("---" for _ in [*present, "AVG", "AVG best of 20"]) + " |",
    ]
    for variant in (*BASELINES, *TRAINED):
        top1 = [
            list(seed_means(rows, present, s, variant, "cv", "All", TOP1).values())
            for s in [*present, "AVG"]
        ]
        if not any(top1):
            continue
        best = list(seed_means(rows, present, "AVG", variant, "cv", "All").values())
        cells = [_cell(c) if c else "-" for c in [*top1, best]]
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def protocol_table(
    rows: list[dict[str, object]], truncated: dict[str, dict[str, tuple[float, float]]]
) -> str:
    """Constant velocity on this benchmark's full windows (from ``rows``) and on the
    constant-velocity paper's truncated ones (``truncated[scene][baseline]``, from
    `truncated_protocol_constant_velocity`), per scene and AVG."""
    scenes = list(truncated)
    lines = [
        "Constant velocity under two window protocols: minADE/minFDE (m), test splits.",
        "",
        "| Baseline | Windows | " + " | ".join([*scenes, "AVG"]) + " |",
        "| --- | --- | " + " | ".join("---" for _ in [*scenes, "AVG"]) + " |",
    ]
    for baseline in BASELINES:
        full = [
            list(seed_means(rows, scenes, s, baseline, "cv", "All").values())
            for s in [*scenes, "AVG"]
        ]
        cut = [truncated[s][baseline] for s in scenes]
        cut.append(tuple(statistics.mean(v[i] for v in cut) for i in (0, 1)))
        lines.append(
            f"| {baseline} | 20 steps (this benchmark) | "
            + " | ".join(_cell(c) if c else "-" for c in full)
            + " |"
        )
        lines.append(
            f"| {baseline} | 10–20 steps (CV paper's code) | "
            + " | ".join(_cell([c]) for c in cut)
            + " |"
        )
    return "\n".join(lines) + "\n"


def plot_tails(rows: list[dict[str, object]], scenes: list[str], path: Path) -> Path:
    """AVG minFDE per subset (ranked by constant velocity) per variant, and each trained
    variant's `paired_changes` against variant 0 per subset (mean, with the std over seeds
    as error bars)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    present = scenes_present(rows, scenes)

    def avg(variant: str, subset: str) -> float | None:
        per_seed = seed_means(rows, present, "AVG", variant, "cv", subset)
        return statistics.mean(fde for _, fde in per_seed.values()) if per_seed else None

    variants = [v for v in (*BASELINES, *TRAINED) if avg(v, "All") is not None]
    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 4.2))
    positions = range(len(SUBSETS))
    for number, variant in enumerate(variants):
        color = f"C{number}"  # one colour per variant in both panels
        values = [avg(variant, subset) for subset in SUBSETS]
        left.plot(positions, values, marker="o", label=variant, color=color)
        if variant not in TRAINED[1:]:
            continue
        changes = [paired_changes(rows, present, variant, "cv", subset) for subset in SUBSETS]
        if all(changes):
            means = [statistics.mean(c) for c in changes]
            spread = [statistics.stdev(c) if len(c) > 1 else 0.0 for c in changes]
            label = f"{variant} (n={len(changes[0])})"
            right.errorbar(
                positions, means, yerr=spread, marker="o", capsize=3, label=label, color=color
            )
    for ax in (left, right):
        ax.set_xticks(list(positions), SUBSETS)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
    left.set_ylabel("AVG best-of-20 minFDE (m)")
    left.set_title("Tails by constant velocity's FDE")
    right.axhline(0.0, color="black", linewidth=0.8)
    right.set_ylabel("minFDE change vs variant 0, same seed (%)")
    right.set_title("Change against the plain predictor (below 0 is better)")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def pooled_report(
    rows: list[dict[str, object]], out: Path, scenes: list[str], heldout_seed: int | None
) -> str:
    """The ``pooled`` section: every long-tail variant against variant 0 on the pooled tails
    (`pooled.pooled_changes`), over the seeds in ``rows`` but ``heldout_seed``."""
    present = scenes_present(rows, scenes)
    seeds = sorted({int(row["seed"]) for row in rows} - {heldout_seed})
    rankings = pooled_rankings(out, present, heldout_seed)
    changes = {v: pooled_changes(out, present, v, seeds, rankings) for v in TRAINED[1:]}
    return pooled_markdown({v: table for v, table in changes.items() if table})


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, required=True, help="folder with eth/, hotel/, ...")
    parser.add_argument("--out", type=Path, default=Path("runs/eth_ucy"))
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--variants", nargs="+", default=list(TABLE8), choices=TRAINED)
    parser.add_argument("--epochs", type=int, default=Budget.epochs)
    parser.add_argument("--samples-per-epoch", type=int, default=Budget.samples_per_epoch)
    parser.add_argument("--report", type=Path, default=None, help="write the CSV and tables here")
    parser.add_argument("--report-only", action="store_true", help="train nothing")
    parser.add_argument(
        "--heldout-seed",
        type=int,
        default=None,
        help="variant 0 of this seed ranks the pooled tails (plain_heldout) and is not compared",
    )
    args = parser.parse_args(argv)
    budget = Budget(epochs=args.epochs, samples_per_epoch=args.samples_per_epoch)
    if not args.report_only:
        run(args.root, args.out, args.scenes, args.seeds, budget, tuple(args.variants))
    if args.report is not None:
        rows = collect(args.out, args.scenes)
        write_csv(rows, args.report / "eth_ucy.csv")
        truncated = {
            scene: truncated_protocol_constant_velocity(args.root, scene)
            for scene in scenes_present(rows, args.scenes)
        }
        tables = report_markdown(rows, args.scenes, truncated)
        tables += "\n" + section(
            "pooled", pooled_report(rows, args.out, args.scenes, args.heldout_seed)
        )
        (args.report / "eth_ucy_tables.md").write_text(tables)
        plot_tails(rows, args.scenes, args.report / "eth_ucy_tails.png")
        print(f"wrote eth_ucy.csv, eth_ucy_tables.md and eth_ucy_tails.png to {args.report}")


if __name__ == "__main__":
    main()
