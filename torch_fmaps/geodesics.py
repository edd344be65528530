"""Batched heat-method geodesic distances on the intrinsic Delaunay triangulation.

The heat method (Crane, Weischedel & Wardetzky 2013) from a vertex ``s``: heat ``u = (M + tL)⁻¹ δ_s``,
unit field ``X = -∇u / |∇u|`` per face, distance ``φ = L⁻¹ div X`` shifted to ``φ_s = 0``. Both
matrices are factorised once per shape; each block of sources is then two multi-column sparse
solves and four sparse products, instead of one pass per source.

The operators are built exactly as potpourri3d's ``MeshHeatMethodDistanceSolver(use_robust=True)``
(geometry-central's robust heat method, Sharp & Crane 2020) builds them, so the distances are the
same up to round-off: the tufted cover of the mesh (each face twice, front and back, glued around
each edge; a boundary edge glues a face to its own back), intrinsic mollification (every length
``+ε`` so each triangle inequality holds by ``1e-5`` × mean edge length), edge flips to the
intrinsic Delaunay triangulation (cotan weight ``< -1e-6``; the edges checked in geometry-central's
queue order, so that ties, cocircular quads where either diagonal passes, fall the same way), then
lumped mass ``M``, cotan Laplacian ``L`` (shifted by ``1e-6 I`` for the Poisson solve) and
``t = t_coef · h²`` with ``h`` the mean intrinsic edge length, all on the cover (whose ``L`` and
``M`` are twice the surface's).

Meshes it does not build (an edge with three or more faces, where the cover's gluing order is
potpourri3d's arbitrary one; a vertex in no face, where potpourri3d's own result is undefined)
raise :class:`UnsupportedMeshError`; :func:`heat_solver` then falls back to potpourri3d, one source
at a time (:class:`PotpourriHeatSolver`, also the reference of the tests and of
``benchmarks/geodesics.py``).
"""

from __future__ import annotations

import math
import warnings
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from .errors import TorchFmapsError
from .geometry import unique_values

#: Relative intrinsic mollification (of the mean edge length), as geometry-central's heat solver.
MOLLIFY_FACTOR = 1e-5
#: An edge is flipped when its cotan weight is below ``-DELAUNAY_EPS``.
DELAUNAY_EPS = 1e-6
#: Shift of the Poisson matrix (``L + shift · I`` on the cover, whose ``L`` is twice the surface's).
POISSON_SHIFT = 1e-6
#: Sources solved together. Measured (one thread): 16 is at or near the fastest both at 5k
#: vertices (0.45 ms per source) and at 52k (12 ms); larger blocks fall out of the caches. The
#: working set is ~``50 · n · block`` bytes (4 MB at 5k vertices, 40 MB at 52k).
DEFAULT_BLOCK = 16


class UnsupportedMeshError(TorchFmapsError):
    """A mesh the batched solver does not build (non-manifold edges, degenerate faces)."""


@dataclass
class IntrinsicTriangulation:
    """A triangulation given by connectivity and edge lengths only (no positions).

    Attributes:
        faces: ``(k, 3)`` vertex indices; halfedge ``h = 3f + i`` runs from ``faces[f, i]`` to
            ``faces[f, (i + 1) % 3]``.
        lengths: ``(k, 3)`` length of halfedge ``3f + i``.
        twin: ``(3k,)`` the opposite halfedge of each halfedge (every edge has two: no boundary).
        n_verts: number of vertices.
        n_flips: edge flips made to reach the Delaunay condition.
    """

    faces: np.ndarray
    lengths: np.ndarray
    twin: np.ndarray
    n_verts: int
    n_flips: int = 0


def tufted_cover(verts: np.ndarray, faces: np.ndarray) -> IntrinsicTriangulation:
    """The tufted cover of an edge-manifold mesh: faces ``0..m-1`` the front, ``m..2m-1`` the back.

    Args:
        verts: ``(n, 3)`` positions.
        faces: ``(m, 3)`` vertex indices.

    Raises:
        UnsupportedMeshError: an edge with three or more faces, or a face with a repeated vertex.
    """
    faces = np.asarray(faces, dtype=np.int64)
    m = faces.shape[0]
    if m == 0 or np.any((faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])):
        raise UnsupportedMeshError("faces with a repeated vertex (or no faces)")
    back = faces[:, [0, 2, 1]]  # front halfedge i of a face is back halfedge (2 - i), reversed
    cover = np.concatenate([faces, back])
    tail, tip = cover.reshape(-1), np.roll(cover, -1, axis=1).reshape(-1)
    lengths = np.linalg.norm(verts[tip] - verts[tail], axis=1).reshape(-1, 3)

    front = np.arange(3 * m)
    other_sheet = 3 * (m + front // 3) + (2 - front % 3)
    lo, hi = np.minimum(tail[front], tip[front]), np.maximum(tail[front], tip[front])
    order = np.lexsort((hi, lo))
    key = lo[order] * (int(verts.shape[0]) + 1) + hi[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, key.size])
    if np.any(counts > 2):
        raise UnsupportedMeshError(f"{int(np.sum(counts > 2))} non-manifold edges")
    twin = np.empty(6 * m, dtype=np.int64)
    single = order[starts[counts == 1]]  # boundary: a face glued to its own back
    twin[single], twin[other_sheet[single]] = other_sheet[single], single
    pairs = starts[counts == 2]
    a, b = order[pairs], order[pairs + 1]
    opposite = tail[a] == tip[b]  # consistently oriented neighbours: front to front, back to back
    b_glued = np.where(opposite, b, other_sheet[b])
    twin[a], twin[b_glued] = b_glued, a
    a_back, b_other = other_sheet[a], np.where(opposite, other_sheet[b], b)
    twin[a_back], twin[b_other] = b_other, a_back
    return IntrinsicTriangulation(cover, lengths, twin, int(verts.shape[0]))


def mollify(tri: IntrinsicTriangulation, factor: float = MOLLIFY_FACTOR) -> None:
    """Add one ``ε ≥ 0`` to every length so each triangle inequality holds by ``factor · mean``."""
    delta = factor * float(tri.lengths.mean())
    la, lb, lc = tri.lengths.T
    slack = np.minimum.reduce([la + lb - lc, lb + lc - la, lc + la - lb])
    eps = max(0.0, float(np.max(delta - slack)))
    if eps > 0:
        tri.lengths += eps


def _face_areas(lengths: np.ndarray) -> np.ndarray:
    """``(k,)`` triangle areas from ``(k, 3)`` side lengths (Kahan's stable Heron formula)."""
    s = -np.sort(-lengths, axis=1)
    a, b, c = s[:, 0], s[:, 1], s[:, 2]
    prod = (a + (b + c)) * (c - (a - b)) * (c + (a - b)) * (a + (b - c))
    return 0.25 * np.sqrt(np.maximum(prod, 0.0))


def _halfedge_cotan(lengths: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """``(k, 3)`` half the cotangent of the angle opposite each halfedge."""
    l2 = lengths**2
    opp = np.roll(l2, -1, axis=1) + np.roll(l2, -2, axis=1) - l2
    return opp / (8.0 * areas[:, None])


def _cotan_weight(l_ij: float, l_jk: float, l_ki: float) -> float:
    """Half the cotangent of the angle opposite side ``l_ij`` of a triangle."""
    s = sorted((l_ij, l_jk, l_ki), reverse=True)
    prod = (s[0] + (s[1] + s[2])) * (s[2] - (s[0] - s[1])) * (s[2] + (s[0] - s[1])) * (s[0] + (s[1] - s[2]))
    area = 0.25 * max(prod, 0.0) ** 0.5
    return (l_jk * l_jk + l_ki * l_ki - l_ij * l_ij) / (8.0 * area) if area > 0 else 0.0


def _next(h: int) -> int:
    return h + 1 if h % 3 < 2 else h - 2


def _prev(h: int) -> int:
    return h - 1 if h % 3 > 0 else h + 2


def _flip(faces: list[int], lengths: list[float], twin: list[int], h: int) -> bool:
    """Flip the edge of halfedge ``h`` in place (flat lists of the triangulation); False if it cannot.

    Face f = (a, b, c) holds h = a→b, face g = (b, a, d) holds its twin t = b→a; they become
    f = (c, a, d) and g = (d, b, c), the new edge c–d at slot 2 of each, its length from laying
    the two triangles out in the plane.
    """
    t = twin[h]
    hn, hp, tn, tp = _next(h), _prev(h), _next(t), _prev(t)
    if h // 3 == t // 3 or {twin[hn], twin[hp], twin[tn], twin[tp]} & {h, t}:
        return False  # an edge glued to its own face, or a degree-1 vertex
    a, b, c, d = faces[h], faces[t], faces[hp], faces[tp]
    l_ab, l_ca, l_bc, l_ad, l_db = lengths[h], lengths[hp], lengths[hn], lengths[tn], lengths[tp]
    cos_f = (l_ab**2 + l_ca**2 - l_bc**2) / (2 * l_ab * l_ca)  # angle at a in f
    cos_g = (l_ab**2 + l_ad**2 - l_db**2) / (2 * l_ab * l_ad)  # angle at a in g
    angle = math.acos(min(1.0, max(-1.0, cos_f))) + math.acos(min(1.0, max(-1.0, cos_g)))
    new_len = math.sqrt(max(0.0, l_ca**2 + l_ad**2 - 2 * l_ca * l_ad * math.cos(angle)))
    if not new_len > 0:
        return False
    f0, g0 = 3 * (h // 3), 3 * (t // 3)
    old = [hp, tn, tp, hn]  # c→a, a→d, d→b, b→c
    new = [f0, f0 + 1, g0, g0 + 1]
    old_twin = [twin[o] for o in old]
    relocate = dict(zip(old, new))
    for slot, vertex, length in zip(new, (c, a, d, b), (l_ca, l_ad, l_db, l_bc)):
        faces[slot], lengths[slot] = vertex, length
    faces[f0 + 2], faces[g0 + 2] = d, c
    lengths[f0 + 2] = lengths[g0 + 2] = new_len
    twin[f0 + 2], twin[g0 + 2] = g0 + 2, f0 + 2
    for slot, other in zip(new, old_twin):
        other = relocate.get(other, other)
        twin[slot], twin[other] = other, slot
    return True


def _edge_order(tri: IntrinsicTriangulation, n_front: int) -> list[int]:
    """One halfedge per edge of a fresh cover, in geometry-central's queue order.

    The front copy of each input edge in order of first appearance (face by face), then the back
    copies in the same order (a boundary edge has one copy). With the flips checked in this order
    the Delaunay ties (cocircular quads, where either diagonal passes) fall as in potpourri3d.
    """
    tail, tip = tri.faces[:n_front].reshape(-1), np.roll(tri.faces[:n_front], -1, axis=1).reshape(-1)
    key = np.minimum(tail, tip) * (tri.n_verts + 1) + np.maximum(tail, tip)
    front = np.sort(np.unique(key, return_index=True)[1])  # the first front halfedge of each edge
    back = 3 * (n_front + front // 3) + (2 - front % 3)
    return np.concatenate([front, back[tri.twin[front] != back]]).tolist()


def flip_to_delaunay(tri: IntrinsicTriangulation, n_front: int, eps: float = DELAUNAY_EPS) -> int:
    """Flip edges of cotan weight ``< -eps`` until none is left (in place); returns the flip count.

    geometry-central's queue: every edge once, in :func:`_edge_order`; a flipped edge keeps its
    place and appends the four sides of its quad that are not queued. Edges have stable ids
    across flips (``edge_of`` each halfedge, ``halfedge_of`` each edge), as in a halfedge mesh.

    Args:
        tri: a fresh :func:`tufted_cover` (faces ``0..n_front-1`` the front sheet).
        n_front: number of input faces.
    """
    faces = tri.faces.reshape(-1).tolist()  # vertex at the tail of each halfedge
    lengths = tri.lengths.reshape(-1).tolist()
    twin = tri.twin.tolist()
    halfedge_of = _edge_order(tri, n_front)
    if 2 * len(halfedge_of) != len(twin):
        raise UnsupportedMeshError("the cover's edges do not pair its halfedges")
    edge_of = [0] * len(twin)
    for edge, h in enumerate(halfedge_of):
        edge_of[h] = edge_of[twin[h]] = edge
    queue = deque(range(len(halfedge_of)))
    queued = bytearray(b"\x01") * len(halfedge_of)
    n_flips = 0
    while queue:
        edge = queue.popleft()
        queued[edge] = 0
        h = halfedge_of[edge]
        t = twin[h]
        w = (_cotan_weight(lengths[h], lengths[_next(h)], lengths[_prev(h)])
             + _cotan_weight(lengths[t], lengths[_next(t)], lengths[_prev(t)]))
        if not w < -eps:
            continue
        sides = [edge_of[x] for x in (_prev(h), _next(t), _prev(t), _next(h))]  # c-a, a-d, d-b, b-c
        if not _flip(faces, lengths, twin, h):
            continue
        n_flips += 1
        f0, g0 = 3 * (h // 3), 3 * (t // 3)
        for slot, side in zip((f0, f0 + 1, g0, g0 + 1), sides):
            edge_of[slot], halfedge_of[side] = side, slot
        edge_of[f0 + 2] = edge_of[g0 + 2] = edge
        halfedge_of[edge] = f0 + 2
        for side in sides:
            if not queued[side]:
                queued[side] = 1
                queue.append(side)
    tri.faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    tri.lengths = np.asarray(lengths, dtype=np.float64).reshape(-1, 3)
    tri.twin = np.asarray(twin, dtype=np.int64)
    tri.n_flips = n_flips
    return n_flips


def _distinct_faces(faces: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the distinct faces (same vertices and side lengths, either orientation) and their copies.

    Lengths are compared to 12 significant digits: merged faces differ by round-off only.
    """
    corner = np.argsort(faces, axis=1, kind="stable")
    opposite = np.roll(lengths, -1, axis=1)  # side opposite corner i is halfedge i + 1
    rows = np.arange(faces.shape[0])[:, None]
    scale = float(lengths.mean())
    key = np.concatenate([faces[rows, corner].astype(np.float64),
                          np.round(opposite[rows, corner] / scale, 12)], axis=1)
    _, first, copies = np.unique(key, axis=0, return_index=True, return_counts=True)
    return first, copies.astype(np.float64)


def intrinsic_delaunay_cover(verts: np.ndarray, faces: np.ndarray) -> IntrinsicTriangulation:
    """Tufted cover, mollified and flipped to intrinsic Delaunay (geometry-central's robust setup)."""
    tri = tufted_cover(np.asarray(verts, dtype=np.float64), faces)
    mollify(tri)
    flip_to_delaunay(tri, int(np.asarray(faces).shape[0]))
    return tri


class HeatGeodesicSolver:
    """Heat-method geodesic rows of one mesh, many sources per solve.

    Args:
        verts: ``(n, 3)`` positions.
        faces: ``(m, 3)`` vertex indices (edge-manifold).
        t_coef: time step ``t = t_coef · h²`` (``h`` the mean intrinsic edge length).

    Raises:
        UnsupportedMeshError: see :func:`tufted_cover`.
    """

    def __init__(self, verts: np.ndarray, faces: np.ndarray, *, t_coef: float = 1.0) -> None:
        tri = intrinsic_delaunay_cover(verts, faces)
        self.n_verts = n = tri.n_verts
        if unique_values(tri.faces).size < n:
            raise UnsupportedMeshError(f"{n - unique_values(tri.faces).size} vertices in no face")
        self.n_flips = tri.n_flips
        k = tri.faces.shape[0]
        areas = _face_areas(tri.lengths)
        if np.any(areas <= 0):
            raise UnsupportedMeshError("zero-area faces after mollification")
        cot = _halfedge_cotan(tri.lengths, areas)  # (k, 3), halfedge i of each face
        tail, tip = tri.faces, np.roll(tri.faces, -1, axis=1)
        w = cot.reshape(-1)
        rows, cols = tail.reshape(-1), tip.reshape(-1)
        lap = sp.coo_matrix((np.concatenate([-w, -w, w, w]),
                             (np.concatenate([rows, cols, rows, cols]), np.concatenate([cols, rows, rows, cols]))),
                            shape=(n, n)).tocsc()
        mass = sp.diags(np.bincount(tri.faces.reshape(-1), weights=np.repeat(areas / 3.0, 3), minlength=n))
        self.t = t_coef * float(tri.lengths.mean()) ** 2
        opts = dict(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        try:
            self._heat = splu((mass + self.t * lap).tocsc(), **opts)
            self._poisson = splu((lap + POISSON_SHIFT * sp.identity(n)).tocsc(), **opts)
        except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
            raise UnsupportedMeshError(f"the heat or Poisson matrix does not factorise ({exc})") from exc

        # The two sheets of the cover repeat most faces: grad, normalise and divergence run once
        # per distinct face, its divergence weighted by the number of copies.
        unique, copies = _distinct_faces(tri.faces, tri.lengths)
        faces_u, lengths_u, areas_u, w_u = tri.faces[unique], tri.lengths[unique], areas[unique], cot[unique]
        ku = unique.size
        # 2-D layout of each face: p0 = 0, p1 = (l0, 0), p2 above the x axis
        l0, l1, l2 = lengths_u.T
        px = np.stack([np.zeros(ku), l0, (l0**2 + l2**2 - l1**2) / (2.0 * l0)], axis=1)
        py = np.stack([np.zeros(ku), np.zeros(ku), 2.0 * areas_u / l0], axis=1)
        ex, ey = np.roll(px, -1, axis=1) - px, np.roll(py, -1, axis=1) - py  # halfedge vectors
        tail_u, tip_u = faces_u.reshape(-1), np.roll(faces_u, -1, axis=1).reshape(-1)
        face_of = np.repeat(np.arange(ku), 3)
        # gradient direction (times -2A), x rows then y rows: sum_i rot90(e_{i+1}) u_i, rot90(x, y) = (-y, x)
        gx, gy = -np.roll(ey, -1, axis=1).reshape(-1), np.roll(ex, -1, axis=1).reshape(-1)
        self._grad = sp.csr_matrix((np.concatenate([gx, gy]),
                                    (np.concatenate([face_of, face_of + ku]), np.concatenate([tail_u, tail_u]))),
                                   shape=(2 * ku, n))
        # divergence: halfedge i of a face adds w_i (e_i · X) at its tail and subtracts it at its tip
        wc = (w_u * copies[:, None]).reshape(-1)
        wx, wy = wc * ex.reshape(-1), wc * ey.reshape(-1)
        self._div = sp.csr_matrix((np.concatenate([wx, -wx, wy, -wy]),
                                   (np.concatenate([tail_u, tip_u, tail_u, tip_u]),
                                    np.concatenate([face_of, face_of, face_of + ku, face_of + ku]))),
                                  shape=(n, 2 * ku))
        self._n_faces = ku

    def solve(self, sources: np.ndarray) -> np.ndarray:
        """``(n, s)`` float64 distances, column ``j`` from vertex ``sources[j]`` (one block)."""
        s = sources.size
        cols = np.arange(s)
        rhs = np.zeros((self.n_verts, s))
        rhs[sources, cols] = 1.0
        grad = (self._grad @ self._heat.solve(rhs)).reshape(2, self._n_faces, s)
        norm = np.einsum("ijk,ijk->jk", grad, grad)
        np.sqrt(norm, out=norm)
        norm[norm == 0] = 1.0  # a zero gradient stays zero
        grad /= norm
        dist = self._poisson.solve(self._div @ grad.reshape(2 * self._n_faces, s))
        dist -= dist[sources, cols]
        return dist

    def rows(self, sources: np.ndarray, *, block: int = DEFAULT_BLOCK) -> Iterator[tuple[slice, np.ndarray]]:
        """Blocks of rows: ``(slice into sources, (b, n) float64 distances)``, ``b <= block``."""
        yield from _blocks(lambda part: self.solve(part).T, sources, block)


def _blocks(solve, sources: np.ndarray, block: int) -> Iterator[tuple[slice, np.ndarray]]:
    sources = np.asarray(sources, dtype=np.int64)
    if block < 1:
        raise ValueError(f"block must be a positive number of sources, got {block}.")
    for start in range(0, sources.size, block):
        part = slice(start, min(start + block, sources.size))
        yield part, solve(sources[part])


class PotpourriHeatSolver:
    """potpourri3d's ``MeshHeatMethodDistanceSolver(use_robust=True)``, one solve per source.

    The same interface as :class:`HeatGeodesicSolver` (``n_verts``, :meth:`rows`); used for the
    meshes that one refuses, and as the reference it is checked against.
    """

    def __init__(self, verts: np.ndarray, faces: np.ndarray, *, t_coef: float = 1.0) -> None:
        import potpourri3d as pp3d

        self.n_verts = int(np.asarray(verts).shape[0])
        self._solver = pp3d.MeshHeatMethodDistanceSolver(np.asarray(verts, dtype=np.float64),
                                                         np.asarray(faces, dtype=np.int64), t_coef=t_coef,
                                                         use_robust=True)

    def rows(self, sources: np.ndarray, *, block: int = DEFAULT_BLOCK) -> Iterator[tuple[slice, np.ndarray]]:
        """Blocks of rows: ``(slice into sources, (b, n) float64 distances)``, ``b <= block``."""
        yield from _blocks(lambda part: np.stack([self._solver.compute_distance(int(v)) for v in part]),
                           sources, block)


def heat_solver(verts: np.ndarray, faces: np.ndarray, *, t_coef: float = 1.0,
                name: str = "mesh") -> HeatGeodesicSolver | PotpourriHeatSolver:
    """The batched solver of a mesh, or potpourri3d's (with a warning) where it is unsupported."""
    try:
        return HeatGeodesicSolver(verts, faces, t_coef=t_coef)
    except UnsupportedMeshError as exc:
        warnings.warn(f"{name}: {exc}; geodesics fall back to potpourri3d, one source at a time (slower).",
                      stacklevel=2)
        return PotpourriHeatSolver(verts, faces, t_coef=t_coef)
