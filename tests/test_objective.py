"""LongTailObjective: each term equals its component, the state survives a checkpoint, and
agent_indices gives stable ids to flat PyG-style agents."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from longtail_contrast import (
    AMCLLoss,
    AttributeHeads,
    FDCLLoss,
    LongTailObjective,
    agent_indices,
    attribute_loss,
)

D = 8


def make(**kwargs: object) -> tuple[nn.Module, LongTailObjective]:
    torch.manual_seed(0)
    encoder = nn.Sequential(nn.Linear(5, D), nn.Tanh(), nn.Linear(D, D))
    options = {"num_samples": 64, "warmup_epochs": 1, "recluster_every": 1, "queue_size": 32,
               "num_negatives": 8, "num_clusters": 3, "efc_backend": "torch"} | kwargs  # fmt: skip
    return encoder, LongTailObjective(encoder, D, **options)


def batch(n: int = 12, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 5, generator=generator)
    return (
        x,
        x + 0.1 * torch.randn(n, 5, generator=generator),
        torch.randn(n, 3, generator=generator),
    )


def test_default_weights_are_the_papers() -> None:
    """λ = (1, 1, 0.1) (SAIL §3.10): with the defaults, each term is its component times that."""
    encoder, objective = make(fdcl_during_warmup=True)
    x, x_view, attributes = batch()
    ids = torch.arange(12)
    embedding, view, key = encoder(x), encoder(x_view), objective.key(x_view)
    amcl = AMCLLoss(D, queue_size=32, num_negatives=8)
    expected = {
        "amcl": amcl(embedding, key, indices=ids),
        "attr": attribute_loss(
            objective.attribute_heads(embedding.unsqueeze(1)).values, attributes
        ),
        "fdcl": 0.1 * FDCLLoss()(torch.stack([embedding, view], 1), torch.full((12,), -1)),
    }
    terms = objective(embedding, ids, key=key, view=view, attributes=attributes)
    for name, value in expected.items():
        torch.testing.assert_close(terms[name], value, msg=name)
    assert objective.lambdas == (1.0, 1.0, 0.1)


def test_each_term_is_its_component_times_lambda() -> None:
    encoder, objective = make(lambdas=(0.5, 2.0, 0.3), fdcl_during_warmup=True)
    x, x_view, attributes = batch()
    ids = torch.arange(12)
    valid = torch.ones(12, dtype=torch.bool)
    valid[[2, 7]] = False
    embedding, view, key = encoder(x), encoder(x_view), objective.key(x_view)
    amcl = AMCLLoss(D, queue_size=32, num_negatives=8)  # a fresh queue, like the objective's
    expected_amcl = amcl(embedding, key, indices=ids, valid=valid)
    values = objective.attribute_heads(embedding.unsqueeze(1)).values
    expected_attr = attribute_loss(values, attributes, valid)
    pair = torch.stack([embedding, view], 1)
    expected_fdcl = FDCLLoss()(pair, torch.full((12,), -1), valid=valid)

    terms = objective(embedding, ids, key=key, view=view, attributes=attributes, valid=valid)
    torch.testing.assert_close(terms["attr"], 0.5 * expected_attr)
    torch.testing.assert_close(terms["amcl"], 2.0 * expected_amcl)
    torch.testing.assert_close(terms["fdcl"], 0.3 * expected_fdcl)
    torch.testing.assert_close(terms["loss"], terms["attr"] + terms["amcl"] + terms["fdcl"])
    assert len(objective.amcl.queue) == 10  # the valid keys were enqueued
    assert objective.efc.seen.sum() == 10 and not objective.efc.seen[[2, 7]].any()


def test_only_the_given_terms_and_a_connected_zero() -> None:
    encoder, objective = make()
    x, _, _ = batch()
    embedding = encoder(x)
    terms = objective(embedding, torch.arange(12))
    assert set(terms) == {"loss"} and float(terms["loss"].detach()) == 0.0
    nothing = torch.zeros(12, dtype=torch.bool)
    terms = objective(encoder(x), torch.arange(12), key=objective.key(x), view=encoder(x),
                      attributes=torch.zeros(12, 3), valid=nothing)  # fmt: skip
    assert set(terms) == {"attr", "amcl", "fdcl", "loss"}
    terms["loss"].backward()
    assert all(p.grad is not None and float(p.grad.abs().sum()) == 0 for p in encoder.parameters())
    # without attributes the heads take no part, but stay connected (DDP)
    objective.zero_grad()
    objective(encoder(x), torch.arange(12), key=objective.key(x))["loss"].backward()
    assert all(p.grad is not None for p in objective.parameters() if p.requires_grad)


def test_the_epoch_schedule_clusters_and_labels_feed_fdcl() -> None:
    encoder, objective = make()
    x, x_view, _ = batch(48)
    ids = torch.arange(48)
    objective(encoder(x), ids, view=encoder(x_view))
    assert objective.on_epoch_end(1)  # warm-up of one epoch, then every epoch
    assert objective.efc.num_clusterings == 1
    labels = objective.efc.labels(ids)
    assert (labels >= 0).all()
    pair = torch.stack([encoder(x), encoder(x_view)], 1)
    expected = 0.1 * FDCLLoss()(pair, labels)
    objective.eval()  # no bank update, same labels
    torch.testing.assert_close(objective(pair[:, 0], ids, view=pair[:, 1])["fdcl"], expected)
    assert not objective.on_epoch_end(1)  # an epoch clusters once


def test_fdcl_waits_for_the_first_clustering_by_default() -> None:
    encoder, objective = make()  # the paper: the warm-up trains AMCL alone
    x, x_view, _ = batch(48)
    ids = torch.arange(48)
    terms = objective(encoder(x), ids, view=encoder(x_view))
    assert float(terms["fdcl"].detach()) == 0.0
    terms["loss"].backward()  # a connected zero: every encoder parameter has a (zero) grad
    assert all(p.grad is not None and float(p.grad.abs().sum()) == 0 for p in encoder.parameters())
    objective.on_epoch_end(1)
    pair = torch.stack([encoder(x), encoder(x_view)], 1)
    expected = 0.1 * FDCLLoss()(pair, objective.efc.labels(ids))
    torch.testing.assert_close(objective(pair[:, 0], ids, view=pair[:, 1])["fdcl"], expected)


def test_efc_clusters_raw_or_normalised_embeddings() -> None:
    x, _, _ = batch(48)
    ids = torch.arange(48)
    for normalize in (False, True):
        encoder, objective = make(efc_normalize=normalize, efc_seed=3)
        assert objective.efc.seed == 3
        embedding = encoder(x)
        objective(embedding, ids)
        stored = embedding.detach()
        expected = torch.nn.functional.normalize(stored, dim=1) if normalize else stored
        torch.testing.assert_close(objective.efc.bank[:48], expected)


def test_fdcl_on_the_key_passes_each_branch_through_its_head_once() -> None:
    """``fdcl_view="key"`` with a projection head: FDCL's pair is g(z) and the momentum
    head's g_k(k), the very key AMCL reads; neither head is applied twice."""
    encoder, objective = make(projection_dim=16, fdcl_view="key", fdcl_during_warmup=True)
    x, x_view, _ = batch()
    ids = torch.arange(12)
    # move the online head away from its momentum copy, so that g and g_k differ
    with torch.no_grad():
        for parameter in objective.projection.parameters():
            parameter.add_(0.3 * torch.randn_like(parameter))
    embedding, key = encoder(x), objective.key(x_view)
    head, key_head = objective.projection, objective.key_projection.target
    pair = torch.stack([head(embedding), key_head(key)], 1)
    terms = objective(embedding, ids, key=key)
    torch.testing.assert_close(terms["fdcl"], 0.1 * FDCLLoss()(pair, torch.full((12,), -1)))
    twice = torch.stack([head(embedding), head(key_head(key))], 1)
    assert not torch.allclose(terms["fdcl"], 0.1 * FDCLLoss()(twice, torch.full((12,), -1)))


def test_projection_head_feeds_the_contrastive_terms_only() -> None:
    encoder, objective = make(projection_dim=16, fdcl_during_warmup=True)
    x, x_view, attributes = batch()
    ids = torch.arange(12)
    embedding, view, key = encoder(x), encoder(x_view), objective.key(x_view)
    head, key_head = objective.projection, objective.key_projection.target
    torch.testing.assert_close(key_head[0].weight, head[0].weight)  # a copy at the start
    expected_amcl = AMCLLoss(D, queue_size=32, num_negatives=8)(
        head(embedding), key_head(key), indices=ids
    )
    pair = torch.stack([head(embedding), head(view)], 1)
    expected_fdcl = 0.1 * FDCLLoss()(pair, torch.full((12,), -1))
    values = objective.attribute_heads(embedding.unsqueeze(1)).values  # on z, not g(z)
    terms = objective(embedding, ids, key=key, view=view, attributes=attributes)
    torch.testing.assert_close(terms["amcl"], expected_amcl)
    torch.testing.assert_close(terms["fdcl"], expected_fdcl)
    torch.testing.assert_close(terms["attr"], attribute_loss(values, attributes))
    torch.testing.assert_close(objective.efc.bank[:12], embedding.detach())  # EFC keeps z
    terms["loss"].backward()
    assert all(float(p.grad.abs().sum()) > 0 for p in head.parameters())
    with torch.no_grad():
        for p in head.parameters():
            p.add_(1.0)
    before = [p.clone() for p in key_head.parameters()]
    momentum = objective.step(0.0)
    for old, new, online in zip(before, key_head.parameters(), head.parameters(), strict=True):
        torch.testing.assert_close(new, momentum * old + (1 - momentum) * online)
    _, restored = make(projection_dim=16, fdcl_during_warmup=True)
    restored.load_state_dict(objective.state_dict())
    for name in ("projection.0.weight", "key_projection.target.2.bias"):
        torch.testing.assert_close(restored.state_dict()[name], objective.state_dict()[name])
    with pytest.raises(ValueError, match="projection_dim"):
        make(projection_dim=0)
    for bad in (2.5, True):
        with pytest.raises(TypeError, match="projection_dim"):
            make(projection_dim=bad)


def test_fuse_gives_the_decoder_the_heads_the_loss_supervises() -> None:
    heads = AttributeHeads(D)
    encoder, objective = make(attribute_heads=heads)
    assert objective.attribute_heads is heads  # shared with the predictor that owns them
    context = torch.randn(12, 4, D)
    fusion = objective.fuse(context)
    torch.testing.assert_close(fusion.fused, heads(context).fused)
    # the mode mask reaches the heads: the same as the heads with it, unlike without it
    valid = torch.ones(12, 4, dtype=torch.bool)
    valid[:, 2:] = False
    masked = objective.fuse(context, valid=valid)
    torch.testing.assert_close(masked.values, heads(context, valid=valid).values)
    assert not torch.allclose(masked.values, fusion.values)
    x, _, attributes = batch()
    terms = objective(encoder(x), torch.arange(12), attributes=attributes,
                      attribute_values=fusion.values)  # fmt: skip
    torch.testing.assert_close(terms["attr"], attribute_loss(fusion.values, attributes))
    with pytest.raises(ValueError, match="attribute_heads must have dim"):
        make(attribute_heads=AttributeHeads(2 * D))
    _, bare = make(attribute_heads=False)
    with pytest.raises(ValueError, match="fuse needs attribute heads"):
        bare.fuse(context)


def test_bad_input_changes_no_state() -> None:
    encoder, objective = make(fdcl_during_warmup=True)
    x, x_view, attributes = batch()
    ids = torch.arange(12)
    embedding, key = encoder(x), objective.key(x_view)
    objective(embedding, ids, key=key)
    queue, bank = objective.amcl.queue.keys.clone(), objective.efc.bank.clone()
    calls = (
        ({"key": key, "view": embedding[:5]}, "view must match"),
        ({"key": key[:, :3]}, "key must match"),
        ({"key": key, "attribute_values": torch.zeros(12, 3)}, "without the attributes"),
        ({"key": key, "attributes": attributes, "attribute_values": torch.zeros(12)}, "(12, 3)"),
    )
    for kwargs, message in calls:
        with pytest.raises(ValueError, match=message):
            objective(embedding, ids, **kwargs)
        assert len(objective.amcl.queue) == 12
        assert torch.equal(objective.amcl.queue.keys, queue)
        assert torch.equal(objective.efc.bank, bank)


def test_step_moves_the_momentum_copy_towards_the_encoder() -> None:
    encoder, objective = make(epochs=10)
    with torch.no_grad():
        for p in encoder.parameters():
            p.add_(1.0)
    before = [p.clone() for p in objective.key_encoder.target.parameters()]
    momentum = objective.step(0.0)
    assert momentum == pytest.approx(0.95)
    for old, new, online in zip(
        before, objective.key_encoder.target.parameters(), encoder.parameters(), strict=True
    ):
        torch.testing.assert_close(new, 0.95 * old + 0.05 * online)


def test_state_survives_a_checkpoint() -> None:
    encoder, objective = make()
    x, x_view, attributes = batch(48)
    ids = torch.arange(48)
    for _ in range(2):
        objective(encoder(x), ids, key=objective.key(x_view), view=encoder(x_view))
        objective.step(0.5)
    objective.on_epoch_end(1)
    state = objective.state_dict()
    _, restored = make()
    restored.load_state_dict(state)
    assert restored.key_encoder.online is not objective.key_encoder.online  # its own encoder
    for name in ("amcl.queue.keys", "efc.bank", "efc.assignments", "key_encoder.target.0.weight"):
        torch.testing.assert_close(restored.state_dict()[name], state[name])
    y, y_view, _ = batch(48, seed=5)
    args = (encoder(y), ids)
    kwargs = {"key": objective.key(y_view), "view": encoder(y_view), "attributes": attributes}
    torch.testing.assert_close(
        objective(*args, **kwargs)["loss"], restored(*args, **kwargs)["loss"]
    )


def test_bad_input() -> None:
    encoder, objective = make(attribute_heads=False)
    x, _, _ = batch()
    embedding = encoder(x)
    with pytest.raises(ValueError, match="embedding must be"):
        objective(torch.randn(12, D + 1), torch.arange(12))
    with pytest.raises(ValueError, match="no attribute heads"):
        objective(embedding, torch.arange(12), attributes=torch.zeros(12, 3))
    with pytest.raises(ValueError, match="indices of valid agents"):
        objective(embedding, torch.arange(12) + 60)
    with pytest.raises(ValueError, match="view must match"):
        objective(embedding, torch.arange(12), view=embedding[:5])
    with pytest.raises(TypeError, match="indices"):
        objective(embedding, torch.arange(12).float())
    with pytest.raises(ValueError, match="lambdas"):
        LongTailObjective(encoder, D, 10, lambdas=(1.0, -1.0, 0.1))


def test_agent_indices_are_stable_and_skip_invalid_agents() -> None:
    batch_vector = torch.tensor([0, 0, 1, 1, 1, 0])
    scenes = torch.tensor([7, 3])
    valid = torch.tensor([True, False, True, True, True, True])
    ids = agent_indices(batch_vector, scenes, 4, valid)
    assert ids.tolist() == [28, -1, 12, 13, 14, 29]
    # the same scenes batched in the other order give every agent the same id
    swapped = agent_indices(torch.tensor([1, 1, 0, 0, 0, 1]), torch.tensor([3, 7]), 4, valid)
    assert swapped.tolist() == ids.tolist()
    assert agent_indices(batch_vector, scenes, 4).tolist() == [28, 29, 12, 13, 14, 30]
    with pytest.raises(ValueError, match="max_agents"):
        agent_indices(batch_vector, scenes, 2)
    with pytest.raises(ValueError, match="batch must lie"):
        agent_indices(torch.tensor([0, 2]), scenes, 4)


def test_the_bank_dtype_and_an_overflow_that_names_the_fix() -> None:
    encoder, objective = make(efc_bank_dtype=torch.float16)
    x, _, _ = batch()
    objective(encoder(x), torch.arange(12))
    assert objective.state_dict()["efc.bank"].dtype == torch.float16
    assert objective.state_dict()["efc.bank"].shape == (64, D)
    with pytest.raises(ValueError, match=r"got \[60, 71\]: size the objective from the data"):
        objective(encoder(x), torch.arange(12) + 60)


def test_fdcl_can_take_its_second_view_from_the_key() -> None:
    encoder, objective = make(fdcl_view="key", fdcl_during_warmup=True)
    x, x_view, _ = batch()
    ids = torch.arange(12)
    embedding, key = encoder(x), objective.key(x_view)
    terms = objective(embedding, ids, key=key)
    expected = 0.1 * FDCLLoss()(torch.stack([embedding, key], 1), torch.full((12,), -1))
    torch.testing.assert_close(terms["fdcl"], expected)
    assert not key.requires_grad  # FDCL's gradient reaches the encoder through z only
    terms["fdcl"].backward()
    assert all(float(p.grad.abs().sum()) > 0 for p in encoder.parameters())
    with pytest.raises(ValueError, match="pass no view"):
        objective(encoder(x), ids, key=key, view=encoder(x_view))
    with pytest.raises(ValueError, match="fdcl_view"):
        make(fdcl_view="momentum")


def test_the_default_weights_are_the_papers() -> None:
    encoder = nn.Linear(5, D)
    objective = LongTailObjective(encoder, D, 64, efc_backend="torch", fdcl_during_warmup=True,
                                  queue_size=32, num_negatives=8)  # fmt: skip
    assert objective.lambdas == (1.0, 1.0, 0.1)
    x, x_view, attributes = batch()
    ids = torch.arange(12)
    embedding, view, key = encoder(x), encoder(x_view), objective.key(x_view)
    expected_amcl = AMCLLoss(D, queue_size=32, num_negatives=8)(embedding, key, indices=ids)
    values = objective.attribute_heads(embedding.unsqueeze(1)).values
    pair = torch.stack([embedding, view], 1)
    terms = objective(embedding, ids, key=key, view=view, attributes=attributes)
    torch.testing.assert_close(terms["attr"], attribute_loss(values, attributes))
    torch.testing.assert_close(terms["amcl"], expected_amcl)
    torch.testing.assert_close(terms["fdcl"], 0.1 * FDCLLoss()(pair, torch.full((12,), -1)))
