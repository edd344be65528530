"""Damaged copies of a mesh, as real meshes come: an extra component, non-manifold edges, a hole,
a scan's many small holes, duplicate vertices, scanner noise, parts grown together where they touch.

Every damage keeps the input vertices at their indices (new vertices are appended, removed
faces leave their vertices unreferenced), so ground truth of the clean mesh (``.vts`` rows)
still applies to the damaged one. Used by the robustness tests and ``benchmarks/damaged.py``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch

from ..geometry import consistently_wound, face_components, midpoint_refine, unique_values, vertex_normals
from ..mesh import TriangleMesh

DamageKind = Literal["component", "contact", "density", "duplicate_faces", "fins", "hole", "noise", "scan_holes",
                     "split_vertices"]
DAMAGE_KINDS: tuple[str, ...] = ("component", "contact", "density", "duplicate_faces", "fins", "hole", "noise",
                                 "scan_holes", "split_vertices")


def _icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(sphere.vertices), np.asarray(sphere.faces)


def _with(mesh: TriangleMesh, verts: np.ndarray, faces: np.ndarray, tag: str) -> TriangleMesh:
    return TriangleMesh(torch.from_numpy(verts), torch.from_numpy(faces), name=f"{mesh.name}+{tag}")


def add_detached_sphere(mesh: TriangleMesh, *, subdivisions: int = 2, rel_radius: float = 0.03) -> TriangleMesh:
    """``mesh`` plus a small icosphere (162 vertices at 2 subdivisions) just outside its bounding box.

    The sphere's radius is ``rel_radius`` times the bounding-box diagonal; its vertices come last.
    """
    v = mesh.verts.numpy()
    lo, hi = v.min(0), v.max(0)
    radius = rel_radius * float(np.linalg.norm(hi - lo))
    sv, sf = _icosphere(subdivisions)
    centre = np.array([hi[0] + 2 * radius, 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])])
    verts = np.concatenate([v, centre + radius * sv])
    faces = np.concatenate([mesh.faces.numpy(), sf + v.shape[0]])
    return _with(mesh, verts, faces, "sphere")


def duplicate_faces(mesh: TriangleMesh, count: int = 5, *, seed: int = 0) -> TriangleMesh:
    """``mesh`` with ``count`` random faces appended a second time: their ``3 count`` edges get 3 faces."""
    rng = np.random.default_rng(seed)
    f = mesh.faces.numpy()
    picked = rng.choice(f.shape[0], size=count, replace=False)
    return _with(mesh, mesh.verts.numpy(), np.concatenate([f, f[picked]]), "dupfaces")


def split_vertices(mesh: TriangleMesh, count: int = 10, *, seed: int = 0) -> TriangleMesh:
    """``mesh`` with ``count`` random vertices duplicated (copies appended, same position) and one
    face around each rewired to its copy: a cut through the mesh as exporters leave at UV seams."""
    rng = np.random.default_rng(seed)
    f = mesh.faces.numpy().copy()
    originals = rng.choice(mesh.n_verts, size=count, replace=False)
    for i, v in enumerate(originals):
        face = np.flatnonzero((f == v).any(axis=1))[0]
        f[face][f[face] == v] = mesh.n_verts + i
    verts = mesh.verts.numpy()
    return _with(mesh, np.concatenate([verts, verts[originals]]), f, "split")


def add_fins(mesh: TriangleMesh, count: int = 5, *, seed: int = 0) -> TriangleMesh:
    """``mesh`` with ``count`` fins: a new triangle on a random interior edge, its apex a new vertex
    standing out along the normal by the edge length (each such edge gets 3 faces)."""
    rng = np.random.default_rng(seed)
    v = mesh.verts.numpy()
    f = mesh.faces.numpy()
    picked = f[rng.choice(f.shape[0], size=count, replace=False)]
    a, b, c = v[picked[:, 0]], v[picked[:, 1]], v[picked[:, 2]]
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    apex = 0.5 * (a + b) + np.linalg.norm(b - a, axis=1, keepdims=True) * normal
    new = v.shape[0] + np.arange(count)
    fins = np.stack([picked[:, 0], picked[:, 1], new], axis=1)
    return _with(mesh, np.concatenate([v, apex]), np.concatenate([f, fins]), "fins")


def remove_patch(mesh: TriangleMesh, fraction: float = 0.01, *, seed: int = 0) -> TriangleMesh:
    """``mesh`` with a hole: the faces touching the ``fraction`` of vertices nearest a random vertex
    are removed (those vertices stay in the file, unreferenced, so vertex indices still apply).

    Centres whose patch would cut a part off (a tail tip, an ear) are skipped: the result has as
    many connected components as ``mesh`` and one boundary loop more. Pieces are counted through
    shared edges (:func:`~torch_fmaps.geometry.face_components`, as ``match`` counts them), so a
    patch that leaves a limb hanging on by one vertex cuts it off too.
    """
    rng = np.random.default_rng(seed)
    v = mesh.verts.numpy()
    f = mesh.faces.numpy()

    def n_components(faces: np.ndarray) -> int:
        return unique_values(face_components(faces)).size

    before = n_components(f)
    for centre in rng.permutation(v.shape[0])[:100]:
        d = np.linalg.norm(v - v[centre], axis=1)
        keep = ~(d <= np.quantile(d, fraction))[f].any(axis=1)
        if n_components(f[keep]) == before:
            return _with(mesh, v, f[keep], "hole")
    raise ValueError(f"{mesh.name}: no patch of {fraction:.1%} of the vertices leaves the mesh in one piece.")


def remove_patches(mesh: TriangleMesh, count: int = 12, fractions: tuple[float, float] = (0.001, 0.005), *,
                   seed: int = 0) -> TriangleMesh:
    """``mesh`` with ``count`` holes, as a scan has (occluded folds, pinholes): :func:`remove_patch`
    ``count`` times, each patch a uniformly drawn share of the vertices in ``fractions``. Patches
    that meet make one larger hole; none cuts a part off."""
    rng = np.random.default_rng(seed)
    holed = mesh
    for _ in range(count):
        holed = remove_patch(holed, float(rng.uniform(*fractions)), seed=int(rng.integers(1 << 31)))
    return _with(mesh, holed.verts.numpy(), holed.faces.numpy(), f"{count}holes")  # one tag, not one per patch


def add_noise(mesh: TriangleMesh, sigma: float = 0.2, *, seed: int = 0) -> TriangleMesh:
    """``mesh`` with every vertex moved by isotropic Gaussian noise of standard deviation ``sigma``
    times the mean edge length, as a scanner's depth noise (the faces and vertex order kept)."""
    v, f = mesh.verts.numpy(), mesh.faces.numpy()
    edge = np.linalg.norm(v[f] - v[f[:, [1, 2, 0]]], axis=2).mean()
    noisy = v + sigma * edge * np.random.default_rng(seed).standard_normal(v.shape)
    return _with(mesh, noisy, f.copy(), f"noise{sigma:g}")


def _phong_lifted(verts: np.ndarray, faces: np.ndarray, refined: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """``refined`` (the old vertices, then the midpoints of the edges ``ends``) with each midpoint
    lifted off the old triangles as Phong tessellation does (Boubekeur & Alexa 2008, shape factor
    3/4: towards the mean of its projections onto the end vertices' tangent planes of ``verts``,
    ``faces``), so that a finer part is as smooth as the rest."""
    normals = vertex_normals(verts, faces)
    mids = refined[verts.shape[0]:]
    projections = [mids - ((mids - verts[e]) * normals[e]).sum(1, keepdims=True) * normals[e] for e in ends.T]
    return np.concatenate([verts, 0.25 * mids + 0.375 * (projections[0] + projections[1])])


def refine_region(mesh: TriangleMesh, fraction: float = 0.25, levels: int = 1, *, curved: bool = True,
                  seed: int = 0) -> TriangleMesh:
    """``mesh`` sampled ``4 ** levels`` times more densely on one region, as mixed-source meshes
    come (a scan finer on the face and hands, an artist mesh coarse on the limbs).

    The region is the faces whose centroid is among the ``fraction`` nearest (in 3D) to a random
    vertex; each level splits its faces into four at the edge midpoints (red-green,
    :func:`~torch_fmaps.geometry.midpoint_refine`,
    re-selecting the region on the refined mesh). The input vertices keep their indices and
    positions; the new ones lie on a smooth lift of the old triangles (``curved``) or on them
    (the surface then does not move, and the finer part is flat between the old vertices, as
    a mesh subdivided without smoothing is).
    """
    rng = np.random.default_rng(seed)
    v, f = mesh.verts.numpy(), mesh.faces.numpy()
    centre = v[rng.integers(v.shape[0])]
    for _ in range(levels):
        d = np.linalg.norm(v[f].mean(axis=1) - centre, axis=1)
        refined, faces, ends = midpoint_refine(v, f, d <= np.quantile(d, fraction))
        v, f = (_phong_lifted(v, f, refined, ends) if curved else refined), faces
    return _with(mesh, v, f, f"dense{levels}")


#: :func:`add_contact` joins vertices at least this many sqrt(area) apart along the surface ...
CONTACT_FAR = 0.4
#: ... and at most this many apart in 3D.
CONTACT_GAP = 0.1


def _link(faces: np.ndarray, v: int) -> np.ndarray | None:
    """The 1-ring of vertex ``v`` in the order its faces wind (``(m,)``), or ``None`` when it is
    not one closed loop (a boundary or non-manifold vertex)."""
    around = faces[(faces == v).any(axis=1)]
    rolled = np.array([np.roll(f, -int(np.flatnonzero(f == v)[0])) for f in around])  # (v, u, w) each
    step = dict(zip(rolled[:, 1].tolist(), rolled[:, 2].tolist()))
    if len(step) != len(rolled):
        return None
    loop = [int(rolled[0, 1])]
    while len(loop) <= len(step):
        nxt = step.get(loop[-1])
        if nxt is None:
            return None
        if nxt == loop[0]:
            return np.array(loop) if len(loop) == len(step) else None
        loop.append(nxt)
    return None


def _band(loop_a: np.ndarray, loop_b: np.ndarray) -> np.ndarray:
    """Triangles joining two 1-rings (each in the order its removed faces wound it), marching
    ``loop_a`` forward and ``loop_b`` backward, evenly by index (``(len a + len b, 3)``):
    every ring edge is traversed as its removed face traversed it, every band edge once each way.
    ``loop_b`` should start at its vertex nearest ``loop_a[0]``."""
    b = np.roll(loop_b[::-1], 1)  # backward, from the same start
    m, n = len(loop_a), len(b)
    faces, i, j = [], 0, 0
    while i < m or j < n:
        if j == n or (i < m and (i + 1) / m <= (j + 1) / n):
            faces.append([loop_a[i], loop_a[(i + 1) % m], b[j % n]])
            i += 1
        else:
            faces.append([b[(j + 1) % n], b[j], loop_a[i % m]])
            j += 1
    return np.array(faces, dtype=np.int64)


#: :func:`add_contact` draws its pair among this many closest candidates ...
CONTACT_DRAW = 20
#: ... found among this many farthest-point samples of a finer mesh (then refined on its vertices).
CONTACT_SAMPLES = 6000


def _closest_far_pairs(tree, verts: np.ndarray, along: np.ndarray, radius: float, least: float,
                       block: int = 2048) -> np.ndarray:
    """``(c, 2)`` the :data:`CONTACT_DRAW` closest vertex pairs within ``radius`` in 3D whose
    landmark bound on the surface distance (``along (L, n)``) reaches ``least``, closest first;
    the ball queries go a block of vertices at a time, so memory stays bounded on fine meshes."""
    found, gaps = [np.empty((0, 2), dtype=np.int64)], [np.empty(0)]
    for start in range(0, verts.shape[0], block):
        rows = np.arange(start, min(start + block, verts.shape[0]))
        balls = tree.query_ball_point(verts[rows], radius)
        i = np.repeat(rows, [len(b) for b in balls])
        j = np.concatenate([np.asarray(b, dtype=np.int64) for b in balls])
        i, j = i[i < j], j[i < j]
        far = np.abs(along[:, i] - along[:, j]).max(axis=0) >= least
        found.append(np.stack([i[far], j[far]], axis=1))
        gaps.append(np.linalg.norm(verts[i[far]] - verts[j[far]], axis=1))
        keep = np.argsort(np.concatenate(gaps), kind="stable")[:CONTACT_DRAW]
        found, gaps = [np.concatenate(found)[keep]], [np.concatenate(gaps)[keep]]
    return found[0]


def _closest_between(verts: np.ndarray, along: np.ndarray, least: float, near_a: list[int], near_b: list[int]
                     ) -> tuple[int, int]:
    """The closest pair of vertices, one from each list, whose landmark bound on the surface
    distance (``along (L, n)``) reaches ``least`` (a ball around one sample can reach across the
    gap to the other part)."""
    a, b = np.asarray(near_a), np.asarray(near_b)
    d = np.linalg.norm(verts[a][:, None] - verts[b][None], axis=2)
    d[np.abs(along[:, a][:, :, None] - along[:, b][:, None, :]).max(axis=0) < least] = np.inf
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    return int(a[i]), int(b[j])


def add_contact(mesh: TriangleMesh, *, seed: int = 0, far: float = CONTACT_FAR, gap: float = CONTACT_GAP
                ) -> TriangleMesh:
    """``mesh`` with two parts grown together, as a scan merges a hand resting on a thigh or an arm
    against the torso (topological noise): one handle more.

    Among the vertex pairs closest in 3D (at most ``gap`` times sqrt(area) apart) whose distance
    along the surface is at least ``far`` times sqrt(area) (a lower bound through 32 landmarks'
    edge-graph distances; drawn from the :data:`CONTACT_DRAW` closest pairs by ``seed``; on a mesh
    above :data:`CONTACT_SAMPLES` vertices, the closest vertices around the closest farthest-point
    samples), both vertices lose their
    1-ring of faces and the two rings are joined by a band of triangles, wound as the surface is.
    No vertex is added and the two centres are left unreferenced, so vertex indices still apply.

    Raises:
        ValueError: no such pair (e.g. a convex shape), or none with two closed, disjoint 1-rings;
            a mesh of several components (the surface distance across them is infinite, and a
            band to a detached part would join it instead of adding a handle).
    """
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    from ..distortion import edge_graph
    from ..pointwise.refine import farthest_point_sampling

    v, f = mesh.verts.numpy(), mesh.faces.numpy()
    if unique_values(face_components(f)).size > 1:  # across components the surface distance is infinite
        raise ValueError(f"{mesh.name}: several connected components; grow parts together before adding "
                         "a component (apply 'contact' first).")
    landmarks = farthest_point_sampling(mesh.verts, min(32, mesh.n_verts)).numpy()
    along = dijkstra(edge_graph(mesh), directed=False, indices=landmarks)  # (32, n)
    least, widest = far * mesh.area ** 0.5, gap * mesh.area ** 0.5
    sampled = mesh.n_verts > CONTACT_SAMPLES
    rows = farthest_point_sampling(mesh.verts, CONTACT_SAMPLES).numpy() if sampled else np.arange(mesh.n_verts)
    spacing = (mesh.area / rows.size) ** 0.5  # about the samples' (or edges') spacing
    tree, radius = cKDTree(v[rows]), min(2.0 * spacing, widest)
    while True:
        pairs = rows[_closest_far_pairs(tree, v[rows], along[:, rows], radius, least)]
        if pairs.shape[0] >= CONTACT_DRAW or radius >= widest:
            break
        radius = min(1.5 * radius, widest)
    if pairs.shape[0] == 0:
        raise ValueError(f"{mesh.name}: no two vertices {far:g} sqrt(area) apart on the surface are within "
                         f"{gap:g} sqrt(area) in 3D; nothing to grow together.")
    if sampled:  # the closest vertices around each pair of samples
        whole = cKDTree(v)
        pairs = np.array([_closest_between(v, along, least, *whole.query_ball_point(v[[a, b]], spacing))
                          for a, b in pairs])
    rng = np.random.default_rng(seed)
    for a, b in pairs[rng.permutation(pairs.shape[0])]:
        loop_a, loop_b = _link(f, int(a)), _link(f, int(b))
        if loop_a is None or loop_b is None or np.intersect1d(loop_a, loop_b).size or b in loop_a:
            continue
        loop_b = np.roll(loop_b, -int(np.argmin(np.linalg.norm(v[loop_b] - v[loop_a[0]], axis=1))))
        joined = np.concatenate([f[~((f == a) | (f == b)).any(axis=1)], _band(loop_a, loop_b)])
        if consistently_wound(joined, mesh.n_verts):  # the rings faced each other
            return _with(mesh, v, joined, "contact")
    raise ValueError(f"{mesh.name}: no pair of closed 1-rings to join among the closest far-apart vertices.")


def damage(mesh: TriangleMesh, kind: DamageKind, *, seed: int = 0, hole_fraction: float = 0.01) -> TriangleMesh:
    """One of :data:`DAMAGE_KINDS` with its default size (a hole: ``hole_fraction`` of the vertices;
    scan holes: 12 of 0.1-0.5 % each; noise: 0.2 mean edge lengths)."""
    if kind == "component":
        return add_detached_sphere(mesh)
    if kind == "contact":
        return add_contact(mesh, seed=seed)
    if kind == "density":
        return refine_region(mesh, seed=seed)
    if kind == "duplicate_faces":
        return duplicate_faces(mesh, seed=seed)
    if kind == "fins":
        return add_fins(mesh, seed=seed)
    if kind == "hole":
        return remove_patch(mesh, hole_fraction, seed=seed)
    if kind == "scan_holes":
        return remove_patches(mesh, seed=seed)
    if kind == "noise":
        return add_noise(mesh, seed=seed)
    if kind == "split_vertices":
        return split_vertices(mesh, seed=seed)
    raise ValueError(f"damage kind must be one of {DAMAGE_KINDS}, got {kind!r}.")
