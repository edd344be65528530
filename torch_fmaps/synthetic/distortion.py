"""How far a deformation or a ground-truth map is from an isometry.

Geodesic distances use the heat method (Crane et al. 2013, potpourri3d), not exact geodesics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import surface_area, unique_edges


def edge_length_change(rest_verts: np.ndarray, posed_verts: np.ndarray, faces: np.ndarray) -> float:
    """Mean relative change of edge lengths ``|l' - l| / l`` of one mesh in two poses.

    Args:
        rest_verts, posed_verts: ``(n, 3)`` positions with the same connectivity.
        faces: ``(m, 3)``.
    """
    e, _ = unique_edges(faces)
    rest = np.linalg.norm(rest_verts[e[:, 0]] - rest_verts[e[:, 1]], axis=1)
    posed = np.linalg.norm(posed_verts[e[:, 0]] - posed_verts[e[:, 1]], axis=1)
    return float(np.mean(np.abs(posed - rest) / np.maximum(rest, 1e-300)))


def geodesic_matrix(verts: np.ndarray, faces: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """Heat-method geodesic distances ``(s, s)`` between the vertices ``sources`` ``(s,)``."""
    import potpourri3d as pp3d

    solver = pp3d.MeshHeatMethodDistanceSolver(np.ascontiguousarray(verts, dtype=np.float64),
                                               np.ascontiguousarray(faces, dtype=np.int64))
    d = np.stack([solver.compute_distance(int(s))[sources] for s in sources])
    return 0.5 * (d + d.T)


@dataclass(frozen=True)
class GeodesicDistortion:
    """Agreement of geodesic distances across a correspondence, on sampled point pairs.

    Attributes:
        correlation: Pearson correlation of ``D_x(i, j)`` and ``D_y(i', j')``, pairs ``i < j``.
        mean_relative_change: mean of ``|D_y - D_x| / D_x`` (with distances over
            ``sqrt(area)`` of each shape, so uniform scale does not count).
    """

    correlation: float
    mean_relative_change: float


def geodesic_distortion(verts_x: np.ndarray, faces_x: np.ndarray, verts_y: np.ndarray,
                        faces_y: np.ndarray, corr_x: np.ndarray, corr_y: np.ndarray, *,
                        n_samples: int = 64, seed: int = 0) -> GeodesicDistortion:
    """Geodesic distortion of a ground-truth correspondence.

    Args:
        verts_x, faces_x: shape x, ``(n_x, 3)`` and ``(m_x, 3)``.
        verts_y, faces_y: shape y.
        corr_x, corr_y: ``(c,)`` vertex indices; ``corr_x[i]`` on x and ``corr_y[i]`` on y are
            the same point (``.vts`` rows of two shapes, or ``p2p_yx`` and ``arange(n_y)``).
        n_samples: correspondences sampled uniformly at random.
        seed: seeds the sample.
    """
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(corr_x), size=min(n_samples, len(corr_x)), replace=False)
    dx = geodesic_matrix(verts_x, faces_x, np.asarray(corr_x)[pick])
    dy = geodesic_matrix(verts_y, faces_y, np.asarray(corr_y)[pick])
    iu = np.triu_indices(len(pick), k=1)
    dx, dy = dx[iu], dy[iu]
    dx = dx / np.sqrt(surface_area(verts_x, faces_x))
    dy = dy / np.sqrt(surface_area(verts_y, faces_y))
    valid = dx > 1e-6
    return GeodesicDistortion(correlation=float(np.corrcoef(dx, dy)[0, 1]),
                              mean_relative_change=float(np.mean(np.abs(dy - dx)[valid] / dx[valid])))
