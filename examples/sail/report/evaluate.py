"""Evaluate a trained SAIL run and write its long-tail report, next to constant velocity.

``python -m examples.sail evaluate --run runs/nuscenes``

Reads the run's ``checkpoint.pt`` (its model, training and data-source configuration),
predicts the evaluation split with the inference path only (`SAILPredictor.predict`: no
augmenter, momentum encoder, AMCL, FDCL or attribute supervision), saves the predictions as
``predictions.pt`` and writes ``report/`` (see `report.write_report`) with the run and the
constant-velocity baseline side by side. ``python -m examples.sail report A B --out DIR``
compares saved runs (e.g. the full model and an ablation).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import torch
from torch import Tensor

from ..data.prepared import Prepared, prepare
from ..data.sources import SourceConfig, load_samples
from ..model.baselines import constant_velocity, load_fde
from ..model.errors import predict
from ..model.predictor import SAILPredictor
from ..training.checkpoints import CHECKPOINT, load_checkpoint
from ..training.config import PARTS, TrainConfig
from . import RunPredictions, write_report

__all__ = ["baseline_run", "evaluate_run", "model_run"]


def _run(
    name: str,
    positions: Tensor,
    probs: Tensor,
    data: Prepared,
    stability: tuple[tuple[int, float], ...] = (),
) -> RunPredictions:
    samples = data.samples
    neighbours, neighbours_valid = samples.observed_neighbours
    return RunPredictions(
        name=name,
        positions=positions,
        probs=probs,
        future=samples.future,
        future_valid=samples.future_valid,
        history=samples.history,
        history_valid=samples.history_valid,
        neighbours=neighbours,
        neighbours_valid=neighbours_valid,
        error_rank=data.attributes.prediction_error,
        collision_risk=data.attributes.collision_risk,
        categories=data.attributes.categories,
        dt=samples.dt,
        tokens=samples.tokens,
        stability=stability,
    )


def model_run(name: str, model: SAILPredictor, data: Prepared, state: dict) -> RunPredictions:
    """The model's predictions with its EFC stability record (from the checkpoint ``state``,
    `Trainer.efc_stability`)."""
    positions, probs = predict(model, data)
    stability = tuple((int(epoch), float(ari)) for epoch, ari in state["efc_stability"])
    return _run(name, positions, probs, data, stability)


def baseline_run(data: Prepared) -> RunPredictions:
    """Constant velocity as a one-mode run."""
    samples = data.samples
    positions = constant_velocity(samples.history, samples.future.shape[1], samples.history_valid)
    return _run("Constant velocity", positions, torch.ones(len(data), 1), data)


def run_name(config: TrainConfig) -> str:
    """``"SAIL"`` or ``"SAIL w/o AMCL, FDCL"``, from the parts the run switched off."""
    off = [part.upper() for part in PARTS if not getattr(config, part)]
    return "SAIL" + (f" w/o {', '.join(off)}" if off else "")


def evaluate_run(
    run: Path, eval_split: str | None = None, baseline_fde: Path | None = None
) -> Path:
    """Predict the evaluation split of a trained run (its source as its checkpoint stores it,
    ``eval_split`` if given); write the predictions and the report."""
    state = load_checkpoint(run / CHECKPOINT)
    config = TrainConfig.from_dict(state["config"])
    if state.get("source") is None:
        raise SystemExit(
            f"{run / CHECKPOINT} does not record its data source (trained before runs stored "
            "it): train it again"
        )
    source = SourceConfig.from_dict(state["source"])
    source = replace(source, eval_split=eval_split or source.eval_split)
    samples = load_samples(source, "eval")
    fde = None if baseline_fde is None else load_fde(baseline_fde, len(samples))
    data = prepare(samples, fde)
    model = SAILPredictor(config.model)
    model.load_state_dict(state["model"])
    ours = model_run(state["name"] or run_name(config), model, data, state)
    ours.save(run / "predictions.pt")
    evaluated = "test" if source.source == "eth_ucy" else "validation"
    title = f"SAIL on {source.source} ({evaluated})"
    # Table 2 reads 2 s of prediction on nuScenes and the whole 4.8 s on ETH/UCY (paper)
    error_horizon = 2.0 if source.source == "nuscenes" else None
    return write_report(run / "report", [ours, baseline_run(data)], title, error_horizon)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a folder written by train")
    parser.add_argument("--eval-split", default=None)
    parser.add_argument("--baseline-fde", type=Path, default=None)
    args = parser.parse_args(argv)
    path = evaluate_run(args.run, args.eval_split, args.baseline_fde)
    print(f"report: {path}")
