"""AttributeHeads forward: shapes, the slow reference loop, mode masks, invariances, gradients."""

from __future__ import annotations

import math

import pytest
import torch
from _heads_cases import EXACT, F64, assert_outputs_close, make_context, make_heads, make_mask
from hypothesis import given
from hypothesis import strategies as st

from longtail_contrast.heads import AttributeHeads, AttributeOutput, attribute_loss

TOL = {"rtol": 1e-6, "atol": 1e-6}


# ---------------------------------------------------------------------------- helpers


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
