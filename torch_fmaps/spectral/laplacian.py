"""Discrete Laplace–Beltrami operators: the cotangent stiffness matrix ``W`` and the lumped mass ``A``.

The discrete problem is the generalised eigenproblem ``W φ = λ A φ`` with ``W`` positive
semi-definite and ``A`` the lumped (barycentric) mass matrix, so that ``Φᵀ A Φ = I``; the robust
variant is the intrinsic-Delaunay Laplacian of the tufted cover (Sharp & Crane 2020), for
non-manifold meshes and point clouds.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import scipy.sparse as sp

#: The two discretisations: cotangent weights, or intrinsic Delaunay on the tufted cover.
LaplacianKind = Literal["cotan", "robust"]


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
