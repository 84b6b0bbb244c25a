"""OutputCapture: keeps the last output, and a copy of the model captures into itself."""

from __future__ import annotations

import copy
import io
import pickle

import pytest
import torch
from torch import nn

from longtail_contrast import OutputCapture


class Model(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.encoder = nn.Linear(3, 4)
        self.capture = OutputCapture(self.encoder)


def test_it_keeps_the_last_output_with_its_graph() -> None:
    model = Model()
    assert model.capture.output is None and repr(model.capture) == "OutputCapture(empty)"
    first = model.encoder(torch.randn(2, 3))
    second = model.encoder(torch.randn(5, 3))
    assert model.capture.output is second and first is not second
    assert model.capture.output.requires_grad and repr(model.capture) == "OutputCapture(Tensor)"


@pytest.mark.parametrize("how", ["deepcopy", "torch.save", "pickle"])
def test_a_copy_captures_into_itself_and_never_copies_the_output(how: str) -> None:
    model = Model()
    held = model.encoder(torch.randn(2, 3))  # a non-leaf tensor, which deepcopy refuses
    if how == "deepcopy":
        twin = copy.deepcopy(model)
    elif how == "torch.save":
        buffer = io.BytesIO()
        torch.save(model, buffer)
        buffer.seek(0)
        twin = torch.load(buffer, weights_only=False)
    else:
        twin = pickle.loads(pickle.dumps(model))
    assert twin.capture is not model.capture and twin.capture.output is None
    # the copy's hook is the copy's attribute (one object), not a second capture
    assert list(twin.encoder._forward_hooks.values()) == [twin.capture]
    out = twin.encoder(torch.randn(1, 3))
    assert twin.capture.output is out and model.capture.output is held


def test_only_a_module_can_be_captured() -> None:
    with pytest.raises(TypeError, match=r"nn\.Module"):
        OutputCapture(lambda x: x)
