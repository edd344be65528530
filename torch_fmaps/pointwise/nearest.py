"""Nearest neighbours between row sets, blockwise.

Nearest neighbours are brute force in torch: blocks of query rows against all reference rows, one
matrix product per block, so memory stays at ``block × n_ref`` (never ``n × n``) and the work runs
at BLAS speed on whatever device the tensors live on.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch

from ..errors import MapError

#: Default budget for one block of the distance matrix, in elements (2**23 float64 = 64 MiB).
NN_BLOCK_ELEMENTS = 2**23


def _score_blocks(query: torch.Tensor, ref: torch.Tensor,
                  block_size: int | None) -> Iterator[tuple[slice, torch.Tensor, torch.Tensor]]:
    """Yield ``(rows, query_block, scores)`` with ``scores = ‖ref_i‖² − 2 ⟨ref_i, query_j⟩``.

    ``scores`` is ``(b, n_r)`` for the query rows ``rows``: the squared distance minus the query
    norm, which does not change any ranking along a row.
    """
    if query.ndim != 2 or ref.ndim != 2 or query.shape[1] != ref.shape[1]:
        raise MapError(f"nearest neighbours: query {tuple(query.shape)} and ref {tuple(ref.shape)} must "
                       "be (n_q, d) and (n_r, d) with the same d.")
    if ref.shape[0] == 0:
        raise MapError("nearest neighbours: the reference set is empty.")
    if block_size is None:
        block_size = max(1, NN_BLOCK_ELEMENTS // ref.shape[0])
    if block_size < 1:
        raise MapError(f"nearest neighbours: block_size must be >= 1, got {block_size}.")
    ref_t = ref.T.contiguous()
    ref_sq = ref.square().sum(dim=1)
    for start in range(0, query.shape[0], block_size):
        block = query[start:start + block_size]
        rows = slice(start, start + block.shape[0])
        yield rows, block, torch.addmm(ref_sq, block, ref_t, beta=1.0, alpha=-2.0)


def nearest_neighbour(query: torch.Tensor, ref: torch.Tensor, *, block_size: int | None = None) -> torch.Tensor:
    """Index of the nearest reference row (Euclidean) for every query row, in blocks.

    Args:
        query: ``(n_q, d)`` points to match.
        ref: ``(n_r, d)`` candidate points, same dtype and device as ``query``.
        block_size: query rows per block; default keeps a block of scores at about
            :data:`NN_BLOCK_ELEMENTS` entries (``n_r`` = 50,000 gives blocks of 167 rows).

    Returns:
        ``(n_q,)`` int64 indices into ``ref``. Ties go to the lowest index.
    """
    out = torch.empty(query.shape[0], dtype=torch.int64, device=query.device)
    for rows, _, scores in _score_blocks(query, ref, block_size):
        # min().indices is ~3x faster than argmin() on CPU; both return the first minimum.
        out[rows] = scores.min(dim=1).indices
    return out


def knn(query: torch.Tensor, ref: torch.Tensor, k: int, *,
        block_size: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest reference rows of every query row, in blocks (see :func:`nearest_neighbour`).

    Args:
        query: ``(n_q, d)``; ref: ``(n_r, d)``; k: ``1 <= k <= n_r``.

    Returns:
        ``(sq_dist (n_q, k), idx (n_q, k))``, nearest first; squared distances clamped at 0.
    """
    if not 1 <= k <= ref.shape[0]:
        raise MapError(f"knn: k must be in [1, {ref.shape[0]}], got {k}.")
    sq_dist = torch.empty(query.shape[0], k, dtype=query.dtype, device=query.device)
    idx = torch.empty(query.shape[0], k, dtype=torch.int64, device=query.device)
    for rows, block, scores in _score_blocks(query, ref, block_size):
        values, idx[rows] = scores.topk(k, dim=1, largest=False)
        sq_dist[rows] = (values + block.square().sum(dim=1, keepdim=True)).clamp_min(0)
    return sq_dist, idx
