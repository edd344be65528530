"""Damaged copies of a mesh, as real meshes come: an extra component, non-manifold edges, a hole,
a scan's many small holes, duplicate vertices, scanner noise.

Every damage keeps the input vertices at their indices (new vertices are appended, removed
faces leave their vertices unreferenced), so ground truth of the clean mesh (``.vts`` rows)
still applies to the damaged one. Used by the robustness tests and ``benchmarks/damaged.py``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch

from ..geometry import face_components, unique_values
from ..mesh import TriangleMesh

DamageKind = Literal["component", "duplicate_faces", "fins", "hole", "noise", "scan_holes", "split_vertices"]
DAMAGE_KINDS: tuple[str, ...] = ("component", "duplicate_faces", "fins", "hole", "noise", "scan_holes",
                                 "split_vertices")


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


def damage(mesh: TriangleMesh, kind: DamageKind, *, seed: int = 0, hole_fraction: float = 0.01) -> TriangleMesh:
    """One of :data:`DAMAGE_KINDS` with its default size (a hole: ``hole_fraction`` of the vertices;
    scan holes: 12 of 0.1-0.5 % each; noise: 0.2 mean edge lengths)."""
    if kind == "component":
        return add_detached_sphere(mesh)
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
