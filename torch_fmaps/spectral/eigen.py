"""The eigen-solve of ``W φ = λ A φ``: shift-invert block Lanczos, with ARPACK and retries behind it.

Eigen-solver: because ``A`` is diagonal the problem is rewritten in standard form
``A^{-1/2} W A^{-1/2} ψ = λ ψ`` and solved in shift-invert mode around a small negative shift
(scaled by the mesh's Weyl constant ``4π / area``), with a symmetric sparse LU of the shifted
matrix (minimum-degree ordering on ``AᵀA``), by our block Lanczos (:func:`block_lanczos`: BLAS-3
reorthogonalisation; 1.8-2.5x faster than ARPACK at the same eigenvalues on 5k-vertex meshes,
k = 100-200).
Fallbacks: ARPACK (``scipy.sparse.linalg.eigsh``) on the same factorisation when the block solver
breaks down or does not converge (and for meshes with fewer than ``4k`` vertices); if the
factorisation or ARPACK fails, the solve is retried with a larger shift and a larger Krylov
space; if that fails too, a :class:`~torch_fmaps.errors.BasisError` names the likely cause.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from ..errors import BasisError


def _fix_signs(evecs: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Deterministic, intrinsic signs: each eigenvector gets ``Σ_i a_i φ_i³ >= 0``.

    For the constant eigenvector this makes it positive. The rule is invariant to vertex
    permutation and rigid motion (it is only ambiguous for eigenvectors with zero skewness).
    """
    cube = evecs * evecs * evecs  # (faster than ** 3)
    skew = mass @ cube
    const = np.abs(skew) < 1e-12 * (mass @ np.abs(cube))
    skew[const] = (mass @ evecs)[const]  # fall back to the mean for symmetric functions
    return evecs * np.where(skew < 0, -1.0, 1.0)


#: Block size of :func:`block_lanczos` (covers eigenvalue multiplicities up to 4 in exact
#: arithmetic; higher ones, e.g. a sphere's 5, 7, …, enter through round-off as in ARPACK).
LANCZOS_BLOCK = 4
#: Convergence test of :func:`block_lanczos`: ``‖A v − θ v‖ <= tol · θ`` for every wanted pair of
#: the shift-inverted operator ``A`` (ARPACK's criterion, on the true residual).
LANCZOS_TOL = 1e-10


def block_lanczos(solve, k: int, sigma: float, v0: np.ndarray, *,
                  block: int = LANCZOS_BLOCK, tol: float = LANCZOS_TOL) -> tuple[np.ndarray, np.ndarray] | None:
    """``k`` eigenpairs of a symmetric ``L`` nearest above ``sigma`` by shift-invert block Lanczos.

    Builds an orthonormal block Krylov basis ``Q`` of ``A = (L − σ I)^{-1}`` (``solve``) with full
    reorthogonalisation (the block three-term recurrence, then one block Gram–Schmidt pass
    against all of ``Q``: BLAS-3, unlike ARPACK's vector-at-a-time reorthogonalisation, which
    took ~70 % of its time here) and no restarts. The Gram–Schmidt
    coefficients are the rows of ``T = Qᵀ A Q``, and the Lanczos relation
    ``A Q = Q T + X_next B Eᵀ`` gives every Ritz pair's residual ``‖B s_last‖`` for free, so the
    space grows until all ``k`` wanted pairs meet ``tol``; the least converged pairs are then
    checked on their true residuals. Memory: the basis, ``~3k × n`` floats. Unrestarted Krylov spaces contain ARPACK's restarted ones, so no more solves are
    needed (5k-vertex meshes, k = 100: ~300 solves, as ARPACK).

    Args:
        solve: ``X (n, b) -> (L − σ I)^{-1} X`` (``L`` itself is never needed).
        k: eigenpairs wanted, ``k < n``.
        sigma: shift below the wanted end of the spectrum.
        v0: ``(n,)`` first start vector (the rest of the start block is seeded, so results are
            deterministic).

    Returns:
        ``(evals (k,), vecs (n, k))`` unsorted, or ``None`` on breakdown or no convergence
        within ``6k + 16 b`` dimensions; the caller then falls back to ARPACK.
    """
    import scipy.linalg as dense_la

    n = v0.shape[0]
    d_max = min(n, 6 * k + 16 * block)
    Q = np.empty((min(d_max, int(3.3 * k) + 16 * block), n))  # rows: basis vectors (grown if needed)
    T = np.zeros((d_max, d_max))
    rng = np.random.default_rng(0)
    X = rng.standard_normal((block, n))
    X[0] = v0
    X = np.linalg.qr(X.T)[0].T
    # measured on 5k-vertex meshes: convergence at 2.7k (k = 200) to 3.7k (k = 30) dimensions
    d, check = 0, min(d_max, int(2.6 * k) + 8 * block)
    last = None  # (d, log of the worst residual ratio) at the previous check
    while True:
        b = X.shape[0]
        if d + b > Q.shape[0]:
            Q = np.concatenate([Q, np.empty((min(d_max, 2 * Q.shape[0]) - Q.shape[0], n))])
        Q[d : d + b] = X
        Y = np.asarray(solve(X.T)).T
        scale = np.linalg.norm(Y, axis=1).max()
        d += b
        lo = max(0, d - 3 * block)
        H = np.zeros((b, d))
        H[:, lo:] = Y @ Q[lo:d].T  # the block three-term recurrence: the last blocks only ...
        Y = Y - H[:, lo:] @ Q[lo:d]
        H2 = Y @ Q[:d].T  # ... then one full reorthogonalisation pass against round-off
        Y = Y - H2 @ Q[:d]
        H = H + H2
        H[:, d - b :] = 0.5 * (H[:, d - b :] + H[:, d - b :].T)
        T[d - b : d, :d] = H
        T[:d, d - b : d] = H.T
        if d >= check:
            theta, S = dense_la.eigh(T[:d, :d], driver="evd")  # all of them: faster than a subset
            theta, S = theta[d - k :], S[:, d - k :]
            if theta[0] <= 0:
                return None
            B = np.linalg.qr(Y.T, mode="r")
            est = np.linalg.norm(B @ S[d - b : d], axis=0)  # ‖A v − θ v‖ by the Lanczos relation
            worst = float(np.log(max(np.max(est / (tol * theta)), 1e-300)))
            if worst <= 0:
                V = S.T @ Q[:d]
                # the estimates assume an orthonormal Q: check the least converged pairs for real
                idx = np.argsort(est / theta)[-block:]
                res = np.linalg.norm(np.asarray(solve(V[idx].T)).T - theta[idx, None] * V[idx], axis=1)
                if np.all(res <= 10 * tol * theta[idx]):
                    return sigma + 1.0 / theta, V.T
            if d >= d_max:
                return None
            # residuals fall geometrically with d: extrapolate to the next check
            step = k // 8
            if last is not None and last[1] > worst:
                step = int(1.1 * worst * (d - last[0]) / (last[1] - worst)) + block
            last = (d, worst)
            check = min(d_max, d + min(max(step, 2 * block), k // 2 + 4 * block))
        small = np.linalg.norm(Y, axis=1) < 1e-10 * scale
        if np.any(small):  # deflation (an invariant subspace): continue with fresh directions
            Y[small] = rng.standard_normal((int(small.sum()), n))
            for _ in range(2):
                Y[small] -= (Y[small] @ Q[:d].T) @ Q[:d]
        X = np.linalg.qr(Y.T)[0].T
        if d + X.shape[0] > d_max:
            X = X[: d_max - d]
        if X.shape[0] == 0:
            return None


def eigenbasis(W: sp.spmatrix, mass: np.ndarray, k: int, *, sigma: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """First ``k`` eigenpairs of ``W φ = λ diag(mass) φ``.

    Args:
        W: ``(n, n)`` sparse symmetric positive semi-definite stiffness.
        mass: ``(n,)`` positive lumped masses.
        k: number of eigenpairs, ``1 <= k < n``.
        sigma: shift for shift-invert; default ``-0.01 · 4π / Σ mass``.

    Returns:
        ``(evals, evecs)``: ``(k,)`` ascending, clamped at 0, and ``(n, k)`` with
        ``evecsᵀ diag(mass) evecs = I`` and deterministic signs (see :func:`_fix_signs`).

    Raises:
        BasisError: the eigen-solve failed even with the fallback.
    """
    n = W.shape[0]
    if not 1 <= k < n:
        raise BasisError(f"k must satisfy 1 <= k < n = {n}, got k = {k}.")
    if np.any(mass <= 0) or not np.all(np.isfinite(mass)):
        raise BasisError("mass must be positive and finite at every vertex; isolated vertices or "
                         "degenerate faces give zero mass -- validate the mesh first.")
    inv_sqrt = 1.0 / np.sqrt(mass)
    D = sp.diags(inv_sqrt)
    L = (D @ W @ D).tocsc()
    L = 0.5 * (L + L.T)
    unit = 4.0 * np.pi / mass.sum()
    shifts = [sigma] if sigma is not None else [-0.01 * unit, -1.0 * unit]
    v0 = np.sqrt(mass) * (1.0 + 0.1 * np.cos(np.arange(n)))  # deterministic start vector
    errors = []
    for attempt, s in enumerate(shifts):
        ncv = min(n, max(int(1.5 * k) + 1, k + 20) * (attempt + 1))
        try:
            K = (L - s * sp.eye(n, format="csc")).tocsc()
            lu = sla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                          options=dict(SymmetricMode=True))
            found = block_lanczos(lu.solve, k, s, v0) if 4 * k < n else None
            if found is None:  # small meshes, breakdown or no convergence: ARPACK
                op_inv = sla.LinearOperator(K.shape, matvec=lu.solve, dtype=np.float64)
                found = sla.eigsh(L, k=k, sigma=s, OPinv=op_inv, ncv=ncv, tol=0.0, v0=v0)
            evals, psi = found
        except (RuntimeError, sla.ArpackNoConvergence, sla.ArpackError) as exc:
            errors.append(f"shift {s:.3g}: {type(exc).__name__}: {exc}")
            continue
        if not np.all(np.isfinite(evals)):
            errors.append(f"shift {s:.3g}: non-finite eigenvalues")
            continue
        order = np.argsort(evals)
        evals = np.maximum(evals[order], 0.0)
        evecs = inv_sqrt[:, None] * psi[:, order]
        return evals, _fix_signs(evecs, mass)
    raise BasisError("eigen-decomposition failed (" + "; ".join(errors) + "). The Laplacian is "
                     "probably singular beyond its constants (degenerate faces, duplicated vertices); "
                     "try laplacian='robust' or clean the mesh.")
