"""AttributeHeads precision (autocast, bfloat16, float64), dropout, state dict, inputs kept."""

from __future__ import annotations

import pytest
import torch
from _heads_cases import F64, assert_outputs_close, make_context, make_heads, make_mask

from longtail_contrast.heads import AttributeHeads, attribute_loss

# ---------------------------------------------------------------------------- forward


def test_autocast_bfloat16_gives_finite_outputs_and_a_float32_loss():
    torch.manual_seed(0)
    heads = AttributeHeads(16, num_heads=4)
    context = torch.randn(8, 5, 16, requires_grad=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = heads(context, valid=torch.rand(8, 5) < 0.7)
        loss = attribute_loss(out.values, torch.rand(8, 3))
    assert all(bool(torch.isfinite(t).all()) for t in out)
    assert loss.dtype == torch.float32 and bool(torch.isfinite(loss))
    loss.backward()
    assert all(bool(torch.isfinite(p.grad).all()) for p in heads.parameters() if p.grad is not None)


BF16_ROUNDOFF = 2.0**-8  # u of bfloat16: 8 significant bits


def gate_gradient_drift(seed: int, n: int = 256, k: int = 6, d: int = 64) -> float:
    """Relative L2 error of phi_g's gradient under bfloat16 autocast against float32."""
    torch.manual_seed(seed)
    heads = AttributeHeads(d, num_heads=4)
    g = torch.Generator().manual_seed(seed)
    context, weight = torch.randn(2, n, k, d, generator=g)
    grads = []
    for enabled in (False, True):
        heads.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=enabled):
            out = heads(context)
        (out.fused.float() * weight).sum().backward()
        grads.append(torch.cat([p.grad.flatten() for p in heads.gate.parameters()]))
    return float((grads[1] - grads[0]).norm() / grads[0].norm())


def test_gate_gradients_under_bfloat16_autocast_drift_by_a_few_roundings_only() -> None:
    # phi_g runs in float32: ~1.3 u (measured 3e-3 to 6e-3); in bfloat16 the rounding of its
    # ReLU's pre-activations flipped some units and the drift was 1.6e-2 to 3e-2 (> 3 u) here
    drifts = [gate_gradient_drift(seed) for seed in range(3)]
    assert max(drifts) < 3 * BF16_ROUNDOFF, drifts
    assert min(drifts) > 0  # the rest of the module did run in bfloat16


@pytest.mark.parametrize(
    ("module", "context"),
    [(F64, torch.float32), (F64, torch.bfloat16), (torch.float32, F64)],
)
def test_float64_mixed_with_another_dtype_under_autocast_raises_naming_context(
    module: torch.dtype, context: torch.dtype
) -> None:
    # autocast leaves float64 alone: the attention would clash on dtypes deep inside
    heads = make_heads().to(module)
    with (
        torch.autocast("cpu", dtype=torch.bfloat16),
        pytest.raises(TypeError, match=r"context must have the dtype.*autocast leaves float64"),
    ):
        heads(make_context(2, 3, 8).to(context))


def test_gates_keep_the_autocast_dtype_though_computed_in_float32() -> None:
    torch.manual_seed(0)
    heads = AttributeHeads(8, num_heads=2)
    context = torch.randn(5, 3, 8)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = heads(context)
        inside = heads.gate(context.mean(dim=1))  # what autocast alone gives phi_g
    assert out.gates.dtype == out.features.dtype == out.values.dtype == torch.bfloat16
    assert out.fused.dtype == torch.float32 and inside.dtype == torch.bfloat16
    expected = torch.sigmoid(heads.gate(context.mean(dim=1)))  # float32, outside autocast
    assert torch.equal(out.gates, expected.to(torch.bfloat16))


def test_float64_module_keeps_float64():
    out = make_heads()(make_context(2, 3, 8))
    assert all(t.dtype == F64 for t in out)


def test_dropout_is_off_in_eval_mode():
    heads = make_heads(dropout=0.5).eval()
    context = make_context(4, 6, 8)
    assert_outputs_close(heads(context), heads(context), rtol=0, atol=0)


def test_state_dict_round_trip_gives_identical_outputs():
    heads = make_heads(8, 2, seed=1)
    fresh = make_heads(8, 2, seed=2)
    context = make_context(4, 3, 8)
    assert not torch.equal(fresh(context).fused, heads(context).fused)
    fresh.load_state_dict(heads.state_dict())
    assert_outputs_close(fresh(context), heads(context), rtol=0, atol=0)
    keys = set(heads.state_dict())
    assert "queries" in keys and "gate.0.weight" in keys
    assert {f"attention.{a}.in_proj_weight" for a in heads.attributes} <= keys
    assert {f"value_heads.{a}.2.bias" for a in heads.attributes} <= keys


def test_forward_does_not_modify_the_context():
    context = make_context(3, 4, 8)
    copy = context.clone()
    make_heads()(context, valid=make_mask(3, 4, 0))
    assert torch.equal(context, copy)
