"""Matrix-free solver: preconditioned conjugate gradients on ``H(C)``, implicit gradient.

Memory ``O(P' k²)`` (the operators themselves; no ``k⁴`` array), ``O(P' k³)`` per product. The
preconditioner (:class:`SeparablePreconditioner`) is the exact Jacobi preconditioner of ``H`` in
a basis ``C = W Ĉ Vᵀ`` that simultaneously diagonalises the nearest sum of two Kronecker
products of ``H`` (Van Loan–Pitsianis; four ``k³`` GEMMs per application), or, if that fit is
not definite, the eigenbasis of the separable part ``C ↦ C S_x + S_y C`` (whose exact inverse is
then ``C = U_y [(U_yᵀ R U_x) / (d_y,i + d_x,j)] U_xᵀ`` up to the diagonal correction). Float64
systems from :data:`MIXED_MIN_UNKNOWNS` unknowns iterate in float32 with float64 iterative
refinement of the true residual (:func:`pcg_mixed`), so the float64 tolerance still holds. The
backward pass solves the adjoint system ``H g = ∂L/∂C`` with the same preconditioner (and float32
copies) and applies :func:`~torch_fmaps.fmap.system.system_vjp`; the iterations themselves are
never differentiated.
"""

from __future__ import annotations

import warnings

import torch

from .system import apply_operator, compress_cross_terms, compression_rtol, system_vjp


class ConvergenceWarning(UserWarning):
    """CG stopped at its iteration cap before reaching the requested tolerance."""


def jacobi_in_basis(tensors: tuple[torch.Tensor, ...], V: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
    """Diagonal of ``H`` in the basis ``C = W Ĉ Vᵀ``, i.e. of ``(V ⊗ W)ᵀ H (V ⊗ W)``: ``(B, k_y, k_x)``.

    Entry ``(i, j)`` is ``‖w_i‖² v_jᵀ S_x v_j + w_iᵀ S_y w_i ‖v_j‖² + ((W²)ᵀ Q V²)_ij
    − Σ_p (w_iᵀ L_p w_i)(v_jᵀ R_p v_j)``; ``O(P' k³)``. For any invertible ``V``, ``W`` and SPD ``H``
    it is positive, and ``(V ⊗ W) D⁻¹ (V ⊗ W)ᵀ`` is an SPD preconditioner.
    """
    S_x, S_y, Q, left, right, _ = tensors
    denom = (W.square().sum(1)[:, :, None] * (V * (S_x @ V)).sum(1)[:, None, :]
             + (W * (S_y @ W)).sum(1)[:, :, None] * V.square().sum(1)[:, None, :])
    denom = denom + W.square().transpose(1, 2) @ Q @ V.square()
    if left.shape[1] > 0:
        l_diag = ((left @ W[:, None]) * W[:, None]).sum(-2)  # (B, P', k_y)
        r_diag = ((right @ V[:, None]) * V[:, None]).sum(-2)  # (B, P', k_x)
        denom = denom - l_diag.transpose(1, 2) @ r_diag
    return denom


def _gram_with_diagonals(dense: torch.Tensor) -> torch.Tensor:
    """Frobenius Gram matrix of ``[dense_1, …, dense_m, E_11, …, E_kk]`` for ``dense (B, m, k, k)``."""
    B, m, k, _ = dense.shape
    flat = dense.reshape(B, m, k * k)
    g_dd = flat @ flat.transpose(1, 2)
    g_de = torch.diagonal(dense, dim1=-2, dim2=-1)  # ⟨D, E_jj⟩ = D_jj
    eye = torch.eye(k, dtype=dense.dtype, device=dense.device).expand(B, k, k)
    return torch.cat([torch.cat([g_dd, g_de], 2), torch.cat([g_de.transpose(1, 2), eye], 2)], 1)


def _factor_gram(G: torch.Tensor, rtol: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(G^{-1/2}, G^{1/2})`` as ``P e^{∓1/2}`` on the numerical range of ``G`` (pseudo-inverse)."""
    e, P = torch.linalg.eigh(G)
    keep = e > rtol * e[:, -1:]
    e = torch.where(keep, e, torch.ones_like(e))
    zero = torch.zeros_like(e)
    return P * torch.where(keep, e.rsqrt(), zero)[:, None, :], P * torch.where(keep, e.sqrt(), zero)[:, None, :]


def _combine(coef: torch.Tensor, dense: torch.Tensor) -> torch.Tensor:
    """Symmetric ``Σ_d coef_d dense_d + Diag(coef_E)`` for ``coef (B, m + k, r)`` → ``(B, r, k, k)``."""
    m = dense.shape[1]
    out = torch.einsum("bmr,bmij->brij", coef[:, :m], dense)
    out = out + torch.diag_embed(coef[:, m:].transpose(1, 2))
    return 0.5 * (out + out.transpose(-1, -2))


def nearest_kronecker_sum(tensors: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest sum of two Kronecker products to ``H`` (Van Loan & Pitsianis 1993), in Frobenius norm.

    Every term of ``H`` is ``C ↦ B C Aᵀ``, i.e. ``A ⊗ B``; the rearrangement
    ``ℛ(A ⊗ B) = vec(A) vec(B)ᵀ`` is an isometry and turns ``H`` into the low-rank matrix
    ``ℛ(H) = vec(S_x) vec(I)ᵀ + vec(I) vec(S_y)ᵀ + Σ_ij Q_ij vec(E_jj) vec(E_ii)ᵀ − Σ_p vec(R_pᵀ) vec(L_p)ᵀ``
    whose best rank-2 approximation ``Σ_{i≤2} σ_i a_i b_iᵀ`` gives ``H ≈ A_1 ⊗ B_1 + A_2 ⊗ B_2``.
    Computed without forming ``ℛ(H)`` (``k⁴``): from the ``(2 + P' + k)``-square Gram matrices of
    the factors, ``O(P'² k²)``.

    Returns:
        ``(A, B)`` of ``(B, 2, k_x, k_x)`` and ``(B, 2, k_y, k_y)``, symmetrised, with
        ``H ≈ Σ_i A_i ⊗ B_i`` (i.e. ``C ↦ Σ_i B_i C A_i``).
    """
    S_x, S_y, Q, left, right, _ = tensors
    Bsz, ky, kx = Q.shape
    P = left.shape[1]
    eye_x = torch.eye(kx, dtype=Q.dtype, device=Q.device).expand(Bsz, 1, kx, kx)
    eye_y = torch.eye(ky, dtype=Q.dtype, device=Q.device).expand(Bsz, 1, ky, ky)
    dense_a = torch.cat([S_x[:, None], eye_x, right.transpose(-1, -2)], 1)
    dense_b = torch.cat([eye_y, S_y[:, None], left], 1)
    m = 2 + P
    core = Q.new_zeros(Bsz, m + kx, m + ky)  # ℛ(H) = [dense_a, E^x] core [dense_b, E^y]ᵀ
    core[:, 0, 0] = 1.0
    core[:, 1, 1] = 1.0
    idx = torch.arange(2, m, device=Q.device)
    core[:, idx, idx] = -1.0
    core[:, m:, m:] = Q.transpose(1, 2)
    rtol = 1e3 * torch.finfo(Q.dtype).eps
    inv_a, half_a = _factor_gram(_gram_with_diagonals(dense_a), rtol)
    inv_b, half_b = _factor_gram(_gram_with_diagonals(dense_b), rtol)
    U, sig, Vh = torch.linalg.svd(half_a.transpose(1, 2) @ core @ half_b)
    A = _combine(inv_a @ (U[:, :, :2] * sig[:, None, :2]), dense_a)
    B = _combine(inv_b @ Vh[:, :2].transpose(1, 2), dense_b)
    return A, B


def _simultaneous_basis(M1: torch.Tensor, M2: torch.Tensor) -> torch.Tensor | None:
    """``V`` with ``Vᵀ M1 V = I`` and ``Vᵀ M2 V`` diagonal, trying ``M1`` then ``M2`` as the SPD one."""
    for spd, other in ((M1, M2), (M2, M1)):
        L, info = torch.linalg.cholesky_ex(spd)
        if bool((info != 0).any()):
            continue
        eye = torch.eye(L.shape[-1], dtype=L.dtype, device=L.device).expand_as(L)
        L_inv = torch.linalg.solve_triangular(L, eye, upper=False)
        _, Z = torch.linalg.eigh(L_inv @ other @ L_inv.transpose(1, 2))
        V = L_inv.transpose(1, 2) @ Z
        if bool(torch.isfinite(V).all()):
            return V
    return None


def kronecker_bases(tensors: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Bases ``(V, W)`` that diagonalise the nearest Kronecker sum of ``H`` simultaneously.

    ``A_1 ⊗ B_1 + A_2 ⊗ B_2`` (:func:`nearest_kronecker_sum`) is rewritten, by a ``2 × 2`` change of
    basis of the pair, as ``Ã_1 ⊗ N_1 + Ã_2 ⊗ N_2`` with ``N_2`` the combination of the ``B_i``
    nearest to the identity. If one of ``Ã_1, Ã_2`` and one of ``N_1, N_2`` is positive definite,
    generalised eigenvectors give ``Vᵀ Ã_c V`` and ``Wᵀ N_c W`` diagonal, so in the basis
    ``C = W Ĉ Vᵀ`` the Kronecker sum is the elementwise product ``Ĉ_ij (μ_i + λ_j)``: its exact
    inverse costs four ``k³`` GEMMs, as for the separable part. Returns ``None`` when no such
    pair is definite or the fit is degenerate.
    """
    A, B = nearest_kronecker_sum(tensors)
    eye_y = torch.eye(B.shape[-1], dtype=B.dtype, device=B.device)
    G = torch.einsum("baij,bcij->bac", B, B)
    t, info = torch.linalg.solve_ex(G, torch.einsum("baij,ij->ba", B, eye_y))
    if bool((info != 0).any()) or not bool(torch.isfinite(t).all()):
        return None
    # columns: new B basis in the old one (N_2 = t·B); A transforms with the inverse transpose
    S = torch.stack([torch.stack([-t[:, 1], t[:, 0]], 1), t], 2)
    S_inv, info = torch.linalg.inv_ex(S)
    if bool((info != 0).any()):
        return None
    N = torch.einsum("bac,baij->bcij", S, B)
    At = torch.einsum("bca,baij->bcij", S_inv, A)
    V = _simultaneous_basis(At[:, 0], At[:, 1])
    W = _simultaneous_basis(N[:, 1], N[:, 0])
    if V is None or W is None:
        return None
    return V, W


class SeparablePreconditioner:
    """Inverse of the diagonal of ``H`` in a basis ``C = W Ĉ Vᵀ`` that nearly diagonalises it.

    ``basis="kronecker"`` (the default): ``V``, ``W`` simultaneously diagonalise the nearest sum of
    two Kronecker products of the **whole** operator (Van Loan–Pitsianis, :func:`kronecker_bases`,
    DESIGN.md §2), so the preconditioner inverts that sum exactly up to its diagonal being
    replaced by ``H``'s own (:func:`jacobi_in_basis`); measured on TOSCA cat0 → cat1 at 1e-8 it
    cuts the CG iterations 2-2.5× against ``"separable"`` (k = 100, P = 128: 100 → 41), for an
    ``O(P'² k² + k³)`` set-up. If that Kronecker sum is not definite enough to diagonalise it
    falls back to ``"separable"``.

    ``basis="separable"``: ``S_x = U_x D_x U_xᵀ`` and ``S_y = U_y D_y U_yᵀ``; ``C = U_y Ĉ U_xᵀ``
    turns the separable part ``C ↦ C S_x + S_y C`` into the elementwise ``Ĉ_ij (d_y,i + d_x,j)``,
    so dividing by that is its **exact inverse**. With ``include_rest`` (the default) the divisor
    also gets the diagonal, in the same basis, of the non-separable terms:
    ``((U_y²)ᵀ Q U_x²)_ij − Σ_p (U_yᵀ L_p U_y)_ii (U_xᵀ R_p U_x)_jj``, i.e. the exact Jacobi
    preconditioner of ``H`` in that rotated basis (TOSCA, k = 50, P = 100: 169 -> 84 iterations).

    Either way one application is four ``k³`` GEMMs.

    Args:
        tensors: the system ``(S_x, S_y, Q, left, right, rhs)``.
        include_rest: add the diagonal of the mask and cross terms (else: separable part only,
            which implies ``basis="separable"``).
        basis: ``"kronecker"`` or ``"separable"``.
    """

    def __init__(self, tensors: tuple[torch.Tensor, ...], include_rest: bool = True,
                 basis: str = "kronecker") -> None:
        S_x, S_y, Q, left, right, _ = tensors
        bases = kronecker_bases(tensors) if basis == "kronecker" and include_rest else None
        #: which basis was used in the end
        self.basis = "separable" if bases is None else "kronecker"
        if bases is not None:
            self.U_x, self.U_y = bases
            denom = jacobi_in_basis(tensors, self.U_x, self.U_y)
        else:
            d_x, self.U_x = torch.linalg.eigh(S_x)
            d_y, self.U_y = torch.linalg.eigh(S_y)
            denom = d_y[:, :, None] + d_x[:, None, :]
            if include_rest:
                denom = jacobi_in_basis(tensors, self.U_x, self.U_y)
        floor = denom.abs().amax((1, 2), keepdim=True) * torch.finfo(denom.dtype).eps
        self.inv_denom = 1.0 / torch.maximum(denom, floor)

    def __call__(self, R: torch.Tensor) -> torch.Tensor:
        return self.U_y @ ((self.U_y.transpose(1, 2) @ R @ self.U_x) * self.inv_denom) @ self.U_x.transpose(1, 2)

    def to(self, dtype: torch.dtype) -> "SeparablePreconditioner":
        """A copy with its factors cast to ``dtype`` (for the float32 inner solves)."""
        out = object.__new__(SeparablePreconditioner)
        out.U_x, out.U_y, out.inv_denom = (t.to(dtype) for t in (self.U_x, self.U_y, self.inv_denom))
        out.basis = self.basis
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
MIXED_MIN_UNKNOWNS = 2000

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
                mixed: bool | str, cross_rtol: float | None, *tensors: torch.Tensor) -> torch.Tensor:
        S_x, S_y, Q, left, right, rhs = tensors
        rtol = compression_rtol(rhs.dtype) if cross_rtol is None else cross_rtol
        left_c, right_c = compress_cross_terms(left, right, rtol)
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
                        compressed_pairs=left_c.shape[1], preconditioner=precond.basis,
                        mixed_precision=low is not None)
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
        return (None,) * 6 + system_vjp(tensors, C, adj, ctx.needs_input_grad[6:])
