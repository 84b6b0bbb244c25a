"""Everything a training run depends on: `TrainConfig` (the model's `SAILConfig` in it), saved
in every checkpoint; the flags of `train` are generated from its fields."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ..flags import option
from ..model.predictor import SAILConfig

__all__ = ["PARTS", "TrainConfig"]

PARTS = ("agta", "adp", "amcl", "efc", "fdcl")


@dataclass
class TrainConfig:
    """Everything a run depends on (saved in the checkpoint); defaults are the paper's.

    ``agta``, ``adp``, ``amcl``, ``efc`` and ``fdcl`` switch the long-tail parts on; each
    ``False`` is one ablation of the paper's Table 8. ``max_simplify`` and ``max_shift`` (m)
    scale the augmenter to the agents: the vehicle defaults, and 0.2 / 0.3 for pedestrians.
    ``workers`` does not change the results. ``samples_per_epoch`` caps an epoch to a fresh
    random subset of that many samples (``None``: all of them), to fit a CPU budget. A batch
    holds a scene's targets in runs of at most ``scene_targets`` (``None``: whole scenes),
    each run's agents encoded once (`data.scenes.Scenes.order`).
    ``mode_refit_epochs`` passes of L_cls alone fit the mode scorer on the final predictor's
    modes after the last epoch (0: the scorer keeps what joint training gave it). They cost a
    forward pass over the training samples, whose scorer inputs are held in memory
    (``N × (D + K D + 2 T_h + 2 K T_f)`` floats), and steps of the small scorer only: in
    batches as large as leave 64 steps per pass, between ``batch_size`` and
    ``mode_refit_batch_size``, with the learning rate scaled by the square root of the
    batch's ratio to ``batch_size`` (a step of the scorer costs about the same at 32 samples
    as at 512, so batches of 32 made the refit a third of a short ETH/UCY run).
    ``fdcl_during_warmup``, ``fdcl_view``, ``efc_normalize`` and ``projection_dim`` are the
    options of `LongTailObjective` of the same names (their defaults are the paper's reading);
    with ``fdcl_view="key"`` the step makes no second online pass, and the augmenter's reward
    is the distance to the momentum embedding of the view. ``bf16`` runs the loss terms under
    bfloat16 autocast (backward and the optimiser step outside it): faster only where the
    CPU has bf16 matrix units (AMX); measure with ``benchmarks/bench_sail_training.py``, which
    prints both, before choosing it.
    """

    epochs: int = option(120, "epochs (the paper's schedule is defined over 120)")
    batch_size: int = option(32, "targets per step")
    lr: float = option(5e-4, "Adam's learning rate")
    seed: int = option(0, "the run's seed (data order, initialisation, augmentation, EFC)")
    lambdas: tuple[float, float, float] = (1.0, 1.0, 0.1)
    warmup_epochs: int = option(10, "epochs before the first clustering (AMCL alone)")
    recluster_every: int = option(5, "epochs between re-clusterings after the warm-up")
    num_clusters: int = 5
    queue_size: int = 4096
    num_negatives: int = 256
    momentum: tuple[float, float] = (0.95, 0.999)
    max_simplify: float = 0.5
    max_shift: float = 1.0
    agta: bool = option(True, "A: the attribute-guided augmenter learns its policy")
    adp: bool = option(True, "B: L_attr supervises the attribute heads")
    amcl: bool = option(True, "C: L_amcl against the momentum model")
    efc: bool = option(True, "D: re-cluster every few epochs (off: once, then fixed)")
    fdcl: bool = option(True, "E: L_fdcl under EFC's pseudo-labels")
    workers: int = option(0, "DataLoader workers (spawn)", minimum=0)
    samples_per_epoch: int | None = option(
        None, "a fresh random subset of this many training samples per epoch (default: all)",
        minimum=1,
    )  # fmt: skip
    scene_targets: int | None = 4
    mode_refit_epochs: int = option(
        16, "passes of L_cls alone that fit the mode scorer after the last epoch (0: none)",
        minimum=0,
    )  # fmt: skip
    mode_refit_batch_size: int = 512
    fdcl_during_warmup: bool = option(
        False, "FDCL from the first step (the paper: only after the first clustering)"
    )
    fdcl_view: str = option(
        "online", "FDCL's second view: a second online pass (the paper) or the momentum key",
        choices=("online", "key"),
    )  # fmt: skip
    efc_normalize: bool = option(False, "EFC clusters L2-normalised embeddings")
    projection_dim: int | None = option(
        None, "hidden width of a projection head before AMCL and FDCL (default: none)", minimum=1
    )
    bf16: bool = option(
        False, "the loss terms under bfloat16 autocast (faster only on CPUs with AMX: measure)"
    )
    model: SAILConfig = field(default_factory=SAILConfig)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """The configuration `dataclasses.asdict` gave (e.g. a checkpoint's ``config``)."""
        values = dict(values)
        values["model"] = SAILConfig(**values["model"])
        values["lambdas"], values["momentum"] = tuple(values["lambdas"]), tuple(values["momentum"])
        return cls(**values)
