"""Meshing a creature's implicit surface at a chosen vertex count, with its own connectivity.

Each call samples the body field on a freshly drawn grid (random rotation, offset and a step
chosen for about ``fine_factor`` times the target vertex count), extracts the zero level set by
marching tetrahedra and decimates it with quadric edge collapses (``fast_simplification``) to
exactly the target count. Two calls with different generators therefore give meshes of the same
surface whose vertices and triangles are unrelated, as in the FAUST_r / TOSCA_r benchmarks.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..geometry import random_rotation, surface_area, unique_edges, vertex_normals
from .creatures import Creature
from .isosurface import marching_tetrahedra
from .primitives import body_field, nearby_points, sample_body_field

#: Marching tetrahedra gives about this many vertices per unit area at unit grid step.
_MT_VERTS_PER_AREA = 4.5
#: Primitives farther than this (body lengths) from a point do not affect its projection.
_PROJECTION_MARGIN = 0.1


class NotASphereError(RuntimeError):
    """The extracted surface is not one closed genus-0 surface (parts fused into a handle)."""


def _grid_box(creature: Creature, rotation: np.ndarray, pad: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid-frame bounding box ``(lo, hi)`` of the creature, padded by ``pad``."""
    lo, hi = creature.bounds()
    corners = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)], dtype=np.float64)
    box = (lo + corners * (hi - lo)) @ rotation
    return box.min(0) - pad, box.max(0) + pad


def isosurface_on_random_grid(creature: Creature, spacing: float,
                              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Marching-tetrahedra mesh of the creature on a randomly rotated and shifted grid.

    Returns:
        ``(verts, faces)``: ``(n, 3)`` world positions and ``(m, 3)`` outward faces.
    """
    rotation = random_rotation(rng)
    max_blend = max(p.blend for p in creature.primitives)
    lo, hi = _grid_box(creature, rotation, 3 * spacing + max_blend)
    origin = lo - rng.uniform(0, spacing, size=3)
    shape = tuple(int(s) for s in np.ceil((hi - origin) / spacing).astype(int) + 1)
    field = sample_body_field(creature.primitives, rotation, origin, spacing, shape)
    verts, faces = marching_tetrahedra(field, spacing, origin)
    return verts @ rotation.T, faces


def euler_characteristic(n_verts: int, faces: np.ndarray) -> int:
    """``V - E + F`` of a closed triangle mesh (``E = 3F / 2``)."""
    return n_verts - 3 * faces.shape[0] // 2 + faces.shape[0]


def estimate_area(creature: Creature, rng: np.random.Generator) -> float:
    """Surface area of the creature from a coarse marching mesh (about 2 % accurate)."""
    lo, hi = creature.bounds()
    return surface_area(*isosurface_on_random_grid(creature, float(np.max(hi - lo)) / 40.0, rng))


def _remove_fins(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop pairs of back-to-back duplicate triangles and the vertices left unused.

    Quadric decimation occasionally folds a valence-3 fan into such a "fin", whose edge is then
    shared by four faces; removing both copies restores a manifold surface.
    """
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    faces = faces[counts[inverse.ravel()] == 1]
    used = np.zeros(verts.shape[0], dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return verts[used], remap[faces]


def _is_closed_manifold(faces: np.ndarray) -> bool:
    """Every undirected edge is used by exactly two faces."""
    return bool(np.all(unique_edges(faces)[1] == 2))


def project_to_surface(creature: Creature, points: np.ndarray, steps: int = 2,
                       nearby: list[np.ndarray] | None = None) -> np.ndarray:
    """Newton steps ``p <- p - f(p) grad f / |grad f|^2`` onto the zero set of the body field.

    Args:
        points: ``(n, 3)`` positions near the surface.
        steps: Newton steps.
        nearby: per primitive, the indices of the points it can affect
            (:func:`~.primitives.nearby_points`); computed here when not given.

    Returns:
        ``(n, 3)`` projected positions (forward-difference gradients, step 1e-5 body lengths).
    """
    h = 1e-5
    n = points.shape[0]
    if nearby is None:
        nearby = nearby_points(creature.primitives, points, _PROJECTION_MARGIN)
    probe_nearby = [np.concatenate([idx + k * n for k in range(4)]) for idx in nearby]
    offsets = np.concatenate([np.zeros((1, 3)), np.eye(3) * h])
    for _ in range(steps):
        probe = (points[None] + offsets[:, None]).reshape(-1, 3)
        values = body_field(creature.primitives, probe, nearby=probe_nearby).reshape(4, n)
        grad = (values[1:] - values[0]).T / h
        step = values[0] / np.maximum(np.einsum("nd,nd->n", grad, grad), 1e-12)
        points = points - step[:, None] * grad
    return points


def relax_on_surface(creature: Creature, verts: np.ndarray, faces: np.ndarray, *,
                     iterations: int = 4, step: float = 0.5) -> np.ndarray:
    """Even out triangle shapes: tangential umbrella smoothing, then projection onto the surface.

    Connectivity is unchanged; vertices slide along the surface towards the centroid of their
    neighbours, which undoes the slivers of quadric decimation.

    Args:
        verts: ``(n, 3)`` positions on the creature's surface.
        faces: ``(m, 3)`` faces.

    Returns:
        ``(n, 3)`` relaxed positions on the surface.
    """
    umbrella = umbrella_operator(faces, verts.shape[0])
    nearby = nearby_points(creature.primitives, verts, _PROJECTION_MARGIN)  # vertices move little
    for _ in range(iterations):
        move = tangential_umbrella_move(verts, faces, umbrella)
        verts = project_to_surface(creature, verts + step * move, steps=1, nearby=nearby)
    return project_to_surface(creature, verts, steps=1, nearby=nearby)


def umbrella_operator(faces: np.ndarray, n_verts: int) -> tuple[sp.csr_matrix, np.ndarray]:
    """The one-ring averaging operator as ``(adjacency (n, n) sparse 0/1, 1 / degree (n,))``."""
    rows = faces[:, [0, 1, 2, 1, 2, 0]].ravel()
    cols = faces[:, [1, 2, 0, 0, 1, 2]].ravel()
    adjacency = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n_verts, n_verts))
    adjacency.data[:] = 1.0
    return adjacency, 1.0 / np.asarray(adjacency.sum(axis=1)).ravel()


def tangential_umbrella_move(verts: np.ndarray, faces: np.ndarray,
                             umbrella: tuple[sp.csr_matrix, np.ndarray]) -> np.ndarray:
    """``(n, 3)`` move of each vertex towards its neighbours' centroid, less its normal part
    (``umbrella`` from :func:`umbrella_operator`)."""
    adjacency, inv_degree = umbrella
    normals = vertex_normals(verts, faces)
    move = adjacency @ verts * inv_degree[:, None] - verts
    move -= np.einsum("nd,nd->n", move, normals)[:, None] * normals
    return move


def remesh_creature(creature: Creature, n_verts: int, rng: np.random.Generator, *, area: float,
                    fine_factor: float = 3.0, relax_iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """A closed genus-0 mesh of the creature's rest surface with exactly ``n_verts`` vertices.

    Args:
        creature: the body.
        n_verts: target vertex count (at least 100).
        rng: draws the grid; different generators give unrelated connectivity.
        area: the surface area (:func:`estimate_area`), which sets the grid step.
        fine_factor: how many times more vertices the marching mesh has before decimation.
            The step is also capped at two thirds of the thinnest part's radius.
        relax_iterations: rounds of :func:`relax_on_surface` after decimation (0: none).

    Returns:
        ``(verts, faces)``: ``(n_verts, 3)`` float64 and ``(2 n_verts - 4, 3)`` int64.

    Raises:
        NotASphereError: the surface has several components or handles (the caller redraws).
    """
    if n_verts < 100:
        raise ValueError(f"n_verts must be at least 100, got {n_verts}")
    thinnest = min(p.radius for p in creature.primitives)
    spacing = min(np.sqrt(_MT_VERTS_PER_AREA * area / (fine_factor * n_verts)), thinnest / 1.5)
    fine_verts, fine_faces = isosurface_on_random_grid(creature, spacing, rng)
    verts, faces = decimate_sphere(fine_verts, fine_faces, n_verts)
    if relax_iterations:
        verts = relax_on_surface(creature, verts, faces, iterations=relax_iterations)
    return verts, faces


def decimate_sphere(fine_verts: np.ndarray, fine_faces: np.ndarray, n_verts: int, margin: int = 0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation of a closed genus-0 mesh to exactly ``n_verts`` vertices.

    Removing the "fins" that decimation sometimes folds costs vertices, so the decimation is
    redone, asking for as many more.

    Args:
        fine_verts: ``(N, 3)`` with ``N >= n_verts``.
        fine_faces: ``(M, 3)`` outward faces of a closed genus-0 surface.
        margin: when positive, decimate to ``n_verts + margin`` vertices first and redo from that
            mesh (fast) rather than from the fine one (0: the creatures' route, kept as it was).

    Returns:
        ``(verts, faces)``: ``(n_verts, 3)`` float64 and ``(2 n_verts - 4, 3)`` int64.

    Raises:
        NotASphereError: the input or the result is not one closed genus-0 surface with
            ``n_verts`` vertices (the caller redraws).
    """
    try:
        import fast_simplification
    except ImportError as exc:  # a declared dependency; say how to get it
        raise ImportError("torch_fmaps.synthetic needs fast-simplification for quadric decimation: "
                          "pip install fast-simplification") from exc

    chi = euler_characteristic(fine_verts.shape[0], fine_faces)
    if chi != 2 or fine_verts.shape[0] < n_verts:
        raise NotASphereError(f"fine mesh has Euler characteristic {chi} and "
                              f"{fine_verts.shape[0]} vertices")
    fine_faces = fine_faces.astype(np.int32)
    if margin > 0:
        fine_verts, fine_faces = fast_simplification.simplify(fine_verts, fine_faces,
                                                              target_count=2 * (n_verts + margin) - 4)
        fine_verts, fine_faces = _remove_fins(fine_verts, fine_faces.astype(np.int64))
        fine_faces = fine_faces.astype(np.int32)
    extra = 0
    for _ in range(3):  # each fin removal costs a vertex: ask for that many more and retry
        target_faces = 2 * (n_verts + extra) - 4  # V - E + F = 2 with E = 3F / 2
        verts, faces = fast_simplification.simplify(fine_verts, fine_faces, target_count=target_faces)
        verts, faces = _remove_fins(verts, faces.astype(np.int64))
        if verts.shape[0] >= n_verts:
            break
        extra += n_verts - verts.shape[0]
    if (verts.shape[0] != n_verts or euler_characteristic(verts.shape[0], faces) != 2
            or not _is_closed_manifold(faces)):
        raise NotASphereError(f"decimation gave {verts.shape[0]} vertices (wanted {n_verts}), Euler "
                              f"characteristic {euler_characteristic(verts.shape[0], faces)}, "
                              f"manifold: {_is_closed_manifold(faces)}")
    return verts, faces
