"""Losses on functional maps, each a small weighted ``nn.Module``.

The unsupervised ones use no ground truth, only the maps, the bases and the features, and so can
train a descriptor network on any pair of shapes. The supervised ones (:class:`SupervisedFMapLoss`,
:class:`SoftCorrespondenceLoss`, combined in :class:`SupervisedObjective`) also take the ground-truth
point map ``p2p_yx`` that the synthetic generator provides for free; unlike every unsupervised
term they tell a map of a left-right symmetric body from its mirror image. The Laplacian mask and the multiplicative operators
are the layer's own (:func:`torch_fmaps.fmap.energy.laplacian_mask`,
:func:`torch_fmaps.fmap.operators.multiplicative_operators`), so loss and solver measure the same thing.

Conventions: ``C_xy`` is ``(k_y, k_x)`` or batched ``(B, k_y, k_x)``; every loss returns a
scalar, the batch mean of the weighted term.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

from .fmap.energy import laplacian_mask
from .fmap.operators import multiplicative_operators, orientation_operators
from .pointwise import p2p_to_fmap
from .spectral import SpectralBasis


def _batched(C: torch.Tensor) -> torch.Tensor:
    if C.ndim == 2:
        return C[None]
    if C.ndim != 3:
        raise ValueError(f"a functional map must be (k_y, k_x) or (B, k_y, k_x), got {tuple(C.shape)}.")
    return C


def _eye_like(C: torch.Tensor, size: int) -> torch.Tensor:
    return torch.eye(size, dtype=C.dtype, device=C.device)


def _sum_over_row_chunks(block, chunk: int, *rows: torch.Tensor) -> torch.Tensor:
    """``Σ_c block(*(r[c] for r in rows))`` over chunks ``c`` of ``chunk`` rows of the tensors.

    With gradients enabled each chunk is checkpointed (recomputed in the backward pass), so the
    memory of an ``(chunk, n_x)`` similarity block is held for one chunk at a time.
    """
    out = None
    for start in range(0, rows[0].shape[0], chunk):
        part = [r[start:start + chunk] for r in rows]
        value = checkpoint(block, *part, use_reentrant=False) if torch.is_grad_enabled() else block(*part)
        out = value if out is None else out + value
    return out


class OrthogonalityLoss(nn.Module):
    """``w ‖C_xyᵀ C_xy − I‖²``: near-isometries give orthogonal maps (area-preserving)."""

    def __init__(self, weight: float = 1.0):
        super().__init__()
        self.weight = weight

    def forward(self, C_xy: torch.Tensor) -> torch.Tensor:
        C = _batched(C_xy)
        gram = C.transpose(-1, -2) @ C
        return self.weight * (gram - _eye_like(C, C.shape[-1])).square().sum((-1, -2)).mean()


class BijectivityLoss(nn.Module):
    """``w (‖C_yx C_xy − I‖² + ‖C_xy C_yx − I‖²)`` for the two maps of a bidirectional layer."""

    def __init__(self, weight: float = 1.0):
        super().__init__()
        self.weight = weight

    def forward(self, C_xy: torch.Tensor, C_yx: torch.Tensor) -> torch.Tensor:
        A, B = _batched(C_xy), _batched(C_yx)
        loop_x = B @ A - _eye_like(A, A.shape[-1])
        loop_y = A @ B - _eye_like(A, A.shape[-2])
        return self.weight * (loop_x.square().sum((-1, -2)) + loop_y.square().sum((-1, -2))).mean()


class LaplacianCommutativityLoss(nn.Module):
    """``w Σ_ij M_ij C_ij²``: the layer's Laplacian term (``"squared"``: ``‖Δ_y C − C Δ_x‖²``).

    Eigenvalues are multiplied by the shapes' areas so the loss does not depend on scale, and for
    ``"squared"`` divided by the largest such value, as in the deep functional map literature.
    """

    def __init__(self, weight: float = 1e-3, kind: str = "squared"):
        super().__init__()
        self.weight = weight
        self.kind = kind

    def forward(self, C_xy: torch.Tensor, basis_x: SpectralBasis, basis_y: SpectralBasis) -> torch.Tensor:
        C = _batched(C_xy)
        k_y, k_x = C.shape[-2:]
        lam_x = basis_x.evals[:k_x] * basis_x.mass.sum()
        lam_y = basis_y.evals[:k_y] * basis_y.mass.sum()
        if self.kind == "squared":
            scale = torch.maximum(lam_x.max(), lam_y.max())
            lam_x, lam_y = lam_x / scale, lam_y / scale
        mask = laplacian_mask(lam_x[None].to(C.dtype), lam_y[None].to(C.dtype), self.kind)  # (1, k_y, k_x)
        return self.weight * (mask * C.square()).sum((-1, -2)).mean()


class DescriptorCommutativityLoss(nn.Module):
    """``w / P Σ_p ‖C X_p − Y_p C‖²`` with the multiplicative operators of the features.

    Features are L²(area)-normalised per channel first so the loss is scale-free.
    """

    def __init__(self, weight: float = 1.0):
        super().__init__()
        self.weight = weight

    def forward(self, C_xy: torch.Tensor, feat_x: torch.Tensor, feat_y: torch.Tensor,
                basis_x: SpectralBasis, basis_y: SpectralBasis) -> torch.Tensor:
        from .descriptors import l2_normalise

        k_y, k_x = C_xy.shape[-2:]
        X = multiplicative_operators(l2_normalise(feat_x, basis_x.mass), basis_x.truncate(k_x))  # (P, k_x, k_x)
        Y = multiplicative_operators(l2_normalise(feat_y, basis_y.mass), basis_y.truncate(k_y))
        residual = C_xy @ X - Y @ C_xy
        return self.weight * residual.square().sum((-1, -2)).mean()


class SoftMapCouplingLoss(nn.Module):
    """``w ‖C_xy − Φ_y⁺ Π_yx Φ_x‖²`` with the soft point map of the features (Cao et al. 2023).

    ``Π_yx = softmax_x(⟨g_j, f_i⟩ / τ)`` over the cosine similarities of the per-vertex features
    of y (rows) and x. Computed over chunks of rows of y with activation checkpointing, so memory
    stays ``O(chunk · n_x)`` even in the backward pass.
    """

    def __init__(self, weight: float = 1.0, tau: float = 0.07, chunk: int = 2048):
        super().__init__()
        self.weight = weight
        self.tau = tau
        self.chunk = chunk

    def soft_fmap(self, feat_x: torch.Tensor, feat_y: torch.Tensor, basis_x: SpectralBasis,
                  basis_y: SpectralBasis, k_x: int, k_y: int) -> torch.Tensor:
        """``(k_y, k_x)`` the functional map of the soft point map."""
        fx = torch.nn.functional.normalize(feat_x, dim=-1)
        fy = torch.nn.functional.normalize(feat_y, dim=-1)
        phi_x = basis_x.evecs[:, :k_x].to(fx.dtype)
        pinv_y = (basis_y.evecs[:, :k_y] * basis_y.mass[:, None]).to(fx.dtype)  # (n_y, k_y)

        def block(fy_rows: torch.Tensor, pinv_rows: torch.Tensor) -> torch.Tensor:
            soft = torch.softmax(fy_rows @ fx.T / self.tau, dim=-1)  # (c, n_x)
            return pinv_rows.T @ (soft @ phi_x)  # (k_y, k_x)

        return _sum_over_row_chunks(block, self.chunk, fy, pinv_y)

    def forward(self, C_xy: torch.Tensor, feat_x: torch.Tensor, feat_y: torch.Tensor,
                basis_x: SpectralBasis, basis_y: SpectralBasis) -> torch.Tensor:
        k_y, k_x = C_xy.shape[-2:]
        C_soft = self.soft_fmap(feat_x, feat_y, basis_x, basis_y, k_x, k_y)
        return self.weight * (C_xy - C_soft).square().sum()


class OrientationLoss(nn.Module):
    """``w Σ_p ‖C O_x,p − O_y,p C‖² / Σ_p (‖C O_x,p‖² + ‖O_y,p C‖²)``, in ``[0, 2]``.

    ``O_p`` are the orientation-preserving operators of the L²-normalised feature channels
    (:func:`~torch_fmaps.fmap.operators.orientation_operators`, Ren et al. 2018). A map that keeps the
    orientation commutes with them (0); a mirror image anti-commutes (2). The losses above cannot
    tell a map of a left-right symmetric body from its mirror image (both are near-isometries);
    this one can. The ratio makes it scale-free and keeps the features from shrinking their
    gradients to make it small.
    """

    def __init__(self, weight: float = 1.0):
        super().__init__()
        self.weight = weight

    def forward(self, C_xy: torch.Tensor, feat_x: torch.Tensor, feat_y: torch.Tensor,
                basis_x: SpectralBasis, basis_y: SpectralBasis, faces_x: torch.Tensor,
                faces_y: torch.Tensor) -> torch.Tensor:
        """``C_xy (k_y, k_x)``, ``feat_* (n_*, P)``, ``faces_* (m_*, 3)`` consistently oriented."""
        from .descriptors import l2_normalise

        if C_xy.ndim != 2:
            raise ValueError(f"OrientationLoss takes one pair's (k_y, k_x) map, got {tuple(C_xy.shape)}.")
        k_y, k_x = C_xy.shape
        O_x = orientation_operators(l2_normalise(feat_x, basis_x.mass), basis_x.truncate(k_x), faces_x)
        O_y = orientation_operators(l2_normalise(feat_y, basis_y.mass), basis_y.truncate(k_y), faces_y)
        CO, OC = C_xy @ O_x, O_y @ C_xy
        return self.weight * (CO - OC).square().sum() / (CO.square().sum() + OC.square().sum())


class SupervisedFMapLoss(nn.Module):
    """``w (‖C_xy − C_gt‖² + ‖C_yx − C_gtᵀ‖²)`` with ``C_gt = Φ_y⁺ Π_yx Φ_x`` the ground truth's map.

    ``C_gt`` is :func:`~torch_fmaps.pointwise.p2p_to_fmap` of the ground-truth ``p2p_yx`` at the
    sizes of ``C_xy``. The reverse map is compared with ``C_gtᵀ``, the adjoint, which is its
    ground truth for an area-preserving correspondence in orthonormal bases (synthetic pairs are
    two samplings of one surface). ``C_yx`` may be ``None`` (one direction only). Zero at the
    ground truth; for a left-right symmetric body the mirror image's map differs from it in the
    sign of every antisymmetric eigenfunction, so it scores about ``4 ×`` their number.
    """

    def __init__(self, weight: float = 1.0):
        super().__init__()
        self.weight = weight

    def forward(self, C_xy: torch.Tensor, C_yx: torch.Tensor | None, p2p_yx: torch.Tensor,
                basis_x: SpectralBasis, basis_y: SpectralBasis) -> torch.Tensor:
        """``C_xy (k_y, k_x)``, ``C_yx (k_x, k_y)`` or ``None``, ``p2p_yx (n_y,)`` vertex of x per vertex of y."""
        if C_xy.ndim != 2:
            raise ValueError(f"SupervisedFMapLoss takes one pair's (k_y, k_x) map, got {tuple(C_xy.shape)}.")
        k_y, k_x = C_xy.shape
        C_gt = p2p_to_fmap(p2p_yx, basis_x, basis_y, k_x=k_x, k_y=k_y).to(C_xy.dtype)
        loss = (C_xy - C_gt).square().sum()
        if C_yx is not None:
            loss = loss + (C_yx - C_gt.T).square().sum()
        return self.weight * loss


class SoftCorrespondenceLoss(nn.Module):
    """``w Σ_j a_j (−log Π_yx[j, p2p_yx[j]]) / Σ_j a_j``: cross-entropy of the features' soft map.

    ``Π_yx = softmax_x(⟨ĝ_j, f̂_i⟩ / τ)`` over the cosine similarities of the per-vertex features
    of y (rows) and x, as in :class:`SoftMapCouplingLoss`; the target of row ``j`` is its
    ground-truth vertex ``p2p_yx[j]``, and rows are weighted by the vertex areas ``a_j`` of y so the
    loss does not depend on how densely y is meshed. It trains the features themselves to tell
    each point (a left hand from a right hand) apart, whatever layer later reads them. Chunked
    over rows of y with activation checkpointing (memory ``O(chunk · n_x)``).
    """

    def __init__(self, weight: float = 1.0, tau: float = 0.07, chunk: int = 2048):
        super().__init__()
        self.weight = weight
        self.tau = tau
        self.chunk = chunk

    def forward(self, feat_x: torch.Tensor, feat_y: torch.Tensor, p2p_yx: torch.Tensor,
                mass_y: torch.Tensor) -> torch.Tensor:
        """``feat_x (n_x, P)``, ``feat_y (n_y, P)``, ``p2p_yx (n_y,)``, ``mass_y (n_y,)`` vertex areas of y."""
        if p2p_yx.shape != (feat_y.shape[0],) or mass_y.shape != (feat_y.shape[0],):
            raise ValueError(f"SoftCorrespondenceLoss: p2p_yx {tuple(p2p_yx.shape)} and mass_y "
                             f"{tuple(mass_y.shape)} must both be ({feat_y.shape[0]},), one entry per vertex of y.")
        fx = torch.nn.functional.normalize(feat_x, dim=-1)
        fy = torch.nn.functional.normalize(feat_y, dim=-1)
        weights = mass_y.to(fx.dtype)

        def block(fy_rows: torch.Tensor, target_rows: torch.Tensor, weight_rows: torch.Tensor) -> torch.Tensor:
            log_soft = torch.log_softmax(fy_rows @ fx.T / self.tau, dim=-1)  # (c, n_x)
            picked = log_soft.gather(1, target_rows[:, None]).squeeze(1)  # (c,)
            return -(weight_rows * picked).sum()

        total = _sum_over_row_chunks(block, self.chunk, fy, p2p_yx.long().to(fx.device), weights)
        return self.weight * total / weights.sum()


#: Keys of an objective's settings that weight ground-truth terms (:class:`SupervisedObjective`);
#: test-time adaptation has no ground truth and drops them.
SUPERVISED_KEYS = ("fmap_supervision", "soft_correspondence", "tau_correspondence")


class UnsupervisedObjective(nn.Module):
    """The training objective: a weighted sum of the losses above for a bidirectional pair.

    ``forward(C_xy, C_yx, feat_x, feat_y, basis_x, basis_y) -> (total, {term: value})`` with the
    orthogonality and Laplacian terms on both maps, bijectivity, the soft-map coupling in both
    directions, and (weight 0 by default; it needs the faces) the orientation loss in both
    directions. Weights of 0 drop a term.
    """

    def __init__(self, orthogonality: float = 1.0, bijectivity: float = 1.0, laplacian: float = 1e-3,
                 coupling: float = 1.0, tau: float = 0.07, orientation: float = 0.0):
        super().__init__()
        self.ortho = OrthogonalityLoss(orthogonality)
        self.bij = BijectivityLoss(bijectivity)
        self.lap = LaplacianCommutativityLoss(laplacian)
        self.couple = SoftMapCouplingLoss(coupling, tau=tau)
        self.orient = OrientationLoss(orientation)

    def forward(self, C_xy: torch.Tensor, C_yx: torch.Tensor, feat_x: torch.Tensor, feat_y: torch.Tensor,
                basis_x: SpectralBasis, basis_y: SpectralBasis, faces_x: torch.Tensor | None = None,
                faces_y: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        terms = {}
        if self.orient.weight:
            if faces_x is None or faces_y is None:
                raise ValueError("the orientation loss needs faces_x and faces_y (the meshes' triangles).")
            terms["orientation"] = (self.orient(C_xy, feat_x, feat_y, basis_x, basis_y, faces_x, faces_y)
                                    + self.orient(C_yx, feat_y, feat_x, basis_y, basis_x, faces_y, faces_x))
        if self.ortho.weight:
            terms["orthogonality"] = self.ortho(C_xy) + self.ortho(C_yx)
        if self.bij.weight:
            terms["bijectivity"] = self.bij(C_xy, C_yx)
        if self.lap.weight:
            terms["laplacian"] = self.lap(C_xy, basis_x, basis_y) + self.lap(C_yx, basis_y, basis_x)
        if self.couple.weight:
            terms["coupling"] = (self.couple(C_xy, feat_x, feat_y, basis_x, basis_y)
                                 + self.couple(C_yx, feat_y, feat_x, basis_y, basis_x))
        total = sum(terms.values())
        return total, {k: float(v.detach()) for k, v in terms.items()}


class SupervisedObjective(nn.Module):
    """:class:`UnsupervisedObjective` plus the ground-truth terms, for synthetic pairs.

    ``forward(C_xy, C_yx, feat_x, feat_y, basis_x, basis_y, faces_x, faces_y, *, p2p_yx)`` adds
    ``fmap_supervision`` × :class:`SupervisedFMapLoss` (both directions) and
    ``soft_correspondence`` × :class:`SoftCorrespondenceLoss` (rows of y, temperature
    ``tau_correspondence``) to the unsupervised total; the remaining keyword arguments are the
    unsupervised weights. Weights of 0 drop a term.
    """

    def __init__(self, fmap_supervision: float = 0.0, soft_correspondence: float = 0.0,
                 tau_correspondence: float = 0.07, **unsupervised: float):
        super().__init__()
        self.unsupervised = UnsupervisedObjective(**unsupervised)
        self.fmap = SupervisedFMapLoss(fmap_supervision)
        self.soft = SoftCorrespondenceLoss(soft_correspondence, tau=tau_correspondence)

    def forward(self, C_xy: torch.Tensor, C_yx: torch.Tensor, feat_x: torch.Tensor, feat_y: torch.Tensor,
                basis_x: SpectralBasis, basis_y: SpectralBasis, faces_x: torch.Tensor | None = None,
                faces_y: torch.Tensor | None = None, *, p2p_yx: torch.Tensor
                ) -> tuple[torch.Tensor, dict[str, float]]:
        total, terms = self.unsupervised(C_xy, C_yx, feat_x, feat_y, basis_x, basis_y, faces_x, faces_y)
        if self.fmap.weight:
            value = self.fmap(C_xy, C_yx, p2p_yx, basis_x, basis_y)
            total, terms["fmap_supervision"] = total + value, float(value.detach())
        if self.soft.weight:
            value = self.soft(feat_x, feat_y, p2p_yx, basis_y.mass)
            total, terms["soft_correspondence"] = total + value, float(value.detach())
        return total, terms
