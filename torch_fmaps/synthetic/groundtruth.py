"""Ground truth between two meshes of one surface: closest points and barycentric coordinates."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree


def closest_point_on_triangles(points: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest point of each triangle to each point, elementwise.

    The projection onto the triangle's plane when it falls inside, otherwise the closest point
    of the three edges.

    Args:
        points: ``(q, 3)``.
        tri: ``(q, 3, 3)`` triangle corners.

    Returns:
        ``(closest, bary)``: ``(q, 3)`` points and ``(q, 3)`` barycentric coordinates.
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e0, e1, rel = b - a, c - a, points - a
    d00 = np.einsum("qd,qd->q", e0, e0)
    d01 = np.einsum("qd,qd->q", e0, e1)
    d11 = np.einsum("qd,qd->q", e1, e1)
    d20 = np.einsum("qd,qd->q", rel, e0)
    d21 = np.einsum("qd,qd->q", rel, e1)
    denom = np.maximum(d00 * d11 - d01 * d01, 1e-300)
    v = (d11 * d20 - d01 * d21) / denom
    w = (d00 * d21 - d01 * d20) / denom
    bary = np.stack([1 - v - w, v, w], axis=1)
    outside = np.any(bary < 0, axis=1)
    if outside.any():
        best_d = np.full(int(outside.sum()), np.inf)
        best_bary = np.zeros((int(outside.sum()), 3))
        p = points[outside]
        for i, j in ((0, 1), (1, 2), (2, 0)):  # closest point on each edge
            s, e = tri[outside, i], tri[outside, j]
            seg = e - s
            length2 = np.maximum(np.einsum("qd,qd->q", seg, seg), 1e-300)
            t = np.clip(np.einsum("qd,qd->q", p - s, seg) / length2, 0, 1)
            d = np.linalg.norm(s + t[:, None] * seg - p, axis=1)
            better = d < best_d
            best_d[better] = d[better]
            cand = np.zeros((int(better.sum()), 3))
            cand[:, i], cand[:, j] = 1 - t[better], t[better]
            best_bary[better] = cand
        bary[outside] = best_bary
    closest = np.einsum("qc,qcd->qd", bary, tri)
    return closest, bary


def vertex_face_incidence(faces: np.ndarray, n_verts: int) -> sp.csr_matrix:
    """``(n_verts, m)`` sparse incidence: row ``i`` lists the faces around vertex ``i``."""
    m = faces.shape[0]
    return sp.csr_matrix((np.ones(3 * m), (faces.ravel(), np.repeat(np.arange(m), 3))),
                         shape=(n_verts, m))


def closest_points_on_mesh(points: np.ndarray, verts: np.ndarray, faces: np.ndarray,
                           k: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest surface point of a mesh to each query point.

    Candidates are the faces around the ``k`` nearest vertices (exact for queries on or near
    the surface, which is how the library uses it, except next to a long sliver triangle none of
    whose corners is among the ``k``: then a neighbouring face is returned, a small fraction of an
    edge away).

    Args:
        points: ``(q, 3)`` queries.
        verts: ``(n, 3)`` mesh vertices.
        faces: ``(m, 3)`` mesh faces.
        k: nearest vertices whose faces are searched.

    Returns:
        ``(face, bary, dist)``: ``(q,)`` int64 face index, ``(q, 3)`` barycentric coordinates in
        that face, ``(q,)`` distance.
    """
    _, near = cKDTree(verts).query(points, k=k)
    q = len(points)
    pick = sp.csr_matrix((np.ones(near.size), (np.repeat(np.arange(q), near.shape[1]), near.ravel())),
                         shape=(q, len(verts)))
    candidates = (pick @ vertex_face_incidence(faces, len(verts))).tocsr()  # union of the k rings
    query = np.repeat(np.arange(q), np.diff(candidates.indptr))
    cand_face = candidates.indices
    closest, bary = closest_point_on_triangles(points[query], verts[faces[cand_face]])
    dist = np.linalg.norm(closest - points[query], axis=1)
    # best candidate per query: sort by (query, distance) and take the first of each query
    order = np.lexsort((dist, query))
    first = order[np.r_[True, query[order][1:] != query[order][:-1]]]
    return cand_face[first].astype(np.int64), bary[first], dist[first]


def transfer_points(verts_x: np.ndarray, faces_x: np.ndarray, points_y: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Correspondence from points of y to the mesh x, both in the same (rest) frame.

    Args:
        verts_x: ``(n_x, 3)`` vertices of x.
        faces_x: ``(m_x, 3)`` faces of x.
        points_y: ``(n_y, 3)`` points of y (usually its vertices).

    Returns:
        ``(p2p_yx, face_yx, bary_yx)``: ``(n_y,)`` the vertex of x nearest to each point's
        closest surface point, ``(n_y,)`` the face of x holding that point and ``(n_y, 3)`` its
        barycentric coordinates.
    """
    face_yx, bary_yx, _ = closest_points_on_mesh(points_y, verts_x, faces_x)
    surface = np.einsum("qc,qcd->qd", bary_yx, verts_x[faces_x[face_yx]])
    _, p2p_yx = cKDTree(verts_x).query(surface)
    return p2p_yx.astype(np.int64), face_yx, bary_yx
