"""Closing a hole like the surface around it: a lid refined to the local edge length and faired.

A hole closed by triangles between its boundary vertices alone is a flat lid of a few long
triangles: on a limb or a curved flank it cuts the geodesics short and shifts the spectrum. After
Liepa ("Filling holes in meshes", SGP 2003), a lid (:func:`fill_holes`) is

1. **refined** (:func:`split_round`): a triangle whose centroid lies farther than ``sqrt(2)``
   times the local edge length ``σ`` from its corners is split at the centroid (``σ`` is the mean
   boundary edge length at a boundary vertex, the mean of the corners' at a new one), and the
   lid's inner edges are flipped to be Delaunay: the new triangles get the size of their
   neighbours;
2. **faired** (:func:`fair`): the new vertices minimise the squared Laplacian ``‖L x‖²`` (uniform,
   or cotangent with the lumped mass) with every old vertex fixed, i.e. solve
   ``(L²)_{new,new} x_new = −(L²)_{new,old} x_old``: a thin-plate surface that continues the
   curvature of the ring around the hole.

Unlike Liepa, who refines once and fairs once, the two alternate from a fan around one new
vertex, each refinement measuring the faired lid, so a lid over a curved hole grows to the area it
bulges into (see :func:`fill_holes`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from .geometry import (edge_keys, edge_sides, face_edges, interior_edge_sides, unique_edges, unique_values,
                       vertex_adjacency)
from .spectral.laplacian import cotangent_laplacian

#: Rounds of fairing and splitting at most (each split triples a triangle). A 122-vertex hole
#: (a 40-degree cap of a 10k-vertex icosphere) got 1415 new vertices in 10 rounds, 1417 in 30.
MAX_REFINE_ROUNDS = 10
#: Delaunay flip sweeps per round at most.
MAX_FLIP_SWEEPS = 20


def _angles(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(e,)`` the angle at ``p`` of each triangle ``(p, a, b)`` (rows of ``(e, 3)`` positions)."""
    u, v = a - p, b - p
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=1), (u * v).sum(axis=1))


def _flip_to_delaunay(verts: np.ndarray, tris: np.ndarray, frozen: np.ndarray) -> np.ndarray:
    """``tris (t, 3)`` with their inner edges flipped until each is locally Delaunay.

    ``frozen`` (sorted :func:`~torch_fmaps.geometry.edge_keys`) holds the edges that must not
    appear or change: the holes' boundaries and every mesh edge among their vertices (a flip
    creating one would make it non-manifold), and the edges of lids left alone. Each sweep flips,
    at once, every non-Delaunay edge that is the first such edge of both its triangles.
    """
    tris = tris.copy()
    for _ in range(MAX_FLIP_SWEEPS):
        edges, edge_id, counts = face_edges(tris)
        _, s1, s2 = interior_edge_sides(edge_id, counts)  # flat 3 * face + i, face order
        # side i of a triangle runs from corner i + 1 to corner i + 2, opposite corner i
        t1, i1, t2, i2 = s1 // 3, s1 % 3, s2 // 3, s2 % 3
        a, b, c, d = tris[t1, (i1 + 1) % 3], tris[t1, (i1 + 2) % 3], tris[t1, i1], tris[t2, i2]
        cd = edge_keys(c, d)
        flip = (c != d) & ~np.isin(edge_keys(a, b), frozen) & ~np.isin(cd, edge_keys(*edges.T)) \
            & ~np.isin(cd, frozen)
        flip &= _angles(verts[c], verts[a], verts[b]) + _angles(verts[d], verts[a], verts[b]) > np.pi + 1e-12
        cand = np.flatnonzero(flip)
        if not cand.size:
            break
        rank = np.arange(cand.size)
        lowest = np.full(tris.shape[0], cand.size)
        np.minimum.at(lowest, t1[cand], rank)
        np.minimum.at(lowest, t2[cand], rank)
        take = cand[(lowest[t1[cand]] == rank) & (lowest[t2[cand]] == rank)]
        take = take[np.sort(np.unique(cd[take], return_index=True)[1])]  # no edge made twice
        tris[t1[take]] = np.stack([a[take], d[take], c[take]], axis=1)  # the winding kept: (a, b, c) -> (a, d, c)
        tris[t2[take]] = np.stack([b[take], c[take], d[take]], axis=1)  # (b, a, d) -> (b, c, d)
    return tris


def split_round(verts: np.ndarray, sigma: np.ndarray, tris: np.ndarray,
                frozen: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One round of Liepa's refinement of lid triangles: flip to Delaunay, split at centroids.

    A triangle is split at its centroid when the centroid lies farther than ``sqrt(2)`` times the
    local edge length ``σ`` from each of its corners (``σ`` of the corner, and the corners' mean).

    Args:
        verts: ``(n, 3)`` positions; sigma: ``(n,)`` local edge lengths (read at the lids' vertices).
        tris: ``(t, 3)`` the lids' triangles; the new vertices are numbered from ``n`` on.
        frozen: edges that must not appear or be flipped (see :func:`_flip_to_delaunay`).

    Returns:
        ``(t', 3)`` the refined triangles, ``(t',)`` the row of ``tris`` each comes from (the last
        ``q`` are the rows split, new vertex ``n + j`` the centroid of the ``j``-th), and ``(q, 3)``
        the new vertices (centroids) with ``(q,)`` their ``σ``.
    """
    tris = _flip_to_delaunay(verts, tris, frozen)
    centre = verts[tris].mean(axis=1)
    s = sigma[tris].mean(axis=1)
    far = np.sqrt(2.0) * np.linalg.norm(centre[:, None] - verts[tris], axis=2)
    is_split = ((far > s[:, None]) & (far > sigma[tris])).all(axis=1)
    split, kept = np.flatnonzero(is_split), np.flatnonzero(~is_split)
    w = verts.shape[0] + np.arange(split.size)
    a, b, c = tris[split].T
    refined = np.concatenate([tris[kept], np.stack([a, b, w], 1), np.stack([b, c, w], 1), np.stack([c, a, w], 1)])
    return refined, np.concatenate([kept, np.tile(split, 3)]), centre[split], s[split]


def fair(verts: np.ndarray, faces: np.ndarray, free: np.ndarray, *, cotan: bool = False) -> np.ndarray:
    """``verts`` with the ``free`` vertices moved to minimise ``‖L x‖²``, the rest fixed.

    ``L`` is the uniform (umbrella) Laplacian, or with ``cotan`` the cotangent Laplacian of the
    current positions with the lumped mass (``‖L x‖² = xᵀ W M⁻¹ W x``, the discrete thin-plate
    energy, which does not depend on how finely the lid is meshed). Only the rows of the free
    vertices are formed (``L[free] @ L``, from the faces of the free vertices and their ring), so
    the cost is that of the lids, not of the mesh (about 0.017 s for TOSCA_fullres david0's 112 new
    vertices at 52.6k, where the whole ``L @ L`` took 1.6 s).

    Where a degenerate triangle leaves the cotangent system singular or non-finite, the uniform
    one is solved instead.

    Args:
        verts: ``(n, 3)`` positions; faces: ``(m, 3)`` the whole mesh, lids included.
        free: ``(q,)`` indices of the vertices to place.
    """
    n = verts.shape[0]
    near = np.zeros(n, dtype=bool)
    near[free] = True
    near[faces[near[faces].any(axis=1)]] = True  # the free vertices and their ring
    local = faces[near[faces].any(axis=1)]  # every face of those: L's rows on ``near`` are exact
    if cotan:
        with np.errstate(divide="ignore", invalid="ignore"):
            W, mass = cotangent_laplacian(verts, local)
        inv_mass = np.divide(1.0, mass, out=np.zeros(n), where=mass > 0)
        rows = (W[free] @ sp.diags(inv_mass) @ W).tocsc()
    else:
        adj = vertex_adjacency(unique_edges(local)[0], n)
        L = (sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj).tocsr()
        rows = (L[free] @ L).tocsc()  # (q, n): the free rows of L² (L is symmetric)
    held = verts.copy()
    held[free] = 0.0
    out = verts.copy()
    try:
        out[free] = sla.splu(rows[:, free].tocsc()).solve(-(rows @ held))
    except RuntimeError:  # singular: a degenerate lid triangle made the cotangent weights meaningless
        out[free] = np.nan
    if cotan and not np.isfinite(out[free]).all():
        return fair(verts, faces, free)  # the uniform thin plate needs no geometry
    return out


class _Rows:
    """Rows of an ``(m, 3)`` int array as lists, converted when first read (the walk reads only the
    faces along the boundary; converting a whole 100k-face mesh took 0.43 s)."""

    def __init__(self, array: np.ndarray) -> None:
        self.array, self.rows = array, {}

    def __getitem__(self, i: int) -> list[int]:
        row = self.rows.get(i)
        if row is None:
            row = self.rows[i] = self.array[i].tolist()
        return row


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Boundary loops ``[(L,), ...]``, each simple and ordered along its faces' half-edges.

    The boundary is walked edge by edge, turning about each vertex through its faces to the next
    boundary edge, so a vertex where the boundary passes twice (two holes touching at a corner,
    or one hole pinched: common in scans) is handled: the walk is cut there into simple loops, and
    filling them all closes the disc around that vertex. The walk does not need a consistent
    winding; a loop runs the way its first edge's face goes. ``faces``: ``(m, 3)``, no edge of more
    than two faces on the boundary (a boundary through one is left out).
    """
    return _walk_boundary(faces, *face_edges(faces))


def _walk_boundary(faces: np.ndarray, edges: np.ndarray, edge_id: np.ndarray, counts: np.ndarray) -> list[np.ndarray]:
    """:func:`boundary_loops` from the faces' :func:`~torch_fmaps.geometry.face_edges`."""
    on_boundary = counts == 1
    if not on_boundary.any():
        return []
    sides_of, first = edge_sides(edge_id, counts)
    faces_of = sides_of // 3  # the faces of edge e: ``faces_of[first[e] : first[e] + counts[e]]``
    tri, sides = _Rows(faces), _Rows(edge_id)  # side i of a face is opposite its corner i

    def turn(face: int, edge: int, v: int) -> tuple[int, int] | None:
        """The boundary edge reached from ``edge`` (of ``face``, at ``v``) by turning about ``v``;
        ``None`` past an edge of more than two faces (the way on is ambiguous)."""
        for _ in range(len(faces)):
            corner = tri[face].index(v)
            edge = next(e for i, e in enumerate(sides[face]) if i != corner and e != edge)
            if counts[edge] != 2:
                return (face, edge) if counts[edge] == 1 else None
            a = faces_of[first[edge]]
            face = int(faces_of[first[edge] + 1]) if a == face else int(a)
        return None

    seen = np.zeros(len(edges), dtype=bool)
    loops = []
    for start in np.flatnonzero(on_boundary).tolist():
        if seen[start]:
            continue
        face = int(faces_of[first[start]])
        u, w = edges[start].tolist()
        f = tri[face]
        if f[(f.index(u) + 1) % 3] != w:  # run the way the face goes
            u, w = w, u
        walk, edge = [u], start
        while not seen[edge]:
            seen[edge] = True
            walk.append(w)
            step = turn(face, edge, w)
            if step is None:
                break
            face, edge = step
            w = int(edges[edge, 0] + edges[edge, 1] - w)
        if step is None or walk[-1] != u:
            continue  # a boundary through non-manifold edges: left open
        walk.pop()  # back at u
        # cut the closed walk into simple loops where it passes a vertex again
        stack: list[int] = []
        where: dict[int, int] = {}
        for v in walk:
            if v in where:
                cut = where[v]
                loop = stack[cut:]
                for x in loop[1:]:
                    del where[x]
                del stack[cut + 1:]
                if len(loop) >= 3:
                    loops.append(np.array(loop))
            else:
                where[v] = len(stack)
                stack.append(v)
        if len(stack) >= 3:
            loops.append(np.array(stack))
    return loops


def _collinear(points: np.ndarray) -> bool:
    """Whether the ``(L, 3)`` points lie on a line (the slit a dropped zero-area face leaves: no lid has area)."""
    spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return bool(spread[1] <= 1e-6 * spread[0])


def fan(loop: np.ndarray, centre: int) -> np.ndarray:
    """``(L, 3)`` triangles closing a boundary loop around one new vertex ``centre``, oriented
    against the loop like the faces around it (each boundary edge is used once each way)."""
    return np.stack([np.roll(loop, -1), loop, np.full_like(loop, centre)], axis=1)


def fill_holes(verts: np.ndarray, faces: np.ndarray,
               max_perimeter: float) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Close every boundary loop shorter than ``max_perimeter``: refined, faired lids.

    A loop of three vertices gets its triangle. A longer one starts as a :func:`fan` around a new
    vertex, and rounds of fairing (:func:`fair`) and refining (:func:`split_round`, at the faired
    positions) alternate until a round splits none of its triangles, lid by lid. Refining
    a flat lid once, as Liepa does, is not enough where the hole is curved: a hole on a leg or a
    flank has a saddle-shaped boundary, its flat lid is a strip of slivers that never split (a
    1 % hole on TOSCA_r cat0 got no new vertex and 40 % of the area it had lost); faired, the lid
    bulges like the surface around it, its triangles grow and split in turn. The first fairing
    uses the uniform Laplacian (the fan's geometry is not yet a surface's), the later ones the
    cotangent Laplacian of the current lid: the umbrella's thin plate grows with its vertex count,
    and alternated with refinement it ballooned out of TOSCA_fullres david0's mouth.

    Returns:
        The vertices (the input's, then the lids' new ones), the faces (the input's, then the
        lids'), and the sizes (boundary vertices) of the loops filled.
    """
    e, edge_id, counts = face_edges(faces)

    def loop_edges(loop: np.ndarray) -> np.ndarray:
        """``(L,)`` edge lengths along a loop, edge ``i`` ending at ``loop[i]``."""
        return np.linalg.norm(verts[loop] - verts[np.roll(loop, 1)], axis=1)

    loops = [lp for lp in _walk_boundary(faces, e, edge_id, counts)
             if loop_edges(lp).sum() <= max_perimeter and not _collinear(verts[lp])]
    if not loops:
        return verts, faces, []
    on_loop = np.zeros(verts.shape[0], dtype=bool)
    on_loop[np.concatenate(loops)] = True
    frozen = unique_values(edge_keys(*e[on_loop[e].all(1)].T))  # mesh edges among boundary vertices
    n_input = verts.shape[0]
    sigma = np.full(n_input, np.nan)
    tris = []  # each lid's triangles
    for loop in loops:
        edge = loop_edges(loop)
        sigma[loop] = 0.5 * (edge + np.roll(edge, -1))
        if loop.size == 3:
            tris.append(loop[None, ::-1])
        else:
            tris.append(fan(loop, verts.shape[0]))
            verts = np.concatenate([verts, verts[loop].mean(axis=0, keepdims=True)])
            sigma = np.append(sigma, edge.mean())
    lid_of = np.concatenate([np.full(len(t), i) for i, t in enumerate(tris)])  # (t,) lid of each triangle
    tris = np.concatenate(tris).astype(np.int64)
    # A lid is refined until a round of its own splits nothing, then left alone until the last
    # fairing: each lid is what its hole would get alone (others do not add rounds to it), and
    # only the lids still growing are faired, flipped and split, all of them at once (58 small
    # holes cut from TOSCA_fullres david0: 2.5 s for the fill one lid at a time, every lid
    # every round; 1.1 s for the growing ones only, one at a time; 0.4 s now).
    active = np.arange(len(loops))
    for round_ in range(MAX_REFINE_ROUNDS):
        growing = np.isin(lid_of, active)
        free = unique_values(tris[growing])
        free = free[free >= n_input]  # the new vertices of the growing lids (lids share no new vertex)
        if free.size:
            verts = fair(verts, np.concatenate([faces, tris]), free, cotan=round_ > 0)
        left = tris[~growing]
        refined, source, new, new_sigma = split_round(
            verts, sigma, tris[growing], np.union1d(frozen, edge_keys(left, left[:, [1, 2, 0]]).ravel()))
        refined_lid = lid_of[growing][source]
        active = unique_values(refined_lid[source.size - new.shape[0]:])  # the lids that split
        tris, lid_of = np.concatenate([left, refined]), np.concatenate([lid_of[~growing], refined_lid])
        verts, sigma = np.concatenate([verts, new]), np.concatenate([sigma, new_sigma])
        if not active.size:
            break
    tris = tris[np.argsort(lid_of, kind="stable")]  # lid by lid
    all_faces = np.concatenate([faces, tris])
    if verts.shape[0] > n_input:
        verts = fair(verts, all_faces, np.arange(n_input, verts.shape[0]), cotan=True)
    return verts, all_faces, [lp.size for lp in loops]
