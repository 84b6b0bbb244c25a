"""The reference SAIL predictor (examples/sail/model/predictor.py) and its task loss."""

from __future__ import annotations

import math

import pytest
import torch

from examples.sail.data.samples import AgentSamples, LaneGraph
from examples.sail.data.scenes import SceneBatch, Scenes
from examples.sail.model.layers import Attention, shared_input_gru
from examples.sail.model.losses import task_loss
from examples.sail.model.predictor import SAILConfig, SAILOutput, SAILPredictor


def _model(k: int = 6, **kwargs: object) -> SAILPredictor:
    torch.manual_seed(0)
    return SAILPredictor(SAILConfig(num_modes=k, **kwargs))


def _samples(n: int = 4, a: int = 3, seed: int = 1, lanes: int | None = None) -> AgentSamples:
    """``n`` targets with ``a`` neighbours each (20-step windows, in the target's frame)."""
    g = torch.Generator().manual_seed(seed)
    history = torch.randn(n, 8, 2, generator=g).cumsum(1)
    graph = None
    if lanes is not None:
        valid = torch.ones(n, lanes, dtype=torch.bool)
        valid[0, -2:] = False
        graph = LaneGraph(
            torch.randn(n, lanes, 4, generator=g) * 3,
            torch.rand(n, lanes, lanes, generator=g) > 0.5,
            valid,
        )
    return AgentSamples(
        history - history[:, -1:],
        torch.ones(n, 8, dtype=torch.bool),
        torch.randn(n, 12, 2, generator=g).cumsum(1),
        torch.ones(n, 12, dtype=torch.bool),
        torch.randn(n, a, 20, 2, generator=g) * 3,
        torch.rand(n, a, 20, generator=g) > 0.2,
        torch.zeros(n, 2),
        torch.zeros(n),
        0.4,
        tuple(f"s{i}" for i in range(n)),
        graph,
    )


def _batch(n: int = 4, a: int = 3, seed: int = 1, lanes: int | None = None) -> SceneBatch:
    return Scenes.from_samples(_samples(n, a, seed, lanes)).batch()


def _finite(out: SAILOutput) -> bool:
    tensors = [out.loc, out.scale, out.logits, out.embedding]
    if out.attribute_values is not None:
        tensors.append(out.attribute_values)
    return all(bool(torch.isfinite(t).all()) for t in tensors)


@pytest.mark.parametrize("k", [1, 6])
@pytest.mark.parametrize("a", [0, 3])
@pytest.mark.parametrize("lanes", [None, 5])
def test_forward_shapes(k: int, a: int, lanes: int | None) -> None:
    model = _model(k)
    out = model(_batch(4, a, lanes=lanes))
    assert out.loc.shape == (4, k, 12, 2)
    assert out.scale.shape == (4, k, 12, 2)
    assert out.logits.shape == (4, k)
    assert out.embedding.shape == (4, 32)
    assert out.attribute_values is not None and out.attribute_values.shape == (4, 3)
    assert _finite(out)
    assert bool((out.scale > 0).all())


def test_invalid_history_and_all_invalid_neighbours_stay_finite() -> None:
    model = _model(6)
    batch = _batch(4, 3, lanes=5)
    valid = batch.agents_valid.clone()
    valid[batch.targets[0], :5] = False
    valid[batch.targets[1]] = False  # a target with no valid step at all
    agents = batch.agents * valid.unsqueeze(-1)
    nobody = torch.full_like(batch.neighbours, -1)
    no_lanes = batch.lanes._replace(tokens=torch.full_like(batch.lanes.tokens, -1))
    for mode in (model.train, model.eval):
        mode()
        out = model(batch._replace(agents=agents, agents_valid=valid, neighbours=nobody))
        assert _finite(out)
    assert _finite(model(batch._replace(agents=agents, agents_valid=valid, lanes=no_lanes)))


def test_predict_gives_probabilities_without_grad() -> None:
    model = _model(6).eval()
    positions, probs = model.predict(_batch(lanes=5))
    assert positions.shape == (4, 6, 12, 2) and probs.shape == (4, 6)
    assert not positions.requires_grad and not probs.requires_grad
    torch.testing.assert_close(probs.sum(-1), torch.ones(4))
    assert bool((probs >= 0).all())


def test_neighbour_and_lane_order_does_not_matter() -> None:
    model = _model(6).eval()
    batch = _batch(4, 5, lanes=6)
    out = model(batch)
    perm, lane_perm = torch.tensor([3, 0, 4, 2, 1]), torch.tensor([5, 2, 0, 1, 4, 3])
    lanes = batch.lanes._replace(
        tokens=batch.lanes.tokens[:, lane_perm], pose=batch.lanes.pose[:, lane_perm]
    )
    permuted = batch._replace(
        neighbours=batch.neighbours[:, perm], pose=batch.pose[:, perm], lanes=lanes
    )
    out2 = model(permuted)
    for name in ("loc", "scale", "logits", "embedding", "attribute_values"):
        torch.testing.assert_close(getattr(out, name), getattr(out2, name), atol=1e-5, rtol=1e-5)


def test_gradients_reach_every_stage() -> None:
    model = _model(6)
    out = model(_batch(lanes=5))
    future = torch.randn(4, 12, 2)
    loss = task_loss(out, future)["total"] + out.attribute_values.square().sum()
    loss = loss + out.embedding.square().sum()
    loss.backward()
    for name in ("encoder", "lane_encoder", "interactor", "attribute_heads", "decoder"):
        grads = [p.grad for p in getattr(model, name).parameters()]
        assert all(g is not None for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name
    for name in ("step_queries", "output_head", "mode_scorer"):
        module = getattr(model, name)
        params = [module] if isinstance(module, torch.nn.Parameter) else module.parameters()
        grads = [p.grad for p in params]
        # (the last bias of mode_scorer is shift-invariant under softmax: zero gradient)
        assert all(g is not None for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name


def test_the_decoder_is_the_gru_it_holds() -> None:
    """`shared_input_gru` is nn.GRU's recurrence with the input gates computed once."""
    gru = torch.nn.GRU(32, 32, batch_first=True)
    inputs = torch.randn(12, 32, dtype=torch.float64)
    h0 = torch.randn(40, 32, dtype=torch.float64)
    gru = gru.double()
    expected, _ = gru(inputs.expand(40, 12, 32), h0.unsqueeze(0))
    torch.testing.assert_close(shared_input_gru(gru, inputs, h0), expected)


def test_the_lean_attention_is_multi_head_attention() -> None:
    """`Attention` computes `nn.MultiheadAttention` with the same weights."""
    torch.manual_seed(3)
    ours = Attention(32, 4, 0.0).double()
    theirs = torch.nn.MultiheadAttention(32, 4, batch_first=True).double()
    with torch.no_grad():
        weight = torch.cat([ours.query.weight, ours.key_value.weight])
        theirs.in_proj_weight.copy_(weight)
        theirs.in_proj_bias.copy_(torch.cat([ours.query.bias, ours.key_value.bias]))
        theirs.out_proj.weight.copy_(ours.out.weight)
        theirs.out_proj.bias.copy_(ours.out.bias)
    queries = torch.randn(3, 5, 32, dtype=torch.float64)
    keys = torch.randn(3, 7, 32, dtype=torch.float64)
    valid = torch.rand(3, 7) > 0.4
    valid[:, 0] = True
    expected, _ = theirs(queries, keys, keys, key_padding_mask=~valid, need_weights=False)
    torch.testing.assert_close(ours(queries, keys, valid[:, None, None, :]), expected)


def test_without_attribute_heads() -> None:
    model = _model(6, use_attribute_heads=False)
    assert model.attribute_heads is None
    out = model(_batch())
    assert out.attribute_values is None
    assert _finite(out) and out.loc.shape == (4, 6, 12, 2)
    task_loss(out, torch.randn(4, 12, 2))["total"].backward()


def _output(loc: torch.Tensor, scale: torch.Tensor, logits: torch.Tensor) -> SAILOutput:
    return SAILOutput(loc, scale, logits, torch.zeros(loc.shape[0], 32), None)


def test_task_loss_hand_computed() -> None:
    future = torch.tensor([[[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]])  # (1, 3, 2)
    wrong = future + torch.tensor([0.0, 1.0])
    loc = torch.stack([wrong, future], dim=1)  # mode 1 is the ground truth
    scale = torch.full_like(loc, 0.5)
    logits = torch.tensor([[0.3, -0.2]])
    terms = task_loss(_output(loc, scale, logits), future)
    assert float(terms["target"]) == pytest.approx(0.0, abs=1e-5)
    assert float(terms["cls"]) == pytest.approx(-float(torch.log_softmax(logits, -1)[0, 1]))
    assert float(terms["reg"]) == pytest.approx(2 * math.log(1.0), abs=1e-6)  # log(2 * 0.5)
    total = terms["target"] + terms["reg"] + terms["cls"]
    assert float(terms["total"]) == pytest.approx(float(total))

    # a worse best mode: offset (0.3, 0.4) everywhere -> ADE 0.5, NLL 2 log(2 s) + 0.7 / s
    loc = torch.stack([wrong, future + torch.tensor([0.3, 0.4])], dim=1)
    scale = torch.full_like(loc, 2.0)
    terms = task_loss(_output(loc, scale, logits), future)
    assert float(terms["target"]) == pytest.approx(0.5, abs=1e-5)
    assert float(terms["reg"]) == pytest.approx(2 * math.log(4.0) + 0.7 / 2.0, abs=1e-5)


def test_task_loss_ignores_invalid_future_steps() -> None:
    g = torch.Generator().manual_seed(3)
    loc = torch.randn(3, 4, 12, 2, generator=g)
    scale = torch.rand(3, 4, 12, 2, generator=g) + 0.1
    logits = torch.randn(3, 4, generator=g)
    future = torch.randn(3, 12, 2, generator=g)
    valid = torch.ones(3, 12, dtype=torch.bool)
    valid[:, 7:] = False
    valid[2] = False  # a sample with nothing valid is left out
    garbage = future.clone()
    garbage[:, 7:] = 100.0
    garbage[2] = -50.0
    a = task_loss(_output(loc, scale, logits), future, valid)
    b = task_loss(_output(loc, scale, logits), garbage, valid)
    c = task_loss(_output(loc[:2, :, :7], scale[:2, :, :7], logits[:2]), future[:2, :7])
    for key in ("target", "reg", "cls", "total"):
        torch.testing.assert_close(a[key], b[key])
        torch.testing.assert_close(a[key], c[key])
    loc.requires_grad_(True)
    nothing = task_loss(_output(loc, scale, logits), future, torch.zeros(3, 12, dtype=torch.bool))
    assert float(nothing["total"].detach()) == 0.0
    nothing["total"].backward()
    assert loc.grad is not None


def test_task_loss_gradient_flows_only_through_losses() -> None:
    loc = torch.zeros(2, 3, 12, 2, requires_grad=True)
    scale = torch.ones(2, 3, 12, 2, requires_grad=True)
    logits = torch.zeros(2, 3, requires_grad=True)
    terms = task_loss(_output(loc, scale, logits), torch.zeros(2, 12, 2))  # exact hit: safe norm
    terms["total"].backward()
    assert all(bool(torch.isfinite(t.grad).all()) for t in (loc, scale, logits))


def test_short_training_run_fits_straight_lines() -> None:
    torch.manual_seed(0)
    n = 64
    speed = torch.rand(n) * 2.0 + 1.0  # m/s
    heading = (torch.rand(n) - 0.5) * 1.0
    direction = torch.stack([torch.cos(heading), torch.sin(heading)], -1)
    steps = torch.arange(-7, 13, dtype=torch.float32)
    track = steps.view(1, 20, 1) * (speed.view(n, 1, 1) * 0.4) * direction.unsqueeze(1)
    history, future = track[:, :8], track[:, 8:]
    batch = SceneBatch(
        history,
        torch.ones(n, 8, dtype=torch.bool),
        torch.arange(n),
        torch.zeros(n, 0, dtype=torch.long),
        torch.zeros(n, 0, 6),
    )

    model = SAILPredictor(SAILConfig(num_modes=6))
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses, targets = [], []  # per step: the total and the minADE term
    for _ in range(60):
        terms = task_loss(model(batch), future)
        optimiser.zero_grad()
        terms["total"].backward()
        optimiser.step()
        losses.append(float(terms["total"].detach()))
        targets.append(float(terms["target"].detach()))
    with torch.no_grad():
        final = task_loss(model(batch), future)
    assert float(final["total"]) < 0.5 * losses[0]
    assert float(final["target"]) < 0.5 * targets[0]


def test_bad_input_is_rejected() -> None:
    model = _model(2)
    batch = _batch(2, 1, lanes=3)
    lanes = batch.lanes
    cases = [
        (batch._replace(agents=batch.agents[:, :7]), ValueError, "batch.agents must be"),
        (batch._replace(agents=batch.agents * float("nan")), ValueError, "agents contains NaN"),
        (batch._replace(agents_valid=batch.agents_valid.float()), TypeError, "agents_valid"),
        (batch._replace(targets=batch.targets.int()), TypeError, "batch.targets must be"),
        (batch._replace(targets=batch.targets + 100), ValueError, "batch.targets must lie"),
        (batch._replace(neighbours=batch.neighbours[:1]), ValueError, "2 rows"),
        (batch._replace(neighbours=batch.neighbours - 5), ValueError, "neighbours must lie"),
        (batch._replace(pose=batch.pose[..., :2]), ValueError, "batch.pose must be"),
        (batch._replace(lanes=lanes._replace(nodes=-1)), ValueError, "lanes.nodes"),
        (batch._replace(lanes=lanes._replace(tokens=lanes.tokens + 99)), ValueError, "tokens"),
        (batch._replace(lanes=lanes._replace(edges=lanes.edges[:1])), ValueError, "edges"),
        (batch._replace(lanes=(1, 2)), TypeError, "LaneBatch"),
        ((1, 2), TypeError, "SceneBatch"),
    ]
    for bad, error, message in cases:
        with pytest.raises(error, match=message):
            model(bad)
    with pytest.raises(ValueError, match="history must be"):
        model.embed(batch, torch.randn(2, 7, 2))
    with pytest.raises(ValueError, match="pass its history too"):
        model.embed(batch, context=model(batch).context)
    with pytest.raises(ValueError, match="heads"):
        SAILConfig(dim=30, heads=4)


def test_embed_is_the_embedding_of_the_forward_pass() -> None:
    model = _model(6).eval()
    batch = _batch(lanes=5)
    embedding = model(batch).embedding
    torch.testing.assert_close(model.embed(batch), embedding, rtol=0, atol=0)


def test_a_second_view_reuses_the_surroundings_and_gets_the_same_embedding() -> None:
    model = _model(6)
    batch = _batch(lanes=5)
    output = model(batch)
    history, valid = batch.history + 0.1, batch.history_valid.clone()
    valid[1, :3] = False  # a masked view, as the augmenter makes
    direct = model.embed(batch, history, valid)
    reused = model.embed(batch, history, valid, context=output.context)
    torch.testing.assert_close(reused, direct)
    # the gradient reaches the encoder through the reused neighbour tokens as well
    model.zero_grad()
    reused.sum().backward()
    grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    model.zero_grad()
    model.embed(batch, history, valid).sum().backward()
    lane = "lane_encoder.node"
    assert lane in grads and float(grads[lane].abs().sum()) > 0
    for name, grad in grads.items():
        torch.testing.assert_close(grad, model.get_parameter(name).grad, msg=name)
    with pytest.raises(ValueError, match="SceneContext of these 2 targets"):
        small = _batch(n=2)
        model.embed(small, small.history, context=output.context)
