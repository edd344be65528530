"""Matrix-free solver: preconditioned conjugate gradients on ``H(C)``, implicit gradient.

Memory ``O(P' k²)`` (the operators themselves; no ``k⁴`` array), ``O(P' k³)`` per product. The
preconditioner is the exact inverse of the separable part ``C ↦ C S_x + S_y C``: with
``S_x = U_x D_x U_xᵀ`` and ``S_y = U_y D_y U_yᵀ``,
``C = U_y [(U_yᵀ R U_x) / (d_y,i + d_x,j)] U_xᵀ`` (four ``k³`` GEMMs). The backward pass solves the
adjoint system ``H g = ∂L/∂C`` with the same preconditioner and applies
:func:`~torch_fmaps.fmap.system.system_vjp`; the iterations themselves are never differentiated.
"""

from __future__ import annotations

import warnings

import torch

from .system import apply_operator, compress_cross_terms, compression_rtol, system_vjp


class ConvergenceWarning(UserWarning):
    """CG stopped at its iteration cap before reaching the requested tolerance."""


class SeparablePreconditioner:
    """Inverse of the diagonal of ``H`` in the eigenbasis of its separable part.

    With ``S_x = U_x D_x U_xᵀ`` and ``S_y = U_y D_y U_yᵀ``, ``C = U_y Ĉ U_xᵀ`` turns the separable
    part ``C ↦ C S_x + S_y C`` into the elementwise ``Ĉ_ij (d_y,i + d_x,j)``, so dividing by that
    is its **exact inverse** (DESIGN.md §2). With ``include_rest`` (the default) the divisor also
    gets the diagonal, in the same basis, of the non-separable terms:
    ``((U_y²)ᵀ Q U_x²)_ij − Σ_p (U_yᵀ L_p U_y)_ii (U_xᵀ R_p U_x)_jj``, i.e. it is the exact
    Jacobi preconditioner of ``H`` in that rotated basis. Same cost per application (four ``k³``
    GEMMs), ``O(P' k³)`` once; measured on TOSCA (k = 50, P = 100) it halves the iterations
    (169 -> 84 at 1e-8).

    Args:
        tensors: the system ``(S_x, S_y, Q, left, right, rhs)``.
        include_rest: add the diagonal of the mask and cross terms (else: separable part only).
    """

    def __init__(self, tensors: tuple[torch.Tensor, ...], include_rest: bool = True) -> None:
        S_x, S_y, Q, left, right, _ = tensors
        d_x, self.U_x = torch.linalg.eigh(S_x)
        d_y, self.U_y = torch.linalg.eigh(S_y)
        denom = d_y[:, :, None] + d_x[:, None, :]
        if include_rest:
            Ux, Uy = self.U_x, self.U_y
            denom = denom + Uy.square().transpose(1, 2) @ Q @ Ux.square()
            if left.shape[1] > 0:
                l_diag = ((left @ Uy[:, None]) * Uy[:, None]).sum(-2)  # (B, P', k_y)
                r_diag = ((right @ Ux[:, None]) * Ux[:, None]).sum(-2)  # (B, P', k_x)
                denom = denom - l_diag.transpose(1, 2) @ r_diag
        floor = denom.abs().amax((1, 2), keepdim=True) * torch.finfo(denom.dtype).eps
        self.inv_denom = 1.0 / torch.maximum(denom, floor)

    def __call__(self, R: torch.Tensor) -> torch.Tensor:
        return self.U_y @ ((self.U_y.transpose(1, 2) @ R @ self.U_x) * self.inv_denom) @ self.U_x.transpose(1, 2)

    def to(self, dtype: torch.dtype) -> "SeparablePreconditioner":
        """A copy with its factors cast to ``dtype`` (for the float32 inner solves)."""
        out = object.__new__(SeparablePreconditioner)
        out.U_x, out.U_y, out.inv_denom = (t.to(dtype) for t in (self.U_x, self.U_y, self.inv_denom))
        return out


def pcg(tensors: tuple[torch.Tensor, ...], rhs: torch.Tensor, precond: SeparablePreconditioner, *,
        tol: float, max_iter: int, x0: torch.Tensor | None = None
        ) -> tuple[torch.Tensor, int, torch.Tensor]:
    """Batched preconditioned CG for ``H(X) = rhs``, each pair stopping at its own tolerance.

    Args:
        tensors: the system ``(S_x, S_y, Q, left, right, rhs)`` (its ``rhs`` is ignored).
        rhs: ``(B, k_y, k_x)``.
        precond: applied to residuals.
        tol: relative residual ``‖rhs − H(X)‖_F / ‖rhs‖_F`` to reach.
        max_iter: iteration cap.
        x0: optional warm start ``(B, k_y, k_x)``.

    Returns:
        ``(X, iterations, relative_residual (B,))``.
    """
    B = rhs.shape[0]
    dims = (1, 2)
    b_norm = rhs.square().sum(dims).sqrt()
    safe_norm = torch.where(b_norm > 0, b_norm, torch.ones_like(b_norm))
    if x0 is None:
        X = torch.zeros_like(rhs)
        r = rhs.clone()
    else:
        X = x0.clone()
        r = rhs - apply_operator(tensors, X)
    z = precond(r)
    p = z
    rz = (r * z).sum(dims)
    rel = r.square().sum(dims).sqrt() / safe_norm
    active = (rel > tol) & (b_norm > 0)
    it = 0
    while bool(active.any()) and it < max_iter:
        Hp = apply_operator(tensors, p)
        pHp = (p * Hp).sum(dims)
        alpha = torch.where(active & (pHp > 0), rz / torch.where(pHp > 0, pHp, torch.ones_like(pHp)),
                            torch.zeros_like(pHp))[:, None, None]
        X = X + alpha * p
        r = r - alpha * Hp
        rel = r.square().sum(dims).sqrt() / safe_norm
        active = active & (rel > tol)
        z = precond(r)
        rz_new = (r * z).sum(dims)
        beta = (rz_new / torch.where(rz != 0, rz, torch.ones_like(rz)))[:, None, None]
        p = z + beta * p
        rz = rz_new
        it += 1
    rel = torch.where(b_norm > 0, rel, torch.zeros_like(rel))
    return X, it, rel


#: Mixed precision is used (``mixed="auto"``) for float64 systems from this many unknowns ``k_y k_x``.
MIXED_MIN_UNKNOWNS = 2500

#: Relative residual reduction asked of each float32 inner solve of :func:`pcg_mixed`.
MIXED_INNER_TOL = 1e-4


def pcg_mixed(tensors: tuple[torch.Tensor, ...], rhs: torch.Tensor, precond: SeparablePreconditioner, *,
              tol: float, max_iter: int, x0: torch.Tensor | None = None,
              low: tuple[tuple[torch.Tensor, ...], SeparablePreconditioner] | None = None,
              inner_tol: float = MIXED_INNER_TOL) -> tuple[torch.Tensor, int, torch.Tensor]:
    """PCG in float32 with float64 iterative refinement: same contract as :func:`pcg`.

    Each outer step computes the true residual ``r = rhs − H(X)`` in the working (float64)
    precision, solves ``H d = r`` to ``inner_tol`` relative with the operator, the preconditioner
    and the iterates in float32 (half the memory traffic, twice the BLAS rate) and updates
    ``X += d`` in float64. The stopping test is on the float64 residual, so the result meets
    ``tol`` exactly as :func:`pcg`'s does. If an outer step fails to reduce the residual by 4×
    (float32 round-off dominating, e.g. a very ill-conditioned system) the remaining
    work is done by plain float64 :func:`pcg` from the current iterate.

    Args:
        low: the float32 ``(tensors, precond)`` if already built (the backward pass reuses them).
    """
    if low is None:
        low = (tuple(t.to(torch.float32) for t in tensors), precond.to(torch.float32))
    t32, p32 = low
    dims = (1, 2)
    b_norm = rhs.square().sum(dims).sqrt()
    safe_norm = torch.where(b_norm > 0, b_norm, torch.ones_like(b_norm))
    X = torch.zeros_like(rhs) if x0 is None else x0.clone()
    r = rhs.clone() if x0 is None else rhs - apply_operator(tensors, X)
    rel = r.square().sum(dims).sqrt() / safe_norm
    total = 0
    while total < max_iter:
        active = (rel > tol) & (b_norm > 0)
        if not bool(active.any()):
            break
        # pairs already converged get a zero right-hand side: the inner solve skips them
        r_in = torch.where(active[:, None, None], r, torch.zeros_like(r)).to(torch.float32)
        goal = (tol / rel).clamp(max=1.0)
        d, its, _ = pcg(t32, r_in, p32, tol=max(inner_tol, 0.5 * float(goal.min())),
                        max_iter=max_iter - total)
        total += max(its, 1)
        X = X + d.to(rhs.dtype)
        r = rhs - apply_operator(tensors, X)
        rel_new = r.square().sum(dims).sqrt() / safe_norm
        stalled = bool(((rel_new > 0.25 * rel) & active & (rel_new > tol)).any())
        rel = rel_new
        if stalled:
            X, its, rel = pcg(tensors, rhs, precond, tol=tol, max_iter=max(max_iter - total, 0), x0=X)
            total += its
            break
    rel = torch.where(b_norm > 0, rel, torch.zeros_like(rel))
    return X, total, rel


def use_mixed(mixed: bool | str, rhs: torch.Tensor) -> bool:
    """Whether ``mixed`` (``True``/``False``/``"auto"``) means float32 inner solves for ``rhs``."""
    if mixed == "auto":
        return rhs.dtype == torch.float64 and rhs.shape[1] * rhs.shape[2] >= MIXED_MIN_UNKNOWNS
    return bool(mixed) and rhs.dtype == torch.float64


def _warn_if_unconverged(rel: torch.Tensor, tol: float, max_iter: int, what: str) -> None:
    worst = float(rel.max())
    if worst > tol:
        warnings.warn(
            f"CG ({what}) stopped after max_iter = {max_iter} iterations at relative residual "
            f"{worst:.2e} > tol = {tol:.1e}; the functional map is approximate. Raise max_iter, "
            "loosen tol, add weight to the Laplacian term or the ridge eps, or use solver='dense' "
            "for small k.", ConvergenceWarning, stacklevel=4)


class CGSolve(torch.autograd.Function):
    """``C = H⁻¹ R`` by PCG; backward: one adjoint PCG solve and the closed-form VJP."""

    @staticmethod
    def forward(ctx, tol: float, max_iter: int, x0: torch.Tensor | None, info: dict | None,
                mixed: bool | str, *tensors: torch.Tensor) -> torch.Tensor:
        S_x, S_y, Q, left, right, rhs = tensors
        left_c, right_c = compress_cross_terms(left, right, compression_rtol(rhs.dtype))
        solver_tensors = (S_x, S_y, Q, left_c, right_c, rhs)
        precond = SeparablePreconditioner(solver_tensors)
        low = None
        if use_mixed(mixed, rhs):
            low = (tuple(t.to(torch.float32) for t in solver_tensors), precond.to(torch.float32))
            C, iters, rel = pcg_mixed(solver_tensors, rhs, precond, tol=tol, max_iter=max_iter, x0=x0,
                                      low=low)
        else:
            C, iters, rel = pcg(solver_tensors, rhs, precond, tol=tol, max_iter=max_iter, x0=x0)
        _warn_if_unconverged(rel, tol, max_iter, "forward")
        ctx.precond, ctx.tol, ctx.max_iter, ctx.low = precond, tol, max_iter, low
        ctx.solver_tensors = solver_tensors
        ctx.info = info
        if info is not None:
            info.update(iterations=iters, residual=rel, pairs=left.shape[1],
                        compressed_pairs=left_c.shape[1])
        ctx.save_for_backward(C, *tensors)
        return C

    @staticmethod
    def backward(ctx, grad_C: torch.Tensor):
        C, *tensors = ctx.saved_tensors
        tensors = tuple(tensors)
        if ctx.low is not None:
            adj, iters, rel = pcg_mixed(ctx.solver_tensors, grad_C, ctx.precond, tol=ctx.tol,
                                        max_iter=ctx.max_iter, low=ctx.low)
        else:
            adj, iters, rel = pcg(ctx.solver_tensors, grad_C, ctx.precond, tol=ctx.tol, max_iter=ctx.max_iter)
        _warn_if_unconverged(rel, ctx.tol, ctx.max_iter, "adjoint")
        if ctx.info is not None:
            ctx.info.update(adjoint_iterations=iters, adjoint_residual=rel)
        return (None, None, None, None, None) + system_vjp(tensors, C, adj, ctx.needs_input_grad[5:])
