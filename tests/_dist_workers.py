"""Worker functions and shared data for the ``test_distributed_*.py`` tests.

Each scenario runs in ``WORLD_SIZE`` processes started with the ``spawn`` method (a forked child
hangs on this machine once the parent ran threaded torch/faiss code) over the gloo backend. The
children import this module by name, so everything they run lives here, the EFC scenarios in
``_dist_efc_workers.py``. A worker returns a dict of tensors and plain values; `entry` saves it
with ``torch.save`` for the parent test to load.

The batches are generated from ``(scenario seed, rank, step)`` by the functions below, so the
parent regenerates exactly what every rank saw and feeds the concatenation, in rank order, to a
single-process reference. The library is imported lazily, inside the workers, so importing this
module (the parent does) has no side effect.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Callable
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import torch
import torch.distributed as dist

WORLD_SIZE = 2
COLLECTIVE_TIMEOUT_S = 60


def entry(
    rank: int, world_size: int, worker_name: str, init_method: str, out_dir: str, args: tuple
) -> None:
    """Run ``worker_name(rank, *args)`` inside a gloo process group of ``world_size`` ranks and
    save what it returns."""
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    dist.init_process_group(
        "gloo",
        init_method=init_method,
        rank=rank,
        world_size=world_size,
        timeout=timedelta(seconds=COLLECTIVE_TIMEOUT_S),
    )
    try:
        result = _worker(worker_name)(rank, *args)
    finally:
        # a DistributedDataParallel left in a reference cycle would otherwise be freed at
        # interpreter exit, after the process group, and abort the process now and then
        gc.collect()
        dist.destroy_process_group()
    torch.save(result, os.path.join(out_dir, f"rank{rank}.pt"))


def _worker(name: str) -> Callable[..., dict[str, Any]]:
    """The worker function ``name``, of this module or of ``_dist_efc_workers.py``."""
    import _dist_efc_workers  # it imports this module: not at this module's top

    return globals().get(name) or getattr(_dist_efc_workers, name)


def seeded_generator(*seed: int) -> torch.Generator:
    value = 0
    for part in seed:
        value = value * 1_000_003 + int(part)
    return torch.Generator().manual_seed(value % (2**63))


# --------------------------------------------------------------------------------------------
# AMCL: queue synchronisation with unequal batches (scenario a)
# --------------------------------------------------------------------------------------------

AMCL_DIM = 8
AMCL_QUEUE_SIZE = 11  # 8 valid keys a step: wraps at the second step, many times after
AMCL_NUM_NEGATIVES = 4
AMCL_BATCH = (5, 3)  # per rank
AMCL_STEPS = 7
AMCL_MASKED_STEP = 3  # one invalid sample on each rank at this step
AMCL_TEMPERATURE = 0.2  # losses and gradients of order 1 on these random features
AMCL_SEED = 11


@dataclass
class AMCLBatch:
    query: torch.Tensor
    key: torch.Tensor
    indices: torch.Tensor
    mask: torch.Tensor


def amcl_batch(rank: int, step: int, batch: int, dim: int, seed: int) -> AMCLBatch:
    """Rank ``rank``'s batch at ``step``: different data per rank, unnormalised features.

    Dataset indices are disjoint between ranks (``rank + WORLD_SIZE * j``, like a
    ``DistributedSampler``) and repeat across steps, so stale same-index keys are in the queue.
    """
    generator = seeded_generator(seed, rank, step)
    query = 2.0 * torch.randn(batch, dim, generator=generator)
    key = query + 2.0 * torch.randn(batch, dim, generator=generator)  # a noisy positive view
    local = torch.randperm(6, generator=generator)[:batch]
    indices = rank + WORLD_SIZE * local
    mask = torch.ones(batch, dtype=torch.bool)
    if step == AMCL_MASKED_STEP:
        mask[rank % batch] = False
    return AMCLBatch(query, key, indices, mask)


def amcl_concatenated(step: int, batches: tuple[int, ...], dim: int, seed: int) -> AMCLBatch:
    """Every rank's batch at ``step`` concatenated in rank order (what one process would see)."""
    parts = [amcl_batch(r, step, batches[r], dim, seed) for r in range(WORLD_SIZE)]
    return AMCLBatch(
        *(torch.cat([getattr(p, f) for p in parts]) for f in AMCLBatch.__annotations__)
    )


def queue_state(loss: Any) -> dict[str, torch.Tensor]:
    queue = loss.queue
    keys, indices = queue.contents()
    return {
        "keys": queue.keys.clone(),
        "indices": queue.indices.clone(),
        "ptr": queue.ptr.clone(),
        "count": queue.count.clone(),
        "contents_keys": keys.clone(),
        "contents_indices": indices.clone(),
    }


def make_amcl(**overrides: Any) -> Any:
    from longtail_contrast import AMCLLoss

    options = {
        "queue_size": AMCL_QUEUE_SIZE,
        "num_negatives": AMCL_NUM_NEGATIVES,
        "temperature": AMCL_TEMPERATURE,
        "reduction": "none",
    }
    options.update(overrides)
    return AMCLLoss(AMCL_DIM, **options)


def amcl_queue_worker(rank: int) -> dict[str, Any]:
    """Per-sample losses and the queue after every step, unequal batch sizes per rank."""
    loss_fn = make_amcl()
    steps = []
    for step in range(AMCL_STEPS):
        batch = amcl_batch(rank, step, AMCL_BATCH[rank], AMCL_DIM, AMCL_SEED)
        losses = loss_fn(batch.query, batch.key, indices=batch.indices, valid=batch.mask)
        steps.append({"losses": losses.detach().clone(), "queue": queue_state(loss_fn)})
    return {"steps": steps}


def amcl_worker(rank: int) -> dict[str, Any]:
    """Both AMCL scenarios in one spawn, each with its own loss module."""
    return {"queue": amcl_queue_worker(rank), "grad": grad_worker(rank)}


# --------------------------------------------------------------------------------------------
# AMCL: gradient convention (scenario c)
# --------------------------------------------------------------------------------------------

GRAD_BATCH = 4  # equal on both ranks
GRAD_QUEUE_SIZE = 12
GRAD_NUM_NEGATIVES = 5
GRAD_LEAF_STEPS = 3  # step 0: empty queue (global batch negatives); then a filled, wrapping queue
GRAD_IN_FEATURES = 6
GRAD_SEED = 23


def grad_model() -> torch.nn.Module:
    """The same small projection on every rank (and in the parent)."""
    torch.manual_seed(GRAD_SEED)
    return torch.nn.Linear(GRAD_IN_FEATURES, AMCL_DIM)


def grad_model_batch(rank: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Inputs, keys and indices of rank ``rank`` for the DDP step."""
    generator = seeded_generator(GRAD_SEED, rank, 1000)
    inputs = torch.randn(GRAD_BATCH, GRAD_IN_FEATURES, generator=generator)
    keys = torch.randn(GRAD_BATCH, AMCL_DIM, generator=generator)
    indices = rank + WORLD_SIZE * torch.randperm(6, generator=generator)[:GRAD_BATCH]
    return inputs, keys, indices


def grad_worker(rank: int) -> dict[str, Any]:
    """Gradients of this rank's mean loss: w.r.t. leaf queries, then w.r.t. DDP parameters."""
    from torch.nn.parallel import DistributedDataParallel

    loss_fn = make_amcl(
        queue_size=GRAD_QUEUE_SIZE, num_negatives=GRAD_NUM_NEGATIVES, reduction="mean"
    )
    leaf_steps = []
    for step in range(GRAD_LEAF_STEPS):
        batch = amcl_batch(rank, step, GRAD_BATCH, AMCL_DIM, GRAD_SEED)
        query = batch.query.clone().requires_grad_(True)
        count = len(loss_fn.queue)  # before the step: what the negatives came from
        loss = loss_fn(query, batch.key, indices=batch.indices)
        loss.backward()
        leaf_steps.append(
            {"loss": loss.detach().clone(), "grad": query.grad.clone(), "count": count}
        )
    model = DistributedDataParallel(grad_model())
    inputs, keys, indices = grad_model_batch(rank)
    loss = loss_fn(model(inputs), keys, indices=indices)
    loss.backward()
    return {
        "leaf_steps": leaf_steps,
        "ddp_loss": loss.detach().clone(),
        "ddp_grads": {name: p.grad.clone() for name, p in model.module.named_parameters()},
        "queue": queue_state(loss_fn),
    }


# --------------------------------------------------------------------------------------------
# Helpers of longtail_contrast.distributed (scenario d)
# --------------------------------------------------------------------------------------------

HELPER_WIDTH = 3


def helper_rows(rank: int, length: int) -> torch.Tensor:
    """Rows that name their rank and position: row j of rank r holds 100 r + 10 j + column."""
    rows = 100.0 * rank + 10.0 * torch.arange(length, dtype=torch.float32)[:, None]
    return rows + torch.arange(HELPER_WIDTH, dtype=torch.float32)[None, :]


def helper_lengths() -> tuple[int, ...]:
    return (2, 3)


def helper_upstream(rank: int, total: int) -> torch.Tensor:
    """The gradient rank ``rank``'s loss sends into the gathered tensor (differs per rank)."""
    return torch.randn(total, HELPER_WIDTH, generator=seeded_generator(31, rank))


def helpers_worker(rank: int) -> dict[str, Any]:
    from longtail_contrast import distributed as ltd

    lengths = helper_lengths()
    total = sum(lengths)
    out: dict[str, Any] = {"world_size": ltd.world_size(), "rank": ltd.rank()}

    leaf = helper_rows(rank, lengths[rank]).requires_grad_(True)
    gathered = ltd.gather_concat(leaf)
    out["gather_concat"] = gathered.clone()
    out["gather_concat_requires_grad"] = gathered.requires_grad
    out["gather_concat_long"] = ltd.gather_concat(torch.arange(lengths[rank]) + 1000 * rank)
    empty_first = helper_rows(rank, rank * 2)  # rank 0 contributes no row
    out["gather_concat_empty_rank"] = ltd.gather_concat(empty_first)

    gathered = ltd.gather_with_grad(leaf)
    out["gather_with_grad"] = gathered.detach().clone()
    out["gather_with_grad_requires_grad"] = gathered.requires_grad
    (gathered * helper_upstream(rank, total)).sum().backward()
    out["gather_with_grad_grad"] = leaf.grad.clone()

    for src in (0, 1):
        tensor = torch.full((2, HELPER_WIDTH), float(rank)) + torch.arange(HELPER_WIDTH)
        returned = ltd.broadcast_(tensor, src=src)
        out[f"broadcast_{src}"] = tensor.clone()
        out[f"broadcast_{src}_in_place"] = returned is tensor
    return out


# --------------------------------------------------------------------------------------------
# LongTailObjective under DDP with find_unused_parameters=False
# --------------------------------------------------------------------------------------------

OBJECTIVE_DIM = 8
OBJECTIVE_AGENTS = 6


def objective_batch(rank: int, step: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Histories, their views and attributes of one rank's step."""
    generator = seeded_generator(47, rank, step)
    history = torch.randn(OBJECTIVE_AGENTS, 4, generator=generator)
    view = history + 0.05 * torch.randn(OBJECTIVE_AGENTS, 4, generator=generator)
    return history, view, torch.randn(OBJECTIVE_AGENTS, 3, generator=generator)


def objective_ddp_worker(rank: int) -> dict[str, Any]:
    """Three steps: everything; no attributes; rank 1 with no valid agent at all. Each would
    break DDP's reducer at the next step if any parameter got no gradient."""
    from torch import nn
    from torch.nn.parallel import DistributedDataParallel

    from longtail_contrast import LongTailObjective

    torch.manual_seed(0)

    class Net(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.encoder = nn.Sequential(nn.Linear(4, OBJECTIVE_DIM), nn.Tanh())
            self.decoder = nn.Linear(OBJECTIVE_DIM, 2)
            self.objective = LongTailObjective(
                self.encoder, OBJECTIVE_DIM, 2 * 4 * OBJECTIVE_AGENTS, queue_size=32,
                num_negatives=4, num_clusters=2, warmup_epochs=1, recluster_every=1,
                efc_backend="torch",
            )  # fmt: skip

        def forward(self, history, view, ids, valid, attributes):
            embedding = self.encoder(history)
            terms = self.objective(
                embedding, ids, key=self.objective.key(view), view=self.encoder(view),
                attributes=attributes, valid=valid,
            )  # fmt: skip
            return self.decoder(embedding).square().mean() + terms["loss"]

    net = Net()
    model = DistributedDataParallel(net, find_unused_parameters=False)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    for step in range(4):
        history, view, attributes = objective_batch(rank, step)
        ids = torch.arange(OBJECTIVE_AGENTS) + OBJECTIVE_AGENTS * (2 * step + rank)
        valid = torch.ones(OBJECTIVE_AGENTS, dtype=torch.bool)
        if step == 2 and rank == 1:
            valid[:] = False
        loss = model(history, view, ids, valid, attributes if step != 1 else None)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        net.objective.step(step / 4)
    net.objective.on_epoch_end(1)
    return {
        "queue": net.objective.amcl.queue.keys.clone(),
        "queue_indices": net.objective.amcl.queue.indices.clone(),
        "bank": net.objective.efc.bank.clone(),
        "shard_start": net.objective.efc.shard_start,
        "assignments": net.objective.efc.assignments.clone(),
        "encoder": net.encoder[0].weight.detach().clone(),
        "heads": next(net.objective.attribute_heads.parameters()).detach().clone(),
    }
