"""Exact top-k hard-negative mining over a large bank, without a dense graph.

AMCL needs, for every query, the ``k`` most similar entries of a queue of tens
of thousands of keys, and a gradient only through those ``k``. Building the
``(N, M)`` similarity matrix with autograd (MoCo's way) costs a second
``(N, M)`` matmul in backward and a fresh ``N x M`` allocation every step.
Here the similarities are computed once without grad into a reused
workspace, the top-k are selected exactly, and `_SelectedSimilarity`
gives them a gradient with a sparse ``(N, U) @ (U, D)`` product in backward,
where ``U`` is the number of distinct keys selected.
"""

from __future__ import annotations

import warnings
from typing import Any

import torch
from torch import Tensor

# Queues at least this many times ``k * _BLOCK`` long use the blocked search.
_BLOCKED_FACTOR = 4
_BLOCK = 16
_CHUNK = 2048


class Workspace:
    """A reusable no-grad scratch tensor, re-allocated only when it must grow or move."""

    def __init__(self) -> None:
        self._buffer: Tensor | None = None

    def get(self, numel: int, dtype: torch.dtype, device: torch.device) -> Tensor:
        """A 1-D tensor of ``numel`` elements (contents undefined)."""
        buffer = self._buffer
        if (
            buffer is None
            or buffer.numel() < numel
            or buffer.dtype != dtype
            or buffer.device != device
        ):
            buffer = torch.empty(numel, dtype=dtype, device=device)
            self._buffer = buffer
        return buffer[:numel]


@torch.no_grad()
def hardest_similarities(
    query: Tensor,
    candidates: Tensor,
    num: int,
    excluded_rows: Tensor | None,
    excluded_cols: Tensor | None,
    workspace: Workspace,
) -> tuple[Tensor, Tensor]:
    """The ``num`` largest similarities ``<query_i, candidates_j>`` of every query, exactly.

    Parameters
    ----------
    query : Tensor
        ``(N, D)`` queries.
    candidates : Tensor
        ``(M, D)`` candidate keys, ``M >= num``.
    num : int
        How many to select per query.
    excluded_rows, excluded_cols : Tensor or None
        ``(P,)`` pairs ``(query row, candidate column)`` that must not be selected.
    workspace : Workspace
        Scratch memory reused across calls.

    Returns
    -------
    values : Tensor
        ``(N, num)`` similarities, unsorted; ``-inf`` where a row had fewer than
        ``num`` admissible candidates.
    positions : Tensor
        ``(N, num)`` candidate columns of ``values`` (arbitrary where ``-inf``).
    """
    m = candidates.shape[0]
    if m < _BLOCKED_FACTOR * num * _BLOCK or m < _CHUNK:
        similarity = query @ candidates.T
        if excluded_rows is not None:
            similarity[excluded_rows, excluded_cols] = float("-inf")
        return similarity.topk(num, dim=1, sorted=False)
    return _blocked_topk(query, candidates, num, excluded_rows, excluded_cols, workspace)


def _blocked_topk(
    query: Tensor,
    candidates: Tensor,
    num: int,
    excluded_rows: Tensor | None,
    excluded_cols: Tensor | None,
    workspace: Workspace,
) -> tuple[Tensor, Tensor]:
    # The top-`num` entries of a row lie in the `num` blocks with the largest
    # block maxima (each block holding a top entry has a maximum >= the
    # num-th largest entry, and at most `num` blocks can), so only those
    # `num * _BLOCK` values need a full top-k.
    n, m = query.shape[0], candidates.shape[0]
    num_chunks = -(-m // _CHUNK)
    blocks_per_chunk = _CHUNK // _BLOCK
    # chunk-major layout (chunk, query, column-in-chunk): every block is contiguous
    similarity = workspace.get(num_chunks * n * _CHUNK, query.dtype, query.device)
    similarity = similarity.view(num_chunks, n, _CHUNK)
    block_max = torch.empty(num_chunks, n, blocks_per_chunk, dtype=query.dtype, device=query.device)
    for chunk in range(num_chunks):
        start = chunk * _CHUNK
        stop = min(start + _CHUNK, m)
        torch.matmul(query, candidates[start:stop].T, out=similarity[chunk, :, : stop - start])
        if stop - start < _CHUNK:
            similarity[chunk, :, stop - start :] = float("-inf")
        if excluded_rows is not None and excluded_cols is not None:
            in_chunk = (excluded_cols >= start) & (excluded_cols < stop)
            similarity[chunk, excluded_rows[in_chunk], excluded_cols[in_chunk] - start] = float(
                "-inf"
            )
        torch.amax(similarity[chunk].view(n, blocks_per_chunk, _BLOCK), dim=2, out=block_max[chunk])
    block_max = block_max.permute(1, 0, 2).reshape(n, num_chunks * blocks_per_chunk)
    _, top_blocks = block_max.topk(num, dim=1, sorted=False)  # (n, num) global block ids
    chunk_of_block = top_blocks // blocks_per_chunk
    block_in_chunk = top_blocks % blocks_per_chunk
    rows = torch.arange(n, device=query.device).unsqueeze(1)
    flat_block = (chunk_of_block * n + rows) * blocks_per_chunk + block_in_chunk
    values = similarity.view(-1, _BLOCK).index_select(0, flat_block.flatten()).view(n, -1)
    top_values, within = values.topk(num, dim=1, sorted=False)
    first_column = (top_blocks * _BLOCK).repeat_interleave(_BLOCK, dim=1)
    columns = first_column + torch.arange(_BLOCK, device=query.device).repeat(num)
    return top_values, columns.gather(1, within)


class _SelectedSimilarity(torch.autograd.Function):
    """``s_{ij} = <q_i, c_{p_ij}>`` with precomputed values and a sparse backward."""

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx,
        query: Tensor,
        values: Tensor,
        selected_keys: Tensor,
        key_of_entry: Tensor,
    ) -> Tensor:
        ctx.save_for_backward(selected_keys, key_of_entry)
        return values.clone()

    @staticmethod
    def backward(  # type: ignore[override]
        ctx: Any, grad_output: Tensor
    ) -> tuple[Tensor | None, None, None, None]:
        selected_keys, key_of_entry = ctx.saved_tensors
        n, k = grad_output.shape
        row_starts = torch.arange(0, n * k + 1, k, device=grad_output.device)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
            sparse_grad = torch.sparse_csr_tensor(
                row_starts,
                key_of_entry.flatten(),
                grad_output.contiguous().flatten(),
                size=(n, selected_keys.shape[0]),
                check_invariants=False,
            )
        return sparse_grad @ selected_keys, None, None, None


def selected_similarity(
    query: Tensor, candidates: Tensor, values: Tensor, positions: Tensor
) -> Tensor:
    """Attach a gradient w.r.t. ``query`` to precomputed similarities.

    Parameters
    ----------
    query : Tensor
        ``(N, D)`` queries (may require grad).
    candidates : Tensor
        ``(M, D)`` keys; treated as constants. The selected rows are copied, so
        the caller may overwrite ``candidates`` (enqueue) before backward.
    values, positions : Tensor
        ``(N, k)`` outputs of `hardest_similarities` (positions valid).

    Returns
    -------
    Tensor
        ``(N, k)`` equal to ``values``, differentiable w.r.t. ``query``.
    """
    if not query.requires_grad:
        return values
    unique_positions, key_of_entry = torch.unique(positions, return_inverse=True)
    selected_keys = candidates.index_select(0, unique_positions)
    return _SelectedSimilarity.apply(query, values, selected_keys, key_of_entry)
