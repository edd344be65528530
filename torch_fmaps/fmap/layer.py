"""``CommutativeFMapLayer``: the exact, differentiable minimiser of the commutativity energy."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence, Union

import torch
from torch import nn

from ..descriptors import l2_normalise
from ..errors import ShapeError
from ..mesh import TriangleMesh
from .operators import multiplicative_operators, orientation_operators
from ..spectral import SpectralBasis
from .batch import BasisBatch, BasisLike, as_basis_batch
from .energy import EnergyTerms, LaplacianKind, OperatorFamily, Weights, build_system, energy, normalised_weights
from .solve import SolverKind, solve_system

MeshLike = Union[TriangleMesh, torch.Tensor]


@dataclass(frozen=True)
class _Shape:
    """One side (x or y) of a batch of pairs, after validation and normalisation."""

    feat: torch.Tensor  # (B, n, P), normalised if asked
    basis: BasisBatch  # truncated to k, in the features' dtype and device
    faces: list[torch.Tensor] | None  # B face arrays, for orientation operators

    @property
    def desc(self) -> torch.Tensor:
        """``(B, k, P)`` projected descriptors ``Φᵀ A F``."""
        return self.basis.evecs.transpose(1, 2) @ (self.basis.mass[..., None] * self.feat)

    def constant_sign(self) -> torch.Tensor:
        """``(B,)`` sign of the first eigenvector (its mean)."""
        s = torch.sign((self.basis.mass * self.basis.evecs[..., 0]).sum(1))
        return torch.where(s == 0, torch.ones_like(s), s)


def _all_finite(x: torch.Tensor) -> bool:
    """``isfinite(x).all()``, by the ~10x cheaper test of the sum first (exact: only a non-finite sum is rechecked)."""
    return bool(torch.isfinite(x.sum())) or bool(torch.isfinite(x).all())


#: Singular values of the channel pairs below this fraction of the largest are dropped by
#: :func:`compress_channel_pairs`; every term is quadratic in the channels, so the energy moves by
#: at most this squared, relatively (``1e-14`` in float64, below the CG tolerance by far).
CHANNEL_PAIR_RTOL = {torch.float64: 1e-7, torch.float32: 1e-4}


def compress_channel_pairs(sx: _Shape, sy: _Shape) -> tuple[_Shape, _Shape]:
    """The same energy from fewer channels: ``(F, G) → (F W, G W)`` with ``W`` orthonormal ``(P, r)``.

    Every term of the energy, its weight normalisation and hence ``C`` depend on the channels
    only through sums over ``p`` of quadratic forms in the pair ``z_p = (f_p, g_p)`` (descriptor
    fit, ``Σ_p X_p²``, ``Σ_p X_p ⊗ Y_p``, the traces and norms of the scales ``τ``), i.e. through
    ``Z Zᵀ`` with ``Z = [F; G]`` ``(n_x + n_y, P)`` (rows weighted by ``√mass``, padding excluded).
    So ``Z → Z W`` with ``W`` the leading eigenvectors of the Gram matrix ``Zᵀ Z`` (one GEMM and a
    ``P × P`` eigendecomposition) moves ``Z Zᵀ``, hence every term, by less than
    ``CHANNEL_PAIR_RTOL² = 1e-14`` relatively (float64), and the gradient through ``Z W`` (``W``
    held fixed) misses only the components along the dropped directions, of relative size below
    ``CHANNEL_PAIR_RTOL`` (``Z W Wᵀ = Z`` up to that). WKS with 100 energies on both shapes keeps
    ``r`` = 28 (TOSCA cat0/cat1, k = 50, P = 100; 37 at k = 100, P = 128), so the operators, the system, the implicit gradient and
    the operators' backward all work on ``r`` instead of ``P`` channels. Skipped (inputs
    returned) unless it saves at least a quarter of the channels.
    """
    fx, fy = sx.feat, sy.feat
    B, _, P = fx.shape
    if P < 8:
        return sx, sy
    with torch.no_grad():
        Z = torch.cat([fx * sx.basis.mass.clamp_min(0).sqrt()[..., None],
                       fy * sy.basis.mass.clamp_min(0).sqrt()[..., None]], dim=1)
        lam, V = torch.linalg.eigh(Z.transpose(1, 2) @ Z)  # ascending
        rtol = CHANNEL_PAIR_RTOL.get(fx.dtype, 1e-4)
        r = max(1, int((lam > rtol**2 * lam[:, -1:]).sum(1).max()))
    if r > 0.75 * P:
        return sx, sy
    W = V[:, :, P - r :].flip(-1)  # (B, P, r), largest first
    return replace(sx, feat=fx @ W), replace(sy, feat=fy @ W)


class CommutativeFMapLayer(nn.Module):
    """Functional map ``C_xy`` minimising the descriptor-commutativity energy, with exact gradients.

    ``C_xy = layer(feat_x, feat_y, basis_x, basis_y)`` minimises (Nogneng & Ovsjanikov 2017)::

        w_desc ‖C A_x − B_y‖² + w_lap ‖Δ_y C − C Δ_x‖² + w_comm Σ_p ‖C X_p − Y_p C‖²
          + w_orient Σ_p ‖C O^x_p − O^y_p C‖² + ε ‖C‖²

    with ``A_x, B_y`` the projected channels, ``X_p, Y_p`` their multiplication operators and
    ``O_p`` the orientation-preserving operators (Ren et al. 2018; needs ``mesh_x``/``mesh_y``).
    The energy is quadratic, so ``C`` solves a linear system (DESIGN.md §2), exactly by Cholesky
    (``solver="dense"``) or matrix-free by preconditioned CG (``"cg"``); gradients w.r.t. the
    features (and bases) are implicit: one adjoint solve, never backpropagation through iterations.
    See :mod:`torch_fmaps.fmap.energy` for the terms and the weight normalisation.

    Args:
        w_desc: descriptor-preservation weight.
        w_lap: Laplacian-commutativity weight.
        w_comm: descriptor-commutativity (multiplicative operators) weight.
        w_orient: orientation-preserving operators weight (0 = off). When positive, ``forward``
            needs ``mesh_x`` and ``mesh_y`` (a :class:`~torch_fmaps.TriangleMesh` or its
            ``(m, 3)`` faces, consistently oriented; a list of them for a batch).
        orientation: ``"preserving"`` (default) or ``"reversing"`` (for mirror-image maps).
        laplacian: ``"squared"`` (``‖Δ_y C − C Δ_x‖²``, the paper) or ``"resolvent"``
            (Ren et al. 2019, bounded in ``k``).
        resolvent_gamma: the resolvent's exponent ``γ``.
        k_x, k_y: use the first ``k`` eigenpairs of larger bases (default: all).
        eps: ridge ``ε`` relative to the mean diagonal of the system, keeping an under-determined
            energy solvable (default ``1e-12`` in float64, ``1e-7`` in float32; it moves a
            well-posed minimiser by about ``eps · cond(H)`` relatively).
        normalise_desc: L²(area)-normalise each channel before use, so weights mean the same on
            any mesh.
        normalise_weights: divide the weights by their sum and each by its term's scale
            (:func:`~torch_fmaps.fmap.energy.normalised_weights`), so only ratios matter. With
            the defaults the energy is twice pyFM 1.3.1's (which halves every term).
        bidirectional: also solve the opposite direction and return ``(C_xy, C_yx)``.
        fix_constant: fix the first column, ``C e₁ = ±sqrt(area_y / area_x) e₁`` (constants map to
            constants); the other columns are solved for.
        solver: ``"auto"``, ``"dense"`` or ``"cg"`` (``auto``: dense up to ``k_x k_y = 900``,
            see :func:`~torch_fmaps.fmap.solve.choose_solver`).
        tol: CG relative-residual tolerance (default ``1e-8`` in float64, ``1e-5`` in float32).
        max_iter: CG iteration cap (a ``ConvergenceWarning`` says when it was hit).
        mixed_precision: CG iterations in float32 with float64 iterative refinement of the true
            residual, so the float64 ``tol`` is still met (:func:`~torch_fmaps.fmap.cg.pcg_mixed`;
            ~1.5x faster at k = 100). ``"auto"`` (default): float64 systems of at least
            ``k_y k_x = 2000`` unknowns; ``True``/``False`` force it on/off (float64 only).
        compress_channels: replace the ``P`` channel pairs by the ``r`` orthonormal combinations
            that span them up to 1e-7 of the largest singular value (:func:`compress_channel_pairs`;
            every term moves by < 1e-14 relatively) before building operators. Default ``True``.
        compute_dtype: build and solve the system in this dtype (e.g. ``torch.float64`` for
            float32 features: the system is often ill-conditioned, cond ~1e5, so float32
            round-off alone can move ``C`` by 1e-2); ``C`` is returned in the features' dtype and
            gradients flow through the casts. Default: the features' dtype.

    Shapes:
        feat_x: ``(n_x, P)`` or ``(B, n_x, P)``; batches of different vertex counts are padded
        (:func:`~torch_fmaps.fmap.pad_features`) and come with one basis per element (a list or a
        :class:`~torch_fmaps.fmap.BasisBatch`), padding rows carrying zero mass.
        basis_x: a :class:`~torch_fmaps.SpectralBasis` (shared by the batch), a list of ``B``, or a
        ``BasisBatch``. Likewise ``feat_y``, ``basis_y``.
        Returns ``C_xy`` ``(k_y, k_x)`` or ``(B, k_y, k_x)``; with ``bidirectional`` also ``C_yx``.
    """

    def __init__(self, *, w_desc: float = 0.1, w_lap: float = 1e-3, w_comm: float = 1.0,
                 w_orient: float = 0.0, orientation: str = "preserving",
                 laplacian: LaplacianKind = "squared", resolvent_gamma: float = 0.5,
                 k_x: int | None = None, k_y: int | None = None, eps: float | None = None,
                 normalise_desc: bool = True, normalise_weights: bool = True,
                 bidirectional: bool = False, fix_constant: bool = False,
                 solver: SolverKind = "auto", tol: float | None = None, max_iter: int = 1000,
                 compute_dtype: torch.dtype | None = None,
                 mixed_precision: bool | str = "auto", compress_channels: bool = True) -> None:
        super().__init__()
        if laplacian not in ("squared", "resolvent"):
            raise ShapeError(f"laplacian must be 'squared' or 'resolvent', got {laplacian!r}.")
        if orientation not in ("preserving", "reversing"):
            raise ShapeError(f"orientation must be 'preserving' or 'reversing', got {orientation!r}.")
        if solver not in ("auto", "dense", "cg"):
            raise ShapeError(f"solver must be 'auto', 'dense' or 'cg', got {solver!r}.")
        if min(w_desc, w_lap, w_comm, w_orient) < 0 or w_desc + w_lap + w_comm + w_orient <= 0:
            raise ShapeError("weights must be non-negative with at least one positive, got "
                             f"w_desc={w_desc}, w_lap={w_lap}, w_comm={w_comm}, w_orient={w_orient}.")
        self.w_desc, self.w_lap, self.w_comm, self.w_orient = w_desc, w_lap, w_comm, w_orient
        self.orientation = orientation
        self.laplacian, self.resolvent_gamma = laplacian, resolvent_gamma
        self.k_x, self.k_y, self.eps = k_x, k_y, eps
        self.normalise_desc, self.normalise_weights = normalise_desc, normalise_weights
        self.bidirectional, self.fix_constant = bidirectional, fix_constant
        self.solver, self.tol, self.max_iter = solver, tol, max_iter
        self.compute_dtype = compute_dtype
        self.mixed_precision = mixed_precision
        self.compress_channels = compress_channels
        #: Diagnostics of the last solve(s): solver used, CG iterations and residuals.
        self.last_info: list[dict] = []

    def extra_repr(self) -> str:
        return (f"w_desc={self.w_desc}, w_lap={self.w_lap}, w_comm={self.w_comm}, "
                f"w_orient={self.w_orient}, laplacian={self.laplacian!r}, solver={self.solver!r}, "
                f"bidirectional={self.bidirectional}, fix_constant={self.fix_constant}")

    # ------------------------------------------------------------ inputs
    def _side(self, feat: torch.Tensor, basis: BasisLike, mesh: MeshLike | Sequence[MeshLike] | None,
              k: int | None, name: str) -> _Shape:
        if not torch.is_tensor(feat) or feat.ndim not in (2, 3):
            raise ShapeError(f"feat_{name} must be a (n, P) or (B, n, P) tensor, got "
                             f"{getattr(feat, 'shape', type(feat).__name__)}.")
        if not feat.is_floating_point():
            raise ShapeError(f"feat_{name} must be floating point, got {feat.dtype}.")
        f = feat[None] if feat.ndim == 2 else feat
        if not _all_finite(feat):
            raise ShapeError(f"feat_{name} contains NaN or inf values; check the network or the "
                             "descriptors that produced it (a NaN would make every entry of C NaN).")
        if self.compute_dtype is not None:
            f = f.to(self.compute_dtype)
        B, n, _ = f.shape
        bb = as_basis_batch(basis, B, n, f"basis_{name}").to(dtype=f.dtype, device=f.device)
        if k is not None:
            bb = bb.truncate(k)
        if self.normalise_desc:
            f = l2_normalise(f, bb.mass)
        faces = None
        if self.w_orient > 0:
            if mesh is None:
                raise ShapeError(f"w_orient > 0 needs mesh_{name} (a TriangleMesh or its (m, 3) faces; "
                                 "a list of them for a batch) to build orientation operators.")
            meshes = list(mesh) if isinstance(mesh, (list, tuple)) else [mesh] * B
            if len(meshes) != B:
                raise ShapeError(f"mesh_{name}: got {len(meshes)} meshes for a batch of {B}.")
            faces = [(m.faces if isinstance(m, TriangleMesh) else torch.as_tensor(m)).to(f.device)
                     for m in meshes]
        return _Shape(f, bb, faces)

    def _families(self, sx: _Shape, sy: _Shape) -> tuple[OperatorFamily, ...]:
        fams = []
        if self.w_comm > 0:
            fams.append(OperatorFamily(multiplicative_operators(sx.feat, sx.basis),
                                       multiplicative_operators(sy.feat, sy.basis),
                                       self.w_comm, symmetric=True, name="multiplicative"))
        if self.w_orient > 0:
            fams.append(OperatorFamily(self._orientation_ops(sx, False),
                                       self._orientation_ops(sy, self.orientation == "reversing"),
                                       self.w_orient, symmetric=False, name="orientation"))
        return tuple(fams)

    @staticmethod
    def _orientation_ops(side: _Shape, reversing: bool) -> torch.Tensor:
        bb = side.basis
        ops = [orientation_operators(side.feat[b], SpectralBasis(bb.evecs[b], bb.evals[b], bb.mass[b]),
                                     side.faces[b], reversing=reversing)
               for b in range(side.feat.shape[0])]
        return torch.stack(ops)

    def energy_terms(self, feat_x: torch.Tensor, feat_y: torch.Tensor, basis_x: BasisLike,
                     basis_y: BasisLike, mesh_x=None, mesh_y=None) -> tuple[EnergyTerms, Weights, _Shape, _Shape]:
        """The energy's ingredients and effective weights for these inputs (what ``forward`` solves)."""
        sx = self._side(feat_x, basis_x, mesh_x, self.k_x, "x")
        sy = self._side(feat_y, basis_y, mesh_y, self.k_y, "y")
        if sx.feat.shape[0] != sy.feat.shape[0] or sx.feat.shape[2] != sy.feat.shape[2]:
            raise ShapeError(f"feat_x {tuple(feat_x.shape)} and feat_y {tuple(feat_y.shape)} must have "
                             "the same batch size and the same number of channels P (channel p of "
                             "x corresponds to channel p of y).")
        if self.compress_channels:
            sx, sy = compress_channel_pairs(sx, sy)
        terms = EnergyTerms(sx.desc, sy.desc, sx.basis.evals, sy.basis.evals, self.w_desc, self.w_lap,
                            self._families(sx, sy), self.laplacian, self.resolvent_gamma)
        return terms, normalised_weights(terms, self.normalise_weights), sx, sy

    # ------------------------------------------------------------ solve
    def _solve(self, terms: EnergyTerms, weights: Weights, sx: _Shape, sy: _Shape) -> torch.Tensor:
        system, _ = build_system(terms, weights, self.eps)
        info: dict = {}
        if self.fix_constant:
            c0 = torch.zeros_like(system.rhs[:, :, 0])
            c0[:, 0] = sx.constant_sign() * sy.constant_sign() * (sy.basis.area / sx.basis.area).sqrt()
            C_free = solve_system(system.fix_first_column(c0), self.solver, tol=self.tol,
                                  max_iter=self.max_iter, info=info,
                                  mixed_precision=self.mixed_precision)
            C = torch.cat([c0[:, :, None], C_free], dim=2)
        else:
            C = solve_system(system, self.solver, tol=self.tol, max_iter=self.max_iter, info=info,
                             mixed_precision=self.mixed_precision)
        self.last_info.append(info)
        return C

    def forward(self, feat_x: torch.Tensor, feat_y: torch.Tensor, basis_x: BasisLike, basis_y: BasisLike,
                mesh_x: MeshLike | Sequence[MeshLike] | None = None,
                mesh_y: MeshLike | Sequence[MeshLike] | None = None
                ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """``C_xy`` ``(k_y, k_x)`` / ``(B, k_y, k_x)``, or ``(C_xy, C_yx)`` if ``bidirectional``."""
        single = feat_x.ndim == 2
        terms, weights, sx, sy = self.energy_terms(feat_x, feat_y, basis_x, basis_y, mesh_x, mesh_y)
        self.last_info = []
        C_xy = self._solve(terms, weights, sx, sy).to(feat_x.dtype)
        if not self.bidirectional:
            return C_xy[0] if single else C_xy
        rev = terms.swapped()
        C_yx = self._solve(rev, normalised_weights(rev, self.normalise_weights), sy, sx).to(feat_x.dtype)
        return (C_xy[0], C_yx[0]) if single else (C_xy, C_yx)

    def energy(self, C_xy: torch.Tensor, feat_x: torch.Tensor, feat_y: torch.Tensor, basis_x: BasisLike,
               basis_y: BasisLike, mesh_x=None, mesh_y=None) -> torch.Tensor:
        """The energy ``E(C_xy)`` that ``forward`` minimises (ridge included), ``()`` or ``(B,)``.

        Evaluated term by term from the definition, so ``torch.autograd`` gives its gradient.
        """
        terms, weights, _, _ = self.energy_terms(feat_x, feat_y, basis_x, basis_y, mesh_x, mesh_y)
        _, ridge = build_system(terms, weights, self.eps)
        C = C_xy[None] if C_xy.ndim == 2 else C_xy
        e = energy(C, terms, weights, ridge)
        return e[0] if C_xy.ndim == 2 else e

