"""`load_pretrained` on a small predictor built as HiVT with the recipe: every tensor of the
unmodified predictor's checkpoint lands, the momentum copy follows the encoder, SAIL's modules
stay fresh, and a checkpoint that does not fit raises with nothing changed."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from longtail_contrast import AttributeGuidedAugmenter, LongTailObjective
from longtail_contrast.attributes import AttributeNormalizer
from longtail_contrast.integrations.hivt import FusedDecoder
from longtail_contrast.integrations.pretrained import load_pretrained

D = 8


class Plain(nn.Module):
    """The unmodified predictor: an encoder, a decoder with a buffer, a norm layer."""

    def __init__(self) -> None:
        super().__init__()
        self.local_encoder = nn.Sequential(nn.Linear(4, D), nn.LayerNorm(D))
        self.decoder = nn.Sequential(nn.Linear(D, D), nn.BatchNorm1d(D))


class WithSAIL(Plain):
    def __init__(self) -> None:
        super().__init__()
        self.objective = LongTailObjective(self.local_encoder, D, 20, efc_backend="torch")
        self.augmenter, self.normalizer = AttributeGuidedAugmenter(), AttributeNormalizer()
        self.decoder = FusedDecoder(self.decoder, self.objective)


def checkpoint() -> dict[str, torch.Tensor]:
    torch.manual_seed(1)
    plain = Plain()
    plain.decoder[1].running_mean += 3.0  # a buffer, not only parameters
    return plain.state_dict()


def snapshot(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_every_tensor_lands_and_only_sails_modules_start_fresh() -> None:
    saved = checkpoint()
    torch.manual_seed(2)
    model = WithSAIL()
    before = snapshot(model)
    fresh = load_pretrained(model, saved)
    state = model.state_dict()
    for name, value in saved.items():
        where = (
            "decoder.decoder." + name[len("decoder.") :] if name.startswith("decoder.") else name
        )
        assert torch.equal(state[where], value), name
    assert set(fresh) == {
        k for k in state if k.split(".")[0] in ("objective", "augmenter", "normalizer")
    }
    target = model.objective.key_encoder.target.state_dict()
    assert all(torch.equal(target[k], v) for k, v in model.local_encoder.state_dict().items())
    for name in fresh:
        if not name.startswith("objective.key_encoder."):
            assert torch.equal(state[name], before[name]), name  # untouched


@pytest.mark.parametrize(
    ("change", "error", "match"),
    [
        (lambda s: s.pop("decoder.0.weight"), ValueError, "1 of its tensors missing"),
        (lambda s: s.update(extra=torch.zeros(1)), ValueError, "1 it does not have"),
        (lambda s: s.update({"local_encoder.0.bias": torch.zeros(3)}), ValueError, "shape"),
        (lambda s: s.update({"local_encoder.0.bias": [0.0] * D}), TypeError, "must be a tensor"),
    ],
)
def test_a_checkpoint_that_does_not_fit_raises_and_changes_nothing(change, error, match) -> None:
    saved = checkpoint()
    change(saved)
    model = WithSAIL()
    before = snapshot(model)
    with pytest.raises(error, match=match):
        load_pretrained(model, saved)
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())


def test_a_lightning_checkpoint_itself_is_refused_with_the_fix() -> None:
    with pytest.raises(TypeError, match=r"checkpoint\['state_dict'\]"):
        load_pretrained(WithSAIL(), [("decoder.0.weight", torch.zeros(D, D))])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="missing"):
        load_pretrained(WithSAIL(), {"state_dict": checkpoint()})  # type: ignore[dict-item]
    with pytest.raises(TypeError, match=r"nn\.Module"):
        load_pretrained(checkpoint(), checkpoint())  # type: ignore[arg-type]
