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

import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

#: Split rounds at most (each at least triples the triangles it splits; 10 is far more than a
#: hole of a few hundred boundary vertices needs).
MAX_REFINE_ROUNDS = 10
#: Delaunay flip sweeps per round at most.
MAX_FLIP_SWEEPS = 20


def _opposite_angle(p, a, b) -> float:
    """The angle at ``p`` of the triangle ``(p, a, b)`` (3-sequences of floats; plain Python, as the
    lids are small and numpy's per-call overhead would dominate)."""
    u = (a[0] - p[0], a[1] - p[1], a[2] - p[2])
    v = (b[0] - p[0], b[1] - p[1], b[2] - p[2])
    cross = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
    return math.atan2(math.sqrt(cross[0] ** 2 + cross[1] ** 2 + cross[2] ** 2),
                      u[0] * v[0] + u[1] * v[1] + u[2] * v[2])


def _flip_to_delaunay(points: dict, tris: list[list[int]], frozen: set[tuple[int, int]]) -> None:
    """Flip the lid's inner edges (in place) until each is locally Delaunay.

    ``frozen`` holds the edges that must not appear or change: the hole's boundary and every edge
    of the mesh among its boundary vertices (a flip creating one would make it non-manifold). Each
    sweep flips every non-Delaunay edge whose two triangles no earlier flip of the sweep touched.
    """
    for _ in range(MAX_FLIP_SWEEPS):
        where: dict[tuple[int, int], list[int]] = {}
        for t, tri in enumerate(tris):
            for i in range(3):
                a, b = tri[i], tri[(i + 1) % 3]
                where.setdefault((min(a, b), max(a, b)), []).append(t)
        touched: set[int] = set()
        created: set[tuple[int, int]] = set()
        for (a, b), ts in where.items():
            if len(ts) != 2 or (a, b) in frozen or ts[0] in touched or ts[1] in touched:
                continue
            t1, t2 = ts
            c = next(v for v in tris[t1] if v not in (a, b))
            d = next(v for v in tris[t2] if v not in (a, b))
            cd = (min(c, d), max(c, d))
            if c == d or cd in where or cd in created or cd in frozen:
                continue
            if _opposite_angle(points[c], points[a], points[b]) + _opposite_angle(points[d], points[a], points[b]) \
                    <= math.pi + 1e-12:
                continue
            # keep the orientation: t1 runs a -> b (then c) or b -> a
            i = tris[t1].index(a)
            first, second = (a, b) if tris[t1][(i + 1) % 3] == b else (b, a)
            tris[t1] = [first, d, c]
            tris[t2] = [second, c, d]
            touched.update(ts)
            created.add(cd)
        if not touched:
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
    points = {v: tuple(verts[v].tolist()) for v in ring}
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
                points[w], sigma[w] = tuple(centre.tolist()), s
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

    Only the rows of the free vertices of ``L²`` are formed (``L[free] @ L``: their 2-ring), so
    the cost is that of the lids, not of the mesh (0.02 s for TOSCA_fullres david0's 74 new vertices
    at 52.6k, where the whole ``L @ L`` took 1.6 s).

    Args:
        verts: ``(n, 3)`` positions; faces: ``(m, 3)`` the whole mesh, lids included.
        free: ``(q,)`` indices of the vertices to place.
    """
    n = verts.shape[0]
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    adj = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    adj.data[:] = 1.0  # repeated half-edges summed: one entry per neighbour
    L = (sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj).tocsr()
    rows = (L[free] @ L).tocsc()  # (q, n): the free rows of L² (L is symmetric)
    held = verts.copy()
    held[free] = 0.0
    out = verts.copy()
    out[free] = sla.splu(rows[:, free].tocsc()).solve(-(rows @ held))
    return out
