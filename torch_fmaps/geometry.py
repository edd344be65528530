"""Small numpy helpers on triangle meshes given as ``(verts, faces)`` arrays (shared by all modules)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def face_cross(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(m, 3)`` cross products of two edges of each face (twice the area times the normal)."""
    tri = verts[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def surface_area(verts: np.ndarray, faces: np.ndarray) -> float:
    """Total area of a mesh ``(n, 3)``, ``(m, 3)``."""
    return 0.5 * float(np.linalg.norm(face_cross(verts, faces), axis=1).sum())


def vertex_normals(verts: np.ndarray, faces: np.ndarray, unit: bool = True) -> np.ndarray:
    """``(n, 3)`` area-weighted vertex normals (each face's cross product summed at its corners),
    unit length unless ``unit=False``; the face winding sets the side."""
    face_n = face_cross(verts, faces)
    normals = np.zeros_like(verts)
    for c in range(3):
        np.add.at(normals, faces[:, c], face_n)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30) if unit else normals


def unique_values(a: np.ndarray) -> np.ndarray:
    """The distinct values of an integer array, sorted (``np.unique(a)``, flattened), by a sort.

    numpy 2.3+ answers a bare ``np.unique`` by hashing, which on a mesh's int64 keys is about 20x
    slower than sorting: 101 ms against 4.3 ms for the 314k directed-edge keys of a 52.6k-vertex
    mesh, and ``match`` asks for many such sets while it checks and repairs a mesh.
    """
    flat = np.sort(np.asarray(a).ravel())
    if flat.size == 0:
        return flat
    return flat[np.concatenate([[True], flat[1:] != flat[:-1]])]


#: Undirected edge keys are ``min * EDGE_KEY + max`` (vertex indices below 2**31).
EDGE_KEY = np.int64(1) << 31


def edge_keys(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(e,)`` int64 keys of the undirected edges ``(a[i], b[i])``: equal keys, the same edge; the
    keys sort as the ``(min, max)`` pairs do."""
    return np.minimum(a, b).astype(np.int64) * EDGE_KEY + np.maximum(a, b)


def face_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The undirected edges of ``faces`` ``(m, 3)`` and which face side uses which.

    Returns:
        ``edges (e, 2)`` sorted pairs in increasing order, ``edge_id (m, 3)`` the edge of each
        face side (side ``i`` is the one opposite corner ``i``: ``(1, 2), (2, 0), (0, 1)``), and
        ``counts (e,)`` the number of face sides on each edge (1: boundary, > 2: non-manifold).
    """
    m = faces.shape[0]
    keys = edge_keys(faces[:, [1, 2, 0]], faces[:, [2, 0, 1]])  # (m, 3): 1-D keys sort fast
    unique, edge_id, counts = np.unique(keys.ravel(), return_inverse=True, return_counts=True)
    return np.stack([unique // EDGE_KEY, unique % EDGE_KEY], axis=1), edge_id.reshape(m, 3), counts


def edge_sides(edge_id: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each edge of :func:`face_edges` is used: the face sides of edge ``e`` are
    ``sides[first[e] : first[e] + counts[e]]``, in face order, as flat indices ``3 * face + i``
    (side ``i`` of a face is opposite its corner ``i``)."""
    return np.argsort(edge_id.ravel(), kind="stable"), np.concatenate([[0], np.cumsum(counts)[:-1]])


def interior_edge_sides(edge_id: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The edges of :func:`face_edges` with exactly two faces and the two face sides on each:
    ``inner (e2,)`` edge indices, ``side_a, side_b (e2,)`` flat side indices ``3 * face + i``, in
    face order (``side // 3`` is the face)."""
    sides, first = edge_sides(edge_id, counts)
    inner = np.flatnonzero(counts == 2)
    return inner, sides[first[inner]], sides[first[inner] + 1]


def unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges ``(e, 2)`` (sorted pairs) and the number of faces using each ``(e,)``."""
    edges, _, counts = face_edges(faces)
    return edges, counts


def midpoint_refine(verts: np.ndarray, faces: np.ndarray, marked: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Midpoint refinement of the ``marked`` faces ``(m,)`` bool (default: every face), red-green.

    Every edge of a marked face gets a vertex at its middle; a face with two such edges gets its
    third too (repeated until none is left), so each face has 0, 1 or 3 split sides. Three: its
    three corner triangles and the middle one (red); one: two triangles through the midpoint and
    the opposite corner (green), so the mesh stays conforming. The surface is the same, only
    finer; the input's vertices come first, in order, and windings are kept.

    Returns:
        ``verts (n + s, 3)``, ``faces``, and ``ends (s, 2)``: new vertex ``n + i`` is the middle of
        the edge ``ends[i]``.
    """
    edges, edge_id, _ = face_edges(faces)
    split = np.zeros(edges.shape[0], dtype=bool)
    split[edge_id[slice(None) if marked is None else marked].ravel()] = True
    while True:
        n_split = split[edge_id].sum(axis=1)
        closing = n_split == 2
        if not closing.any():
            break
        split[edge_id[closing].ravel()] = True
    ends = edges[split]
    mid = np.full(edges.shape[0], -1, dtype=np.int64)
    mid[split] = verts.shape[0] + np.arange(ends.shape[0])
    m = mid[edge_id]  # (m, 3): the midpoint of the side opposite each corner, or -1
    a, b, c = faces.T
    red = n_split == 3
    ma, mb, mc = m[red].T
    pieces = [faces[n_split == 0], np.stack([a[red], mc, mb], 1), np.stack([mc, b[red], ma], 1),
              np.stack([mb, ma, c[red]], 1), np.stack([ma, mb, mc], 1)]
    for side in range(3):  # green: the split side is opposite corner ``side``
        g = (n_split == 1) & (m[:, side] >= 0)
        corner, nxt, prv = faces[g, side], faces[g, (side + 1) % 3], faces[g, (side + 2) % 3]
        pieces += [np.stack([corner, nxt, m[g, side]], 1), np.stack([corner, m[g, side], prv], 1)]
    new_verts = np.concatenate([verts, 0.5 * (verts[ends[:, 0]] + verts[ends[:, 1]])])
    return new_verts, np.concatenate(pieces).astype(faces.dtype), ends


def vertex_adjacency(edges: np.ndarray, n: int, weights: np.ndarray | None = None) -> sp.csr_matrix:
    """``(n, n)`` symmetric adjacency of the undirected ``edges (e, 2)`` (e.g. :func:`unique_edges`):
    0/1, or ``weights (e,)`` (edge lengths: a graph for Dijkstra)."""
    a, b = edges[:, 0], edges[:, 1]
    w = np.ones(len(edges)) if weights is None else weights
    return sp.csr_matrix((np.r_[w, w], (np.r_[a, b], np.r_[b, a])), shape=(n, n))


def random_rotation(rng: np.random.Generator, axis: int | None = None) -> np.ndarray:
    """A random proper ``(3, 3)`` rotation: uniform over SO(3) (QR of a Gaussian matrix with the
    sign fix), or by a uniform angle about coordinate ``axis`` (0, 1, 2) when one is given."""
    if axis is None:
        q, r = np.linalg.qr(rng.standard_normal((3, 3)))
        q = q * np.sign(np.diag(r))
        if np.linalg.det(q) < 0:
            q[:, 0] = -q[:, 0]
        return q
    angle = rng.uniform(0.0, 2 * np.pi)
    c, s = np.cos(angle), np.sin(angle)
    i, j = [a for a in range(3) if a != axis]
    rot = np.eye(3)
    rot[i, i], rot[i, j], rot[j, i], rot[j, j] = c, -s, s, c
    return rot


def face_components(faces: np.ndarray) -> np.ndarray:
    """``(m,)`` connected-component label of each face, through shared *edges*.

    Two pieces that touch at a single vertex are two components, not one: a surface pinched to a
    point has no Laplacian that a functional map can use across the pinch (a 1 % hole cut
    around TOSCA_r victoria2's limb left it attached to the body at one vertex; with both sides
    closed by lids, that vertex joined two closed surfaces). :mod:`torch_fmaps.prepare` keeps the
    largest of these; the damage generator counts pieces the same way. The graph links each face
    to its three edges (faces ``0..m-1``, edges ``m..``), so it is ``O(m)``.
    """
    m = faces.shape[0]
    _, edge_id, _ = face_edges(faces)
    rows = np.repeat(np.arange(m), 3)
    graph = sp.coo_matrix((np.ones(3 * m, dtype=np.int8), (rows, m + edge_id.ravel())),
                          shape=(m + int(edge_id.max()) + 1,) * 2)
    return sp.csgraph.connected_components(graph, directed=False)[1][:m]


def genus(faces: np.ndarray, n_boundary_loops: int | None = None) -> int:
    """The genus of one connected, edge-manifold surface ``faces (m, 3)``, from its Euler
    characteristic ``V − E + F = 2 − 2g − b`` (unreferenced vertices not counted). A handle (two
    parts grown together where they touched, as scans merge limbs) adds one.

    ``n_boundary_loops``: ``b``, e.g. ``len(holes.boundary_loops(faces))``; ``None`` counts the
    connected pieces of the boundary edges instead (``O(m log m)``, no walk; a boundary pinched at
    a vertex is one piece there, two loops for the walk).
    """
    edges, counts = unique_edges(faces)
    if n_boundary_loops is None:
        border = edges[counts == 1]
        n_boundary_loops = 0
        if border.size:
            ends = unique_values(border)
            local = np.searchsorted(ends, border)
            graph = sp.coo_matrix((np.ones(len(border)), (local[:, 0], local[:, 1])), shape=(ends.size,) * 2)
            n_boundary_loops = sp.csgraph.connected_components(graph, directed=False)[0]
    chi = unique_values(faces).size - edges.shape[0] + faces.shape[0]
    return (2 - chi - n_boundary_loops) // 2


def consistently_wound(faces: np.ndarray, n: int) -> bool:
    """Whether no directed edge of ``faces (m, 3)`` (vertices below ``n``) occurs twice: every two
    faces sharing an edge traverse it in opposite directions."""
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    return unique_values(directed[:, 0] * n + directed[:, 1]).size == directed.shape[0]
