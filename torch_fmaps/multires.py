"""Multi-resolution matching: solve on simplified proxies, lift the map to every original vertex.

Above a vertex budget a mesh is simplified by quadric decimation (``fast-simplification``) to a
*proxy* for the spectral part of the pipeline (basis, descriptors, solve, ZoomOut); below a floor
it is midpoint-subdivided instead (:func:`subdivide`: the same surface, finer, so that its
eigenfunctions are resolved as a finer mesh's are). Decimation moves vertices, so every original
vertex keeps its **closest point on the proxy surface** (:class:`SurfaceProjection`: a proxy
triangle and barycentric weights), found with a KD-tree over the proxy's face centroids and an
exact point–triangle projection on a few candidate faces (``O(n log n)``, never ``n × n``); on a
subdivided proxy that point is the vertex itself.

Lifting (:func:`lift_map`): the proxy eigenvectors are interpolated barycentrically to the
original vertices of both shapes (:func:`lifted_basis`, with the original lumped mass), and each original vertex of y is matched to the original vertex
of x with the nearest spectral embedding (``Φ_x C_xyᵀ`` against ``Φ_y``, the last ZoomOut step at
full resolution), searched only among the ``n_candidates`` original vertices of x nearest in 3D to
the proxy match (a KD-tree), so the cost is ``n_y · n_candidates · k`` instead of ``n_x n_y k``.
:func:`torch_fmaps.match` then polishes the lifted map on the original vertices with the same
interpolated bases (:func:`torch_fmaps.pointwise.refine.polish`), each iteration again local.
"""

from __future__ import annotations

import threading
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch

from .errors import MeshError, TorchFmapsError
from .geometry import face_edges, midpoint_refine
from .mesh import TriangleMesh
from .pointwise.convert import embedded_rows
from .pointwise.nearest import nearest_among, spatial_neighbours
from .prepare import MeshRepairWarning, prepare_mesh
from .spectral import SpectralBasis

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

#: ``fast_simplification.simplify`` is not thread-safe (its C++ core keeps the mesh in globals):
#: two calls at once on TOSCA_fullres david0 returned no faces on 5 of 12, and david0 and david1
#: at once came out different, silently, on 3 of 16; calls from any thread take turns.
_SIMPLIFY_LOCK = threading.Lock()


class MultiresError(TorchFmapsError):
    """A vertex budget or proxy that cannot be used."""


def _kd_tree(points: np.ndarray) -> "cKDTree":
    """A KD-tree of ``points``; scipy.spatial is imported here (80 ms), as meshes under the
    budget never need it."""
    from scipy.spatial import cKDTree

    return cKDTree(points)


def check_budget(max_verts: int, k_basis: int, min_verts: int = 0) -> None:
    """Raise :class:`MultiresError` unless ``max_verts`` is 0 (off) or leaves room for ``k_basis``,
    and ``min_verts`` is a non-negative vertex count (0: off)."""
    for name, value in (("max_verts", max_verts), ("min_verts", min_verts)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 0:
            raise MultiresError(f"{name} must be a non-negative integer (0 = off), got {value!r}.")
    if max_verts != 0 and max_verts < max(4 * k_basis, 500):
        raise MultiresError(f"max_verts = {max_verts} is too small a simplification budget for a basis of "
                            f"{k_basis} eigenpairs; use 0 (never simplify) or at least "
                            f"{max(4 * k_basis, 500)} (--max-verts on the command line).")


# --------------------------------------------------------------------- closest points
class SurfaceProjection(NamedTuple):
    """Closest points of ``n`` query points on a proxy surface.

    Attributes:
        face: ``(n,)`` int64 proxy face holding the closest point.
        bary: ``(n, 3)`` float64 barycentric weights of that point in the face (rows sum to 1).
        dist: ``(n,)`` float64 distance from the query point to the surface.
    """

    face: torch.Tensor
    bary: torch.Tensor
    dist: torch.Tensor

    def interpolate(self, faces: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        """``(n, d)`` values at the closest points from per-proxy-vertex ``values (n_p, d)``."""
        corners = faces[self.face]  # (n, 3)
        bary = self.bary.to(values.dtype)
        # corner by corner and PROJECT_BLOCK rows at a time: an (n, 3, d) gather and product would
        # peak at 7 times the output (1.5 GB for 150 eigenvectors on 210k vertices), whole
        # columns of corners at 3 times (3 GB on 840k); this holds the output and one block
        out = values.new_empty((corners.shape[0],) + tuple(values.shape[1:]))
        for s in range(0, corners.shape[0], PROJECT_BLOCK):
            rows = slice(s, s + PROJECT_BLOCK)
            torch.mul(values[corners[rows, 0]], bary[rows, :1], out=out[rows])
            for i in (1, 2):
                out[rows].addcmul_(values[corners[rows, i]], bary[rows, i : i + 1])
        return out

    def nearest_corner(self, faces: torch.Tensor) -> torch.Tensor:
        """``(n,)`` the proxy vertex of largest barycentric weight for each query point."""
        return faces[self.face].gather(1, self.bary.argmax(dim=1, keepdim=True)).squeeze(1)


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of ``p (N, 3)`` on triangles ``(a, b, c)`` (each ``(N, 3)``), vectorised.

    The projection on the plane when its barycentric weights are all non-negative, else the best
    of the three clamped edge projections (exact for any point and non-degenerate triangle).

    Returns:
        ``(sq_dist (N,), bary (N, 3))``.
    """
    ab, ac, ap = b - a, c - a, p - a
    d00, d01, d11 = (ab * ab).sum(1), (ab * ac).sum(1), (ac * ac).sum(1)
    d20, d21 = (ap * ab).sum(1), (ap * ac).sum(1)
    denom = np.maximum(d00 * d11 - d01 * d01, 1e-300)
    v = (d11 * d20 - d01 * d21) / denom
    w = (d00 * d21 - d01 * d20) / denom
    bary = np.stack([1.0 - v - w, v, w], axis=1)
    inside = (bary >= 0).all(axis=1)
    # edges (a, b), (b, c), (c, a): parameter t along the edge clamped to [0, 1]
    best_sq = np.full(p.shape[0], np.inf)
    best_bary = bary.copy()
    for i, (s, e) in enumerate(((a, b), (b, c), (c, a))):
        se = e - s
        t = np.clip(((p - s) * se).sum(1) / np.maximum((se * se).sum(1), 1e-300), 0.0, 1.0)
        q = s + t[:, None] * se
        sq = ((p - q) ** 2).sum(1)
        better = (sq < best_sq) & ~inside
        best_sq = np.where(better, sq, best_sq)
        edge_bary = np.zeros_like(bary)
        edge_bary[:, i], edge_bary[:, (i + 1) % 3] = 1.0 - t, t
        best_bary = np.where(better[:, None], edge_bary, best_bary)
    plane = a + bary[:, 1:2] * ab + bary[:, 2:3] * ac
    sq_inside = ((p - plane) ** 2).sum(1)
    return np.where(inside, sq_inside, best_sq), best_bary


#: Points projected together by :func:`project_to_surface` (its temporaries: about 2 kB a point).
PROJECT_BLOCK = 1 << 16


def project_to_surface(points: torch.Tensor, proxy: TriangleMesh, *, n_candidates: int = 12,
                       block: int = PROJECT_BLOCK) -> SurfaceProjection:
    """Closest point on ``proxy`` of every row of ``points``, among the faces of nearest centroids.

    Args:
        points: ``(n, 3)`` positions (e.g. the original vertices of a simplified mesh).
        proxy: the surface to project on (``m`` faces).
        n_candidates: faces considered per point, those with the nearest centroids
            (``O(n log m)``); each is projected on exactly only when its bounding sphere comes
            closer than the nearest centroid's face (about 5 of 12 on decimated meshes). 12 is exact
            on decimated meshes up to rare slivers, where the error is a fraction of an edge.
        block: points projected at a time; the result does not depend on it, the memory does
            (all 840k vertices of a mesh at once: 2.3 GB above the mesh, 8.8 s; in blocks of 65536:
            see :data:`PROJECT_BLOCK`).

    Returns:
        :class:`SurfaceProjection` of the ``n`` points.
    """
    pts = np.asarray(torch.as_tensor(points, dtype=torch.float64))
    n = pts.shape[0]
    verts, faces = proxy.verts.numpy(), proxy.faces.numpy()
    tri = verts[faces]  # (m, 3, 3)
    centroids = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centroids[:, None], axis=2).max(axis=1)  # (m,) bounding sphere
    tree = _kd_tree(centroids)
    m = min(n_candidates, faces.shape[0])
    face, bary, dist = np.empty(n, dtype=np.int64), np.empty((n, 3)), np.empty(n)
    step = max(1, block)
    for s in range(0, n, step):
        face[s:s + step], bary[s:s + step], dist[s:s + step] = _project_block(pts[s:s + step], tri, radius, tree, m)
    return SurfaceProjection(torch.from_numpy(face), torch.from_numpy(bary), torch.from_numpy(dist))


def _project_block(pts: np.ndarray, tri: np.ndarray, radius: np.ndarray, tree: "cKDTree", m: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`project_to_surface` of ``pts (b, 3)`` on the triangles ``tri (m, 3, 3)``: face, bary, distance."""
    n = pts.shape[0]
    centre_dist, cand = tree.query(pts, k=m)
    centre_dist, cand = centre_dist.reshape(n, m), cand.reshape(n, m)
    # exact on the nearest centroid's face, then only on faces whose bounding sphere comes closer
    sq = np.full((n, m), np.inf)
    bary = np.zeros((n, m, 3))
    sq[:, 0], bary[:, 0] = _closest_on_triangles(pts, *(tri[cand[:, 0], c] for c in range(3)))
    row, slot = np.nonzero(centre_dist - radius[cand] < np.sqrt(sq[:, :1]))
    keep = slot > 0
    row, slot = row[keep], slot[keep]
    face = cand[row, slot]
    sq[row, slot], bary[row, slot] = _closest_on_triangles(pts[row], *(tri[face, c] for c in range(3)))
    best = sq.argmin(axis=1)
    rows = np.arange(n)
    return cand[rows, best].astype(np.int64), bary[rows, best], np.sqrt(sq[rows, best])


# --------------------------------------------------------------------- proxies
@dataclass(frozen=True)
class Proxy:
    """A simplified stand-in of a mesh for the spectral solve.

    Attributes:
        mesh: the proxy (``n_p`` vertices, one connected manifold component).
        projection: closest point on the proxy of every original vertex (``n`` rows).
    """

    mesh: TriangleMesh
    projection: SurfaceProjection

    def lift(self, values: torch.Tensor) -> torch.Tensor:
        """``(n, d)`` per-original-vertex values from per-proxy-vertex ``values (n_p, d)``."""
        return self.projection.interpolate(self.mesh.faces, values)


def simplify(mesh: TriangleMesh, n_target: int) -> TriangleMesh:
    """Quadric decimation of ``mesh`` to about ``n_target`` vertices, cleaned for the spectral solve.

    Repaired as an input mesh is (:func:`torch_fmaps.prepare.prepare_mesh`, holes kept). Raises
    :class:`MultiresError` when that fails or keeps less than half the target (then raise the
    budget, ``--max-verts``).
    """
    import fast_simplification

    verts, faces = mesh.verts.numpy(), mesh.faces.numpy()
    reduction = 1.0 - n_target / mesh.n_verts
    with _SIMPLIFY_LOCK:
        v, f = fast_simplification.simplify(verts, faces.astype(np.int32), target_reduction=reduction)
    v, f = np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)
    # decimation can leave repeated vertices, slivers, a few non-manifold edges and specks: the
    # same repairs as for an input mesh (holes and handles are left: the input's were mended before)
    try:
        proxy = prepare_mesh(TriangleMesh(torch.from_numpy(v), torch.from_numpy(f), name=f"{mesh.name} (proxy)"),
                             holes="keep", handles="keep").mesh
    except MeshError as exc:
        raise MultiresError(f"{mesh.name}: the simplified mesh cannot be used for the spectral solve ({exc}); "
                            "raise the budget (--max-verts) or 0 to match at full resolution.") from None
    if proxy.n_verts < n_target // 2:
        raise MultiresError(f"{mesh.name}: simplification to {n_target} vertices kept only {proxy.n_verts}; "
                            "raise the budget (--max-verts) or 0 to match at full resolution.")
    return proxy


class ProxyWarning(MeshRepairWarning):
    """A mesh above the budget had no usable proxy and is matched at full resolution."""


def subdivide(mesh: TriangleMesh, min_verts: int, max_verts: int = 0) -> TriangleMesh:
    """``mesh`` midpoint-subdivided until it has at least ``min_verts`` vertices, or until another
    round would take it above ``max_verts`` (0: no limit).

    Each round puts a vertex at the middle of every edge (after the vertices it had) and splits
    every triangle into its three corner triangles and the middle one, wound as it was: about 4x
    the vertices, the same surface, only finer; the input's vertices come first, in order.
    """
    verts, faces = mesh.verts.numpy(), mesh.faces.numpy()
    while verts.shape[0] < min_verts and faces.size:
        if max_verts and verts.shape[0] + face_edges(faces)[0].shape[0] > max_verts:
            break
        verts, faces, _ = midpoint_refine(verts, faces)
    if verts.shape[0] == mesh.n_verts:
        return mesh
    return TriangleMesh(torch.from_numpy(verts), torch.from_numpy(faces), name=mesh.name)


def make_proxy(mesh: TriangleMesh, max_verts: int, min_verts: int = 0) -> Proxy | None:
    """The :class:`Proxy` the spectral part solves on, or ``None`` to solve on ``mesh`` itself.

    A mesh with more than ``max_verts`` vertices is simplified to that many; one with fewer than
    ``min_verts`` is subdivided (:func:`subdivide`) towards that many while it stays within
    ``max_verts`` (0 turns either off). When the simplification gives no usable proxy
    (:func:`simplify` raises), the mesh is matched as it is instead, with a :class:`ProxyWarning`.
    """
    if max_verts == 0 or mesh.n_verts <= max_verts:
        proxy = subdivide(mesh, min_verts, max_verts) if min_verts else mesh
        return None if proxy is mesh else Proxy(proxy, project_to_surface(mesh.verts, proxy))
    try:
        proxy = simplify(mesh, max_verts)
    except MultiresError as exc:
        warnings.warn(f"{exc} Matched at full resolution instead ({mesh.n_verts} vertices; slower).",
                      ProxyWarning, stacklevel=2)
        return None
    return Proxy(proxy, project_to_surface(mesh.verts, proxy))


# --------------------------------------------------------------------- lifting
def _proxy_vertex(n: int, proxy: Proxy | None) -> torch.Tensor:
    """``(n,)`` the proxy vertex standing for each original vertex (itself without a proxy)."""
    return torch.arange(n) if proxy is None else proxy.projection.nearest_corner(proxy.mesh.faces)


def lifted_basis(basis: SpectralBasis, proxy: Proxy | None, mesh: TriangleMesh) -> SpectralBasis:
    """The proxy's basis on the original vertices of ``mesh``: its eigenvectors interpolated
    ``(n, k)``, its eigenvalues, and ``mesh``'s own lumped mass ``(n,)`` (``basis`` itself without a
    proxy). Orthonormal in that mass up to the interpolation error, enough for least-squares fits
    of functional maps on the original vertices."""
    if proxy is None:
        return basis
    return SpectralBasis(evecs=proxy.lift(basis.evecs), evals=basis.evals, mass=mesh.vertex_areas().to(basis.evecs.dtype))


def lift_nearest(p2p_proxy_yx: torch.Tensor, verts_x: torch.Tensor, proxy_x: Proxy | None,
                 proxy_y: Proxy | None, n_y: int) -> torch.Tensor:
    """``(n_y,)`` a proxy map lifted by nearest vertices only (no spectral step).

    Each original vertex of y takes its proxy vertex's match on x's proxy, then the original
    vertex of x nearest to it in 3D.
    """
    matched = p2p_proxy_yx[_proxy_vertex(n_y, proxy_y)]  # (n_y,) proxy vertex of x
    if proxy_x is None:
        return matched
    used, inverse = torch.unique(matched, return_inverse=True)
    nearest = spatial_neighbours(verts_x, 1, queries=proxy_x.mesh.verts[used])[:, 0]
    return nearest[inverse]


def lift_map(
    C_xy: torch.Tensor,
    basis_x: SpectralBasis,
    basis_y: SpectralBasis,
    p2p_proxy_yx: torch.Tensor,
    verts_x: torch.Tensor,
    proxy_x: Proxy | None,
    proxy_y: Proxy | None,
    *,
    n_candidates: int = 32,
) -> torch.Tensor:
    """Point map between the original meshes from a functional map between their proxies.

    Each original vertex ``j`` of y is matched to the original vertex ``i`` of x minimising
    ``‖(Φ̃_x C_xyᵀ)[i] − Φ̃_y[j]‖`` (``Φ̃``: proxy eigenvectors interpolated to the original
    vertices), among the ``n_candidates`` vertices of x nearest in 3D to the proxy match of ``j``.

    Args:
        C_xy: ``(k_y, k_x)`` functional map between the proxies.
        basis_x, basis_y: the proxies' bases on the original vertices (:func:`lifted_basis`; a
            side without a proxy: its own), ``(n_x, ≥k_x)`` and ``(n_y, ≥k_y)`` eigenvectors.
        p2p_proxy_yx: ``(n_py,)`` the point map of ``C_xy`` between the proxies.
        verts_x: ``(n_x, 3)`` original vertices of x.
        proxy_x, proxy_y: the proxies, or ``None`` for a side matched at its own resolution.
        n_candidates: vertices of x scored per vertex of y.

    Returns:
        ``(n_y,)`` int64 ``p2p_yx`` on the original vertices.
    """
    k_y, k_x = C_xy.shape
    emb_y = basis_y.evecs[:, :k_y]  # (n_y, k_y)
    matched = p2p_proxy_yx[_proxy_vertex(basis_y.n, proxy_y)]  # (n_y,) proxy vertex of x
    centres_x = verts_x if proxy_x is None else proxy_x.mesh.verts
    used, inverse = torch.unique(matched, return_inverse=True)
    cand_used = spatial_neighbours(verts_x, n_candidates, queries=centres_x[used])  # (u, m)
    # x's embedding on the candidates only (a 5k y's 32 candidates reach 60k vertices of an
    # 840k-vertex x, whose whole (n_x, k) embedding took 1 GB)
    rows, local = torch.unique(cand_used, return_inverse=True)
    emb_x = embedded_rows(basis_x.evecs[:, :k_x], rows, C_xy)  # (r, k_y)
    return rows[nearest_among(emb_y, emb_x, local[inverse])]
