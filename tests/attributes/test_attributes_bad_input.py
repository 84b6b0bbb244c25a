"""The attributes on bad input (a ValueError naming the argument, a TypeError for a float mask)
and on empty batches."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
import torch
from _trajectories import (
    F64,
)

from longtail_contrast.attributes import (
    collision_risk,
    prediction_error,
    state_category,
    state_complexity,
    state_components,
)


def test_empty_batches_give_empty_results() -> None:
    empty = torch.zeros(0, 6, 2, dtype=F64)
    assert prediction_error(torch.zeros(0, 3, 6, 2, dtype=F64), empty).shape == (0,)
    assert collision_risk(empty, torch.zeros(0, 2, 6, 2, dtype=F64), 0.5).shape == (0,)
    assert state_complexity(empty, 0.5).shape == (0,)
    assert state_category(empty, 0.5).shape == (0,)
    assert state_complexity(torch.zeros(0, 20, 2, dtype=F64), 0.1, smoothing=5).shape == (0,)
    empty_long = torch.zeros(0, 20, 2, dtype=F64)
    assert state_components(empty_long, 0.1, smoothing=5).max_jerk.shape == (0,)


POS = torch.zeros(2, 4, 2, dtype=F64)
OTHERS = torch.zeros(2, 3, 4, 2, dtype=F64)
PRED = torch.zeros(2, 5, 4, 2, dtype=F64)
NAN_P = POS.clone()
NAN_P[1, 2, 0] = math.nan
INF_O = OTHERS.clone()
INF_O[0, 1, 1, 1] = math.inf
FMASK_T = torch.ones(2, 4)
FMASK_O = torch.ones(2, 3, 4)

VALUE_ERRORS: dict[str, tuple[Callable[[], object], str]] = {
    # collision_risk
    "risk target rank": (lambda: collision_risk(POS[0], OTHERS, 0.5), "target_pos"),
    "risk target last dim": (
        lambda: collision_risk(torch.zeros(2, 4, 3, dtype=F64), OTHERS, 0.5),
        "target_pos",
    ),
    "risk others rank": (lambda: collision_risk(POS, OTHERS[:, 0], 0.5), "others_pos"),
    "risk others last dim": (
        lambda: collision_risk(POS, torch.zeros(2, 3, 4, 3, dtype=F64), 0.5),
        "others_pos",
    ),
    "risk mismatched N": (lambda: collision_risk(POS, OTHERS[:1], 0.5), "others_pos|target_pos"),
    "risk mismatched T": (
        lambda: collision_risk(POS, OTHERS[:, :, :3], 0.5),
        "others_pos|target_pos",
    ),
    "risk NaN target": (lambda: collision_risk(NAN_P, OTHERS, 0.5), "target_pos"),
    "risk inf others": (lambda: collision_risk(POS, INF_O, 0.5), "others_pos"),
    "risk dt zero": (lambda: collision_risk(POS, OTHERS, 0.0), "dt"),
    "risk dt negative": (lambda: collision_risk(POS, OTHERS, -0.5), "dt"),
    "risk dt nan": (lambda: collision_risk(POS, OTHERS, math.nan), "dt"),
    "risk contact zero": (
        lambda: collision_risk(POS, OTHERS, 0.5, contact_distance=0.0),
        "contact_distance",
    ),
    "risk contact negative": (
        lambda: collision_risk(POS, OTHERS, 0.5, contact_distance=-1.0),
        "contact_distance",
    ),
    "risk target_valid shape": (
        lambda: collision_risk(POS, OTHERS, 0.5, target_valid=torch.ones(2, 3, dtype=torch.bool)),
        "target_valid",
    ),
    "risk others_valid shape": (
        lambda: collision_risk(
            POS, OTHERS, 0.5, others_valid=torch.ones(2, 4, 4, dtype=torch.bool)
        ),
        "others_valid",
    ),
    "risk target_vel shape": (
        lambda: collision_risk(POS, OTHERS, 0.5, target_vel=POS[:, :3]),
        "target_vel",
    ),
    "risk others_vel shape": (
        lambda: collision_risk(POS, OTHERS, 0.5, others_vel=OTHERS[:, :2]),
        "others_vel",
    ),
    "risk NaN velocity": (lambda: collision_risk(POS, OTHERS, 0.5, target_vel=NAN_P), "target_vel"),
    # state_complexity / state_components / state_category
    "state rank": (lambda: state_complexity(OTHERS, 0.5), "pos"),
    "state last dim": (lambda: state_complexity(torch.zeros(2, 4, 3, dtype=F64), 0.5), "pos"),
    "state NaN": (lambda: state_complexity(NAN_P, 0.5), "pos"),
    "state dt zero": (lambda: state_complexity(POS, 0.0), "dt"),
    "state dt negative": (lambda: state_complexity(POS, -0.1), "dt"),
    "state valid shape": (
        lambda: state_complexity(POS, 0.5, valid=torch.ones(2, 5, dtype=torch.bool)),
        "valid",
    ),
    "state even window": (lambda: state_complexity(POS, 0.5, smoothing=6), "smoothing"),
    "state window one": (lambda: state_complexity(POS, 0.5, smoothing=1), "smoothing"),
    "state window zero": (lambda: state_complexity(POS, 0.5, smoothing=0), "smoothing"),
    "state window negative": (lambda: state_complexity(POS, 0.5, smoothing=-5), "smoothing"),
    "components dt zero": (lambda: state_components(POS, 0.0), "dt"),
    "components NaN": (lambda: state_components(NAN_P, 0.5), "pos"),
    "category NaN": (lambda: state_category(NAN_P, 0.5), "pos"),
    "category dt zero": (lambda: state_category(POS, 0.0), "dt"),
    "category rank": (lambda: state_category(POS[0], 0.5), "pos"),
    # prediction_error
    "pred rank": (lambda: prediction_error(PRED[:, 0], POS), "pred"),
    "pred last dim": (lambda: prediction_error(torch.zeros(2, 5, 4, 3, dtype=F64), POS), "pred"),
    "pred mismatched N": (lambda: prediction_error(PRED[:1], POS), "pred|gt"),
    "pred mismatched T": (lambda: prediction_error(PRED[:, :, :3], POS), "pred|gt"),
    "pred gt rank": (lambda: prediction_error(PRED, POS[0]), "gt"),
    "pred NaN gt": (lambda: prediction_error(PRED, NAN_P), "gt"),
    "pred NaN pred": (lambda: prediction_error(PRED.clone().fill_(math.nan), POS), "pred"),
    "pred no modes": (lambda: prediction_error(PRED[:, :0], POS), "pred"),
    "state alpha nan": (lambda: state_complexity(POS, 0.5, alpha=math.nan), "alpha"),
    "state beta inf": (lambda: state_complexity(POS, 0.5, beta=math.inf), "beta"),
    "state min_speed nan": (lambda: state_complexity(POS, 0.5, min_speed=math.nan), "min_speed"),
    "state min_speed negative": (lambda: state_complexity(POS, 0.5, min_speed=-1.0), "min_speed"),
    "pred valid shape": (
        lambda: prediction_error(PRED, POS, torch.ones(2, 5, dtype=torch.bool)),
        "valid",
    ),
}

TYPE_ERRORS: dict[str, Callable[[], object]] = {
    "risk float target_valid": lambda: collision_risk(POS, OTHERS, 0.5, target_valid=FMASK_T),
    "risk float others_valid": lambda: collision_risk(POS, OTHERS, 0.5, others_valid=FMASK_O),
    "risk int others_valid": lambda: collision_risk(POS, OTHERS, 0.5, others_valid=FMASK_O.long()),
    "state float valid": lambda: state_complexity(POS, 0.5, valid=FMASK_T),
    "components float valid": lambda: state_components(POS, 0.5, valid=FMASK_T),
    "category float valid": lambda: state_category(POS, 0.5, valid=FMASK_T),
    "pred float valid": lambda: prediction_error(PRED, POS, FMASK_T),
}


@pytest.mark.parametrize("name", list(VALUE_ERRORS))
def test_bad_input_raises_value_error_naming_the_argument(name: str) -> None:
    call, argument = VALUE_ERRORS[name]
    with pytest.raises(ValueError, match=argument):
        call()


@pytest.mark.parametrize("name", list(TYPE_ERRORS))
def test_bad_mask_dtype_raises_type_error(name: str) -> None:
    with pytest.raises(TypeError):
        TYPE_ERRORS[name]()
