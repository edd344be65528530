"""Damage augmentation of synthetic pairs: the meshes a matcher meets in use, after its repairs.

Real scans come with holes and noise; ``match`` fills the holes (:mod:`torch_fmaps.holes`) and
keeps the noise. A network trained on clean synthetic meshes only never saw a filled lid or a
noisy surface, and its features can move far from the damage (TOSCA_r horse14 with a 1 % hole:
22 % away from the hole, WKS's 2 %). :func:`damage_pair` gives a pair the same treatment as the
inference pipeline: each side is, with probability ``p``, damaged by one of the kinds below with a
random size, then prepared by :func:`~torch_fmaps.prepare.prepare_mesh` (the default repairs:
holes filled), and the ground truth is carried through the repairs. The sizes are drawn from
wide ranges on purpose rather than matched to any benchmark's damage:

- ``"hole"``: one hole of 0.3-3 % of the vertices;
- ``"scan_holes"``: 4-20 holes of 0.05-0.5 % each;
- ``"noise"``: Gaussian vertex noise of 0.05-0.3 mean edge lengths;
- ``"scan"``: noise of 0.05-0.2 edge lengths and 4-20 small holes together.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from ..mesh import TriangleMesh
from ..prepare import prepare_mesh
from .damage import add_noise, remove_patch, remove_patches
from .groundtruth import vertex_face_incidence
from .pairs import SyntheticPair

#: The augmentation kinds :class:`DamageAugment` may name.
AUGMENT_KINDS: tuple[str, ...] = ("hole", "scan_holes", "noise", "scan")


@dataclass(frozen=True)
class DamageAugment:
    """Which sides of a pair are damaged, and how.

    Attributes:
        p: probability that a side (x or y) is damaged, independently of the other.
        kinds: the kinds drawn from (uniformly; a kind listed twice is drawn twice as often).
    """

    p: float = 0.5
    kinds: tuple[str, ...] = ("hole", "scan_holes", "noise", "scan")

    def __post_init__(self) -> None:
        unknown = [k for k in self.kinds if k not in AUGMENT_KINDS]
        if not 0.0 <= self.p <= 1.0 or not self.kinds or unknown:
            raise ValueError(f"DamageAugment needs 0 <= p <= 1 and kinds among {AUGMENT_KINDS}; got p={self.p!r}, "
                             f"kinds={self.kinds!r}.")


def damage_shape(mesh: TriangleMesh, kind: str, rng: np.random.Generator) -> TriangleMesh:
    """``mesh`` damaged by ``kind`` (:data:`AUGMENT_KINDS`) with sizes drawn from ``rng``; input
    vertices keep their indices (holes leave them unreferenced)."""
    if kind not in AUGMENT_KINDS:
        raise ValueError(f"damage kind must be one of {AUGMENT_KINDS}, got {kind!r}.")
    seed = int(rng.integers(1 << 31))
    if kind == "hole":
        return remove_patch(mesh, float(rng.uniform(0.003, 0.03)), seed=seed)
    if kind in ("noise", "scan"):
        mesh = add_noise(mesh, float(rng.uniform(0.05, 0.3 if kind == "noise" else 0.2)), seed=seed)
    if kind in ("scan_holes", "scan"):
        patch_seed = seed + 1 if kind == "scan" else seed  # after noise, the patches draw their own stream
        mesh = remove_patches(mesh, int(rng.integers(4, 21)), (0.0005, 0.005), seed=patch_seed)
    return mesh


def _vertex_points(p2p_yx: torch.Tensor, mesh_x: TriangleMesh) -> tuple[torch.Tensor, torch.Tensor]:
    """``face_yx``, ``bary_yx`` of the vertices ``p2p_yx`` of x: a face holding each vertex and
    the one-hot barycentric coordinates of that vertex in it."""
    faces = mesh_x.faces
    incidence = vertex_face_incidence(faces.numpy(), mesh_x.n_verts)  # every prepared vertex has a face
    face_yx = torch.from_numpy(incidence.indices[incidence.indptr[p2p_yx.numpy()]].astype(np.int64))
    bary_yx = (faces[face_yx] == p2p_yx[:, None]).to(torch.float64)
    return face_yx, bary_yx


def damage_pair(pair: SyntheticPair, augment: DamageAugment, seed: int) -> tuple[SyntheticPair, tuple[str, str]]:
    """``pair`` with each side damaged with
    probability ``augment.p`` and prepared as ``match`` prepares its input.

    Ground truth is carried through: a kept vertex of y keeps its partner, mapped to the
    prepared x (a vertex of x that a hole removed stands in as its nearest prepared vertex); a
    vertex that filled a hole of y takes the partner of its nearest kept vertex. Side labels
    and the mirror ground truth follow the same way; ``face_yx``/``bary_yx`` become the matched
    vertices of x (one-hot). The draw is fixed by ``seed``.

    Returns:
        the damaged pair (the input itself when neither side was drawn) and the kinds applied
        to x and y (``""`` for an undamaged side).
    """
    rng = np.random.default_rng([seed, 977])
    drawn = [str(rng.choice(augment.kinds)) if rng.random() < augment.p else "" for _ in range(2)]
    if not any(drawn):
        return pair, ("", "")
    px, py = (prepare_mesh(damage_shape(mesh, kind, rng) if kind else mesh)  # prepare_mesh does not warn
              for mesh, kind in zip((pair.x, pair.y), drawn))

    def to_x(p2p: torch.Tensor | None) -> torch.Tensor | None:
        return None if p2p is None else px.lift[p2p[py.kept]]

    p2p_yx = to_x(pair.p2p_yx)
    face_yx, bary_yx = _vertex_points(p2p_yx, px.mesh)
    return replace(
        pair, x=px.mesh, y=py.mesh, p2p_yx=p2p_yx, face_yx=face_yx, bary_yx=bary_yx,
        side_x=None if pair.side_x is None else pair.side_x[px.kept],
        side_y=None if pair.side_y is None else pair.side_y[py.kept],
        p2p_sym_yx=to_x(pair.p2p_sym_yx)), (drawn[0], drawn[1])
