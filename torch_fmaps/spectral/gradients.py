"""Diffusion operators beside the eigenbasis: tangent frames and vertex gradients (what a DiffusionNet needs).

Per vertex ``i`` a tangent frame ``(e1_i, e2_i, n_i)`` is built from the area-weighted vertex
normal; the gradient of a function ``f`` at ``i`` is the least-squares fit of
``f_j - f_i ≈ ⟨g_i, π_i(x_j - x_i)⟩`` over the one-ring neighbours ``j`` (edges projected on the
tangent plane and written in the frame), giving two sparse ``(n, n)`` matrices ``grad_x``,
``grad_y`` (the frame components). Everything downstream uses only rotation-invariant
combinations of these components, so the arbitrary choice of ``e1`` does not matter.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch

from ..cache import cache_root, content_key, read_entry, require, write_entry
from ..geometry import unique_values, vertex_normals
from ..mesh import TriangleMesh
from .basis import SpectralBasis

#: Bumped whenever the cached gradient operators would change for the same mesh.
GRADIENT_CACHE_VERSION = 2


def tangent_frames(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(n, 3, 3)`` orthonormal frames, rows ``(e1, e2, normal)``."""
    normals = vertex_normals(verts, faces)
    # e1: the coordinate axis least aligned with the normal, projected on the tangent plane
    axis = np.eye(3)[np.argmin(np.abs(normals), axis=1)]
    e1 = axis - (axis * normals).sum(1, keepdims=True) * normals
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(normals, e1)
    return np.stack([e1, e2, normals], axis=1)


def gradient_matrices(verts: np.ndarray, faces: np.ndarray, frames: np.ndarray,
                      ridge: float = 1e-8) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Least-squares vertex gradients in the tangent frames.

    Args:
        verts: ``(n, 3)``; faces: ``(m, 3)``; frames: ``(n, 3, 3)`` from :func:`tangent_frames`.
        ridge: Tikhonov term relative to the mean squared edge length (keeps 2×2 solves regular).

    Returns:
        ``(grad_x, grad_y)``, each ``(n, n)`` sparse: ``grad_x @ f`` is the ``e1`` component of the
        gradient of ``f`` at every vertex.
    """
    n = verts.shape[0]
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    # directed one-ring edges, sorted by (i, j): unique int64 keys, ~10x faster than unique(axis=0)
    key = unique_values(np.concatenate([e[:, 0] * n + e[:, 1], e[:, 1] * n + e[:, 0]]))
    i, j = key // n, key % n
    d = verts[j] - verts[i]
    local = np.einsum("eab,eb->ea", frames[i, :2], d)  # (E, 2) edge in the frame of i
    S = np.zeros((n, 2, 2))
    np.add.at(S, i, local[:, :, None] * local[:, None, :])
    S += ridge * np.mean((local**2).sum(1)) * np.eye(2)
    w = np.einsum("eab,eb->ea", np.linalg.inv(S)[i], local)  # (E, 2): row weights of (f_j - f_i)
    mats = []
    for c in range(2):
        rows = np.concatenate([i, i])
        cols = np.concatenate([j, i])
        vals = np.concatenate([w[:, c], -w[:, c]])
        mats.append(sp.csr_matrix((vals, (rows, cols)), shape=(n, n)))
    return mats[0], mats[1]


def _sparse_to_torch(m: sp.spmatrix) -> torch.Tensor:
    coo = m.tocoo()
    idx = torch.from_numpy(np.vstack([coo.row, coo.col]).astype(np.int64))
    return torch.sparse_coo_tensor(idx, torch.from_numpy(coo.data), m.shape, check_invariants=False).coalesce()


@dataclass(frozen=True)
class DiffusionOperators:
    """What :class:`~torch_fmaps.nn.DiffusionNet` needs for one shape.

    Attributes:
        basis: eigenbasis (``evecs (n, k)``, ``evals (k,)``, ``mass (n,)``).
        grad_x, grad_y: ``(n, n)`` sparse torch tensors, frame components of vertex gradients.
        verts: ``(n, 3)`` vertex positions (the input of extrinsic, ``inputs="xyz"`` models).
    """

    basis: SpectralBasis
    grad_x: torch.Tensor
    grad_y: torch.Tensor
    verts: torch.Tensor | None = None

    @property
    def n(self) -> int:
        return self.basis.n

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "DiffusionOperators":
        verts = None if self.verts is None else self.verts.to(device=device, dtype=dtype)
        return DiffusionOperators(self.basis.to(device, dtype), self.grad_x.to(device=device, dtype=dtype),
                                  self.grad_y.to(device=device, dtype=dtype), verts)


def prepare_operators(mesh: TriangleMesh, k: int = 128, *, basis: SpectralBasis | None = None,
                      cache_dir: str | os.PathLike | None = None) -> DiffusionOperators:
    """Eigenbasis plus gradient operators of a mesh, cached on disk beside the basis.

    Args:
        mesh: the shape.
        k: basis size for the spectral diffusion (ignored when ``basis`` is given).
        basis: a precomputed basis to reuse.
        cache_dir: as in :meth:`SpectralBasis.from_mesh` (default ``$TORCH_FMAPS_CACHE``).
    """
    if basis is None:
        basis = SpectralBasis.from_mesh(mesh, k, cache_dir=cache_dir)
    verts, faces = mesh.verts.numpy(), mesh.faces.numpy()
    directory = cache_root(cache_dir)
    key = content_key("gradients", GRADIENT_CACHE_VERSION, np.asarray(verts, dtype=np.float64),
                      np.asarray(faces, dtype=np.int64))
    path = None if directory is None else directory / f"gradients-{key}.npz"
    n = mesh.n_verts

    def check(z) -> None:
        nnz = z["rows"].shape
        require(z["cols"].shape == nnz and z["vx"].shape == nnz and z["vy"].shape == nnz and len(nnz) == 1,
                "arrays of different lengths")
        require(nnz[0] == 0 or (min(z["rows"].min(), z["cols"].min()) >= 0
                                and max(z["rows"].max(), z["cols"].max()) < n), "indices outside the mesh")
        require(bool(np.all(np.isfinite(z["vx"])) and np.all(np.isfinite(z["vy"]))), "non-finite values")

    z = read_entry(path, key, check, "gradient")
    if z is not None:
        shape = (n, n)
        grads = (sp.csr_matrix((z["vx"], (z["rows"], z["cols"])), shape=shape),
                 sp.csr_matrix((z["vy"], (z["rows"], z["cols"])), shape=shape))
    else:
        grads = gradient_matrices(verts, faces, tangent_frames(verts, faces))
        if path is not None:
            gx, gy = grads[0].tocoo(), grads[1].tocsr()
            vy = np.asarray(gy[gx.row, gx.col]).ravel()
            write_entry(path, key, {"rows": gx.row, "cols": gx.col, "vx": gx.data, "vy": vy})
    return DiffusionOperators(basis, _sparse_to_torch(grads[0]), _sparse_to_torch(grads[1]), mesh.verts)
