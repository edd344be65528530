"""Remeshing a closed triangle mesh to a chosen vertex count, with a connectivity of its own.

The route for bodies given as meshes (the creatures' route meshes an implicit surface instead):
a midpoint subdivision (each triangle into four) unless the input has :data:`FINE_FACTOR` times
the target's vertices already, a random tangential jitter of every vertex, quadric decimation to
exactly the target count (:func:`.remesh.decimate_sphere`), rounds of tangential relaxation, and
a projection onto the input surface. Every output vertex is returned as a point of the input
mesh (a face and barycentric coordinates), so any field on the input mesh, its vertex positions
in another pose included, carries over exactly. Two calls with different generators give
unrelated triangles: the jitter moves the collapse order of the decimation, and no input vertex
survives as such.
"""

from __future__ import annotations

import numpy as np

from ..geometry import face_cross
from .groundtruth import closest_points_on_mesh
from .remesh import decimate_sphere, tangential_umbrella_move, umbrella_operator

#: Jitter of each fine vertex along its tangent plane, in units of its mean edge length.
JITTER = 0.3
#: The input is subdivided first unless it has this many times the target's vertices.
FINE_FACTOR = 3.0


def midpoint_subdivision(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every triangle into four at its edge midpoints.

    Returns:
        ``(verts, faces)``: ``(n + e, 3)`` (the input vertices first, then one per edge) and
        ``(4 m, 3)`` with the input orientation.
    """
    n = verts.shape[0]
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    unique, inverse = np.unique(edges[:, 0] * n + edges[:, 1], return_inverse=True)
    mid = n + inverse.reshape(3, -1).T  # (m, 3): midpoint of edge (0,1), (1,2), (2,0)
    a, b = unique // n, unique % n
    new_verts = np.concatenate([verts, 0.5 * (verts[a] + verts[b])])
    v0, v1, v2 = faces.T
    m01, m12, m20 = mid.T
    new_faces = np.concatenate([np.stack([v0, m01, m20], 1), np.stack([v1, m12, m01], 1),
                                np.stack([v2, m20, m12], 1), np.stack([m01, m12, m20], 1)])
    return new_verts, new_faces


def tangential_jitter(verts: np.ndarray, faces: np.ndarray, rng: np.random.Generator,
                      amount: float = JITTER) -> np.ndarray:
    """``(n, 3)`` vertices moved by a random tangent vector of length up to ``amount`` times
    their mean edge length."""
    face_normals = face_cross(verts, faces)
    normals = np.stack([np.bincount(faces.ravel(), weights=np.repeat(face_normals[:, d], 3),
                                    minlength=len(verts)) for d in range(3)], axis=1)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    length = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    mean_edge = np.bincount(edges[:, 0], weights=length, minlength=len(verts)) / np.maximum(
        np.bincount(edges[:, 0], minlength=len(verts)), 1)
    step = rng.standard_normal(verts.shape)
    step -= np.einsum("nd,nd->n", step, normals)[:, None] * normals
    step /= np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-30)
    return verts + (amount * mean_edge * rng.uniform(0, 1, len(verts)))[:, None] * step


def remesh_mesh(verts: np.ndarray, faces: np.ndarray, n_verts: int, rng: np.random.Generator, *,
                relax_iterations: int = 3, step: float = 0.5
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A new closed genus-0 mesh of the surface ``(verts, faces)`` with exactly ``n_verts`` vertices.

    Args:
        verts: ``(N, 3)`` vertices of a closed genus-0 mesh (``4 N`` should exceed ``n_verts``).
        faces: ``(M, 3)`` its outward faces.
        n_verts: target vertex count (at least 100).
        rng: draws the jitter; different generators give unrelated connectivity.
        relax_iterations: rounds of tangential relaxation (0: keep the decimation's triangles);
            they move vertices off the surface by far less than an edge, and the final
            projection puts them back.
        step: relaxation step, a fraction of the move to the neighbours' centroid.

    Returns:
        ``(new_faces, face, bary)``: ``(2 n_verts - 4, 3)`` int64 faces of the new mesh, and for
        each of its vertices the face ``(n_verts,)`` of the input mesh holding it and its
        barycentric coordinates ``(n_verts, 3)`` there.

    Raises:
        NotASphereError: decimation did not give a closed genus-0 mesh (redraw ``rng``).
    """
    if n_verts < 100:
        raise ValueError(f"n_verts must be at least 100, got {n_verts}")
    fine_verts, fine_faces = verts, faces
    if len(verts) < FINE_FACTOR * n_verts:
        fine_verts, fine_faces = midpoint_subdivision(verts, faces)
    fine_verts = tangential_jitter(fine_verts, fine_faces, rng)
    coarse, new_faces = decimate_sphere(fine_verts, fine_faces, n_verts, margin=10 + n_verts // 50)
    umbrella = umbrella_operator(new_faces, n_verts)
    for _ in range(relax_iterations):
        coarse = coarse + step * tangential_umbrella_move(coarse, new_faces, umbrella)
    face, bary, _ = closest_points_on_mesh(coarse, verts, faces)
    return new_faces, face, bary
