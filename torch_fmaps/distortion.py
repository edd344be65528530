"""Geodesic distortion of a point map, without ground truth: did ZoomOut make the map worse?

ZoomOut matches the shapes' higher eigenfunctions to each other, which assumes a near-isometry.
Between shapes far from isometric (a gorilla and a person, a child and an adult) those
eigenfunctions do not correspond, and ZoomOut moves whole parts: TOSCA_r_nonisometric went from
8.33 before ZoomOut to 11.17 after, strict error ×100. The safeguard's score
(:mod:`torch_fmaps.safeguard`) does not see it; the geodesic distortion does. Sampled points of
y keep their distances under a good map, and under ZoomOut's moved parts they do not.

:class:`DistortionScorer` compares the edge-graph (Dijkstra) distances between
:data:`DISTORTION_SAMPLES` farthest-point samples of y with those between their images on x:
``mean |d_x(p(i), p(j)) − d_y(i, j)| / mean d_y(i, j)``, 0 for an isometry (at one scale: ``match``
scales each shape to unit area). Graph distances overestimate geodesics by the edges' zigzag,
alike on both shapes of a pair, and only two maps of the same pair are compared. The pipeline
keeps the map from before ZoomOut when its distortion is lower by more than
:data:`~torch_fmaps.config.ZOOMOUT_GUARD` (``MatchConfig.zoomout_guard``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch
from scipy.sparse.csgraph import dijkstra

from .errors import MapError
from .geometry import unique_edges, vertex_adjacency
from .mesh import TriangleMesh
from .pointwise import farthest_point_sampling

#: Samples of y whose pairwise distances are compared. Chosen on 24 held-out synthetic pairs of
#: two people (Anny, phenotypes N(0, 1) apart): 50 samples picked the worse map on 4 more pairs
#: than 100 did, or than 150 heat-method geodesics (potpourri3d) did.
DISTORTION_SAMPLES = 100


def edge_graph(mesh: TriangleMesh) -> sp.csr_matrix:
    """``(n, n)`` symmetric sparse matrix of the mesh's edge lengths."""
    edges, _ = unique_edges(mesh.faces.numpy())
    verts = mesh.verts.double().numpy()
    return vertex_adjacency(edges, mesh.n_verts, np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1))


def _sample_distances(graph: sp.csr_matrix, points: np.ndarray) -> np.ndarray:
    """``(s, s)`` symmetric graph distances between ``points (s,)`` (repeats allowed)."""
    sources, inverse = np.unique(points, return_inverse=True)
    d = dijkstra(graph, directed=True, indices=sources)[:, points][inverse]
    return 0.5 * (d + d.T)


class DistortionScorer:
    """Geodesic distortion of point maps ``y → x`` of one pair; y's distances are computed once.

    Args:
        mesh_x, mesh_y: the two shapes (one connected surface each, as ``match`` prepares them).
        n_samples: farthest-point samples of y (at most its vertex count).

    Attributes:
        samples: ``(s,)`` int64 vertices of y whose images :meth:`distortion` takes.
    """

    def __init__(self, mesh_x: TriangleMesh, mesh_y: TriangleMesh, n_samples: int = DISTORTION_SAMPLES) -> None:
        self.samples = farthest_point_sampling(mesh_y.verts, min(n_samples, mesh_y.n_verts))
        self._d_y = _sample_distances(edge_graph(mesh_y), self.samples.numpy())
        self._graph_x = edge_graph(mesh_x)
        self._n_x = mesh_x.n_verts

    def distortion(self, images: torch.Tensor) -> float:
        """``mean |d_x − d_y| / mean d_y`` over the pairs of samples, from ``images (s,)``: the
        vertex of x matched to each of :attr:`samples`. Pairs out of reach on either shape (none on
        one connected surface) are left out."""
        images = torch.as_tensor(images).long()
        if images.shape != self.samples.shape or int(images.min()) < 0 or int(images.max()) >= self._n_x:
            raise MapError(f"images must hold a vertex of x (0..{self._n_x - 1}) for each of the "
                             f"{self.samples.numel()} samples of y.")
        d_x = _sample_distances(self._graph_x, images.numpy())
        finite = np.isfinite(d_x) & np.isfinite(self._d_y)
        return float(np.abs(d_x - self._d_y)[finite].mean() / self._d_y[finite].mean())
