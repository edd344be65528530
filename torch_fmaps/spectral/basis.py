"""``SpectralBasis``: the first ``k`` eigenpairs and the mass of a shape, as torch tensors, cached on disk.

Geometry and eigen-decomposition run in float64 with scipy (:mod:`.laplacian`, :mod:`.eigen`);
entries are cached through :mod:`torch_fmaps.cache`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch

from ..cache import cache_root, content_key, read_entry, require, write_entry
from ..errors import BasisError
from ..mesh import TriangleMesh
from .eigen import eigenbasis
from .laplacian import LaplacianKind, cotangent_laplacian, robust_laplacian_matrices

#: Bumped whenever the cached arrays would change for the same input.
CACHE_VERSION = 1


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
