"""Every public module under autocast (bfloat16 on the CPU, float16 on CUDA: ``-m cuda``) gives
the dtypes its docstrings promise, no NaN or inf, and stays within a stated bound of float32 on
the same inputs. Bounds are in units of the unit roundoff ``u`` of the low dtype, the largest
relative error of one rounding (bfloat16: 8 significant bits, ``u = 2**-8``; float16 ``2**-11``):
what computes in float32/float64 from the low-precision values matches float32 on the same
(upcast) values to float32 rounding (``SAME``) or exactly; what follows autocast errs by a few
``u``. Each test also checks, where it can, that the low dtype was really used."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import NamedTuple

import pytest
import torch
from _blobs import ari, make_blobs
from torch import Tensor, nn

from longtail_contrast import (
    AMCLLoss,
    AttributeHeads,
    CosineMomentumSchedule,
    EvolvingFeatureClustering,
    FDCLLoss,
    LongTailObjective,
    MomentumEncoder,
    NegativeQueue,
    attribute_loss,
)
from longtail_contrast.attributes import (
    AttributeNormalizer,
    collision_risk,
    prediction_error,
    state_complexity,
)
from longtail_contrast.augment import random_mask, shift, simplify, subset
from longtail_contrast.metrics import min_ade, min_fde, miss_rate

SAME = {"rtol": 1e-6, "atol": 1e-6}  # float32 arithmetic on identical values: ~1e-7


class Amp(NamedTuple):
    """An autocast setting: device and low dtype."""

    device: str
    dtype: torch.dtype

    @property
    def u(self) -> float:
        """Unit roundoff of ``dtype`` (half its machine epsilon)."""
        return torch.finfo(self.dtype).eps / 2

    def autocast(self, enabled: bool = True) -> torch.autocast:
        return torch.autocast(self.device, dtype=self.dtype, enabled=enabled)


CUDA = [
    pytest.mark.cuda,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (float16)"),
]
AMPS = [
    pytest.param(Amp("cpu", torch.bfloat16), id="cpu-bfloat16"),
    pytest.param(Amp("cuda", torch.float16), id="cuda-float16", marks=CUDA),
]


@pytest.fixture(params=AMPS)
def amp(request: pytest.FixtureRequest) -> Amp:
    return request.param


def assert_within(actual: Tensor, expected: Tensor, bound: float, what: str) -> float:
    """Finite, and ``||actual - expected|| / ||expected|| <= bound``; returns that error."""
    assert bool(torch.isfinite(actual).all()), f"{what}: NaN or inf"
    actual, expected = actual.detach().double(), expected.detach().double()
    error = float((actual - expected).norm() / expected.norm())
    assert error <= bound, f"{what}: relative error {error:.2e} > {bound:.2e}"
    return error


def randn(*shape: int, seed: int, device: str) -> Tensor:
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed)).to(device)


def gradient(module: nn.Module) -> Tensor:
    return torch.cat([p.grad.flatten() for p in module.parameters() if p.grad is not None])


# ---------------------------------------------------------------------------- losses


@pytest.mark.parametrize("name", ["amcl", "fdcl"])
def test_contrastive_losses_of_autocast_embeddings_are_float32_and_close_to_float32(
    amp: Amp, name: str
) -> None:
    """Documented: computed in float32 also under autocast. On the same low-precision
    embeddings the loss is float32 arithmetic (``SAME``); against a float32 encoder the
    cosine similarities err by a few ``u`` and the logits divide them by the temperature
    (AMCL 0.07, FDCL 0.1), so the loss and the encoder's gradient err by ``~u / tau``."""
    torch.manual_seed(0)
    encoder = nn.Linear(6, 16).to(amp.device)
    x, noise = randn(32, 6, seed=1, device=amp.device), randn(32, 6, seed=2, device=amp.device)
    labels = torch.arange(32, device=amp.device) % 4
    queue_keys = nn.functional.normalize(randn(64, 16, seed=3, device=amp.device), dim=1)
    loss_fn = AMCLLoss(16, queue_size=64, num_negatives=8) if name == "amcl" else FDCLLoss()
    loss_fn.to(amp.device).eval()  # no enqueue: the same queue for every run
    if name == "amcl":
        loss_fn.queue.enqueue(queue_keys)
    tau = loss_fn.temperature

    def loss_of(query: Tensor, key: Tensor) -> Tensor:
        if name == "amcl":
            return loss_fn(query, key.detach(), indices=torch.arange(32, device=amp.device))
        return loss_fn(torch.stack([query, key], dim=1), labels)

    results = []
    for enabled in (False, True):
        encoder.zero_grad()
        with amp.autocast(enabled):
            query, key = encoder(x), encoder(x + 0.5 * noise)
            loss = loss_of(query, key)
        loss.backward()
        results.append((loss.detach(), gradient(encoder)))
    assert query.dtype == amp.dtype and loss.dtype == torch.float32
    torch.testing.assert_close(loss, loss_of(query.float(), key.float()), **SAME)
    (loss32, grad32), (low, grad) = results
    assert abs(float(low - loss32)) <= amp.u / tau
    assert assert_within(grad, grad32, amp.u / tau, f"{name} encoder gradient") > 0


def test_negative_queue_stores_autocast_keys_exactly_in_float32(amp: Amp) -> None:
    """The queue keeps float32 storage: a low-precision key upcasts exactly; the keys
    themselves are one autocast Linear away from float32 (a few roundings: ``4u``)."""
    torch.manual_seed(0)
    encoder = nn.Linear(4, 8).to(amp.device)
    x = randn(5, 4, seed=1, device=amp.device)
    queue = NegativeQueue(16, 8).to(amp.device)
    with amp.autocast():
        keys = encoder(x)
        queue.enqueue(keys, torch.arange(5, device=amp.device))
    stored, indices = queue.contents()
    assert keys.dtype == amp.dtype and stored.dtype == queue.keys.dtype == torch.float32
    assert torch.equal(stored, keys.float()) and torch.equal(indices.cpu(), torch.arange(5))
    assert assert_within(stored, encoder(x), 4 * amp.u, "keys") > 0


# ---------------------------------------------------------------------------- state


def test_momentum_update_under_autocast_is_bit_identical_to_float32(amp: Amp) -> None:
    """The EMA step is not an autocast op: the copy stays float32 and equals a float32 update;
    the copy's forward follows autocast like any layer (``4u``)."""
    torch.manual_seed(0)
    online = nn.Sequential(nn.Linear(4, 8), nn.BatchNorm1d(8)).to(amp.device)
    encoders = [MomentumEncoder(online, CosineMomentumSchedule(total=10)) for _ in range(2)]
    online(randn(16, 4, seed=1, device=amp.device))  # BatchNorm statistics to copy
    with torch.no_grad():
        for parameter in online.parameters():
            parameter.add_(torch.randn_like(parameter))
    with amp.autocast():
        encoders[0].update(3.0)
    encoders[1].update(3.0)
    updated, reference = (encoder.state_dict() for encoder in encoders)
    for name, low in updated.items():
        assert low.dtype == reference[name].dtype and torch.equal(low, reference[name]), name
    x = randn(5, 4, seed=2, device=amp.device)
    encoders[0].eval()
    with amp.autocast():
        keys = encoders[0](x)
    assert keys.dtype == amp.dtype
    assert assert_within(keys, encoders[0](x), 4 * amp.u, "momentum forward") > 0


@pytest.mark.parametrize("bank", ["float32", "low"])
def test_clustering_of_low_precision_features_finds_the_float32_clusters(
    amp: Amp, bank: str
) -> None:
    """A low-precision feature enters the bank exactly (a float32 bank upcasts it); k-means
    runs in float32, so the blobs, 20 sigma apart, give the float32 run's labels and centroids
    up to the rounding of the features, averaged: ``u``."""
    features, truth, _ = make_blobs((200, 80, 30, 10), dim=8, seed=2)
    features, indices = features.to(amp.device), torch.arange(len(features), device=amp.device)
    bank_dtype = torch.float32 if bank == "float32" else amp.dtype
    runs = []
    for batch, low in ((features, False), (features.to(amp.dtype), True)):
        efc = EvolvingFeatureClustering(
            len(features),
            8,
            num_clusters=4,
            warmup_epochs=0,
            backend="torch",
            bank_dtype=bank_dtype,
        ).to(amp.device)
        with amp.autocast(low):
            efc.update(batch, indices)
            assert efc.recluster_if_due(0)
        runs.append(efc)
    full, low = runs
    assert low.bank.dtype == bank_dtype and torch.equal(
        low.bank, features.to(amp.dtype).to(bank_dtype)
    )
    assert low.centroids.dtype == torch.float32 and bool(torch.isfinite(low.centroids).all())
    labels = low.labels(indices).cpu()
    assert ari(labels, truth) == 1.0 and torch.equal(labels, full.labels(indices).cpu())
    assert_within(low.centroids, full.centroids, amp.u, "centroids")


# ---------------------------------------------------------------------------- heads, objective


def test_attribute_heads_and_loss_stay_within_their_documented_autocast_bounds(amp: Amp) -> None:
    """AttributeHeads' Notes: outputs within ``2u``; attention, queries and phi_g gradients
    (through ``fused``) within a few ``u`` (here ``4u``); the value-head path, through a
    ReLU fed low-precision features, ``~sqrt(u)`` (here ``2 sqrt(u)``). Loss in float32."""
    torch.manual_seed(0)
    heads = AttributeHeads(32, num_heads=4).to(amp.device)
    context = randn(256, 6, 32, seed=1, device=amp.device).to(amp.dtype).float()
    valid = randn(256, 6, seed=2, device=amp.device) < 1.0  # ~84 % valid modes
    targets = randn(256, 3, seed=3, device=amp.device)
    weight = randn(256, 6, 32, seed=4, device=amp.device)
    parameters = dict(heads.named_parameters())
    results = []
    for enabled in (False, True):
        inputs = context.clone().requires_grad_()
        with amp.autocast(enabled):
            out = heads(inputs, valid=valid)
            attr = attribute_loss(out.values, targets)
            fused = (out.fused.float() * weight).sum() / len(context)
        smooth = torch.autograd.grad(
            fused, list(parameters.values()), retain_graph=True, allow_unused=True
        )
        kinked = torch.autograd.grad(attr, [inputs, *parameters.values()], allow_unused=True)
        results.append((out, attr, dict(zip(parameters, smooth, strict=True)), kinked))
    (out32, attr32, smooth32, kinked32), (out, attr, smooth, kinked) = results
    assert [t.dtype for t in out] == [amp.dtype, amp.dtype, amp.dtype, torch.float32]
    assert attr.dtype == torch.float32
    for field, low, full in zip(out._fields, out, out32, strict=True):
        assert assert_within(low, full, 2 * amp.u, field) > 0
    for name in parameters:
        if not name.startswith("value_heads."):  # the value heads do not reach fused
            assert_within(smooth[name], smooth32[name], 4 * amp.u, f"{name} (fused)")
    for name, low, full in zip(["context", *parameters], kinked, kinked32, strict=True):
        if full is not None:
            assert_within(low, full, 2 * math.sqrt(amp.u), f"{name} (attribute_loss)")
    attr, attr32 = float(attr.detach()), float(attr32.detach())
    assert abs(attr - attr32) <= 2 * amp.u * attr32


def test_a_long_tail_objective_step_under_autocast_is_finite_and_close_to_float32(
    amp: Amp,
) -> None:
    """Every term is float32; the bank stores the low-precision embeddings exactly. The total
    and the encoder's gradient carry AMCL's ``u / tau`` and the heads' ``sqrt(u)``."""
    torch.manual_seed(0)
    encoder = nn.Sequential(nn.Linear(5, 16), nn.Tanh(), nn.Linear(16, 16)).to(amp.device)
    objective = LongTailObjective(
        encoder,
        16,
        64,
        queue_size=32,
        num_negatives=8,
        efc_backend="torch",
        fdcl_during_warmup=True,
    ).to(amp.device)
    x, noise = randn(24, 5, seed=1, device=amp.device), randn(24, 5, seed=2, device=amp.device)
    attributes, ids = randn(24, 3, seed=3, device=amp.device), torch.arange(24, device=amp.device)
    runs = []
    for enabled in (False, True):
        net, objective_copy = copy.deepcopy((encoder, objective))  # the same start for both
        with amp.autocast(enabled):
            embedding = net(x)
            key = objective_copy.key(x + 0.3 * noise)
            view = net(x + 0.3 * noise)
            terms = objective_copy(embedding, ids, key=key, view=view, attributes=attributes)
        terms["loss"].backward()
        runs.append((terms, gradient(net), objective_copy, embedding, key))
    (terms32, grad32, _, _, _), (terms, grad, low, embedding, key) = runs
    assert embedding.dtype == key.dtype == amp.dtype
    assert sorted(terms) == ["amcl", "attr", "fdcl", "loss"]
    assert all(value.dtype == torch.float32 for value in terms.values())
    assert torch.equal(low.efc.bank[ids], embedding.detach().float())
    assert low.amcl.queue.keys.dtype == torch.float32
    difference = float(terms["loss"].detach() - terms32["loss"].detach())
    assert abs(difference) <= amp.u / low.amcl.temperature
    assert assert_within(grad, grad32, 2 * math.sqrt(amp.u), "encoder gradient") > 0
    heads = low.attribute_heads
    assert heads is not None and all(bool(torch.isfinite(p.grad).all()) for p in heads.parameters())


# ---------------------------------------------------------------------------- attributes, data


@pytest.mark.parametrize("method", ["log1p_standard", "quantile"])
def test_normaliser_transforms_low_precision_values_exactly_as_their_float32_copy(
    amp: Amp, method: str
) -> None:
    """Documented: float32 out for a lower precision, computed in float64 from the values:
    the same values give the same result (tolerance 0), also under autocast."""
    g = torch.Generator().manual_seed(0)
    values = (torch.rand(200, 3, generator=g) ** 3 * torch.tensor([10.0, 2.0, 50.0])).to(amp.device)
    normaliser = AttributeNormalizer(method=method).to(amp.device).fit(values)
    low = values.to(amp.dtype)
    with amp.autocast():
        z = normaliser.transform(low)
    assert z.dtype == torch.float32 and bool(torch.isfinite(z).all())
    assert torch.equal(z, normaliser.transform(low.float()))
    assert not torch.equal(z, normaliser.transform(values))  # the rounding did happen


AUGMENTATIONS: dict[str, tuple[Callable[..., tuple[Tensor, Tensor]], dict, float]] = {
    # name: (function, arguments, bound on the values in u: 0 = the kept points unchanged)
    "shift": (shift, {"magnitude": 1.0}, 2.0),  # the offset and the sum round: 2u
    "random_mask": (random_mask, {"keep_prob": 0.7}, 0.0),
    "subset": (subset, {"ratio": 0.6}, 0.0),
    "simplify": (simplify, {"epsilon": 0.2}, 0.0),
    "simplify-interpolate": (simplify, {"epsilon": 0.2, "fill": "interpolate"}, 4.0),
}


@pytest.mark.parametrize("name", list(AUGMENTATIONS))
def test_augmentations_keep_the_low_dtype_and_match_float32_on_the_same_points(
    amp: Amp, name: str
) -> None:
    """Documented: same shapes and dtypes out, differentiable in ``traj``, a fixed generator
    gives the same draws. Against float32 on the same points: the same mask, values within
    the stated ``u`` (interpolation: a few roundings, 4u), gradients within one rounding of
    the upstream gradient (``u``; interpolation ``4u``)."""
    function, arguments, bound = AUGMENTATIONS[name]
    steps = randn(64, 12, 2, seed=0, device=amp.device) * 0.3 + 1.0
    points = (steps.cumsum(dim=1) + 20 * randn(64, 1, 2, seed=1, device=amp.device)).to(amp.dtype)
    valid = randn(64, 12, seed=2, device=amp.device) < 1.3
    upstream = randn(64, 12, 2, seed=3, device=amp.device)
    if function is not simplify:
        arguments = arguments | {"generator": torch.Generator(amp.device).manual_seed(4)}
    results = []
    for traj, enabled in ((points.float(), False), (points, True)):
        traj = traj.clone().requires_grad_()
        if "generator" in arguments:
            arguments["generator"].manual_seed(4)
        with amp.autocast(enabled):
            out, out_valid = function(traj, valid, **arguments)
        (out.float() * upstream).sum().backward()
        results.append((out, out_valid, traj.grad))
    (out32, valid32, grad32), (out, out_valid, grad) = results
    assert out.dtype == grad.dtype == amp.dtype and torch.equal(out_valid, valid32)
    if bound == 0:
        assert torch.equal(out.float(), out32)
    else:
        assert assert_within(out, out32, bound * amp.u, f"{name} values") > 0
    assert_within(grad, grad32, max(bound, 1.0) * amp.u, f"{name} gradient")


def trajectories(amp: Amp) -> dict[str, Tensor]:
    """Low-precision agents in metres: ground truth, 6 predicted modes, 3 neighbours."""
    steps = randn(48, 12, 2, seed=0, device=amp.device) * 0.4 + 1.0
    gt = steps.cumsum(dim=1) + 30 * randn(48, 1, 2, seed=1, device=amp.device)
    pred = gt.unsqueeze(1) + 2 * randn(48, 6, 12, 2, seed=2, device=amp.device)
    others = gt.unsqueeze(1) + 3 * randn(48, 3, 12, 2, seed=3, device=amp.device)
    low = {name: x.to(amp.dtype) for name, x in (("gt", gt), ("pred", pred), ("others", others))}
    return low | {
        "valid": randn(48, 12, seed=4, device=amp.device) < 1.5,
        "others_valid": randn(48, 3, 12, seed=5, device=amp.device) < 1.5,
        "probs": randn(48, 6, seed=6, device=amp.device).softmax(dim=1).to(amp.dtype),
    }


MEASURES: dict[str, Callable[[dict[str, Tensor]], Tensor]] = {
    "prediction_error": lambda t: prediction_error(t["pred"], t["gt"], t["valid"]),
    "collision_risk": lambda t: collision_risk(
        t["gt"], t["others"], 0.5, t["valid"], t["others_valid"]
    ),
    "state_complexity": lambda t: state_complexity(t["gt"], 0.5, t["valid"]),
    "state_complexity-smoothed": lambda t: state_complexity(t["gt"], 0.5, t["valid"], smoothing=5),
    "min_ade": lambda t: min_ade(t["pred"], t["gt"], t["valid"]),
    "min_ade-top3": lambda t: min_ade(t["pred"], t["gt"], t["valid"], t["probs"], k=3),
    "min_fde": lambda t: min_fde(t["pred"], t["gt"], t["valid"]),
    "miss_rate": lambda t: miss_rate(t["pred"], t["gt"], t["valid"]),
    "miss_rate-any": lambda t: miss_rate(
        t["pred"], t["gt"], t["valid"], threshold=4.0, criterion="any"
    ),
}


@pytest.mark.parametrize("name", MEASURES)
def test_attribute_measures_and_metrics_of_low_precision_points_are_float32_computations(
    amp: Amp, name: str
) -> None:
    """The attributes and the metrics compute in float32 (``compute_dtype``): on low-precision
    points, also under autocast, the float32 result of the same points (``SAME``), never NaN."""
    low = trajectories(amp)
    with amp.autocast():
        result = MEASURES[name](low)
    upcast = {k: v.float() if v.is_floating_point() else v for k, v in low.items()}
    expected = MEASURES[name](upcast)
    assert result.dtype == torch.float32 and bool(torch.isfinite(result).all())
    assert bool(expected.abs().sum() > 0)  # something to compare
    if name.startswith("miss_rate"):
        assert 0 < float(expected.mean()) < 1
    torch.testing.assert_close(result, expected, **SAME)
