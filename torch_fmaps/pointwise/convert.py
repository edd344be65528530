"""Functional maps <-> point maps, and their refinement (spectral ICP, ZoomOut).

Directions follow the library's convention (DESIGN.md §4): ``C_xy`` (``k_y × k_x``) maps spectral
coefficients of functions on x to functions on y, and ``p2p_yx[j]`` is the vertex of x matched to
vertex ``j`` of y. A point map ``T: y → x`` pulls functions back, ``f_y = Π_yx f_x``, so

    C_xy = Φ_y⁺ Π_yx Φ_x                          (:func:`p2p_to_fmap`)

and, conversely, vertex ``j`` of y is matched to the vertex of x whose spectral embedding
transported by ``C_xy`` is nearest (:func:`fmap_to_p2p`):

    p2p_yx[j] = argmin_i ‖ (Φ_x C_xyᵀ)[i] − Φ_y[j] ‖        (default)
    p2p_yx[j] = argmin_i ‖ Φ_x[i] − (Φ_y C_xy)[j] ‖          (adjoint: Cᵀ transports deltas y → x)

Speed: every conversion is exact brute force, ``n_x n_y k`` multiply-adds; float32 bases
(``basis.to(dtype=torch.float32)``) roughly halve the time, at the price of occasional swaps
between near-equidistant neighbours.
"""

from __future__ import annotations

import torch

from ..errors import BasisError, MapError
from ..spectral import SpectralBasis
from .nearest import nearest_neighbour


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
    rows_y: torch.Tensor | None = None,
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
        rows_y: ``(s,)`` vertices of y to match, instead of all (the search costs ``s n_x k``).

    Returns:
        ``(n_y,)`` int64 ``p2p_yx``: the vertex of x matched to each vertex of y (``(s,)``: to
        each of ``rows_y``).
    """
    _check_fmap(C_xy, basis_x, basis_y)
    phi_y = basis_y.evecs if rows_y is None else basis_y.evecs[rows_y]
    return _embedding_p2p(C_xy, basis_x.evecs, phi_y, adjoint, block_size)


def _embedding_p2p(C_xy: torch.Tensor, phi_x: torch.Tensor, phi_y: torch.Tensor, adjoint: bool,
                   block_size: int | None, features: tuple[torch.Tensor, torch.Tensor, float] | None = None
                   ) -> torch.Tensor:
    """:func:`fmap_to_p2p` on raw eigenvector rows ``phi_x (n_x', K_x)``, ``phi_y (n_y', K_y)``;
    with ``features = (feat_x (n_x', P), feat_y (n_y', P), w)`` the default search also compares
    the features, times ``sqrt(w k_y)`` (a unit mean squared norm then weighs ``w`` against the
    ``k_y`` eigenvectors, whose rows have a mean squared norm of about 1 each on a unit-area shape)."""
    k_y, k_x = C_xy.shape
    C_xy = C_xy.to(phi_x.dtype)
    phi_x, phi_y = phi_x[:, :k_x], phi_y[:, :k_y]
    if adjoint:
        return nearest_neighbour(phi_y @ C_xy, phi_x, block_size=block_size)
    emb_x = phi_x @ C_xy.T
    if features is not None:
        feat_x, feat_y, w = features
        s = (w * k_y) ** 0.5
        phi_y, emb_x = torch.cat([phi_y, s * feat_y.to(phi_y.dtype)], 1), torch.cat([emb_x, s * feat_x.to(emb_x.dtype)], 1)
    return nearest_neighbour(phi_y, emb_x, block_size=block_size)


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
    pinv_y = basis_y.pinv[:k_y]
    return pullback_fmap(pinv_y, basis_x.evecs[:, :k_x].to(pinv_y.dtype), p2p_yx)


def embedded_rows(phi_x: torch.Tensor, rows: torch.Tensor, C_xy: torch.Tensor,
                  dtype: torch.dtype | None = None) -> torch.Tensor:
    """``(r, k_y)`` x's vertices ``rows`` in y's coordinates, ``Φ_x[rows] C_xyᵀ`` (in ``dtype``,
    default ``phi_x``'s): the rows a search among candidates reads, without x's whole embedding."""
    dtype = dtype or phi_x.dtype
    return phi_x[rows].to(dtype) @ C_xy.T.to(dtype)


def pullback_fmap(pinv_y: torch.Tensor, phi_x: torch.Tensor, p2p_yx: torch.Tensor) -> torch.Tensor:
    """``(k_y, k_x)`` ``C_xy = Φ_y⁺ Π_yx Φ_x`` from ``pinv_y (k_y, n_y)``, the rows ``phi_x (n_x, k_x)``
    and ``p2p_yx (n_y,)`` (a row of ``phi_x`` for each vertex of y), without checks.

    Usually x's rows are gathered (``n_y k_x`` values, an ``n_y k_y k_x`` product). When y has more
    than twice as many rows as x, y's pseudo-inverse columns are summed into x's rows first
    (``Πᵀ Φ_y⁺ᵀ``, an ``n_y k_y`` scatter, then an ``n_x k_y k_x`` product): a 210k-vertex y
    against a 5k x at k = 150, 0.385 -> 0.103 s a fit. The two agree up to round-off.
    """
    n_x, n_y = phi_x.shape[0], pinv_y.shape[1]
    if n_y > 2 * n_x:
        pulled = pinv_y.new_zeros(n_x, pinv_y.shape[0]).index_add_(0, p2p_yx, pinv_y.T)  # (n_x, k_y)
        return pulled.T @ phi_x
    return pinv_y @ phi_x[p2p_yx]


#: :func:`repulled_fmap` refits from scratch when more than this share of y's matches moved.
REFIT_SHARE = 0.5


def repulled_fmap(C_xy: torch.Tensor, pinv_y: torch.Tensor, phi_x: torch.Tensor, old_yx: torch.Tensor,
                  new_yx: torch.Tensor) -> torch.Tensor:
    """``pullback_fmap(pinv_y, phi_x, new_yx)`` from ``C_xy``, the fit of ``old_yx``, by the
    columns that moved: ``C_xy + Φ_y⁺[:, J] (Φ_x[new[J]] − Φ_x[old[J]])`` over the vertices ``J`` of
    y whose match changed (the fit is a sum over the vertices of y). The two agree up to round-off.

    An iteration that moves ``c`` of ``n_y`` matches costs ``c k_y k_x`` instead of ``n_y k_y k_x``:
    the polish moves 73 %, 48 %, ..., 10 % of a 52.6k-vertex y's matches in its 10 iterations, and
    18 % down to 4 % of a 5k one's. Above :data:`REFIT_SHARE` it refits from scratch, which also
    keeps round-off from accumulating over many iterations.
    """
    moved = torch.nonzero(new_yx != old_yx).squeeze(1)
    if moved.numel() > REFIT_SHARE * new_yx.numel():
        return pullback_fmap(pinv_y, phi_x, new_yx)
    step = phi_x[new_yx[moved]] - phi_x[old_yx[moved]]  # (c, k_x)
    # the columns as rows of pinv_yᵀ (a basis's pinv is stored that way): half the time of
    # pinv_y[:, moved] on a 52.6k-vertex y, the same product bit for bit
    return C_xy + pinv_y.T.index_select(0, moved).T @ step
