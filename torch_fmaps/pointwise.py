"""Functional maps <-> point maps, and their refinement (spectral ICP, ZoomOut).

Directions follow the library's convention (DESIGN.md §4): ``C_xy`` (``k_y × k_x``) maps spectral
coefficients of functions on x to functions on y, and ``p2p_yx[j]`` is the vertex of x matched to
vertex ``j`` of y. A point map ``T: y → x`` pulls functions back, ``f_y = Π_yx f_x``, so

    C_xy = Φ_y⁺ Π_yx Φ_x                          (:func:`p2p_to_fmap`)

and, conversely, vertex ``j`` of y is matched to the vertex of x whose spectral embedding
transported by ``C_xy`` is nearest (:func:`fmap_to_p2p`):

    p2p_yx[j] = argmin_i ‖ (Φ_x C_xyᵀ)[i] − Φ_y[j] ‖        (default)
    p2p_yx[j] = argmin_i ‖ Φ_x[i] − (Φ_y C_xy)[j] ‖          (adjoint: Cᵀ transports deltas y → x)

Nearest neighbours are brute force in torch: blocks of query rows against all reference rows, one
matrix product per block, so memory stays at ``block × n_ref`` (never ``n × n``) and the work runs
at BLAS speed on whatever device the tensors live on.

Refinement:

- :func:`icp_refine` — spectral ICP (Ovsjanikov et al. 2012): alternate point map and the nearest
  orthogonal functional map at a fixed size.
- :func:`zoomout` — ZoomOut (Melzi et al. 2019): alternate point map and functional map while the
  basis grows from ``k_init`` to ``k_final``; optionally on sampled vertices only
  (:func:`farthest_point_sampling`), which is what makes it fast on 5k+ vertex meshes.
- :func:`sinkhorn_zoomout` — ZoomOut with the fast Sinkhorn filter (Pai et al. 2021): each point
  map becomes a sparse soft map from log-domain Sinkhorn scaling on the k nearest candidates
  (:func:`sinkhorn_soft_map`), which discourages many-to-one maps; all vertices, ~4x the time
  of :func:`zoomout` at the same step.

Speed: every conversion is exact brute force, ``n_x n_y k`` multiply-adds; float32 bases
(``basis.to(dtype=torch.float32)``) roughly halve the time, at the price of occasional swaps
between near-equidistant neighbours.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import numpy as np
import torch

from .errors import BasisError, TorchFmapsError
from .mesh import TriangleMesh
from .spectral import SpectralBasis

#: Default budget for one block of the distance matrix, in elements (2**23 float64 = 64 MiB).
NN_BLOCK_ELEMENTS = 2**23


class MapError(TorchFmapsError):
    """A functional or point map whose shape, dtype or indices do not fit the shapes it maps."""


class RefinedMap(NamedTuple):
    """Result of a refinement: the functional map and the point map it induces.

    Attributes:
        C_xy: ``(k_y, k_x)`` functional map from x to y.
        p2p_yx: ``(n_y,)`` int64, vertex of x matched to each vertex of y.
    """

    C_xy: torch.Tensor
    p2p_yx: torch.Tensor


# --------------------------------------------------------------------- nearest neighbours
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


# --------------------------------------------------------------------- conversions
def _check_basis_size(basis: SpectralBasis, k: int, side: str) -> None:
    if k > basis.k:
        raise BasisError(f"the map needs {k} basis functions on {side} but its basis has only "
                         f"{basis.k}; compute SpectralBasis.from_mesh(..., k>={k}).")


def _check_fmap(C_xy: torch.Tensor, basis_x: SpectralBasis, basis_y: SpectralBasis) -> tuple[int, int]:
    if C_xy.ndim != 2:
        raise MapError(f"C_xy must be a (k_y, k_x) matrix, got shape {tuple(C_xy.shape)}.")
    k_y, k_x = C_xy.shape
    _check_basis_size(basis_x, k_x, "x (the source, columns of C_xy)")
    _check_basis_size(basis_y, k_y, "y (the target, rows of C_xy)")
    return k_y, k_x


def check_p2p(p2p_yx: torch.Tensor, n_x: int, n_y: int) -> torch.Tensor:
    """``p2p_yx`` as int64 after checking it is a point map from y (``n_y`` vertices) to x (``n_x``).

    Raises:
        MapError: not a 1-D integer tensor, not one entry per vertex of y, or an index outside x.
    """
    p2p_yx = torch.as_tensor(p2p_yx)
    if p2p_yx.dtype.is_floating_point or p2p_yx.dtype == torch.bool or p2p_yx.ndim != 1:
        raise MapError(f"p2p_yx must be a 1-D integer tensor, got {p2p_yx.dtype} {tuple(p2p_yx.shape)}.")
    if p2p_yx.numel() != n_y:
        raise MapError(f"p2p_yx has {p2p_yx.numel()} entries but y has {n_y} vertices; it must hold "
                       "one vertex of x per vertex of y (did you pass p2p_xy?).")
    if n_y and (int(p2p_yx.min()) < 0 or int(p2p_yx.max()) >= n_x):
        raise MapError(f"p2p_yx indices span [{int(p2p_yx.min())}, {int(p2p_yx.max())}] but x has {n_x} "
                       "vertices; indices must be 0-based vertices of x.")
    return p2p_yx.long()


def fmap_to_p2p(
    C_xy: torch.Tensor,
    basis_x: SpectralBasis,
    basis_y: SpectralBasis,
    *,
    adjoint: bool = False,
    block_size: int | None = None,
) -> torch.Tensor:
    """Point map induced by a functional map, by nearest neighbours in the spectral embedding.

    Args:
        C_xy: ``(k_y, k_x)`` functional map x → y; the bases need at least ``k_x`` and ``k_y``
            eigenvectors (the first ones are used).
        basis_x, basis_y: bases of the source x (``n_x`` vertices) and the target y (``n_y``).
        adjoint: match ``Φ_y C_xy`` against ``Φ_x`` (deltas of y transported by ``C_xyᵀ``, the
            adjoint of an orthogonal map) instead of ``Φ_y`` against ``Φ_x C_xyᵀ``.
        block_size: query rows per block of the nearest-neighbour search (see
            :func:`nearest_neighbour`).

    Returns:
        ``(n_y,)`` int64 ``p2p_yx``: the vertex of x matched to each vertex of y.
    """
    _check_fmap(C_xy, basis_x, basis_y)
    return _embedding_p2p(C_xy, basis_x.evecs, basis_y.evecs, adjoint, block_size)


def _embedding_p2p(C_xy: torch.Tensor, phi_x: torch.Tensor, phi_y: torch.Tensor, adjoint: bool,
                   block_size: int | None) -> torch.Tensor:
    """:func:`fmap_to_p2p` on raw eigenvector rows ``phi_x (n_x', K_x)``, ``phi_y (n_y', K_y)``."""
    k_y, k_x = C_xy.shape
    C_xy = C_xy.to(phi_x.dtype)
    phi_x, phi_y = phi_x[:, :k_x], phi_y[:, :k_y]
    if adjoint:
        return nearest_neighbour(phi_y @ C_xy, phi_x, block_size=block_size)
    return nearest_neighbour(phi_y, phi_x @ C_xy.T, block_size=block_size)


def p2p_to_fmap(
    p2p_yx: torch.Tensor,
    basis_x: SpectralBasis,
    basis_y: SpectralBasis,
    *,
    k_x: int | None = None,
    k_y: int | None = None,
) -> torch.Tensor:
    """Functional map ``C_xy = Φ_y⁺ Π_yx Φ_x`` of a point map (``Φ_y⁺ = Φ_yᵀ A_y``).

    Args:
        p2p_yx: ``(n_y,)`` integer, vertex of x matched to each vertex of y.
        basis_x, basis_y: bases of x and y.
        k_x, k_y: sizes of the map (default: the full bases).

    Returns:
        ``(k_y, k_x)`` functional map x → y, in the dtype of ``basis_x``.
    """
    k_x = basis_x.k if k_x is None else k_x
    k_y = basis_y.k if k_y is None else k_y
    _check_basis_size(basis_x, k_x, "x")
    _check_basis_size(basis_y, k_y, "y")
    p2p_yx = check_p2p(p2p_yx, basis_x.n, basis_y.n).to(basis_x.device)
    pulled_back = basis_x.evecs[p2p_yx, :k_x]  # (n_y, k_x) = Π_yx Φ_x
    weighted_y = basis_y.evecs[:, :k_y] * basis_y.mass[:, None]  # (n_y, k_y) = (Φ_y⁺)ᵀ
    return weighted_y.T @ pulled_back.to(weighted_y.dtype)


# --------------------------------------------------------------------- refinement
def nearest_orthogonal(C_xy: torch.Tensor) -> torch.Tensor:
    """The (semi-)orthogonal matrix nearest to ``C_xy`` in Frobenius norm, ``U Vᵀ`` from its SVD.

    Args:
        C_xy: ``(k_y, k_x)``.

    Returns:
        ``(k_y, k_x)`` with orthonormal rows or columns (whichever are fewer).
    """
    U, _, Vh = torch.linalg.svd(C_xy, full_matrices=False)
    return U @ Vh


def icp_refine(
    C_xy: torch.Tensor,
    basis_x: SpectralBasis,
    basis_y: SpectralBasis,
    *,
    n_iter: int = 10,
    adjoint: bool = False,
    block_size: int | None = None,
) -> RefinedMap:
    """Spectral ICP: alternate the point map and the nearest orthogonal functional map.

    Each iteration: ``p2p_yx = fmap_to_p2p(C_xy)``, ``C_xy = nearest_orthogonal(p2p_to_fmap(p2p_yx))``
    at the size of the input map. Stops early once the point map no longer changes.

    Args:
        C_xy: ``(k_y, k_x)`` initial map.
        basis_x, basis_y: bases with at least ``k_x`` and ``k_y`` eigenvectors.
        n_iter: maximum number of iterations.
        adjoint: point-map conversion variant, see :func:`fmap_to_p2p`.
        block_size: see :func:`nearest_neighbour`.

    Returns:
        :class:`RefinedMap` with the refined ``(k_y, k_x)`` map and its ``(n_y,)`` point map.
    """
    k_y, k_x = _check_fmap(C_xy, basis_x, basis_y)
    p2p_yx = fmap_to_p2p(C_xy, basis_x, basis_y, adjoint=adjoint, block_size=block_size)
    for _ in range(n_iter):
        C_xy = nearest_orthogonal(p2p_to_fmap(p2p_yx, basis_x, basis_y, k_x=k_x, k_y=k_y))
        new_p2p = fmap_to_p2p(C_xy, basis_x, basis_y, adjoint=adjoint, block_size=block_size)
        converged = bool(torch.equal(new_p2p, p2p_yx))
        p2p_yx = new_p2p
        if converged:
            break
    return RefinedMap(C_xy, p2p_yx)


def zoomout_sizes(k_start: int, k_final: int, step: int) -> list[int]:
    """Basis sizes ZoomOut visits after ``k_start``: ``k_start + step, ...``, ending at ``k_final``."""
    if step < 1:
        raise MapError(f"ZoomOut step must be >= 1, got {step}.")
    if k_final < k_start:
        raise MapError(f"ZoomOut grows the basis: k_final = {k_final} is below the initial size "
                       f"{k_start}; raise k_final or start from a smaller map.")
    sizes = list(range(k_start + step, k_final, step))
    return sizes + [k_final] if k_final > k_start else []


def farthest_point_sampling(points: torch.Tensor, n_samples: int, *, start: int = 0) -> torch.Tensor:
    """Greedy farthest-point sample of the rows of ``points`` (Euclidean distance).

    Args:
        points: ``(n, d)`` e.g. vertex positions.
        n_samples: number of samples, ``1 <= n_samples <= n``.
        start: index of the first sample.

    Returns:
        ``(n_samples,)`` int64 distinct row indices; deterministic.
    """
    n = points.shape[0]
    if not 1 <= n_samples <= n:
        raise MapError(f"farthest_point_sampling: n_samples must be in [1, {n}], got {n_samples}.")
    chosen = torch.empty(n_samples, dtype=torch.int64, device=points.device)
    chosen[0] = start
    dist = (points - points[start]).square().sum(dim=1)
    for i in range(1, n_samples):  # one vectorised O(n) update per sample
        chosen[i] = dist.argmax()
        dist = torch.minimum(dist, (points - points[chosen[i]]).square().sum(dim=1))
    return chosen


def _fit_fmap_full(basis_x: SpectralBasis, basis_y: SpectralBasis):
    """``p2p_yx, k_x, k_y ↦ Φ_y⁺ Π_yx Φ_x`` on all vertices, with ``Φ_y⁺`` formed once."""
    pinv_y = basis_y.pinv  # (K, n_y)

    def fit(p2p_yx: torch.Tensor, k_x: int, k_y: int) -> torch.Tensor:
        return pinv_y[:k_y] @ basis_x.evecs[p2p_yx, :k_x]

    return fit


def _fit_fmap_sampled(phi_x: torch.Tensor, phi_y: torch.Tensor):
    """``p2p, k_x, k_y ↦`` least-squares ``C_xy`` with ``Φ_y[S_y] C_xy ≈ Φ_x[S_x][p2p]`` on samples.

    One QR of the sampled ``Φ_y`` serves every size: the QR of its first ``k`` columns is the
    leading block of the full one, so each fit is a product and a triangular solve.
    """
    Q, R = torch.linalg.qr(phi_y)  # (s, K), (K, K)

    def fit(p2p_sub: torch.Tensor, k_x: int, k_y: int) -> torch.Tensor:
        rhs = Q[:, :k_y].T @ phi_x[p2p_sub, :k_x]  # (k_y, k_x)
        return torch.linalg.solve_triangular(R[:k_y, :k_y], rhs, upper=True)

    return fit


def zoomout(
    C_xy: torch.Tensor,
    basis_x: SpectralBasis,
    basis_y: SpectralBasis,
    *,
    k_final: int,
    step: int = 1,
    subsample: tuple[torch.Tensor, torch.Tensor] | None = None,
    adjoint: bool = False,
    block_size: int | None = None,
) -> RefinedMap:
    """ZoomOut (Melzi et al. 2019): refine a small functional map by growing the basis.

    From ``C_xy`` of size ``(k_y, k_x)``, each iteration converts the current map to a point map
    and back at ``step`` more basis functions on each side (capped at ``k_final``), until both
    sides reach ``k_final``; the returned point map, on all vertices, is that of the final map.

    With ``subsample``, the iterations run on sampled vertices only (as in the paper): point maps
    between the samples, functional maps by least squares on the samples. This is what makes
    ZoomOut fast on large meshes (cost per iteration ``s_x s_y k`` instead of ``n_x n_y k``); the
    final point map is still computed on all vertices.

    Args:
        C_xy: ``(k_y, k_x)`` initial functional map x → y, ``k_x, k_y <= k_final``.
        basis_x, basis_y: bases with at least ``k_final`` eigenvectors each.
        k_final: size of the refined map.
        step: basis functions added per iteration.
        subsample: ``(sub_x (s_x,), sub_y (s_y,))`` vertex indices (e.g. from
            :func:`farthest_point_sampling` on the vertices; ``s ≥ k_final``, ~1000 is typical),
            or ``None`` to iterate on all vertices.
        adjoint: point-map conversion variant, see :func:`fmap_to_p2p`.
        block_size: see :func:`nearest_neighbour`.

    Returns:
        :class:`RefinedMap` with the ``(k_final, k_final)`` map and its ``(n_y,)`` point map.
    """
    k_y, k_x = _check_fmap(C_xy, basis_x, basis_y)
    _check_basis_size(basis_x, k_final, "x (ZoomOut's k_final)")
    _check_basis_size(basis_y, k_final, "y (ZoomOut's k_final)")
    if max(k_x, k_y) > k_final:
        raise MapError(f"ZoomOut grows the map: the initial map is {k_y} × {k_x}, larger than "
                       f"k_final = {k_final}; truncate it (C_xy[:k, :k]) or raise k_final.")
    basis_x, basis_y = basis_x.truncate(k_final), basis_y.truncate(k_final)
    if subsample is None:
        phi_x, phi_y = basis_x.evecs, basis_y.evecs
        fit = _fit_fmap_full(basis_x, basis_y)
    else:
        sub_x, sub_y = (torch.as_tensor(s, dtype=torch.int64, device=basis_x.device) for s in subsample)
        if sub_y.numel() < k_final:
            raise MapError(f"ZoomOut subsample of y has {sub_y.numel()} vertices, fewer than k_final = "
                           f"{k_final}; the least-squares fit needs at least k_final samples.")
        phi_x, phi_y = basis_x.evecs[sub_x], basis_y.evecs[sub_y]
        fit = _fit_fmap_sampled(phi_x, phi_y)
    C_xy = C_xy.to(basis_x.dtype)
    for k in zoomout_sizes(min(k_x, k_y), k_final, step):
        p2p = _embedding_p2p(C_xy, phi_x, phi_y, adjoint, block_size)
        C_xy = fit(p2p, max(k, k_x), max(k, k_y))
    p2p_yx = fmap_to_p2p(C_xy, basis_x, basis_y, adjoint=adjoint, block_size=block_size)
    return RefinedMap(C_xy, p2p_yx)


def zoomout_from_p2p(
    p2p_yx: torch.Tensor,
    basis_x: SpectralBasis,
    basis_y: SpectralBasis,
    *,
    k_init: int,
    k_final: int,
    **zoomout_options,
) -> RefinedMap:
    """ZoomOut started from a point map: ``zoomout(p2p_to_fmap(p2p_yx, k_init), ...)``.

    Args:
        p2p_yx: ``(n_y,)`` initial point map y → x.
        k_init: size of the initial ``(k_init, k_init)`` functional map.
        k_final, zoomout_options: as in :func:`zoomout` (``step``, ``subsample``, ``adjoint``,
            ``block_size``).

    Returns:
        :class:`RefinedMap` at size ``(k_final, k_final)``.
    """
    C_xy = p2p_to_fmap(p2p_yx, basis_x, basis_y, k_x=k_init, k_y=k_init)
    return zoomout(C_xy, basis_x, basis_y, k_final=k_final, **zoomout_options)


# --------------------------------------------------------------------- Sinkhorn filter
class SoftMap(NamedTuple):
    """A sparse soft point map y → x: each vertex of y spread over ``m`` vertices of x.

    Attributes:
        idx: ``(n_y, m)`` int64 candidate vertices of x per vertex of y.
        weight: ``(n_y, m)`` non-negative weights, each row summing to 1.
    """

    idx: torch.Tensor
    weight: torch.Tensor

    def hard(self) -> torch.Tensor:
        """``(n_y,)`` the candidate of largest weight per row (a ``p2p_yx``)."""
        best = self.weight.argmax(dim=1, keepdim=True)
        return self.idx.gather(1, best).squeeze(1)


def _column_logsumexp(values: torch.Tensor, idx: torch.Tensor, n_cols: int) -> torch.Tensor:
    """``(n_cols,)`` log Σ exp of the entries of ``values (n, m)`` grouped by column ``idx (n, m)``."""
    flat_idx, flat_val = idx.flatten(), values.flatten()
    peak = torch.full((n_cols,), -torch.inf, dtype=values.dtype, device=values.device)
    peak = peak.scatter_reduce(0, flat_idx, flat_val, reduce="amax")
    total = torch.zeros(n_cols, dtype=values.dtype, device=values.device)
    total.index_add_(0, flat_idx, (flat_val - peak[flat_idx]).exp())
    return peak + total.log()


def sinkhorn_soft_map(
    C_xy: torch.Tensor,
    basis_x: SpectralBasis,
    basis_y: SpectralBasis,
    *,
    n_neighbours: int = 16,
    entropy: float = 0.1,
    n_iter: int = 10,
    block_size: int | None = None,
) -> SoftMap:
    """Soft point map of a functional map by entropic optimal transport (Pai et al. 2021).

    The nearest-neighbour step of :func:`fmap_to_p2p` becomes a Sinkhorn matrix scaling of the
    kernel ``exp(-‖(Φ_x C_xyᵀ)[i] − Φ_y[j]‖² / ε)``, kept sparse on the ``n_neighbours`` nearest
    candidates of each vertex of y (the "fast Sinkhorn filter"), with the vertex areas of x and y
    as marginals. The scaling spreads the mass over x, discouraging many-to-one maps.

    Args:
        C_xy: ``(k_y, k_x)`` functional map x → y.
        basis_x, basis_y: bases with at least ``k_x`` and ``k_y`` eigenvectors.
        n_neighbours: candidates kept per vertex of y.
        entropy: ``ε`` relative to the mean squared distance to the nearest candidate
            (heuristic scale; smaller is closer to the hard map).
        n_iter: Sinkhorn iterations (log domain).
        block_size: see :func:`nearest_neighbour`.

    Returns:
        :class:`SoftMap` with rows summing to 1 (the last scaling is over rows).
    """
    k_y, k_x = _check_fmap(C_xy, basis_x, basis_y)
    C_xy = C_xy.to(basis_x.dtype)
    ref = basis_x.evecs[:, :k_x] @ C_xy.T
    sq_dist, idx = knn(basis_y.evecs[:, :k_y], ref, min(n_neighbours, basis_x.n), block_size=block_size)
    eps = entropy * float(sq_dist[:, 0].mean()) + torch.finfo(sq_dist.dtype).tiny
    log_kernel = -sq_dist / eps  # (n_y, m)
    log_a = (basis_y.mass / basis_y.mass.sum()).log()
    log_b = (basis_x.mass / basis_x.mass.sum()).log()
    g = torch.zeros(basis_x.n, dtype=sq_dist.dtype, device=sq_dist.device)
    for _ in range(n_iter):
        f = log_a - torch.logsumexp(log_kernel + g[idx], dim=1)
        lse = _column_logsumexp(log_kernel + f[:, None], idx, basis_x.n)
        g = torch.where(torch.isfinite(lse), log_b - lse, torch.zeros_like(lse))  # unreached columns: 0
    weight = torch.softmax(log_kernel + g[idx], dim=1)
    return SoftMap(idx, weight)


def soft_map_to_fmap(soft_yx: SoftMap, basis_x: SpectralBasis, basis_y: SpectralBasis, *,
                     k_x: int, k_y: int) -> torch.Tensor:
    """``(k_y, k_x)`` functional map ``Φ_y⁺ P_yx Φ_x`` of a sparse soft map (cf. :func:`p2p_to_fmap`)."""
    _check_basis_size(basis_x, k_x, "x")
    _check_basis_size(basis_y, k_y, "y")
    pulled_back = (soft_yx.weight[..., None] * basis_x.evecs[soft_yx.idx, :k_x]).sum(dim=1)  # (n_y, k_x)
    return basis_y.pinv[:k_y] @ pulled_back


def sinkhorn_zoomout(
    C_xy: torch.Tensor,
    basis_x: SpectralBasis,
    basis_y: SpectralBasis,
    *,
    k_final: int,
    step: int = 1,
    n_neighbours: int = 16,
    entropy: float = 0.1,
    n_iter: int = 10,
    block_size: int | None = None,
) -> RefinedMap:
    """ZoomOut with the Sinkhorn filter in place of nearest neighbours (Pai et al. 2021).

    As :func:`zoomout` (all vertices), with each point map replaced by
    :func:`sinkhorn_soft_map` and each functional map by :func:`soft_map_to_fmap`; the returned
    point map is the largest weight of the final soft map. Options as in
    :func:`sinkhorn_soft_map`.

    Returns:
        :class:`RefinedMap` with the ``(k_final, k_final)`` map and its ``(n_y,)`` point map.
    """
    k_y, k_x = _check_fmap(C_xy, basis_x, basis_y)
    _check_basis_size(basis_x, k_final, "x (ZoomOut's k_final)")
    _check_basis_size(basis_y, k_final, "y (ZoomOut's k_final)")
    options = dict(n_neighbours=n_neighbours, entropy=entropy, n_iter=n_iter, block_size=block_size)
    for k in zoomout_sizes(min(k_x, k_y), k_final, step):
        soft = sinkhorn_soft_map(C_xy, basis_x, basis_y, **options)
        C_xy = soft_map_to_fmap(soft, basis_x, basis_y, k_x=max(k, k_x), k_y=max(k, k_y))
    return RefinedMap(C_xy, sinkhorn_soft_map(C_xy, basis_x, basis_y, **options).hard())
