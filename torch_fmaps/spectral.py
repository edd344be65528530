"""Laplace–Beltrami operators and eigenbases.

The discrete problem is the generalised eigenproblem ``W φ = λ A φ`` with ``W`` the cotangent
stiffness matrix (positive semi-definite) and ``A`` the lumped (barycentric) mass matrix, so that
``Φᵀ A Φ = I``. Geometry and eigen-decomposition run in float64 with scipy; :class:`SpectralBasis`
holds the result as torch tensors.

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

import os
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
import torch

from .cache import CACHE_ENV  # noqa: F401  (kept importable here, where it always was)
from .cache import cache_root, content_key, read_entry, require, write_entry
from .errors import BasisError
from .mesh import TriangleMesh

LaplacianKind = Literal["cotan", "robust"]

#: Bumped whenever the cached arrays would change for the same input.
CACHE_VERSION = 1


# ---------------------------------------------------------------- Laplacians
def cotangent_laplacian(verts: np.ndarray, faces: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """Cotangent stiffness and lumped mass.

    Args:
        verts: ``(n, 3)`` float64 positions.
        faces: ``(m, 3)`` int vertex indices.

    Returns:
        ``(W, mass)``: ``W`` ``(n, n)`` sparse symmetric positive semi-definite with
        ``W_ij = -(cot α_ij + cot β_ij) / 2`` and zero row sums; ``mass`` ``(n,)`` one third of the
        area of the faces around each vertex.
    """
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    n = verts.shape[0]
    tri = verts[faces]  # (m, 3, 3)
    # edge opposite to corner c: from corner c+1 to corner c+2
    e = np.stack([tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2], tri[:, 1] - tri[:, 0]], axis=1)
    cross = np.cross(e[:, 1], e[:, 2])
    dbl_area = np.linalg.norm(cross, axis=1)  # 2 * face area
    # cot of the angle at corner c = <u, v> / |u x v| with u, v the two edges leaving corner c
    dots = -np.einsum("mcd,mcd->mc", e[:, [1, 2, 0]], e[:, [2, 0, 1]])
    cot = dots / dbl_area[:, None]
    i = faces[:, [1, 2, 0]].ravel()
    j = faces[:, [2, 0, 1]].ravel()
    w = 0.5 * cot.ravel()
    off = sp.coo_matrix((-w, (i, j)), shape=(n, n))
    off = off + off.T
    diag = -np.asarray(off.sum(axis=1)).ravel()
    W = (off + sp.diags(diag)).tocsc()
    mass = np.zeros(n)
    np.add.at(mass, faces.ravel(), np.repeat(dbl_area / 6.0, 3))
    return W, mass


def robust_laplacian_matrices(verts: np.ndarray, faces: np.ndarray | None) -> tuple[sp.csc_matrix, np.ndarray]:
    """Intrinsic-Delaunay / tufted-cover Laplacian (Sharp & Crane 2020) for hard meshes and points.

    Args:
        verts: ``(n, 3)`` positions.
        faces: ``(m, 3)`` faces, or ``None`` for a point cloud.

    Returns:
        ``(W, mass)`` as in :func:`cotangent_laplacian`.
    """
    import robust_laplacian

    verts = np.ascontiguousarray(verts, dtype=np.float64)
    if faces is None:
        L, M = robust_laplacian.point_cloud_laplacian(verts, mollify_factor=1e-5)
    else:
        L, M = robust_laplacian.mesh_laplacian(verts, np.ascontiguousarray(faces, dtype=np.int64),
                                               mollify_factor=1e-5)
    return sp.csc_matrix(L), np.asarray(M.diagonal(), dtype=np.float64)


# ---------------------------------------------------------------- eigen-solve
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


# ---------------------------------------------------------------- cache
def spectral_cache_key(verts: np.ndarray, faces: np.ndarray | None, k: int, laplacian: str) -> str:
    """Content hash of the geometry, connectivity, ``k``, Laplacian kind and cache version."""
    faces = None if faces is None else np.asarray(faces, dtype=np.int64)
    return content_key("spectral", CACHE_VERSION, f"k={k}", laplacian, np.asarray(verts, dtype=np.float64), faces)


def _check_entry(n: int, k: int):
    """The spectral entry check: shapes of ``n`` vertices and ``k`` pairs, finite, positive mass."""

    def check(z) -> None:
        require(z["evals"].shape == (k,) and z["evecs"].shape == (n, k) and z["mass"].shape == (n,),
                "array shapes do not match the mesh")
        require(bool(np.all(np.isfinite(z["evals"])) and np.all(np.isfinite(z["evecs"])) and np.all(z["mass"] > 0)),
                "non-finite values")

    return check


# ---------------------------------------------------------------- basis
@dataclass(frozen=True)
class SpectralBasis:
    """First ``k`` Laplace–Beltrami eigenpairs of a shape and its lumped mass.

    Attributes:
        evecs: ``(n, k)`` eigenvectors Φ, orthonormal in the mass metric (``Φᵀ A Φ = I``).
        evals: ``(k,)`` ascending eigenvalues, ``evals[0] == 0`` up to round-off.
        mass: ``(n,)`` lumped vertex areas (the diagonal of ``A``).
    """

    evecs: torch.Tensor
    evals: torch.Tensor
    mass: torch.Tensor

    def __post_init__(self) -> None:
        n, k = self.evecs.shape
        if self.evals.shape != (k,) or self.mass.shape != (n,):
            raise BasisError(f"inconsistent basis: evecs {tuple(self.evecs.shape)}, evals "
                             f"{tuple(self.evals.shape)}, mass {tuple(self.mass.shape)}; expected "
                             "(n, k), (k,), (n,).")

    # -------------------------------------------------------- construction
    @classmethod
    def from_mesh(
        cls,
        mesh: TriangleMesh,
        k: int,
        *,
        laplacian: LaplacianKind = "cotan",
        cache_dir: str | os.PathLike | None = None,
    ) -> "SpectralBasis":
        """Eigenbasis of a mesh.

        Args:
            mesh: the surface.
            k: number of eigenpairs (must be below the vertex count).
            laplacian: ``"cotan"`` (cotangent weights, the standard choice) or ``"robust"``
                (intrinsic Delaunay / tufted cover; for non-manifold or poorly shaped meshes).
            cache_dir: directory of an on-disk cache (default: ``$TORCH_FMAPS_CACHE`` if set,
                else no cache). Entries are keyed by a hash of vertices, faces, ``k`` and kind,
                written atomically; corrupt entries are recomputed.
        """
        mesh.check_basis_size(k)
        verts = mesh.verts.numpy()
        faces = mesh.faces.numpy()
        return cls._build(verts, faces, k, laplacian, cache_dir, mesh.name)

    @classmethod
    def from_points(cls, points: torch.Tensor | np.ndarray, k: int, *,
                    cache_dir: str | os.PathLike | None = None) -> "SpectralBasis":
        """Eigenbasis of a point cloud ``(n, 3)`` with the robust point-cloud Laplacian."""
        pts = np.asarray(torch.as_tensor(points, dtype=torch.float64))
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise BasisError(f"points must have shape (n, 3), got {pts.shape}.")
        if not np.all(np.isfinite(pts)):
            raise BasisError("points contain NaN/inf coordinates; remove or repair them.")
        if not 1 <= k < pts.shape[0]:
            raise BasisError(f"k = {k} eigenpairs requested from {pts.shape[0]} points; use k < n.")
        return cls._build(pts, None, k, "robust", cache_dir, "point cloud")

    @classmethod
    def _build(cls, verts: np.ndarray, faces: np.ndarray | None, k: int, laplacian: str,
               cache_dir: str | os.PathLike | None, name: str) -> "SpectralBasis":
        if laplacian not in ("cotan", "robust"):
            raise BasisError(f"laplacian must be 'cotan' or 'robust', got {laplacian!r}.")
        directory = cache_root(cache_dir)
        key = spectral_cache_key(verts, faces, k, laplacian)
        path = None if directory is None else directory / f"spectral-{key}.npz"
        cached = read_entry(path, key, _check_entry(verts.shape[0], k), "spectral")
        if cached is not None:
            evals, evecs, mass = cached["evals"], cached["evecs"], cached["mass"]
        else:
            if laplacian == "cotan":
                W, mass = cotangent_laplacian(verts, faces)
            else:
                W, mass = robust_laplacian_matrices(verts, faces)
            try:
                evals, evecs = eigenbasis(W, mass, k)
            except BasisError as exc:
                raise BasisError(f"{name}: {exc}") from None
            write_entry(path, key, {"evals": evals, "evecs": evecs, "mass": mass})
        return cls(torch.from_numpy(evecs), torch.from_numpy(evals), torch.from_numpy(mass))

    # -------------------------------------------------------- properties
    @property
    def n(self) -> int:
        """Number of vertices."""
        return int(self.evecs.shape[0])

    @property
    def k(self) -> int:
        """Number of eigenpairs."""
        return int(self.evecs.shape[1])

    @property
    def area(self) -> float:
        return float(self.mass.sum())

    @property
    def pinv(self) -> torch.Tensor:
        """``(k, n)`` the mass-weighted pseudo-inverse ``Φ⁺ = Φᵀ A``."""
        return self.evecs.T * self.mass

    # -------------------------------------------------------- operations
    def project(self, f: torch.Tensor) -> torch.Tensor:
        """Spectral coefficients ``Φᵀ A f`` of per-vertex functions.

        Args:
            f: ``(n,)`` or ``(n, P)``.

        Returns:
            ``(k,)`` or ``(k, P)``.
        """
        f = torch.as_tensor(f).to(self.evecs.dtype)
        if f.shape[0] != self.n:
            raise BasisError(f"project: function has {f.shape[0]} rows but the basis has "
                             f"{self.n} vertices.")
        weighted = f * (self.mass if f.ndim == 1 else self.mass[:, None])
        return self.evecs.T @ weighted

    def unproject(self, coeffs: torch.Tensor) -> torch.Tensor:
        """Per-vertex functions ``Φ a`` from spectral coefficients ``(k,)`` or ``(k, P)``."""
        coeffs = torch.as_tensor(coeffs).to(self.evecs.dtype)
        if coeffs.shape[0] != self.k:
            raise BasisError(f"unproject: {coeffs.shape[0]} coefficients for a basis of size {self.k}.")
        return self.evecs @ coeffs

    def truncate(self, k: int) -> "SpectralBasis":
        """The first ``k`` eigenpairs (a view, no copy)."""
        if not 1 <= k <= self.k:
            raise BasisError(f"truncate: k must be in [1, {self.k}], got {k}.")
        return SpectralBasis(self.evecs[:, :k], self.evals[:k], self.mass)

    def scaled(self, s: float) -> "SpectralBasis":
        """The basis of the shape with all coordinates multiplied by ``s``: ``Φ / s``, ``λ / s²``, ``A s²``."""
        return SpectralBasis(self.evecs / s, self.evals / s**2, self.mass * s**2)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "SpectralBasis":
        """Copy on another device and/or floating dtype."""
        return SpectralBasis(self.evecs.to(device=device, dtype=dtype),
                             self.evals.to(device=device, dtype=dtype),
                             self.mass.to(device=device, dtype=dtype))

    @property
    def device(self) -> torch.device:
        return self.evecs.device

    @property
    def dtype(self) -> torch.dtype:
        return self.evecs.dtype
