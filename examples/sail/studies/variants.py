"""The trained variants of the studies: the paper's Table 8 set and the objective's options.

Each variant is a set of `train.TrainConfig` fields changed from the defaults (full SAIL, the
objective's defaults being the paper's reading); `0` and `H` also train without the long-tail
parts, `0` without the attribute heads as well.
"""

from __future__ import annotations

from dataclasses import replace

from ..training.config import TrainConfig

__all__ = ["OPTIONS", "SETTINGS", "TABLE8", "TRAINED", "with_variant"]

TABLE8 = ("0", "F", "A", "B", "C", "D", "E", "H")
OPTIONS = ("Fw", "Fn", "Fp", "Fk")
TRAINED = (*TABLE8, *OPTIONS)
EVERY_PART_OFF = {"agta": False, "adp": False, "amcl": False, "efc": False, "fdcl": False}
SETTINGS: dict[str, dict[str, object]] = {
    "0": EVERY_PART_OFF,
    "F": {},
    "A": {"agta": False},
    "B": {"adp": False},
    "C": {"amcl": False},
    "D": {"efc": False},
    "E": {"fdcl": False},
    "H": EVERY_PART_OFF,  # with the attribute heads, unlike "0"
    "Fw": {"fdcl_during_warmup": True},
    "Fn": {"efc_normalize": True},
    "Fp": {"projection_dim": 64},
    "Fk": {"fdcl_view": "key"},
}


def with_variant(config: TrainConfig, variant: str) -> TrainConfig:
    """``config`` with the fields of ``variant`` set (and, for ``0``, no attribute heads)."""
    if variant not in SETTINGS:
        raise ValueError(f"variant must be one of {TRAINED}, got {variant!r}")
    model = replace(config.model, use_attribute_heads=variant != "0")
    return replace(config, model=model, **SETTINGS[variant])
