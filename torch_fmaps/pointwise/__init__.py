"""Functional maps <-> point maps, and their refinement, one room each.

- :mod:`.nearest`: blockwise nearest neighbours (memory ``block × n_ref``, never ``n × n``);
- :mod:`.convert`: ``fmap_to_p2p`` and ``p2p_to_fmap`` (``C_xy = Φ_y⁺ Π_yx Φ_x``), map checks;
- :mod:`.refine`: spectral ICP, ZoomOut (optionally on farthest-point samples), its polish;
- :mod:`.isometry`: the polish's edge-length term (a match keeps the lengths of y's edges);
- :mod:`.sinkhorn`: ZoomOut with the fast Sinkhorn filter (sparse soft maps).

Directions follow DESIGN.md §4: ``C_xy`` (``k_y × k_x``) maps functions on x to functions on y;
``p2p_yx[j]`` is the vertex of x matched to vertex ``j`` of y.
"""

from ..errors import MapError
from .convert import check_p2p, fmap_to_p2p, p2p_to_fmap
from .isometry import EdgeLengths
from .nearest import NN_BLOCK_ELEMENTS, knn, nearest_among, nearest_neighbour, spatial_neighbours
from .refine import (RefinedMap, farthest_point_sampling, icp_refine, nearest_orthogonal, polish, zoomout,
                     zoomout_from_p2p, zoomout_sizes)
from .sinkhorn import SoftMap, sinkhorn_soft_map, sinkhorn_zoomout, soft_map_to_fmap

__all__ = ["MapError", "check_p2p", "fmap_to_p2p", "p2p_to_fmap", "EdgeLengths", "NN_BLOCK_ELEMENTS", "knn", "nearest_among", "nearest_neighbour",
           "spatial_neighbours", "RefinedMap", "farthest_point_sampling", "icp_refine", "nearest_orthogonal",
           "polish", "zoomout",
           "zoomout_from_p2p", "zoomout_sizes", "SoftMap", "sinkhorn_soft_map", "sinkhorn_zoomout",
           "soft_map_to_fmap"]
