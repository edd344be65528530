"""The functional-map solve as a pure function: tensors and settings in, a named result out.

:func:`commutative_fmap` validates the inputs, builds the energy of
:class:`~torch_fmaps.fmap.config.EnergyConfig` (:mod:`.energy`), and solves its linear system
(:mod:`.solve`) with implicit gradients. It keeps no state: what the solvers report comes back in
:attr:`FMapSolution.info`. :class:`~torch_fmaps.fmap.layer.CommutativeFMapLayer` is a thin
``nn.Module`` around it that holds the weights as buffers (or learnable parameters).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple, Sequence, Union

import torch

from ..descriptors import l2_normalise
from ..errors import ShapeError
from ..mesh import TriangleMesh
from ..spectral import SpectralBasis
from .batch import BasisBatch, BasisLike, as_basis_batch
from .config import EnergyConfig, SolverConfig
from .energy import EnergyTerms, OperatorFamily, Weights, build_system, normalised_weights, weight_value
from .energy import energy as evaluate_energy
from .operators import multiplicative_operators, orientation_operators
from .solve import solve_system

MeshLike = Union[TriangleMesh, torch.Tensor]
#: The four raw weights ``(w_desc, w_lap, w_comm, w_orient)``, floats or 0-dim tensors (through
#: which the implicit gradient flows, for learnable weights).
RawWeights = Sequence[Union[float, torch.Tensor]]


class FMapSolution(NamedTuple):
    """What :func:`commutative_fmap` returns.

    Attributes:
        C_xy: ``(k_y, k_x)`` or ``(B, k_y, k_x)`` the functional map x → y, in the features' dtype.
        C_yx: the map y → x (its own energy, the terms swapped), or ``None`` unless asked for.
        info: per direction (``"xy"``, ``"yx"``), what the solver reports: ``solver`` and, for
            CG, ``iterations``, ``residual``, ``preconditioner``, ``mixed_precision``; the
            ``adjoint_*`` entries are added when the backward pass runs.
    """

    C_xy: torch.Tensor
    C_yx: torch.Tensor | None
    info: dict[str, dict]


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


# ------------------------------------------------------------ inputs
def _side(feat: torch.Tensor, basis: BasisLike, mesh: MeshLike | Sequence[MeshLike] | None, k: int | None,
          name: str, energy_cfg: EnergyConfig, dtype: torch.dtype | None, needs_faces: bool) -> _Shape:
    if not torch.is_tensor(feat) or feat.ndim not in (2, 3):
        raise ShapeError(f"feat_{name} must be a (n, P) or (B, n, P) tensor, got "
                         f"{getattr(feat, 'shape', type(feat).__name__)}.")
    if not feat.is_floating_point():
        raise ShapeError(f"feat_{name} must be floating point, got {feat.dtype}.")
    f = feat[None] if feat.ndim == 2 else feat
    if not _all_finite(feat):
        raise ShapeError(f"feat_{name} contains NaN or inf values; check the network or the "
                         "descriptors that produced it (a NaN would make every entry of C NaN).")
    if dtype is not None:
        f = f.to(dtype)
    B, n, _ = f.shape
    bb = as_basis_batch(basis, B, n, f"basis_{name}").to(dtype=f.dtype, device=f.device)
    if k is not None:
        bb = bb.truncate(k)
    if energy_cfg.normalise_desc:
        f = l2_normalise(f, bb.mass)
    faces = None
    if needs_faces:
        if mesh is None:
            raise ShapeError(f"w_orient > 0 needs mesh_{name} (a TriangleMesh or its (m, 3) faces; "
                             "a list of them for a batch) to build orientation operators; or set "
                             "EnergyConfig(w_orient=0).")
        meshes = list(mesh) if isinstance(mesh, (list, tuple)) else [mesh] * B
        if len(meshes) != B:
            raise ShapeError(f"mesh_{name}: got {len(meshes)} meshes for a batch of {B}.")
        faces = [(m.faces if isinstance(m, TriangleMesh) else torch.as_tensor(m)).to(f.device)
                 for m in meshes]
    return _Shape(f, bb, faces)


def _orientation_ops(side: _Shape, reversing: bool) -> torch.Tensor:
    bb = side.basis
    ops = [orientation_operators(side.feat[b], SpectralBasis(bb.evecs[b], bb.evals[b], bb.mass[b]),
                                 side.faces[b], reversing=reversing)
           for b in range(side.feat.shape[0])]
    return torch.stack(ops)


def _raw_weights(energy_cfg: EnergyConfig, weights: RawWeights | None, dtype: torch.dtype,
                 device: torch.device) -> tuple[torch.Tensor | float, ...]:
    """The four raw weights, tensors cast to the system's dtype (gradients flow through the cast)."""
    if weights is None:
        return energy_cfg.weights
    if len(weights) != 4:
        raise ShapeError(f"weights must be (w_desc, w_lap, w_comm, w_orient), got {len(weights)} values.")
    return tuple(w.to(dtype=dtype, device=device) if torch.is_tensor(w) else float(w) for w in weights)


def energy_terms(feat_x: torch.Tensor, feat_y: torch.Tensor, basis_x: BasisLike, basis_y: BasisLike, *,
                 energy: EnergyConfig = EnergyConfig(), solver: SolverConfig = SolverConfig(),
                 mesh_x=None, mesh_y=None, k_x: int | None = None, k_y: int | None = None,
                 weights: RawWeights | None = None) -> tuple[EnergyTerms, Weights, _Shape, _Shape]:
    """The energy's ingredients and effective weights for these inputs (what :func:`commutative_fmap` solves).

    ``solver`` matters through its ``dtype`` and ``compress_channels``; ``weights`` overrides
    ``energy``'s four weights (floats or 0-dim tensors; a term of weight 0 is left out).
    """
    dtype = None if solver.dtype is None else getattr(torch, solver.dtype)
    w_desc, w_lap, w_comm, w_orient = _raw_weights(energy, weights, dtype or feat_x.dtype, feat_x.device)
    orient = weight_value(w_orient) > 0
    sx = _side(feat_x, basis_x, mesh_x, k_x, "x", energy, dtype, orient)
    sy = _side(feat_y, basis_y, mesh_y, k_y, "y", energy, dtype, orient)
    if sx.feat.shape[0] != sy.feat.shape[0] or sx.feat.shape[2] != sy.feat.shape[2]:
        raise ShapeError(f"feat_x {tuple(feat_x.shape)} and feat_y {tuple(feat_y.shape)} must have "
                         "the same batch size and the same number of channels P (channel p of "
                         "x corresponds to channel p of y).")
    if solver.compress_channels:
        sx, sy = compress_channel_pairs(sx, sy)
    families = []
    if weight_value(w_comm) > 0:
        families.append(OperatorFamily(multiplicative_operators(sx.feat, sx.basis),
                                       multiplicative_operators(sy.feat, sy.basis),
                                       w_comm, symmetric=True, name="multiplicative"))
    if orient:
        families.append(OperatorFamily(_orientation_ops(sx, False),
                                       _orientation_ops(sy, energy.orientation == "reversing"),
                                       w_orient, symmetric=False, name="orientation"))
    terms = EnergyTerms(sx.desc, sy.desc, sx.basis.evals, sy.basis.evals, w_desc, w_lap, tuple(families),
                        energy.laplacian_term, energy.resolvent_gamma)
    return terms, normalised_weights(terms, energy.normalise_weights), sx, sy


# ------------------------------------------------------------ solve
def _solve(terms: EnergyTerms, weights: Weights, sx: _Shape, sy: _Shape, energy_cfg: EnergyConfig,
           solver: SolverConfig, info: dict) -> torch.Tensor:
    system, _ = build_system(terms, weights, energy_cfg.eps)
    options = dict(tol=solver.tol, max_iter=solver.max_iter, info=info, mixed_precision=solver.mixed_precision,
                   cross_rtol=solver.cross_rtol)
    if not energy_cfg.fix_constant:
        return solve_system(system, solver.solver, **options)
    c0 = torch.zeros_like(system.rhs[:, :, 0])
    c0[:, 0] = sx.constant_sign() * sy.constant_sign() * (sy.basis.area / sx.basis.area).sqrt()
    C_free = solve_system(system.fix_first_column(c0), solver.solver, **options)
    return torch.cat([c0[:, :, None], C_free], dim=2)


def commutative_fmap(feat_x: torch.Tensor, feat_y: torch.Tensor, basis_x: BasisLike, basis_y: BasisLike, *,
                     energy: EnergyConfig = EnergyConfig(), solver: SolverConfig = SolverConfig(),
                     mesh_x: MeshLike | Sequence[MeshLike] | None = None,
                     mesh_y: MeshLike | Sequence[MeshLike] | None = None,
                     k_x: int | None = None, k_y: int | None = None, bidirectional: bool = False,
                     weights: RawWeights | None = None) -> FMapSolution:
    """The functional map minimising ``energy``, exactly, with implicit gradients (no side effects).

    The energy is quadratic in ``C``, so ``C`` solves a linear system (DESIGN.md §2), by Cholesky
    or matrix-free preconditioned CG (``solver``); gradients with respect to the features, the
    bases and tensor ``weights`` need one adjoint solve, never backpropagation through iterations.

    Args:
        feat_x, feat_y: ``(n_x, P)`` / ``(n_y, P)``, or ``(B, n, P)`` batches (different vertex
            counts padded, :func:`~torch_fmaps.fmap.pad_features`, with one basis per element);
            channel ``p`` of x corresponds to channel ``p`` of y.
        basis_x, basis_y: a :class:`~torch_fmaps.SpectralBasis` (shared by a batch), a list of
            ``B``, or a :class:`~torch_fmaps.fmap.BasisBatch`.
        energy: the energy (:class:`EnergyConfig`). solver: how to solve it (:class:`SolverConfig`).
        mesh_x, mesh_y: a :class:`~torch_fmaps.TriangleMesh` or its ``(m, 3)`` faces (a list for
            a batch), needed when ``w_orient > 0``.
        k_x, k_y: use the first ``k`` eigenpairs of larger bases (default: all).
        bidirectional: also solve the opposite direction's energy for ``C_yx``.
        weights: ``(w_desc, w_lap, w_comm, w_orient)`` in place of ``energy``'s (0-dim tensors
            receive gradients).

    Returns:
        :class:`FMapSolution` ``(C_xy (k_y, k_x), C_yx (k_x, k_y) or None, info)``, with a leading
        ``B`` for batched features.
    """
    single = feat_x.ndim == 2
    terms, w, sx, sy = energy_terms(feat_x, feat_y, basis_x, basis_y, energy=energy, solver=solver,
                                    mesh_x=mesh_x, mesh_y=mesh_y, k_x=k_x, k_y=k_y, weights=weights)
    info: dict[str, dict] = {"xy": {}}
    C_xy = _solve(terms, w, sx, sy, energy, solver, info["xy"]).to(feat_x.dtype)
    C_yx = None
    if bidirectional:
        rev = terms.swapped()
        info["yx"] = {}
        C_yx = _solve(rev, normalised_weights(rev, energy.normalise_weights), sy, sx, energy, solver,
                      info["yx"]).to(feat_x.dtype)
    if single:
        C_xy, C_yx = C_xy[0], None if C_yx is None else C_yx[0]
    return FMapSolution(C_xy, C_yx, info)


def fmap_energy(C_xy: torch.Tensor, feat_x: torch.Tensor, feat_y: torch.Tensor, basis_x: BasisLike,
                basis_y: BasisLike, *, energy: EnergyConfig = EnergyConfig(),
                solver: SolverConfig = SolverConfig(), mesh_x=None, mesh_y=None, k_x: int | None = None,
                k_y: int | None = None, weights: RawWeights | None = None) -> torch.Tensor:
    """The energy ``E(C_xy)`` that :func:`commutative_fmap` minimises (ridge included), ``()`` or ``(B,)``.

    Evaluated term by term from the definition, so ``torch.autograd`` gives its gradient.
    """
    terms, w, _, _ = energy_terms(feat_x, feat_y, basis_x, basis_y, energy=energy, solver=solver,
                                  mesh_x=mesh_x, mesh_y=mesh_y, k_x=k_x, k_y=k_y, weights=weights)
    _, ridge = build_system(terms, w, energy.eps)
    C = C_xy[None] if C_xy.ndim == 2 else C_xy
    e = evaluate_energy(C, terms, w, ridge)
    return e[0] if C_xy.ndim == 2 else e
