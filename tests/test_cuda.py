"""The CUDA path: the components on a GPU agree with the CPU (skipped without a CUDA device;
run it where a GPU is lent: ``pytest -m cuda``)."""

from __future__ import annotations

import pytest
import torch
from _blobs import ari, make_blobs

from longtail_contrast import (
    AMCLLoss,
    AttributeHeads,
    EvolvingFeatureClustering,
    FDCLLoss,
    LongTailObjective,
)

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device"),
]


def test_efc_clusters_a_cuda_bank_with_the_torch_backend_as_the_cpu_does() -> None:
    features, truth, _ = make_blobs((400, 150, 40, 10), dim=8, seed=2)
    labels = {}
    for device in ("cpu", "cuda"):
        efc = EvolvingFeatureClustering(len(features), 8, num_clusters=4, warmup_epochs=0,
                                        backend="auto" if device == "cuda" else "torch",
                                        bank_dtype=torch.float16).to(device)  # fmt: skip
        efc.update(features.to(device), torch.arange(len(features), device=device))
        efc.recluster(0)
        assert efc.bank.device.type == device and efc.assignments.device.type == device
        labels[device] = efc.labels(torch.arange(len(features), device=device)).cpu()
    assert ari(labels["cuda"], truth) == 1.0
    assert ari(labels["cuda"], labels["cpu"]) == 1.0


def test_losses_and_gradients_on_cuda_match_the_cpu() -> None:
    generator = torch.Generator().manual_seed(0)
    query, key = torch.randn(16, 8, generator=generator), torch.randn(16, 8, generator=generator)
    pair, labels = torch.randn(16, 2, 8, generator=generator), torch.randint(3, (16,))
    results = {}
    for device in ("cpu", "cuda"):
        q = query.to(device).requires_grad_(True)
        f = pair.to(device).requires_grad_(True)
        amcl = AMCLLoss(8, queue_size=32, num_negatives=4).to(device)
        loss = amcl(q, key.to(device), indices=torch.arange(16, device=device))
        loss = loss + FDCLLoss()(f, labels.to(device))
        loss.backward()
        results[device] = (loss.detach().cpu(), q.grad.cpu(), f.grad.cpu())
    for cpu, cuda in zip(results["cpu"], results["cuda"], strict=True):
        torch.testing.assert_close(cuda, cpu, rtol=1e-4, atol=1e-5)


def test_a_training_step_of_the_objective_on_cuda_under_float16_autocast() -> None:
    encoder = torch.nn.Sequential(torch.nn.Linear(5, 16), torch.nn.Tanh()).cuda()
    objective = LongTailObjective(encoder, 16, 64, queue_size=32, num_negatives=4).cuda()
    x = torch.randn(12, 5, device="cuda")
    with torch.autocast("cuda", dtype=torch.float16):
        embedding = encoder(x)
        terms = objective(embedding, torch.arange(12, device="cuda"),
                          key=objective.key(x + 0.1), view=encoder(x + 0.1),
                          attributes=torch.randn(12, 3, device="cuda"))  # fmt: skip
    terms["loss"].backward()
    assert all(bool(torch.isfinite(value)) for value in terms.values())
    assert objective.efc.bank.device.type == "cuda"
    assert all(p.grad is not None for p in encoder.parameters())


def test_attribute_heads_under_float16_autocast_stay_close_to_float32() -> None:
    heads = AttributeHeads(16, num_heads=4).cuda()
    context = torch.randn(8, 6, 16, device="cuda")
    reference = heads(context)
    with torch.autocast("cuda", dtype=torch.float16):
        half = heads(context)
    torch.testing.assert_close(half.fused.float(), reference.fused, rtol=1e-2, atol=1e-2)
    torch.testing.assert_close(half.values.float(), reference.values, rtol=1e-2, atol=1e-2)
