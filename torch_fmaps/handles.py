"""Cutting the handles that topological noise adds: where a scan merged two touching parts.

A scan merges a hand resting on a thigh or an arm against the torso into one surface: a handle
(one more genus) that the shape does not have. It changes the Laplacian's spectrum, and the
functional map with it (:func:`torch_fmaps.synthetic.damage.add_contact` on 12 TOSCA_r pairs:
strict error ×100 2.33 -> 5.29, and 3.34 cut; on 7 Anny pairs at 20k-50k vertices 0.83 -> 4.92,
and 0.89 cut). Such a handle has a short *meridian*, the loop around the bridge; cutting the
surface along it (:func:`cut_loop`) gives two boundary loops that
:func:`torch_fmaps.holes.fill_holes` closes, and the surface is the shape's own again.

The meridian is found as the shortest loop of a greedy homotopy basis (Erickson & Whittlesey,
"Greedy optimal homotopy and homology generators", SODA 2005; :func:`handle_loops`): a
shortest-path tree ``T`` from a root vertex, a maximum spanning tree ``C*`` of the dual graph of
the edges not in ``T`` (each weighted by the length of the loop it closes through the root), and
the ``2g`` edges in neither close the basis loops. Each is shortened to the cycle below the
lowest common ancestor of its ends (a root far from the handle adds the way there and back). A
basis rooted on the meridian finds it exactly, so bases are rooted along the loops of a first one,
which cross every meridian (:func:`shortest_handle_loop`). Every
basis loop is non-separating (it is non-trivial in homology), so a cut removes one handle and
keeps one component. Open boundaries count as capped (each boundary loop is one node of the dual
graph), so loops around holes are not handles. A basis is a Dijkstra and a spanning tree,
``O(n log n)``; a search takes up to ``1 + 2g (12 + 64)`` of them, only on a surface whose Euler
characteristic says it has a handle (a 5k mesh 0.25 s, a 52.6k one 2.8 s).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra, minimum_spanning_tree

from .geometry import edge_keys, edge_sides, face_edges, genus, unique_values, vertex_adjacency

#: Handles whose shortest loop is at most this times sqrt(surface area) are cut by default. The
#: contact damage's loops measure 0.05-0.13 on TOSCA_r shapes and 0.01-0.13 on Anny bodies at
#: 20k-50k vertices; the handle of a torus whose tube has a third of its radius measures 0.55 (a
#: tenth: 0.32; both on a 48 x 16 grid), so a shape's own, thick handles are kept.
HANDLE_CUT_MAX_LOOP = 0.3


def _boundary_nodes(edges: np.ndarray, counts: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Dual-graph links of the boundary: one node per boundary edge (``m + i``), each linked to its
    face, and the nodes of one boundary loop chained together (so a loop acts as one capped face).

    Returns:
        ``node (e,)`` the dual node on the far side of each edge (``-1`` for inner edges), and the
        ``(c, 2)`` chain links between boundary nodes.
    """
    node = np.full(edges.shape[0], -1, dtype=np.int64)
    border = np.flatnonzero(counts == 1)
    node[border] = m + np.arange(border.size)
    if not border.size:
        return node, np.empty((0, 2), dtype=np.int64)
    # boundary edges sharing a vertex belong to one loop: link each to the next one at its vertices
    ends = np.concatenate([edges[border, 0], edges[border, 1]])
    owner = np.concatenate([border, border])
    order = np.argsort(ends, kind="stable")
    ends, owner = ends[order], owner[order]
    same = ends[1:] == ends[:-1]
    chain = np.stack([node[owner[:-1][same]], node[owner[1:][same]]], axis=1)
    return node, chain


class _Surface:
    """A surface's edge graph and dual graph, built once for many greedy bases (:meth:`loops`)."""

    def __init__(self, verts: np.ndarray, faces: np.ndarray):
        n, m = verts.shape[0], faces.shape[0]
        self.verts = verts
        self.edges, edge_id, counts = face_edges(faces)
        self.length = np.linalg.norm(verts[self.edges[:, 0]] - verts[self.edges[:, 1]], axis=1)
        self.graph = vertex_adjacency(self.edges, n, np.maximum(self.length, 1e-300))
        self.keys = edge_keys(self.edges[:, 0], self.edges[:, 1])  # sorted (face_edges sorts them)
        sides, first = edge_sides(edge_id, counts)
        face_a = sides[first] // 3
        face_b = np.where(counts == 2, sides[np.minimum(first + 1, sides.size - 1)] // 3, -1)
        node, self.chain = _boundary_nodes(self.edges, counts, m)
        self.inner = np.flatnonzero(counts <= 2)  # edges with a dual edge
        self.dual = np.stack([face_a, np.where(counts == 2, face_b, node)], axis=1)
        self.size = m + int(np.count_nonzero(counts == 1))
        dual_keys = self._dual_keys(self.dual[self.inner, 0], self.dual[self.inner, 1])
        order = np.argsort(dual_keys, kind="stable")
        self.dual_sorted, self.dual_edge = dual_keys[order], self.inner[order]

    def _dual_keys(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.minimum(a, b).astype(np.int64) * self.size + np.maximum(a, b)

    def loops(self, root: int) -> list[tuple[np.ndarray, float]]:
        """The greedy homotopy basis at ``root``, each loop shortened to a simple cycle: ``2g`` pairs
        ``(cycle (L,), length)``, the vertices of a simple non-separating cycle in order (the last
        joins the first) and its length; empty for genus 0."""
        dist, pred = dijkstra(self.graph, indices=root, return_predecessors=True)
        child = np.flatnonzero(pred >= 0)
        in_tree = np.zeros(self.edges.shape[0], dtype=bool)
        in_tree[np.searchsorted(self.keys, edge_keys(child, pred[child]))] = True
        dual = self.inner[~in_tree[self.inner]]
        loop_len = dist[self.edges[dual, 0]] + dist[self.edges[dual, 1]] + self.length[dual]
        # the maximum spanning tree, as a minimum one of (top - length) > 0, the chain links first
        top = float(loop_len.max(initial=0.0)) + 2.0
        ends = np.concatenate([self.dual[dual], self.chain])
        weight = np.concatenate([top - loop_len, np.full(self.chain.shape[0], 0.5)])
        tree = minimum_spanning_tree(sp.coo_matrix((weight, (ends[:, 0], ends[:, 1])), shape=(self.size,) * 2)).tocoo()
        taken = self._dual_keys(tree.row, tree.col)
        at = np.minimum(np.searchsorted(self.dual_sorted, taken), self.dual_sorted.size - 1)
        in_cotree = np.zeros(self.edges.shape[0], dtype=bool)
        in_cotree[self.dual_edge[at[self.dual_sorted[at] == taken]]] = True  # chain links match no edge
        left = dual[~in_cotree[dual]]
        loops = []
        for e in left.tolist():
            u, w = (int(x) for x in self.edges[e])
            up_u, up_w = _to_root(pred, u), _to_root(pred, w)
            on_w = set(up_w)
            lca = next(x for x in up_u if x in on_w)
            cycle = np.array(up_u[:up_u.index(lca) + 1] + up_w[:up_w.index(lca)][::-1], dtype=np.int64)
            loops.append((cycle, float(dist[u] + dist[w] + self.length[e] - 2.0 * dist[lca])))
        return loops


def handle_loops(verts: np.ndarray, faces: np.ndarray, root: int) -> list[tuple[np.ndarray, float]]:
    """The greedy homotopy basis at ``root`` (:meth:`_Surface.loops`) of ``faces (m, 3)``: one
    connected, edge-manifold, orientable surface (boundaries allowed), ``verts (n, 3)``."""
    return _Surface(verts, faces).loops(root)


def _to_root(pred: np.ndarray, v: int) -> list[int]:
    """The vertices from ``v`` up the shortest-path tree to its root, both included."""
    path = [v]
    while pred[path[-1]] >= 0:
        path.append(int(pred[path[-1]]))
    return path


#: :func:`shortest_handle_loop` roots a basis at this many vertices evenly spaced along a loop ...
ALONG_SAMPLES = 12
#: ... and then at most this many more, at every vertex near the samples whose loop may be short.
ALONG_MAX_ROOTS = 64


def _search_along(surface: _Surface, cycle: np.ndarray, within: float) -> tuple[np.ndarray, float]:
    """The shortest loop of bases rooted on ``cycle``'s vertices: at :data:`ALONG_SAMPLES` evenly
    spaced ones, then at every vertex within a spacing of a sample whose loop is at most ``within``
    plus twice the longest stretch of the cycle between samples (a root at the crossing with a loop
    within ``within`` has such a sample; at most :data:`ALONG_MAX_ROOTS`, the nearest first)."""
    size = cycle.size
    seen: dict[int, tuple[np.ndarray, float]] = {}

    def at(i: int) -> tuple[np.ndarray, float]:
        i %= size
        if i not in seen:
            seen[i] = min(surface.loops(int(cycle[i])), key=lambda lp: lp[1])
        return seen[i]

    step = max(1, -(-size // ALONG_SAMPLES))
    samples = list(range(0, size, step))
    arc = np.linalg.norm(surface.verts[cycle] - surface.verts[np.roll(cycle, 1)], axis=1)  # edge ending at i
    stretch = float(max(np.roll(arc, -i)[1:step + 1].sum() for i in samples))
    near = [i for i in samples if at(i)[1] <= within + stretch]
    window = sorted({(abs(o), (i + o) % size) for i in near for o in range(-step + 1, step)})
    for _, j in window[:ALONG_MAX_ROOTS]:
        at(j)
    return min(seen.values(), key=lambda lp: lp[1])


def shortest_handle_loop(verts: np.ndarray, faces: np.ndarray, max_loop: float = np.inf
                         ) -> tuple[np.ndarray, float] | None:
    """The shortest non-separating cycle, found as a loop of greedy bases; ``None`` for genus 0, or
    when no cycle is found within ``max_loop``.

    A basis rooted on the cycle itself finds it, so the roots are searched for: a handle's meridian
    crosses some loop of any basis (the intersection form is non-degenerate), here one rooted at the
    vertex nearest the centroid, and two edge paths that cross share a vertex. So bases are rooted
    along each loop of that basis (:func:`_search_along`).
    """
    surface = _Surface(verts, faces)
    used = unique_values(faces)
    root = int(used[np.argmin(np.linalg.norm(verts[used] - verts[used].mean(axis=0), axis=1))])
    basis = surface.loops(root)
    if not basis:
        return None
    best = min(basis, key=lambda lp: lp[1])
    for cycle, _ in basis:
        best = min(best, _search_along(surface, cycle, min(max_loop, best[1])), key=lambda lp: lp[1])
    return best if best[1] <= max_loop else None


def cut_loop(verts: np.ndarray, faces: np.ndarray, cycle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The surface cut open along a simple closed ``cycle (L,)`` of edges: each cycle vertex gets
    a copy (appended, at its position) that the faces on one side use, so the cycle becomes two
    boundary loops.

    Raises:
        ValueError: the cycle touches the boundary or a non-manifold edge, or it is one-sided.
    """
    n, size = verts.shape[0], cycle.size
    touching = np.flatnonzero(np.isin(faces, cycle).any(axis=1))
    faces_of: dict[tuple[int, int], list[int]] = defaultdict(list)
    for f in touching.tolist():
        a, b, c = faces[f].tolist()
        for x, y in ((a, b), (b, c), (c, a)):
            faces_of[(min(x, y), max(x, y))].append(f)

    def other(face: int, x: int, y: int) -> int:
        """The face across edge ``(x, y)`` from ``face``."""
        pair = faces_of[(min(x, y), max(x, y))]
        if len(pair) != 2:
            raise ValueError("the cycle touches the boundary or a non-manifold edge")
        return pair[1] if pair[0] == face else pair[0]

    steps = zip(cycle.tolist(), np.roll(cycle, -1).tolist())
    if any(len(faces_of[(min(a, b), max(a, b))]) != 2 for a, b in steps):
        raise ValueError("a cycle edge is not an inner edge of two faces (on the boundary, non-manifold or missing)")
    out = faces.copy()
    start = faces_of[tuple(sorted((int(cycle[0]), int(cycle[1]))))][0]
    face = start
    for i in range(size):
        prev, v, nxt = (int(cycle[(i + k) % size]) for k in range(3))
        came = prev
        for _ in range(len(touching) + 1):  # around v, from the edge (prev, v) to (v, nxt)
            out[face][faces[face] == v] = n + (i + 1) % size
            x = next(int(c) for c in faces[face] if c != v and c != came)
            if x == nxt:
                break
            face, came = other(face, v, x), x
        else:
            raise ValueError("the walk around a cycle vertex did not reach the next cycle edge")
    if face != start:
        raise ValueError("the cycle is one-sided")
    return np.concatenate([verts, verts[cycle]]), out


def cut_handles(verts: np.ndarray, faces: np.ndarray, max_loop: float) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Cut, shortest first, every handle whose shortest loop (:func:`shortest_handle_loop`) is at
    most ``max_loop`` long.

    Each side keeps half the bridge. Trimming them (every face within half the loop's length of it
    in 3D, then the pieces cut off) did not help where parts were joined across a gap (a band of
    long triangles; ``benchmarks/damaged.py --kinds contact``, 12 TOSCA_r pairs: 3.34 cut, 4.10
    trimmed, 5 pairs within +10 % cut, 2 trimmed; WKS 6.87 cut, 8.91 trimmed): the larger holes cost
    more than the stubs.

    Returns:
        The vertices (the input's, then one copy per cut-loop vertex), the faces, and the lengths
        of the loops cut.
    """
    cut: list[float] = []
    while genus(faces) > 0:  # the Euler characteristic says there is a handle
        found = shortest_handle_loop(verts, faces, max_loop)
        if found is None:
            return verts, faces, cut
        try:
            verts, faces = cut_loop(verts, faces, found[0])
        except ValueError:
            return verts, faces, cut
        cut.append(found[1])
    return verts, faces, cut

