"""The polish's local isometry term: how well a point map keeps the lengths of y's edges.

A near-isometry keeps distances, and on the scale of one edge the geodesic and the straight
distance agree, so the vertex ``i`` of x matched to a vertex ``j`` of y should lie from the
matches of ``j``'s neighbours at about the lengths of ``j``'s edges. The spectral embedding at a
fixed basis size cannot tell apart vertices a fraction of its shortest wavelength apart; this
term can, and :func:`~torch_fmaps.pointwise.refine.polish` adds it to the embedding distance.
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import MapError
from ..geometry import unique_edges, vertex_adjacency


#: Entries of the ``(rows, m, D, 3)`` differences :meth:`EdgeLengths.scores` forms per block.
SCORE_BLOCK_ENTRIES = 1 << 22


class EdgeLengths:
    """y's 1-rings with their edge lengths, and x's vertex positions.

    :meth:`scores` gives, for candidate matches of every vertex ``j`` of y, the mean over ``j``'s
    edges ``(j, j')`` of ``(‖x_c − x_{p(j')}‖ − ‖y_j − y_{j'}‖)²``, divided by the mean squared
    edge length of y: 0 where the map keeps the 1-ring's edge lengths, scale-free.

    Args:
        verts_x: ``(n_x, 3)`` positions of x (the vertices the map's values index).
        verts_y: ``(n_y, 3)`` positions of y.
        faces_y: ``(m_y, 3)`` triangles of y; a vertex on no edge scores 0 for every candidate.

    The vertices are grouped by degree ``D`` (``rings``: ``(rows (n_D,), ring (n_D, D), lengths
    (n_D, D), 1 / (D mean_sq))``), so each group is scored with a few dense ``(rows, m, D)`` operations and no
    padding, in float32 (coordinates of a unit-area shape: edge lengths kept to about 1e-6 of
    their size).
    """

    def __init__(self, verts_x: torch.Tensor, verts_y: torch.Tensor, faces_y: torch.Tensor) -> None:
        if verts_x.ndim != 2 or verts_x.shape[1] != 3 or verts_y.ndim != 2 or verts_y.shape[1] != 3:
            raise MapError(f"EdgeLengths: positions must be (n, 3), got {tuple(verts_x.shape)} and "
                           f"{tuple(verts_y.shape)}.")
        n_y = verts_y.shape[0]
        edges, _ = unique_edges(faces_y.detach().cpu().numpy())
        vy = verts_y.detach().to(torch.float64).cpu().numpy()
        # the edge-length graph's rows are the rings: row j holds j's neighbours and edge lengths
        graph = vertex_adjacency(edges, n_y, np.linalg.norm(vy[edges[:, 0]] - vy[edges[:, 1]], axis=1))
        first, dst, length = graph.indptr[:-1], graph.indices.astype(np.int64), graph.data
        degree = np.diff(graph.indptr)
        mean_sq = max(float(np.square(length).mean()) if length.size else 1.0, np.finfo(np.float64).tiny)
        #: per degree D: the vertices, their rings, the ring's edge lengths, and 1 / (D mean_sq)
        self.rings: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]] = []
        for D in np.unique(degree[degree > 0]):
            rows = np.flatnonzero(degree == D)
            at = first[rows, None] + np.arange(D)  # (n_D, D) positions in the sorted edge list
            self.rings.append((torch.from_numpy(rows), torch.from_numpy(dst[at]),
                               torch.from_numpy(length[at]).to(torch.float32), 1.0 / (D * mean_sq)))
        self.verts_x = verts_x.detach().to(torch.float32).cpu()
        self.n_y = n_y

    def scores(self, p2p_yx: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """``(n_y, m)`` float64 scores of the ``candidates`` ``(n_y, m)`` of every vertex of y,
        its neighbours taken at their matches ``p2p_yx`` ``(n_y,)``."""
        if candidates.ndim != 2 or candidates.shape[0] != self.n_y or p2p_yx.shape != (self.n_y,):
            raise MapError(f"EdgeLengths.scores: candidates {tuple(candidates.shape)} and map "
                           f"{tuple(p2p_yx.shape)} must be (n_y, m) and (n_y,) with n_y = {self.n_y}.")
        m = candidates.shape[1]
        p2p, candidates = p2p_yx.cpu(), candidates.cpu()
        out = torch.zeros(candidates.shape, dtype=torch.float64)
        for rows, ring, lengths, weight in self.rings:
            step = max(1, SCORE_BLOCK_ENTRIES // (3 * m * ring.shape[1]))
            for s in range(0, rows.numel(), step):
                r = rows[s : s + step]
                at_ring = self.verts_x[p2p[ring[s : s + step]]]  # (b, D, 3): where the map puts the ring
                at_cand = self.verts_x[candidates[r]]  # (b, m, 3)
                stretch = (at_cand[:, :, None] - at_ring[:, None]).norm(dim=-1) - lengths[s : s + step, None]  # (b, m, D)
                out[r] = weight * stretch.square().sum(-1).to(torch.float64)
        return out.to(p2p_yx.device)

    def stretch(self, p2p_yx: torch.Tensor) -> float:
        """How far ``p2p_yx`` ``(n_y,)`` is from keeping y's edge lengths: the mean over the
        vertices of y of their :meth:`scores` at their own matches (0 for an isometry up to the
        vertex positions; blind to a mirror image, which keeps lengths)."""
        return float(self.scores(p2p_yx, p2p_yx.reshape(-1, 1)).mean())
