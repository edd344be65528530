"""Solver selection and the differentiable solve ``C = H⁻¹ R`` of a :class:`QuadraticSystem`."""

from __future__ import annotations

from typing import Literal

import torch

from ..errors import TorchFmapsError
from .cg import CGSolve
from .dense import DenseSolve
from .system import QuadraticSystem

SolverKind = Literal["auto", "dense", "cg"]

#: ``auto`` uses the dense solver up to this many unknowns ``k_y k_x`` (see :func:`choose_solver`).
DENSE_MAX_UNKNOWNS = 900


def default_tol(dtype: torch.dtype) -> float:
    """Default CG tolerance (relative residual): ``1e-8`` in float64, ``1e-5`` in float32.

    Measured on a 5k-vertex TOSCA pair (k = 100, P = 128): 1e-8 leaves a relative error of
    ~1e-6 in ``C`` (1e-6: ~1e-4, 1e-4: ~1e-2), well below what a point map can resolve.
    """
    return 1e-8 if dtype == torch.float64 else 1e-5


def choose_solver(n_unknowns: int, n_pairs: int) -> Literal["dense", "cg"]:
    """The solver ``"auto"`` picks for ``n_unknowns = k_y k_x`` and ``n_pairs = P'`` cross terms.

    Dense costs ``P' N² + N³ / 3`` flops (``N = k_y k_x``) and ``16 N²`` bytes; CG costs 50-130
    products of ``4 P' k³`` each (compressed ``P'``) plus one adjoint solve for the backward pass.
    Measured on this project's 2-core CPU (TOSCA cat0 -> cat1, 5k vertices, P = 64, float64,
    one thread, forward): k = 20: dense 0.067 s, CG 0.105 s; k = 30: dense 0.157 s, CG 0.145 s;
    k = 40: dense 0.36 s, CG 0.24 s; k = 50 (P = 100): dense 0.42 s, CG 0.22 s. So dense up to
    ``N = 900`` (k = 30, where it is also exact and has the cheaper backward), CG above; dense
    at k >= 125 would need > 4 GB and is never chosen.
    """
    del n_pairs  # the measured cut-over depends on k only to first order
    return "dense" if n_unknowns <= DENSE_MAX_UNKNOWNS else "cg"


def solve_system(system: QuadraticSystem, solver: SolverKind = "auto", *, tol: float | None = None,
                 max_iter: int = 1000, x0: torch.Tensor | None = None, info: dict | None = None,
                 mixed_precision: bool | str = "auto") -> torch.Tensor:
    """Differentiable minimiser ``C`` ``(B, k_y, k_x)`` of the system's energy.

    Args:
        system: the structured system (gradients flow to all its tensors).
        solver: ``"dense"`` (Cholesky), ``"cg"`` (matrix-free PCG) or ``"auto"``.
        tol: CG relative-residual tolerance (default :func:`default_tol`), also for the adjoint.
        max_iter: CG iteration cap; a :class:`~torch_fmaps.fmap.cg.ConvergenceWarning` is issued
            when it is hit first.
        x0: CG warm start (ignored by the dense solver).
        mixed_precision: CG iterations in float32 with float64 iterative refinement
            (:func:`~torch_fmaps.fmap.cg.pcg_mixed`; same float64 tolerance on the true residual).
            ``"auto"``: for float64 systems of at least
            :data:`~torch_fmaps.fmap.cg.MIXED_MIN_UNKNOWNS` unknowns.
        info: optional dict that receives ``solver`` and, for CG, ``iterations``/``residual``
            (and ``adjoint_*`` after the backward pass).
    """
    B, ky, kx = system.shape
    kind = choose_solver(ky * kx, system.left.shape[1]) if solver == "auto" else solver
    if kind not in ("dense", "cg"):
        raise TorchFmapsError(f"solver must be 'auto', 'dense' or 'cg', got {solver!r}.")
    if info is not None:
        info["solver"] = kind
    if kind == "dense":
        return DenseSolve.apply(*system.tensors)
    tol = default_tol(system.rhs.dtype) if tol is None else tol
    x0 = None if x0 is None else x0.detach().to(system.rhs)
    return CGSolve.apply(tol, max_iter, x0, info, mixed_precision, *system.tensors)
