"""Solver selection and the differentiable solve ``C = H⁻¹ R`` of a :class:`QuadraticSystem`."""

from __future__ import annotations

from typing import Literal

import torch

from ..errors import TorchFmapsError
from .cg import CGSolve
from .config import SolverKind
from .dense import DenseSolve
from .system import QuadraticSystem

#: ``auto`` uses the dense solver up to this many unknowns ``k_y k_x`` (see :func:`choose_solver`).
DENSE_MAX_UNKNOWNS = 900


def default_tol(dtype: torch.dtype) -> float:
    """Default CG tolerance (relative residual): ``1e-8`` in float64, ``1e-5`` in float32.

    Measured on a 5k-vertex TOSCA pair (cat0 -> cat1, k = 100, P = 128; k = 50, P = 100), against
    the point map ``fmap_to_p2p`` of a 1e-13 solution: 1e-8 leaves a relative error of ~1e-7 in
    ``C`` and changes no vertex; 1e-6 (error ~5e-6) is the loosest tolerance that changes none,
    1e-5 changes 2-16 of 5000, 1e-4 88-194. With the Kronecker preconditioner 1e-8 costs only
    ~10 iterations more than 1e-6 (41 vs 32 at k = 100), so the default keeps the margin.
    """
    return 1e-8 if dtype == torch.float64 else 1e-5


def choose_solver(n_unknowns: int, n_pairs: int) -> Literal["dense", "cg"]:
    """The solver ``"auto"`` picks for ``n_unknowns = k_y k_x`` and ``n_pairs = P'`` cross terms.

    Dense costs ``P' N² + N³ / 3`` flops (``N = k_y k_x``) and ``16 N²`` bytes; CG costs 30-120
    products of ``4 P' k³`` each (compressed ``P'``, Kronecker preconditioner) plus one adjoint
    solve for the backward pass. Measured on this project's 2-core CPU (TOSCA cat0 -> cat1, 5k
    vertices, P = 64, float64, one thread; forward / forward+backward): k = 20: dense 0.052 /
    0.085 s, CG 0.046 / 0.149 s; k = 30: dense 0.061 / 0.118 s, CG 0.046 / 0.142 s; k = 40: dense
    0.137 / 0.227 s, CG 0.102 / 0.173 s. CG's forward now wins from k = 20, but with gradients
    (the layer's use) dense wins up to k = 30, so dense up to ``N = 900`` (where it is also exact
    and has the cheaper backward), CG above; dense at k >= 125 would need > 4 GB and is never
    chosen.
    """
    del n_pairs  # the measured cut-over depends on k only to first order
    return "dense" if n_unknowns <= DENSE_MAX_UNKNOWNS else "cg"


def is_row_separable(system: QuadraticSystem) -> bool:
    """No cross terms and a diagonal ``S_y``: every row of ``C`` then solves its own ``k_x × k_x`` system.

    The case of descriptor preservation with a Laplacian term only (``w_comm = w_orient = 0``,
    the paper's "value preservation" baseline): ``H(C)_i = c_i (S_x + S_y,ii I + Diag(Q_i))``.
    """
    if system.left.shape[1] != 0:
        return False
    S_y = system.S_y
    return bool((S_y - torch.diag_embed(torch.diagonal(S_y, dim1=1, dim2=2))).abs().max() == 0)


def solve_rows(system: QuadraticSystem) -> torch.Tensor | None:
    """Exact, differentiable solve of a row-separable system (:func:`is_row_separable`).

    ``k_y`` Cholesky factorisations of ``k_x × k_x`` (one batched call, ``O(k_y k_x³ / 3)``);
    autograd differentiates the factorisation and solve directly. ``None`` if one is not
    positive definite (the caller then uses the general solvers).
    """
    S_x, S_y, Q, _, _, rhs = system.tensors
    M = S_x[:, None] + torch.diag_embed(Q + torch.diagonal(S_y, dim1=1, dim2=2)[:, :, None])  # (B, k_y, k_x, k_x)
    factor, info = torch.linalg.cholesky_ex(M)
    if bool((info != 0).any()):
        return None
    return torch.cholesky_solve(rhs[..., None], factor)[..., 0]


def solve_system(system: QuadraticSystem, solver: SolverKind = "auto", *, tol: float | None = None,
                 max_iter: int = 1000, x0: torch.Tensor | None = None, info: dict | None = None,
                 mixed_precision: bool | str = "auto", cross_rtol: float | None = None) -> torch.Tensor:
    """Differentiable minimiser ``C`` ``(B, k_y, k_x)`` of the system's energy.

    Args:
        system: the structured system (gradients flow to all its tensors).
        solver: ``"dense"`` (Cholesky), ``"cg"`` (matrix-free PCG) or ``"auto"`` (by
            :func:`choose_solver`, after :func:`solve_rows` for row-separable systems, which
            CG would need thousands of iterations for: the under-determined value-preservation
            energy with few descriptors has a condition number near ``1 / eps``).
        tol: CG relative-residual tolerance (default :func:`default_tol`), also for the adjoint.
        max_iter: CG iteration cap; a :class:`~torch_fmaps.fmap.cg.ConvergenceWarning` is issued
            when it is hit first.
        x0: CG warm start (ignored by the dense solver).
        mixed_precision: CG iterations in float32 with float64 iterative refinement
            (:func:`~torch_fmaps.fmap.cg.pcg_mixed`; same float64 tolerance on the true residual).
            ``"auto"``: for float64 systems of at least
            :data:`~torch_fmaps.fmap.cg.MIXED_MIN_UNKNOWNS` unknowns.
        cross_rtol: CG's threshold for compressing the cross terms (default
            :func:`~torch_fmaps.fmap.system.compression_rtol`); the dense solver compresses
            at that default always.
        info: optional dict that receives ``solver`` and, for CG, ``iterations``/``residual``,
            ``preconditioner`` (``"kronecker"`` or ``"separable"``), ``mixed_precision`` (and
            ``adjoint_*`` after the backward pass).
    """
    B, ky, kx = system.shape
    if solver == "auto" and is_row_separable(system):
        C = solve_rows(system)
        if C is not None:
            if info is not None:
                info["solver"] = "rows"
            return C
    kind = choose_solver(ky * kx, system.left.shape[1]) if solver == "auto" else solver
    if kind not in ("dense", "cg"):
        raise TorchFmapsError(f"solver must be 'auto', 'dense' or 'cg', got {solver!r}.")
    if info is not None:
        info["solver"] = kind
    if kind == "dense":
        return DenseSolve.apply(*system.tensors)
    tol = default_tol(system.rhs.dtype) if tol is None else tol
    x0 = None if x0 is None else x0.detach().to(system.rhs)
    return CGSolve.apply(tol, max_iter, x0, info, mixed_precision, cross_rtol, *system.tensors)
