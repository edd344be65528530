"""Closing a hole like the surface around it: triangulate, refine to the local edge length, fair.

A hole closed by triangles between its boundary vertices alone is a flat lid of a few long
triangles: on a limb or a curved flank it cuts the geodesics short and shifts the spectrum. After
Liepa ("Filling holes in meshes", SGP 2003) the lid is

1. **refined**: a triangle whose centroid lies farther than ``sqrt(2)`` times the local edge
   length ``σ`` from its corners is split at the centroid (``σ`` is the mean boundary edge
   length at a boundary vertex, the mean of the corners' at a new one), and the lid's inner edges
   are flipped to be Delaunay, until no triangle splits: the new triangles have the size of their
   neighbours;
2. **faired**: the new vertices minimise the squared uniform (umbrella) Laplacian ``‖L x‖²`` with
   every old vertex fixed, i.e. solve ``(L²)_{new,new} x_new = −(L²)_{new,old} x_old``: a thin-plate
   surface that continues the curvature of the ring around the hole.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

#: Split rounds at most (each at least triples the triangles it splits; 10 is far more than a
#: hole of a few hundred boundary vertices needs).
MAX_REFINE_ROUNDS = 10
#: Delaunay flip sweeps per round at most.
MAX_FLIP_SWEEPS = 20


def _opposite_angle(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The angle at ``p`` of the triangle ``(p, a, b)``."""
    u, v = a - p, b - p
    return float(np.arctan2(np.linalg.norm(np.cross(u, v)), np.dot(u, v)))


def _flip_to_delaunay(points: list[np.ndarray], tris: list[list[int]], frozen: set[tuple[int, int]]) -> None:
    """Flip the lid's inner edges (in place) until each is locally Delaunay.

    ``frozen`` holds the edges that must not appear or change: the hole's boundary and every edge
    of the mesh among its boundary vertices (a flip creating one would make it non-manifold).
    """
    for _ in range(MAX_FLIP_SWEEPS):
        where: dict[tuple[int, int], list[int]] = {}
        for t, tri in enumerate(tris):
            for i in range(3):
                a, b = tri[i], tri[(i + 1) % 3]
                where.setdefault((min(a, b), max(a, b)), []).append(t)
        flipped = False
        for (a, b), ts in where.items():
            if len(ts) != 2 or (a, b) in frozen:
                continue
            t1, t2 = ts
            c = next(v for v in tris[t1] if v not in (a, b))
            d = next(v for v in tris[t2] if v not in (a, b))
            if c == d or (min(c, d), max(c, d)) in where or (min(c, d), max(c, d)) in frozen:
                continue
            if _opposite_angle(points[c], points[a], points[b]) + _opposite_angle(points[d], points[a], points[b]) \
                    <= np.pi + 1e-12:
                continue
            # keep the orientation: t1 runs a -> b (then c) or b -> a
            i = tris[t1].index(a)
            first, second = (a, b) if tris[t1][(i + 1) % 3] == b else (b, a)
            tris[t1] = [first, d, c]
            tris[t2] = [second, c, d]
            flipped = True
            break  # the edge map is stale: rebuild it
        if not flipped:
            return


def refine_patch(verts: np.ndarray, loop: np.ndarray, tris: np.ndarray,
                 frozen: set[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Split and flip a hole's lid until its triangles have the size of the mesh around it.

    Args:
        verts: ``(n, 3)`` vertex positions of the mesh.
        loop: ``(L,)`` the hole's boundary vertices, in order.
        tris: ``(L - 2, 3)`` the lid over them (boundary vertices only).
        frozen: edges that must not appear or be flipped (see :func:`_flip_to_delaunay`).

    Returns:
        ``(q, 3)`` the new vertices (at centroids; :func:`fair` moves them), indexed ``n ..
        n + q - 1``, and the lid's triangles over old and new vertices.
    """
    n = verts.shape[0]
    ring = loop.tolist()
    edge = np.linalg.norm(verts[ring] - verts[np.roll(ring, 1)], axis=1)
    sigma = {v: 0.5 * (edge[i] + edge[(i + 1) % len(ring)]) for i, v in enumerate(ring)}
    points = {v: verts[v] for v in ring}
    faces = [list(t) for t in tris.tolist()]
    new: list[np.ndarray] = []
    for _ in range(MAX_REFINE_ROUNDS):
        split = []
        for tri in faces:
            centre = np.mean([points[v] for v in tri], axis=0)
            s = float(np.mean([sigma[v] for v in tri]))
            far = [np.sqrt(2.0) * np.linalg.norm(centre - points[v]) for v in tri]
            if all(f > s and f > sigma[v] for f, v in zip(far, tri)):
                w = n + len(new)
                new.append(centre)
                points[w], sigma[w] = centre, s
                a, b, c = tri
                split.append([[a, b, w], [b, c, w], [c, a, w]])
            else:
                split.append([tri])
        if len(split) == sum(len(s) for s in split):
            break
        faces = [t for group in split for t in group]
        _flip_to_delaunay(points, faces, frozen)
    return np.array(new, dtype=np.float64).reshape(-1, 3), np.array(faces, dtype=np.int64)


def fair(verts: np.ndarray, faces: np.ndarray, free: np.ndarray) -> np.ndarray:
    """``verts`` with the ``free`` vertices moved to minimise ``‖L x‖²`` (uniform Laplacian), the rest fixed.

    Args:
        verts: ``(n, 3)`` positions; faces: ``(m, 3)`` the whole mesh, lids included.
        free: ``(q,)`` indices of the vertices to place.
    """
    n = verts.shape[0]
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adj = ((adj + adj.T) > 0).astype(np.float64)
    degree = np.asarray(adj.sum(axis=1)).ravel()
    L = sp.diags(degree) - adj
    L2 = (L @ L).tocsr()
    fixed = np.setdiff1d(np.arange(n), free)
    out = verts.copy()
    A = L2[free][:, free].tocsc()
    rhs = -(L2[free][:, fixed] @ verts[fixed])
    out[free] = sla.splu(A).solve(rhs)
    return out
