"""Nearest neighbours between row sets, blockwise.

Nearest neighbours are brute force in torch: blocks of query rows against all reference rows, one
matrix product per block, so memory stays at ``block × n_ref`` (never ``n × n``) and the work runs
at BLAS speed on whatever device the tensors live on.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator

import numpy as np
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


def candidate_scores(query: torch.Tensor, ref: torch.Tensor, candidates: torch.Tensor, *,
                     distances: bool = True) -> torch.Tensor:
    """``(n_q, m)`` squared distances from every query row to each of its candidate reference rows.

    Cost ``n_q · m · d`` instead of ``n_q · n_r · d``; memory ``n_q · m`` for the result.

    Args:
        query: ``(n_q, d)`` points to match.
        ref: ``(n_r, d)`` reference points, same dtype as ``query``.
        candidates: ``(n_q, m)`` int64 rows of ``ref`` each query row may take.
        distances: ``False`` leaves out each row's constant ``‖q‖²`` (the same ranking).
    """
    if candidates.ndim != 2 or candidates.shape[0] != query.shape[0]:
        raise MapError(f"candidate_scores: candidates {tuple(candidates.shape)} must be (n_q, m) with "
                       f"n_q = {query.shape[0]} query rows.")
    if query.ndim != 2 or ref.ndim != 2 or query.shape[1] != ref.shape[1] or query.dtype != ref.dtype:
        raise MapError(f"candidate_scores: query {tuple(query.shape)} {query.dtype} and ref {tuple(ref.shape)} "
                       f"{ref.dtype} must be (n_q, d) and (n_r, d) of one dtype.")
    inner = candidate_inner(query, ref, candidates)  # checks the rows first
    score = ref.square().sum(dim=1)[candidates] - 2.0 * inner
    return score + query.square().sum(dim=1, keepdim=True) if distances else score


def candidate_inner(query: torch.Tensor, ref: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """``(n_q, m)`` inner products ``⟨query_i, ref_{candidates[i, j]}⟩``: the entries of ``query refᵀ``
    at the candidates only, as one sampled dense-dense product (``torch.sparse.sampled_addmm`` on
    the candidates' sparsity pattern): ``n_q · m · d`` work and memory ``n_q · m``. On a map's local
    candidates (16 per row, d = 150) 5.7x faster than a row gather per candidate slot at 5k rows
    and 1.4x at 52k, the same values up to round-off."""
    n_q, m = candidates.shape
    if n_q == 0 or m == 0:
        return query.new_zeros(n_q, m)
    if int(candidates.min()) < 0 or int(candidates.max()) >= ref.shape[0]:  # unchecked below: never read out of bounds
        raise MapError(f"candidate rows must be in [0, {ref.shape[0]}), got {int(candidates.min())} to "
                       f"{int(candidates.max())}.")
    crow = torch.arange(0, n_q * m + 1, m, dtype=torch.int64, device=query.device)
    with warnings.catch_warnings():  # "sparse CSR support is in beta": sampled_addmm on CSR is all it uses
        warnings.simplefilter("ignore", UserWarning)
        pattern = torch.sparse_csr_tensor(crow, candidates.reshape(-1), query.new_zeros(n_q * m),
                                          size=(n_q, ref.shape[0]), check_invariants=False)
        sampled = torch.sparse.sampled_addmm(pattern, query.contiguous(), ref.T, beta=0.0)
    return sampled.values().view(n_q, m)


def nearest_among(query: torch.Tensor, ref: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """The nearest reference row of every query row, among that row's candidates only
    (:func:`candidate_scores`, same arguments).

    For refining a map whose matches are already close (candidates around the current match), or
    lifting one to a finer mesh.

    Returns:
        ``(n_q,)`` int64 rows of ``ref``, each one of its row's candidates; ties go to the
        earlier candidate.
    """
    return pick_candidates(candidate_scores(query, ref, candidates, distances=False), candidates)


def pick_candidates(scores: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """``(n_q,)`` the candidate of each row with the lowest of its ``(n_q, m)`` ``scores`` (ties: the earlier)."""
    return candidates.gather(1, scores.argmin(dim=1, keepdim=True)).squeeze(1)


def spatial_neighbours(points: torch.Tensor, m: int, *, queries: torch.Tensor | None = None) -> torch.Tensor:
    """``(q, m)`` int64 the ``m`` rows of ``points (n, 3)`` nearest in 3D to each row of ``queries
    (q, 3)`` (default: ``points`` itself, each row first among its own), nearest first, by a
    KD-tree (``O(n log n)``; scipy.spatial is imported here). ``m`` is capped at ``n``."""
    from scipy.spatial import cKDTree

    m = min(m, points.shape[0])
    pts = points.detach().cpu().numpy()
    queries = points if queries is None else queries
    _, idx = cKDTree(pts).query(queries.detach().cpu().numpy(), k=m)
    return torch.from_numpy(np.asarray(idx, dtype=np.int64).reshape(queries.shape[0], m)).to(points.device)
