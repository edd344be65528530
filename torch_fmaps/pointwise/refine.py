"""Refinement of a functional map with its point map.

- :func:`icp_refine` — spectral ICP (Ovsjanikov et al. 2012): alternate point map and the nearest
  orthogonal functional map at a fixed size.
- :func:`zoomout` — ZoomOut (Melzi et al. 2019): alternate point map and functional map while the
  basis grows from ``k_init`` to ``k_final``; optionally on sampled vertices only
  (:func:`farthest_point_sampling`), which is what makes it fast on 5k+ vertex meshes.
- :func:`~torch_fmaps.pointwise.sinkhorn.sinkhorn_zoomout` — ZoomOut with the fast Sinkhorn filter (Pai et al. 2021): each point
  map becomes a sparse soft map from log-domain Sinkhorn scaling on the k nearest candidates
  (:func:`sinkhorn_soft_map`), which discourages many-to-one maps; all vertices, ~4x the time
  of :func:`zoomout` at the same step.
- :func:`polish` — the last ZoomOut size iterated on every vertex, each vertex searching only the
  vertices around its current match: what the sampled iterations leave unconverged.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from ..errors import MapError
from ..spectral import SpectralBasis
from .convert import (_check_basis_size, _check_fmap, _embedding_p2p, check_p2p, embedded_rows, fmap_to_p2p, p2p_to_fmap,
                      pullback_fmap, repulled_fmap)
from .isometry import EdgeLengths
from .nearest import candidate_scores, nearest_among, nearest_neighbour, pick_candidates


class RefinedMap(NamedTuple):
    """Result of a refinement: the functional map and the point map it induces.

    Attributes:
        C_xy: ``(k_y, k_x)`` functional map from x to y.
        p2p_yx: ``(n_y,)`` int64, vertex of x matched to each vertex of y.
    """

    C_xy: torch.Tensor
    p2p_yx: torch.Tensor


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
    # One O(n) update per sample, in numpy on contiguous coordinate columns with preallocated
    # buffers: the per-sample loop is call overhead, 12x less than with torch ops (0.2 -> 0.017 s
    # for 1000 samples of 5k vertices), the same squared distances summed in the same order.
    cols = [np.ascontiguousarray(c) for c in points.detach().cpu().numpy().T]
    dist, step = np.empty_like(cols[0]), np.empty_like(cols[0])

    def squared_distances(i: int, out: np.ndarray) -> np.ndarray:
        np.subtract(cols[0], cols[0][i], out=out)
        np.multiply(out, out, out=out)
        for col in cols[1:]:
            np.subtract(col, col[i], out=step)
            np.multiply(step, step, out=step)
            np.add(out, step, out=out)
        return out

    chosen = np.empty(n_samples, dtype=np.int64)
    chosen[0] = start
    squared_distances(start, dist)
    nearer = np.empty_like(dist)
    for i in range(1, n_samples):
        chosen[i] = dist.argmax()
        np.minimum(dist, squared_distances(int(chosen[i]), nearer), out=dist)
    return torch.from_numpy(chosen).to(points.device)


def _fit_fmap_full(phi_x: torch.Tensor, basis_y: SpectralBasis):
    """``p2p_yx, k_x, k_y ↦ Φ_y⁺ Π_yx Φ_x`` on every vertex of y (``p2p_yx`` indexes the rows
    ``phi_x`` of x: all vertices, or samples), with ``Φ_y⁺`` formed once."""
    pinv_y = basis_y.pinv  # (K, n_y)

    def fit(p2p_yx: torch.Tensor, k_x: int, k_y: int) -> torch.Tensor:
        return pullback_fmap(pinv_y[:k_y], phi_x[:, :k_x], p2p_yx)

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
    subsample: tuple[torch.Tensor | None, torch.Tensor | None] | None = None,
    adjoint: bool = False,
    block_size: int | None = None,
    search_dtype: torch.dtype | None = None,
    features: tuple[torch.Tensor, torch.Tensor] | None = None,
    feature_weight: float = 0.0,
) -> RefinedMap:
    """ZoomOut (Melzi et al. 2019): refine a small functional map by growing the basis.

    From ``C_xy`` of size ``(k_y, k_x)``, each iteration converts the current map to a point map
    and back at ``step`` more basis functions on each side (capped at ``k_final``), until both
    sides reach ``k_final``; the returned point map, on all vertices, is that of the final map.

    With ``subsample``, the iterations run on sampled vertices only (as in the paper): point maps
    from the samples of y to those of x, functional maps by least squares on the samples of y.
    This is what makes ZoomOut fast on large meshes (cost per iteration ``s_x s_y k`` instead of
    ``n_x n_y k``); the final point map is still computed on all vertices. The samples of x can be
    every vertex (``sub_x = None``): then each sample of y is matched to its nearest point of x,
    not to the nearest of a second sample set, whose spacing (about 3 edges of a 5k mesh for
    1000 samples) otherwise quantises every correspondence the fits see.

    Args:
        C_xy: ``(k_y, k_x)`` initial functional map x → y, ``k_x, k_y <= k_final``.
        basis_x, basis_y: bases with at least ``k_final`` eigenvectors each.
        k_final: size of the refined map.
        step: basis functions added per iteration.
        subsample: ``(sub_x (s_x,), sub_y (s_y,))`` vertex indices (e.g. from
            :func:`farthest_point_sampling` on the vertices; ``s_y ≥ k_final``, ~1000 is typical;
            either may be ``None``: every vertex of that shape), or ``None`` to iterate on all
            vertices of both.
        adjoint: point-map conversion variant, see :func:`fmap_to_p2p`.
        block_size: see :func:`nearest_neighbour`.
        search_dtype: dtype of the nearest-neighbour searches (default: the bases'); the fits
            stay in the bases' dtype. ``torch.float32`` makes them cheaper (TOSCA_r cat0 → cat1, 1000
            samples, k 100 → 150, one thread: ZoomOut 0.77 → 0.55 s, the same point map and
            ``C_xy``; the same error on each of 24 TOSCA_r pairs matched by the shipped model).
        features: ``(feat_x (n_x, P), feat_y (n_y, P))`` descriptors that every point-map search
            also compares (a learned model's: they tell parts apart where the higher
            eigenfunctions of two different bodies do not correspond), scaled together to a unit
            mean squared norm per vertex and weighed by ``feature_weight`` against the
            eigenvectors (see :func:`~torch_fmaps.pointwise.convert._embedding_p2p`).
        feature_weight: the features' weight (0: the plain spectral search).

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
    sub_x, sub_y = (None if s is None else torch.as_tensor(s, dtype=torch.int64, device=basis_x.device)
                    for s in (subsample or (None, None)))
    if sub_y is not None and sub_y.numel() < k_final:
        raise MapError(f"ZoomOut subsample of y has {sub_y.numel()} vertices, fewer than k_final = "
                       f"{k_final}; the least-squares fit needs at least k_final samples.")
    phi_x = basis_x.evecs if sub_x is None else basis_x.evecs[sub_x]
    phi_y = basis_y.evecs if sub_y is None else basis_y.evecs[sub_y]
    # on every vertex of y the fit is the mass-weighted projection, on samples a least-squares fit
    fit = _fit_fmap_full(phi_x, basis_y) if sub_y is None else _fit_fmap_sampled(phi_x, phi_y)

    def searched(rows: torch.Tensor) -> torch.Tensor:
        return rows if search_dtype is None else rows.to(search_dtype)

    C_xy = C_xy.to(basis_x.dtype)
    search_x, search_y = searched(phi_x), searched(phi_y)
    if feature_weight < 0:
        raise MapError(f"feature_weight must be >= 0 (0: the spectral search only), got {feature_weight}.")
    whole = sampled = None  # the features on every vertex, and on the samples
    if features is not None and feature_weight > 0:
        feat_x, feat_y = (searched(f) for f in _unit_features(features, basis_x.n, basis_y.n))
        whole = (feat_x, feat_y, feature_weight)
        sampled = (feat_x if sub_x is None else feat_x[sub_x], feat_y if sub_y is None else feat_y[sub_y],
                   feature_weight)
    for k in zoomout_sizes(min(k_x, k_y), k_final, step):
        p2p = _embedding_p2p(C_xy, search_x, search_y, adjoint, block_size, sampled)
        C_xy = fit(p2p, max(k, k_x), max(k, k_y))
    # the last point map is on every vertex of both shapes
    search_x = search_x if sub_x is None else searched(basis_x.evecs)
    search_y = search_y if sub_y is None else searched(basis_y.evecs)
    p2p_yx = _embedding_p2p(C_xy, search_x, search_y, adjoint, block_size, whole)
    return RefinedMap(C_xy, p2p_yx)


def _unit_features(features: tuple[torch.Tensor, torch.Tensor], n_x: int, n_y: int
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Both shapes' features divided by one scale, their mean squared row norm (over both)."""
    feat_x, feat_y = features
    if feat_x.ndim != 2 or feat_y.ndim != 2 or feat_x.shape[0] != n_x or feat_y.shape[0] != n_y \
            or feat_x.shape[1] != feat_y.shape[1]:
        raise MapError(f"ZoomOut's features must be (n_x, P) and (n_y, P) with n_x = {n_x}, n_y = {n_y}, "
                       f"got {tuple(feat_x.shape)} and {tuple(feat_y.shape)}.")
    scale = 0.5 * (feat_x.pow(2).sum(1).mean() + feat_y.pow(2).sum(1).mean())
    if not torch.isfinite(scale) or scale <= 0:
        raise MapError("ZoomOut's features are all zero or not finite; pass features=None.")
    return feat_x / scale.sqrt(), feat_y / scale.sqrt()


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


#: Candidates of :func:`polish` nearest in the embedding that its edge-length term compares. On 15
#: TOSCA_r pairs (the wolf pairs and every 24th) the default match went 1.693 -> 1.662 with 4 and
#: 1.649 with all 16; 10 iterations on a 52.6k-vertex pair took 0.4 s longer with 4, 2.5 s with 16.
EDGE_CANDIDATES = 4


#: Above this many vertices of x, the polish both ways keeps its map x → y on this many of them
#: (:func:`backward_rows`): the fit of ``C_yx`` is an integral over x, which a fixed random sample
#: reweighted by area estimates, and y's map, the one returned, still takes its matches among
#: every vertex of x. The benchmark meshes (up to 52.6k vertices) are polished on every vertex.
#: TOSCA_fullres shapes subdivided against TOSCA_r (``benchmarks/scale.py``): david0 at 840k
#: vertices, the refine stage 29.8 -> 11.2 s, error ×100 1.62 either way (1.53 -> 1.50 under
#: another rotation); david0, michael0, victoria0 at 180k-210k vertices 1.49 / 1.88 / 1.72 ->
#: 1.53 / 1.86 / 1.73.
BACKWARD_MAX_VERTS = 60000


def backward_rows(n_x: int, max_verts: int = BACKWARD_MAX_VERTS) -> torch.Tensor | None:
    """``(max_verts,)`` sorted vertices of x, a fixed random sample (seed 0), that the polish both
    ways keeps its map x → y on, or ``None`` (every vertex) when ``n_x <= max_verts`` or ``max_verts`` is 0."""
    if max_verts <= 0 or n_x <= max_verts:
        return None
    generator = torch.Generator().manual_seed(0)
    return torch.randperm(n_x, generator=generator)[:max_verts].sort().values


def polish(
    p2p_yx: torch.Tensor,
    basis_x: SpectralBasis,
    basis_y: SpectralBasis,
    neighbours_x: torch.Tensor,
    *,
    k: int,
    n_iter: int,
    search_dtype: torch.dtype | None = None,
    edge_lengths: EdgeLengths | None = None,
    edge_weight: float = 0.0,
    neighbours_y: torch.Tensor | None = None,
    backward_max_verts: int = BACKWARD_MAX_VERTS,
) -> RefinedMap:
    """Spectral ICP at a fixed size on every vertex, with local searches.

    Each iteration fits ``C_xy = Φ_y⁺ Π_yx Φ_x`` (``k × k``) on every vertex of y, then moves each
    vertex of y to the vertex nearest to it in ``Φ_x C_xyᵀ`` among ``neighbours_x`` of its current
    match; stops after ``n_iter`` iterations or when the point map no longer changes. After
    ZoomOut on samples it takes what the sampled fits (least squares on 1000 samples of y) left
    unconverged at the final size: with the shipped model, 10 iterations (16 candidates) took 27
    TOSCA_r pairs (the 3 wolf pairs and every 12th test pair) from 2.009 to 1.943 error ×100,
    lower on 24; 12 held-out synthetic Anny humans 1.051 → 1.055 (lower on 6), the same damaged
    1.787 → 1.746 (lower on 10 of 12); 30 iterations gave 1.938, 1.057 and 1.748. More ZoomOut
    iterations on the samples do not do it (10 more: 2.003), a whole-mesh search in place of the
    local one does about the same (1.937) at ``n_x / m`` times the cost.

    With ``edge_lengths`` and ``edge_weight > 0`` each candidate's squared embedding distance,
    divided by its mean over the vertices of y at their best candidates, is added to
    ``edge_weight`` times :meth:`EdgeLengths.scores`: a candidate must also keep the lengths of
    the vertex's edges to its neighbours' matches (:mod:`~torch_fmaps.pointwise.isometry`).

    With ``neighbours_y`` the polish runs both ways (:func:`_polish_both_ways`): a map x → y is
    polished beside the map y → x and every fit is the mean of the two maps' fits, so a slide of
    the matches along a limb, which keeps edge lengths but not the inverse map, is pulled back.
    Above ``backward_max_verts`` vertices of x (0: never) that map x → y is kept on a fixed random
    sample of that many (:data:`BACKWARD_MAX_VERTS`): the polish's time and memory then grow with
    y's vertices, not with x's.

    Args:
        p2p_yx: ``(n_y,)`` point map to start from, e.g. ZoomOut's.
        basis_x, basis_y: bases with at least ``k`` eigenvectors.
        neighbours_x: ``(n_x, m)`` int64 candidate vertices of x around each vertex of x (e.g.
            :func:`~torch_fmaps.pointwise.nearest.spatial_neighbours`, itself included).
        neighbours_y: ``(n_y, m)`` the same for y, to polish both ways (default: one way).
        k: size of the functional maps.
        n_iter: maximum number of iterations (0 returns the fit of ``p2p_yx``).
        search_dtype: dtype of the searches (default: the bases').
        edge_lengths: y's edges and x's positions, for the local isometry term (default none).
        edge_weight: its weight (0: the embedding distance alone).
        backward_max_verts: most vertices of x the map x → y is kept on (0: every vertex).

    Returns:
        :class:`RefinedMap` with the ``(k, k)`` map fitted to the returned ``(n_y,)`` point map.
    """
    _check_basis_size(basis_x, k, "x (polish)")
    _check_basis_size(basis_y, k, "y (polish)")
    p2p_yx = check_p2p(p2p_yx, basis_x.n, basis_y.n)
    if neighbours_x.ndim != 2 or neighbours_x.shape[0] != basis_x.n:
        raise MapError(f"polish: neighbours_x {tuple(neighbours_x.shape)} must be (n_x, m) with "
                       f"n_x = {basis_x.n}.")
    if neighbours_y is not None and (neighbours_y.ndim != 2 or neighbours_y.shape[0] != basis_y.n):
        raise MapError(f"polish: neighbours_y {tuple(neighbours_y.shape)} must be (n_y, m) with "
                       f"n_y = {basis_y.n}.")
    dtype = search_dtype or basis_x.dtype
    edges = edge_lengths if edge_lengths is not None and edge_weight > 0 else None
    if neighbours_y is not None:
        return _polish_both_ways(p2p_yx, basis_x, basis_y, neighbours_x, neighbours_y, k=k, n_iter=n_iter,
                                 dtype=dtype, edge_lengths=edges, edge_weight=edge_weight,
                                 rows_x=backward_rows(basis_x.n, backward_max_verts))
    phi_x, pinv_y = basis_x.evecs[:, :k], basis_y.pinv[:k]
    query, phi_x_search = basis_y.evecs[:, :k].to(dtype), phi_x.to(dtype)  # the embedding, as ZoomOut's, in the search dtype
    C_xy = pullback_fmap(pinv_y, phi_x, p2p_yx)
    for _ in range(n_iter):
        keys = phi_x_search @ C_xy.T.to(dtype)
        new = _local_step(query, keys, neighbours_x[p2p_yx], p2p_yx, edges, edge_weight)
        if torch.equal(new, p2p_yx):
            break
        C_xy = repulled_fmap(C_xy, pinv_y, phi_x, p2p_yx, new)  # the columns of the moved matches
        p2p_yx = new
    return RefinedMap(C_xy, p2p_yx)


def _local_step(query: torch.Tensor, keys: torch.Tensor, candidates: torch.Tensor, p2p: torch.Tensor,
                edge_lengths: EdgeLengths | None, edge_weight: float, rows: torch.Tensor | None = None) -> torch.Tensor:
    """Each query row's new match among its ``candidates`` ``(n_q, m)`` rows of ``keys``: the nearest
    in the embedding, or, with ``edge_lengths``, the best of the :data:`EDGE_CANDIDATES` nearest by
    embedding distance (normalised by its mean at the best candidates) plus ``edge_weight`` times
    the edge-length scores, the neighbours taken at their current matches ``p2p`` ``(n_q,)``.

    ``rows`` ``(r,)``: the vertices that the ``r`` rows of ``keys`` stand for, when ``candidates``
    index those rows (``keys`` computed for the candidates only); the result is in vertices."""
    if edge_lengths is None:
        picked = nearest_among(query, keys, candidates)
        return picked if rows is None else rows[picked]
    spectral, best = candidate_scores(query, keys, candidates).to(torch.float64).topk(
        min(EDGE_CANDIDATES, candidates.shape[1]), dim=1, largest=False, sorted=True)
    nearest = candidates.gather(1, best)
    nearest = nearest if rows is None else rows[nearest]
    scale = spectral[:, 0].mean().clamp_min(torch.finfo(torch.float64).tiny)
    return pick_candidates(spectral / scale + edge_weight * edge_lengths.scores(p2p, nearest), nearest)


def inverse_map(p2p_yx: torch.Tensor, neighbours_x: torch.Tensor) -> torch.Tensor:
    """``(n_x,)`` a map x → y that starts a polish of the inverse of ``p2p_yx`` ``(n_y,)``: a vertex
    of x that some vertex of y is matched to takes one such vertex; any other takes the preimage
    of the nearest such vertex along ``neighbours_x`` ``(n_x, m)`` (nearest first), found in rounds
    of one neighbourhood each, as many as it takes: a 52.6k-vertex x against a 5k y has 30k
    vertices with no hit vertex among their 16 nearest. ``-1`` where no hit vertex can be
    reached at all."""
    n_x = neighbours_x.shape[0]
    inv = torch.full((n_x,), -1, dtype=torch.int64, device=p2p_yx.device)
    inv[p2p_yx] = torch.arange(p2p_yx.numel(), device=p2p_yx.device)
    missing = torch.nonzero(inv < 0).squeeze(1)
    while missing.numel():
        around = inv[neighbours_x[missing]]  # (r, m): last round's preimages of the neighbours
        found = around >= 0
        reached = found.any(1)
        if not bool(reached.any()):
            break
        first = found.to(torch.int8).argmax(1, keepdim=True)
        inv[missing[reached]] = around.gather(1, first).squeeze(1)[reached]
        missing = missing[~reached]
    return inv


def inverse_start(p2p_yx: torch.Tensor, neighbours_x: torch.Tensor, keys_x: torch.Tensor,
                  search_y: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
    """``(n_x,)`` the map x → y that the polish both ways starts from: :func:`inverse_map`, and
    for the vertices of x that no hit vertex reaches, their nearest vertex of y in the embedding
    (``keys_x`` ``(n_x, k)``, x in y's coordinates, against ``search_y`` ``(n_y, k)``). With
    ``rows`` ``(s,)``, on those vertices of x only: ``(s,)``, and ``keys_x`` ``(s, k)`` is theirs."""
    p2p_xy = inverse_map(p2p_yx, neighbours_x)
    p2p_xy = p2p_xy if rows is None else p2p_xy[rows]
    unreached = torch.nonzero(p2p_xy < 0).squeeze(1)
    if unreached.numel():
        p2p_xy[unreached] = nearest_neighbour(keys_x[unreached], search_y)
    return p2p_xy


def _polish_both_ways(p2p_yx: torch.Tensor, basis_x: SpectralBasis, basis_y: SpectralBasis,
                      neighbours_x: torch.Tensor, neighbours_y: torch.Tensor, *, k: int, n_iter: int,
                      dtype: torch.dtype, edge_lengths: EdgeLengths | None, edge_weight: float,
                      rows_x: torch.Tensor | None = None) -> RefinedMap:
    """:func:`polish` of ``p2p_yx`` beside a map x → y started at its :func:`inverse_map`.

    Each iteration fits ``C_xy = ½ (Φ_y⁺ Π_yx Φ_x + (Φ_x⁺ Π_xy Φ_y)ᵀ)`` (an isometry's map is
    orthogonal, so ``C_yx ≈ C_xyᵀ``), then moves every vertex of y to the local candidate nearest
    to it in ``Φ_x C_xyᵀ`` (with the edge term) and every vertex of x, in turn, to the local
    candidate of y nearest to its row of ``Φ_x C_xyᵀ`` (embedding only). Stops when neither map
    moves. Returns the fit and the map y → x.

    With ``rows_x`` ``(s,)`` (:func:`backward_rows`) the map x → y is kept on those vertices only,
    its fit ``Φ_x⁺ Π_xy Φ_y`` summed over them with their pseudo-inverse columns scaled by x's
    area over theirs, and ``Φ_x C_xyᵀ`` is computed on them and on y's candidates only, so an
    iteration costs ``O((s + n_y m) k²)`` instead of ``O(n_x k²)``."""
    phi_x, phi_y, pinv_y = basis_x.evecs[:, :k], basis_y.evecs[:, :k], basis_y.pinv[:k]
    search_y = phi_y.to(dtype)  # y's embedding, in the search dtype
    C_fwd = pullback_fmap(pinv_y, phi_x, p2p_yx)  # C_xy
    if rows_x is None:
        pinv_x, search_x = basis_x.pinv[:k], phi_x.to(dtype)
        p2p_xy = inverse_start(p2p_yx, neighbours_x, search_x @ C_fwd.T.to(dtype), search_y)
    else:  # Φ_x⁺'s columns of the sample, scaled to x's area (not the whole (k, n_x) Φ_x⁺)
        mass = basis_x.mass
        pinv_x = (phi_x[rows_x] * (mass[rows_x] * (mass.sum() / mass[rows_x].sum()))[:, None]).T
        p2p_xy = inverse_start(p2p_yx, neighbours_x, embedded_rows(phi_x, rows_x, C_fwd, dtype), search_y, rows=rows_x)
    C_bwd = pullback_fmap(pinv_x, phi_y, p2p_xy)  # C_yx
    for _ in range(n_iter):
        C_xy = 0.5 * (C_fwd + C_bwd.T)
        if rows_x is None:
            keys = search_x @ C_xy.T.to(dtype)  # (n_x, k): x in y's coordinates
            new_yx = _local_step(search_y, keys, neighbours_x[p2p_yx], p2p_yx, edge_lengths, edge_weight)
            new_xy = nearest_among(keys, search_y, neighbours_y[p2p_xy])
        else:
            hit, local = torch.unique(neighbours_x[p2p_yx], return_inverse=True)  # y's candidates, as rows of ``hit``
            new_yx = _local_step(search_y, embedded_rows(phi_x, hit, C_xy, dtype), local, p2p_yx, edge_lengths, edge_weight,
                                 rows=hit)
            new_xy = nearest_among(embedded_rows(phi_x, rows_x, C_xy, dtype), search_y, neighbours_y[p2p_xy])
        if torch.equal(new_yx, p2p_yx) and torch.equal(new_xy, p2p_xy):
            break
        C_fwd = repulled_fmap(C_fwd, pinv_y, phi_x, p2p_yx, new_yx)
        C_bwd = repulled_fmap(C_bwd, pinv_x, phi_y, p2p_xy, new_xy)
        p2p_yx, p2p_xy = new_yx, new_xy
    return RefinedMap(0.5 * (C_fwd + C_bwd.T), p2p_yx)

