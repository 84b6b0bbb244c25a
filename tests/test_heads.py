"""AttributeHeads and attribute_loss: attribute disentanglement, value heads, gated fusion and
the auxiliary loss L_attr (paper §3.6, §3.9, §3.10). The forward pass is
re-derived by the literal per-sample, per-attribute, per-head loop in ``reference_forward``."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given
from hypothesis import strategies as st

from longtail_contrast.heads import AttributeHeads, AttributeOutput, attribute_loss

F64 = torch.float64
TOL = {"rtol": 1e-6, "atol": 1e-6}
EXACT = {"rtol": 1e-12, "atol": 1e-12}  # invariances that hold up to float64 rounding


# ---------------------------------------------------------------------------- helpers


def make_heads(dim: int = 8, num_heads: int = 2, seed: int = 0, **kwargs) -> AttributeHeads:
    torch.manual_seed(seed)
    return AttributeHeads(dim, num_heads=num_heads, **kwargs).double()


def make_context(n: int, k: int, d: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, k, d, generator=g, dtype=F64)


def make_mask(n: int, k: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, k, generator=g) < 0.6


def manual_mlp(mlp: torch.nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    first, _, second = mlp
    return second.weight @ torch.relu(first.weight @ x + first.bias) + second.bias


def manual_attention(
    attention: torch.nn.MultiheadAttention, query: torch.Tensor, tokens: torch.Tensor
) -> torch.Tensor:
    """One query (D,) over tokens (K, D), head by head, with the module's own weights."""
    d = query.shape[0]
    heads = attention.num_heads
    width = d // heads
    w_q, w_k, w_v = attention.in_proj_weight.chunk(3)
    b_q, b_k, b_v = attention.in_proj_bias.chunk(3)
    q = w_q @ query + b_q
    keys = tokens @ w_k.T + b_k
    vals = tokens @ w_v.T + b_v
    out = torch.zeros(d, dtype=query.dtype)
    for h in range(heads):
        part = slice(h * width, (h + 1) * width)
        scores = torch.stack([keys[j, part] @ q[part] for j in range(len(tokens))])
        weights = torch.exp(scores / math.sqrt(width))
        weights = weights / weights.sum()
        out[part] = sum(weights[j] * vals[j, part] for j in range(len(tokens)))
    return attention.out_proj.weight @ out + attention.out_proj.bias


def reference_forward(
    heads: AttributeHeads, context: torch.Tensor, mask: torch.Tensor | None = None
) -> AttributeOutput:
    """The documented equations, sample by sample and attribute by attribute."""
    n, k, d = context.shape
    if mask is None:
        mask = torch.ones(n, k, dtype=torch.bool)
    features = torch.zeros(n, 3, d, dtype=context.dtype)
    values = torch.zeros(n, 3, dtype=context.dtype)
    gates = torch.zeros(n, 3, dtype=context.dtype)
    fused = context.clone()
    for i in range(n):
        modes = context[i, mask[i]]
        scene = modes.mean(dim=0) if len(modes) else torch.zeros(d, dtype=context.dtype)
        for a, name in enumerate(heads.attributes):
            if len(modes):
                query = heads.queries[a] + scene
                features[i, a] = manual_attention(heads.attention[name], query, modes)
            values[i, a] = manual_mlp(heads.value_heads[name], features[i, a])[0]
        gates[i] = torch.sigmoid(manual_mlp(heads.gate, scene))
        gated = gates[i, 0] * features[i, 0] + gates[i, 1] * features[i, 1]
        gated = gated + gates[i, 2] * features[i, 2]
        for j in range(k):
            if mask[i, j]:
                fused[i, j] = context[i, j] + gated
    return AttributeOutput(features, values, gates, fused)


def assert_outputs_close(actual: AttributeOutput, expected: AttributeOutput, **tol) -> None:
    for name, a, e in zip(AttributeOutput._fields, actual, expected, strict=True):
        torch.testing.assert_close(a, e, **tol, msg=lambda m, name=name: f"{name}: {m}")


shapes = st.tuples(
    st.integers(0, 5),  # N
    st.integers(1, 5),  # K
    st.sampled_from([(4, 1), (8, 2), (12, 4)]),  # (D, num_heads)
    st.integers(0, 2**16),  # seed
)


# ---------------------------------------------------------------------------- forward


def test_output_is_a_named_tuple_in_contract_order():
    out = make_heads()(make_context(3, 2, 8))
    assert isinstance(out, AttributeOutput)
    assert AttributeOutput._fields == ("features", "values", "gates", "fused")
    assert AttributeHeads.attributes == ("error", "risk", "complexity")


@given(shapes)
def test_output_shapes_for_any_batch_modes_and_width(case):
    n, k, (d, h), seed = case
    out = make_heads(d, h, seed)(make_context(n, k, d, seed))
    assert out.features.shape == (n, 3, d)
    assert out.values.shape == (n, 3)
    assert out.gates.shape == (n, 3)
    assert out.fused.shape == (n, k, d)
    assert all(bool(torch.isfinite(t).all()) for t in out)


@given(shapes)
def test_forward_equals_the_slow_reference_in_float64(case):
    n, k, (d, h), seed = case
    heads = make_heads(d, h, seed)
    context = make_context(n, k, d, seed)
    with torch.no_grad():
        assert_outputs_close(heads(context), reference_forward(heads, context), **TOL)


@given(shapes)
def test_forward_with_a_mode_mask_equals_the_slow_reference(case):
    n, k, (d, h), seed = case
    heads = make_heads(d, h, seed)
    context = make_context(n, k, d, seed)
    mask = make_mask(n, k, seed)
    with torch.no_grad():
        expected = reference_forward(heads, context, mask)
        assert_outputs_close(heads(context, valid=mask), expected, **TOL)


def test_gates_lie_strictly_between_zero_and_one():
    out = make_heads(16, 4)(3 * make_context(64, 5, 16))
    assert bool((out.gates > 0).all()) and bool((out.gates < 1).all())


def test_fused_is_context_plus_gated_sum_of_attribute_features_exactly():
    context = make_context(6, 4, 8)
    out = make_heads()(context)
    gated = (out.gates.unsqueeze(2) * out.features).sum(dim=1)
    assert torch.equal(out.fused, context + gated.unsqueeze(1))


def test_single_mode_reduces_to_the_papers_self_attention_on_the_scene_feature():
    # with K = 1 the attention weight is 1: F_a = W_o (W_v F_scene + b_v) + b_o, no query
    heads = make_heads(8, 2)
    context = make_context(5, 1, 8)
    out = heads(context)
    for a, name in enumerate(heads.attributes):
        attention = heads.attention[name]
        _, w_v = attention.in_proj_weight.split([16, 8])
        b_v = attention.in_proj_bias[16:]
        expected = attention.out_proj(context[:, 0] @ w_v.T + b_v)
        torch.testing.assert_close(out.features[:, a], expected, **EXACT)


@given(shapes)
def test_permuting_the_modes_permutes_fused_and_nothing_else(case):
    n, k, (d, h), seed = case
    heads = make_heads(d, h, seed)
    context = make_context(n, k, d, seed)
    mask = make_mask(n, k, seed)
    order = torch.randperm(k, generator=torch.Generator().manual_seed(seed))
    for m in (None, mask):
        out = heads(context, valid=m)
        permuted = heads(context[:, order], valid=None if m is None else m[:, order])
        torch.testing.assert_close(permuted.features, out.features, **EXACT)
        torch.testing.assert_close(permuted.values, out.values, **EXACT)
        torch.testing.assert_close(permuted.gates, out.gates, **EXACT)
        torch.testing.assert_close(permuted.fused, out.fused[:, order], **EXACT)


def test_masked_modes_have_no_influence_and_keep_their_context():
    heads = make_heads()
    context = make_context(4, 5, 8)
    mask = torch.tensor([[True, False, True, True, False]] * 4)
    out = heads(context, valid=mask)
    changed = context.clone()
    changed[~mask] = 100.0
    again = heads(changed, valid=mask)
    for name in ("features", "values", "gates"):
        torch.testing.assert_close(getattr(again, name), getattr(out, name), **EXACT)
    assert torch.equal(again.fused[~mask], changed[~mask])
    # the same as running the valid modes alone
    alone = heads(context[:, mask[0]])
    torch.testing.assert_close(out.fused[:, mask[0]], alone.fused, **EXACT)
    torch.testing.assert_close(out.values, alone.values, **EXACT)


def test_an_agent_without_valid_modes_gets_zero_features_and_unchanged_context():
    heads = make_heads()
    context = make_context(3, 4, 8).requires_grad_()
    mask = torch.ones(3, 4, dtype=torch.bool)
    mask[1] = False
    out = heads(context, valid=mask)
    assert torch.equal(out.features[1], torch.zeros(3, 8, dtype=F64))
    assert torch.equal(out.fused[1], context[1])
    assert all(bool(torch.isfinite(t).all()) for t in out)
    (out.values.sum() + out.fused.sum()).backward()
    assert bool(torch.isfinite(context.grad).all())


def test_an_all_true_mask_equals_no_mask():
    heads = make_heads()
    context = make_context(5, 3, 8)
    everything = torch.ones(5, 3, dtype=torch.bool)
    assert_outputs_close(heads(context, valid=everything), heads(context), **EXACT)


def test_gradients_reach_every_attention_every_value_head_and_the_gate():
    heads = make_heads(8, 2)
    context = make_context(6, 4, 8).requires_grad_()
    out = heads(context)
    loss = attribute_loss(out.values, torch.rand(6, 3, dtype=F64)) + out.fused.square().mean()
    loss.backward()
    for name, parameter in heads.named_parameters():
        assert parameter.grad is not None and bool(parameter.grad.abs().sum() > 0), name
    assert bool(context.grad.abs().sum() > 0)


@pytest.mark.parametrize("a", [0, 1, 2])
def test_each_predicted_value_depends_only_on_its_own_branch(a):
    heads = make_heads(8, 2)
    out = heads(make_context(6, 4, 8))
    out.values[:, a].sum().backward()
    own = heads.attributes[a]
    for name, parameter in heads.named_parameters():
        branch = name.split(".")[1] if name.startswith(("attention.", "value_heads.")) else None
        touched = parameter.grad is not None and bool(parameter.grad.abs().sum() > 0)
        if name == "queries":
            others = [i for i in range(3) if i != a]
            assert bool(parameter.grad[a].abs().sum() > 0)
            assert not bool(parameter.grad[others].any())
        elif branch == own:
            assert touched, name
        else:
            assert not touched, name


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


# ---------------------------------------------------------------------------- forward: bad input


@pytest.mark.parametrize(
    ("context", "error", "match"),
    [
        (torch.zeros(4, 8, dtype=F64), ValueError, r"context must be \(N, K, D\)"),
        (torch.zeros(2, 4, 3, 8, dtype=F64), ValueError, r"context must be \(N, K, D\)"),
        (torch.zeros(2, 3, 6, dtype=F64), ValueError, r"context must be \(N, K, 8\)"),
        (torch.zeros(2, 0, 8, dtype=F64), ValueError, r"K >= 1"),
        (torch.full((2, 3, 8), math.nan, dtype=F64), ValueError, "context contains NaN"),
        (torch.full((2, 3, 8), math.inf, dtype=F64), ValueError, "context contains NaN or inf"),
        (torch.zeros(2, 3, 8, dtype=torch.long), TypeError, "context must be a floating"),
        (torch.zeros(2, 3, 8, dtype=torch.float32), TypeError, "context must have the dtype"),
        ([[0.0] * 8], TypeError, "context must be a torch.Tensor"),
    ],
)
def test_bad_context_raises_naming_context(context, error, match):
    with pytest.raises(error, match=match):
        make_heads()(context)


@pytest.mark.parametrize(
    ("mask", "error", "match"),
    [
        (torch.ones(2, 3), TypeError, r"valid must be a bool tensor of shape \(2, 3\)"),
        (torch.ones(2, dtype=torch.bool), ValueError, r"valid must be \(2, 3\)"),
        (torch.ones(3, 2, dtype=torch.bool), ValueError, r"valid must be \(2, 3\)"),
    ],
)
def test_bad_mode_mask_raises_naming_valid(mask, error, match):
    with pytest.raises(error, match=match):
        make_heads()(make_context(2, 3, 8), valid=mask)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dim": 0}, "dim must be an integer >= 1"),
        ({"dim": 10, "num_heads": 4}, "num_heads must divide dim"),
        ({"dim": 8, "num_heads": 0}, "num_heads must be an integer >= 1"),
        ({"dim": 8, "hidden": 0}, "hidden must be an integer >= 1"),
        ({"dim": 8, "dropout": 1.0}, r"dropout must lie in \[0, 1\)"),
    ],
)
def test_bad_constructor_arguments_raise_naming_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AttributeHeads(**kwargs)


def test_a_width_that_is_not_an_integer_is_the_wrong_kind():
    with pytest.raises(TypeError, match=r"dim must be an integer >= 1, got 8\.0"):
        AttributeHeads(dim=8.0)


# ---------------------------------------------------------------------------- attribute_loss


def loss_inputs(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    values = torch.randn(n, 3, generator=g, dtype=F64, requires_grad=True)
    return values, torch.rand(n, 3, generator=g, dtype=F64)


def test_loss_is_the_squared_l2_norm_per_sample_averaged_over_samples():
    values, targets = loss_inputs(7, 0)
    per_sample = ((values - targets) ** 2).sum(dim=1)
    torch.testing.assert_close(attribute_loss(values, targets, reduction="none"), per_sample)
    torch.testing.assert_close(attribute_loss(values, targets, reduction="sum"), per_sample.sum())
    torch.testing.assert_close(attribute_loss(values, targets), per_sample.mean())
    torch.testing.assert_close(attribute_loss(values, targets), 3 * F.mse_loss(values, targets))


@given(st.integers(0, 8), st.integers(0, 2**16), st.booleans())
def test_reductions_are_consistent_under_any_mask(n, seed, per_entry):
    values, targets = loss_inputs(n, seed)
    g = torch.Generator().manual_seed(seed)
    valid = torch.rand((n, 3) if per_entry else (n,), generator=g) < 0.5
    none = attribute_loss(values, targets, valid, reduction="none")
    total = attribute_loss(values, targets, valid, reduction="sum")
    mean = attribute_loss(values, targets, valid, reduction="mean")
    counted = int((valid.any(dim=1) if per_entry else valid).sum())
    torch.testing.assert_close(total, none.sum(), **EXACT)
    torch.testing.assert_close(mean, total / max(counted, 1), **EXACT)


@given(st.integers(1, 8), st.integers(0, 2**16))
def test_loss_with_a_mask_equals_the_literal_loop(n, seed):
    values, targets = loss_inputs(n, seed)
    valid = torch.rand(n, 3, generator=torch.Generator().manual_seed(seed)) < 0.5
    per_sample = [
        sum((values[i, a] - targets[i, a]) ** 2 for a in range(3) if valid[i, a]) for i in range(n)
    ]
    counted = [bool(valid[i].any()) for i in range(n)]
    expected = sum(p for p, c in zip(per_sample, counted, strict=True) if c) / max(sum(counted), 1)
    torch.testing.assert_close(
        attribute_loss(values, targets, valid), torch.as_tensor(expected, dtype=F64)
    )


def test_per_sample_mask_equals_the_per_entry_mask_it_expands_to():
    values, targets = loss_inputs(6, 1)
    samples = torch.tensor([True, False, True, True, False, True])
    entries = samples.unsqueeze(1).expand(6, 3)
    for reduction in ("mean", "sum", "none"):
        torch.testing.assert_close(
            attribute_loss(values, targets, samples, reduction=reduction),
            attribute_loss(values, targets, entries, reduction=reduction),
        )


def test_masked_entries_ignore_their_targets_and_get_no_gradient():
    values, targets = loss_inputs(5, 2)
    valid = torch.ones(5, 3, dtype=torch.bool)
    valid[[0, 3], 1] = False  # collision risk undefined without neighbours
    loss = attribute_loss(values, targets, valid)
    other = targets.clone()
    other[~valid] = 1e6
    torch.testing.assert_close(attribute_loss(values, other, valid), loss, **EXACT)
    loss.backward()
    assert torch.equal(values.grad[~valid], torch.zeros(2, dtype=F64))
    expected = 2 * (values - targets).detach() * valid / 5
    torch.testing.assert_close(values.grad, expected, **EXACT)


@pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
@pytest.mark.parametrize("n", [0, 4])
def test_nothing_valid_gives_a_graph_connected_zero(reduction, n):
    values, targets = loss_inputs(n, 3)
    loss = attribute_loss(values, targets, torch.zeros(n, dtype=torch.bool), reduction=reduction)
    assert loss.shape == ((n,) if reduction == "none" else ())
    assert torch.equal(loss, torch.zeros_like(loss))
    loss.sum().backward()
    assert torch.equal(values.grad, torch.zeros_like(values))


def test_loss_is_float32_under_autocast_and_float64_stays_float64():
    values = torch.randn(4, 3, dtype=torch.bfloat16)
    targets = torch.rand(4, 3)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert attribute_loss(values, targets).dtype == torch.float32
    assert attribute_loss(values.double(), targets).dtype == F64
    assert attribute_loss(values, targets.double()).dtype == F64


@pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
@pytest.mark.parametrize(
    ("values", "dtype"), [(1e20, torch.float32), (1e20, torch.bfloat16), (1e160, F64)]
)
def test_finite_values_whose_squared_error_overflows_raise_naming_values(
    values: float, dtype: torch.dtype, reduction: str
) -> None:
    compute = "torch.float64" if dtype == F64 else "torch.float32"
    with pytest.raises(ValueError, match=rf"^values and targets are too far apart for {compute}"):
        attribute_loss(
            torch.full((4, 3), values, dtype=dtype), torch.zeros(4, 3), reduction=reduction
        )


def test_a_sum_of_squares_that_overflows_raises_though_each_square_is_finite() -> None:
    values = torch.full((4, 3), 1e19)  # 1e38 each, 3e38 per sample, 1.2e39 in the sum
    assert bool(torch.isfinite(attribute_loss(values, torch.zeros(4, 3), reduction="none")).all())
    with pytest.raises(ValueError, match="values and targets are too far apart"):
        attribute_loss(values, torch.zeros(4, 3), reduction="sum")


def test_huge_values_stay_finite_in_float64_and_below_the_float32_limit() -> None:
    values = torch.full((2, 3), 1e20, dtype=F64, requires_grad=True)
    loss = attribute_loss(values, torch.zeros(2, 3))
    torch.testing.assert_close(loss, torch.tensor(3e40, dtype=F64))
    loss.backward()
    assert bool(torch.isfinite(values.grad).all())
    assert bool(torch.isfinite(attribute_loss(torch.full((2, 3), 5e18), torch.zeros(2, 3))))


def test_masked_entries_that_would_overflow_give_a_finite_loss_and_gradient() -> None:
    values = torch.full((4, 3), 3e38, requires_grad=True)
    targets = torch.full((4, 3), -3e38)  # the difference itself overflows float32
    targets[:, 0] = 3e38
    valid = torch.tensor([[True, False, False]] * 4)
    loss = attribute_loss(values, targets, valid)
    loss.backward()
    assert torch.equal(loss.detach(), torch.tensor(0.0))
    assert torch.equal(values.grad, torch.zeros(4, 3))  # no inf * 0 = NaN from the masked


def test_loss_does_not_modify_its_inputs():
    values, targets = loss_inputs(4, 4)
    copies = values.detach().clone(), targets.clone()
    attribute_loss(values, targets, torch.tensor([True, False, True, True]))
    assert torch.equal(values.detach(), copies[0]) and torch.equal(targets, copies[1])


@pytest.mark.parametrize(
    ("arguments", "error", "match"),
    [
        ((torch.zeros(4), torch.zeros(4)), ValueError, r"values must be \(N, 3\), got \(4,\)"),
        ((torch.zeros(4, 2), torch.zeros(4, 2)), ValueError, r"values must be \(N, 3\)"),
        ((torch.zeros(4, 3), torch.zeros(4, 2)), ValueError, r"targets must be \(4, 3\)"),
        ((torch.zeros(4, 3), torch.zeros(3, 3)), ValueError, r"targets must be \(4, 3\)"),
        ((torch.zeros(4, 3), torch.zeros(12)), ValueError, r"targets must be \(N, 3\)"),
        ((torch.full((4, 3), math.nan), torch.zeros(4, 3)), ValueError, "values contains NaN"),
        ((torch.zeros(4, 3), torch.full((4, 3), math.inf)), ValueError, "targets contains NaN"),
        ((torch.zeros(4, 3), torch.zeros(4, 3, dtype=torch.long)), TypeError, "targets must be"),
        ((torch.zeros(4, 3), torch.zeros(4, 3), torch.ones(4)), TypeError, "valid must be a bool"),
        (
            (torch.zeros(4, 3), torch.zeros(4, 3), torch.ones(3, dtype=torch.bool)),
            ValueError,
            r"valid must be \(4,\) or \(4, 3\)",
        ),
        (
            (torch.zeros(4, 3), torch.zeros(4, 3), torch.ones(4, 2, dtype=torch.bool)),
            ValueError,
            r"valid must be \(4,\) or \(4, 3\)",
        ),
    ],
)
def test_bad_loss_input_raises_naming_the_argument(arguments, error, match):
    with pytest.raises(error, match=match):
        attribute_loss(*arguments)


def test_unknown_reduction_raises():
    with pytest.raises(ValueError, match="reduction must be one of"):
        attribute_loss(torch.zeros(2, 3), torch.zeros(2, 3), reduction="max")


def test_nan_in_a_masked_target_still_raises():
    targets = torch.zeros(2, 3)
    targets[0, 1] = math.nan
    valid = torch.tensor([[True, False, True], [True, True, True]])
    with pytest.raises(ValueError, match="targets contains NaN"):
        attribute_loss(torch.zeros(2, 3), targets, valid)
