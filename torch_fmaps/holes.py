"""Closing a hole like the surface around it: triangulate, refine to the local edge length, fair.

A hole closed by triangles between its boundary vertices alone (:func:`ear_clip`, over the loops
of :func:`boundary_loops`) is a flat lid of a few long triangles: on a limb or a curved flank it
cuts the geodesics short and shifts the spectrum. After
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

from .geometry import face_edges, unique_edges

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
    e, _ = unique_edges(faces)
    adj = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n))
    L = (sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj).tocsr()
    rows = (L[free] @ L).tocsc()  # (q, n): the free rows of L² (L is symmetric)
    held = verts.copy()
    held[free] = 0.0
    out = verts.copy()
    out[free] = sla.splu(rows[:, free].tocsc()).solve(-(rows @ held))
    return out


def boundary_loops(faces: np.ndarray, n: int) -> list[np.ndarray]:
    """Boundary loops ``[(L,), ...]``, each ordered along its faces' half-edges.

    Loops through a vertex with two outgoing boundary half-edges (two holes touching) are left out.
    """
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])  # oriented, side-major
    _, edge_id, counts = face_edges(faces)  # edge_id's columns are the sides (1, 2), (2, 0), (0, 1)
    boundary = half[counts[edge_id[:, [2, 0, 1]].T.ravel()] == 1]
    nxt = -np.ones(n, dtype=np.int64)
    nxt[boundary[:, 0]] = boundary[:, 1]
    pinched = np.bincount(boundary[:, 0], minlength=n) > 1
    seen = np.zeros(n, dtype=bool)
    loops = []
    for start in boundary[:, 0].tolist():
        loop, v, ok = [], start, True
        while v >= 0 and not seen[v]:
            seen[v] = True
            ok = ok and not pinched[v]
            loop.append(v)
            v = int(nxt[v])
        if ok and v == start and loop:
            loops.append(np.array(loop))
    return loops


def ear_clip(verts: np.ndarray, loop: np.ndarray, edges: set[tuple[int, int]]) -> np.ndarray | None:
    """``(L - 2, 3)`` triangles closing a boundary loop without new vertices, or ``None``.

    Ear clipping: each step cuts the ear whose new edge is shortest, among ears whose new edge is
    not an edge already (that would be non-manifold) and whose triangle has area; the triangles
    are oriented against the loop, like the faces around it.
    """
    ring = list(loop.tolist())
    scale = float(np.mean(np.linalg.norm(verts[ring] - verts[np.roll(ring, 1)], axis=1))) ** 2
    tris = []
    while len(ring) > 3:
        p = verts[ring]
        before, after = np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)
        cost = np.linalg.norm(after - before, axis=1)
        area = np.linalg.norm(np.cross(p - before, after - before), axis=1)
        cost[area <= 1e-8 * scale] = np.inf
        while True:
            i = int(np.argmin(cost))
            if not np.isfinite(cost[i]):
                return None
            a, b = ring[i - 1], ring[(i + 1) % len(ring)]
            if (min(a, b), max(a, b)) not in edges:
                break
            cost[i] = np.inf
        tris.append((b, ring[i], a))
        edges.add((min(a, b), max(a, b)))
        del ring[i]
    tri = np.array(ring)
    if np.linalg.norm(np.cross(*(verts[tri[1:]] - verts[tri[0]]))) <= 1e-8 * scale:
        return None
    tris.append((ring[2], ring[1], ring[0]))
    return np.array(tris, dtype=np.int64)


def fill_holes(verts: np.ndarray, faces: np.ndarray,
                max_perimeter: float) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Close every boundary loop shorter than ``max_perimeter``: ear-clipped, refined and faired lids.

    Returns:
        The vertices (the input's, then the lids' new ones), the faces (the input's, then the
        lids'), and the sizes (boundary vertices) of the loops filled.
    """
    loops = [lp for lp in boundary_loops(faces, verts.shape[0])
             if np.linalg.norm(verts[lp] - verts[np.roll(lp, 1)], axis=1).sum() <= max_perimeter]
    if not loops:
        return verts, faces, []
    on_loop = np.zeros(verts.shape[0], dtype=bool)
    on_loop[np.concatenate(loops)] = True
    e, _ = unique_edges(faces)
    edges = set(map(tuple, e[on_loop[e].all(1)].tolist()))
    frozen = set(edges)  # the mesh's own edges among boundary vertices: never flipped or duplicated
    lids, filled, n_input = [faces], [], verts.shape[0]
    for loop in loops:
        tris = ear_clip(verts, loop, edges)
        if tris is None:
            continue
        new, tris = refine_patch(verts, loop, tris, frozen)
        verts = np.concatenate([verts, new])
        lids.append(tris)
        filled.append(loop.size)
    faces = np.concatenate(lids)
    if verts.shape[0] > n_input:
        verts = fair(verts, faces, np.arange(n_input, verts.shape[0]))
    return verts, faces, filled
