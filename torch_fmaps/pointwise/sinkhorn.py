"""ZoomOut with the fast Sinkhorn filter (Pai et al. 2021): sparse soft maps instead of nearest neighbours."""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..spectral import SpectralBasis
from .convert import _check_basis_size, _check_fmap
from .nearest import knn
from .refine import RefinedMap, zoomout_sizes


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
