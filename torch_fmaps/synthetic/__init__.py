"""Procedural near-isometric shape pairs with ground truth (no real data involved).

A seed gives a random articulated creature (humanoid, quadruped or free form) made of implicit
primitives on a skeleton; each shape of it is an independent remeshing of the rest surface at a
chosen vertex count, re-posed by dual-quaternion skinning (plus optional non-isometric noise).
Ground truth comes from closest points in the rest frame. The ``"human"`` family
(:mod:`.human`, optional ``anny`` package) draws bodies of the Anny parametric model instead,
with per-vertex body sides and a mirror ground truth.

    >>> from torch_fmaps.synthetic import make_pair, PairConfig
    >>> pair = make_pair(seed=3, config=PairConfig(n_verts=5000))
    >>> pair.p2p_yx.shape == (pair.y.n_verts,)
    True
"""

from ..viz import contact_sheet, correspondence_figure  # the package's pictures (re-exported)
from .creatures import CREATURE_KINDS, Creature, random_creature
from .dataset import SyntheticPairDataset, collate_pairs
from .distortion import GeodesicDistortion, edge_length_change, geodesic_distortion
from .export import export_dataset
from .pairs import FAMILIES, PairConfig, PosedShape, SyntheticPair, make_pair, make_shapes

__all__ = [
    "CREATURE_KINDS", "Creature", "random_creature",
    "FAMILIES", "PairConfig", "PosedShape", "SyntheticPair", "make_pair", "make_shapes",
    "SyntheticPairDataset", "collate_pairs", "export_dataset",
    "contact_sheet", "correspondence_figure",
    "GeodesicDistortion", "edge_length_change", "geodesic_distortion",
]
