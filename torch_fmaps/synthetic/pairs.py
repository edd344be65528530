"""Synthetic near-isometric shapes and pairs from a seed: the orchestration of the pieces.

For one seed: draw a creature (:mod:`.creatures`), then for each shape of it draw an
independent remeshing of the rest surface (:mod:`.remesh`), optional non-isometric noise and a
pose (:mod:`.deform`). Ground truth between two shapes is found in the rest frame, where both
meshes sample the same surface (:mod:`.groundtruth`).

The family is ``kinds[seed % len(kinds)]``; the ``"human"`` family (bodies of the Anny model,
an optional dependency) is made by :mod:`.human`. Random streams are
``numpy.random.default_rng([seed, stream, attempt])`` with stream 1 for the creature and
``2 + s`` for shape ``s`` (no stream 0: numpy's seeding ignores trailing zeros), so changing the
pose strength or noise of a configuration keeps the body and the meshes; ``attempt`` counts
redraws of a creature whose surface was not a sphere. Creatures are normalised to unit
surface area.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

import numpy as np
import torch

from ..mesh import TriangleMesh
from .creatures import CREATURE_KINDS, Creature, random_creature
from .deform import non_isometric_noise, pose_points, random_pose
from .distortion import GeodesicDistortion, edge_length_change, geodesic_distortion
from .groundtruth import transfer_points
from .remesh import NotASphereError, estimate_area, remesh_creature

#: Every family ``PairConfig.kinds`` may name: the creatures and Anny's humans (:mod:`.human`).
FAMILIES = CREATURE_KINDS + ("human",)
#: Version of the human generator, part of the cache key of configurations that draw humans
#: (bumped when a human pair would change for the same seed, so creature caches stay valid).
HUMAN_GENERATOR_VERSION = 2
#: Redraws of a creature before giving up (a redraw is needed for well under 5 % of seeds).
MAX_ATTEMPTS = 10
#: Grids tried per mesh before the creature is redrawn.
GRID_ATTEMPTS = 3


@dataclass(frozen=True)
class PairConfig:
    """How synthetic shapes are made.

    Attributes:
        n_verts: nominal vertex count of each mesh (2k-20k is the intended range).
        n_verts_jitter: each mesh's count is drawn uniformly in ``n_verts · (1 ± jitter)``, so
            the two shapes of a pair differ in size as well as connectivity.
        pose_strength: multiplies every joint's rotation limit (0: rest pose).
        noise: non-isometric noise level (0: near-isometric; 0.05 mild; 0.2 strong).
        kinds: creature families; seed ``s`` makes a ``kinds[s % len(kinds)]``.
        fine_factor: marching mesh size over the target before decimation.
        relax_iterations: rounds of tangential relaxation after decimation; 0 keeps the
            curvature-adapted, anisotropic triangles of quadric decimation (a harder variant:
            95th-percentile triangle aspect about 25 instead of about 4).
        skin_smoothness: skinning-weight temperature, in part radii.
        human_n_verts: ``(lo, hi)`` vertex counts of ``"human"`` shapes, drawn log-uniformly
            (``n_verts`` and its jitter apply to the creatures).
        human_noise: phenotype noise of ``"human"`` shapes only, added to ``noise``: each shape's
            phenotype parameters move by ``N(0, noise + human_noise)`` from the subject's, so the
            two shapes of a pair are two people of related build (0.3: another weight, build and
            height), while the creatures stay near-isometric.
        human_shared_mesh: give the shapes of a ``"human"`` pair one connectivity (a remeshing
            of the subject's body, ``human_n_verts`` vertices), as registrations to one template
            share theirs; the ground truth is still found by closest points.
    """

    n_verts: int = 5000
    n_verts_jitter: float = 0.1
    pose_strength: float = 1.0
    noise: float = 0.0
    kinds: tuple[str, ...] = CREATURE_KINDS
    fine_factor: float = 3.0
    relax_iterations: int = 3
    skin_smoothness: float = 0.5
    human_n_verts: tuple[int, int] = (3000, 15000)
    human_noise: float = 0.0
    human_shared_mesh: bool = False

    def __post_init__(self) -> None:
        unknown = [k for k in self.kinds if k not in FAMILIES]
        if not self.kinds or unknown:
            raise ValueError(f"PairConfig.kinds must name families among {FAMILIES}, got {self.kinds!r}")
        lo, hi = self.human_n_verts
        if not 100 <= lo <= hi:
            raise ValueError(f"PairConfig.human_n_verts must be (lo, hi) with 100 <= lo <= hi, "
                             f"got {self.human_n_verts!r}")
        if not self.noise >= 0 or not self.human_noise >= 0:
            raise ValueError(f"PairConfig.noise and human_noise must be >= 0, got {self.noise!r} and "
                             f"{self.human_noise!r}")

    def key(self) -> str:
        """Short content hash of the configuration (cache directory names).

        Fields added after a configuration's pairs could first be cached
        (:data:`_KEY_LATER_FIELDS`) are left out while at their default, so those caches stay
        valid; configurations with humans also hash :data:`HUMAN_GENERATOR_VERSION`."""
        values = asdict(self)
        for name in _KEY_LATER_FIELDS:
            if values[name] == self.__dataclass_fields__[name].default:
                del values[name]
        if "human" in self.kinds:
            values["human_generator"] = HUMAN_GENERATOR_VERSION
        text = json.dumps(values, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


#: :class:`PairConfig` fields that its :meth:`~PairConfig.key` omits at their default value.
_KEY_LATER_FIELDS = ("human_n_verts", "human_noise", "human_shared_mesh")


@dataclass(frozen=True, eq=False)
class PosedShape:
    """One remeshed, posed shape of a creature.

    Attributes:
        rest_verts: ``(n, 3)`` positions on the rest surface (before noise and pose).
        verts: ``(n, 3)`` final positions.
        faces: ``(m, 3)`` faces.
        edge_change: mean relative edge-length change from rest to final.
    """

    rest_verts: np.ndarray
    verts: np.ndarray
    faces: np.ndarray
    edge_change: float


@dataclass(frozen=True, eq=False)
class SyntheticPair:
    """Two shapes of one creature with ground truth from y to x.

    Attributes:
        x, y: the meshes (independent connectivity and vertex counts).
        p2p_yx: ``(n_y,)`` int64, the vertex of x corresponding to each vertex of y.
        face_yx: ``(n_y,)`` int64, the face of x holding the corresponding point.
        bary_yx: ``(n_y, 3)`` float64, its barycentric coordinates in that face.
        seed: the seed that made the pair.
        kind: creature family.
        edge_change_x, edge_change_y: mean relative edge-length change of each shape from the
            rest pose (a per-shape isometry distortion).
        side_x, side_y: ``(n_x,)`` / ``(n_y,)`` int8 body side of each vertex (-1 left,
            0 midline, +1 right) for the ``"human"`` family, else ``None``.
        p2p_sym_yx: ``(n_y,)`` int64 the vertex of x at the mirror image (left and right
            swapped) of each vertex of y, for the ``"human"`` family, else ``None``.
    """

    x: TriangleMesh
    y: TriangleMesh
    p2p_yx: torch.Tensor
    face_yx: torch.Tensor
    bary_yx: torch.Tensor
    seed: int
    kind: str
    edge_change_x: float
    edge_change_y: float
    side_x: torch.Tensor | None = None
    side_y: torch.Tensor | None = None
    p2p_sym_yx: torch.Tensor | None = None

    def points_yx(self) -> torch.Tensor:
        """``(n_y, 3)`` the corresponding surface points on x (posed)."""
        return torch.einsum("qc,qcd->qd", self.bary_yx, self.x.verts[self.x.faces[self.face_yx]])

    def geodesic_distortion(self, n_samples: int = 64, seed: int = 0) -> GeodesicDistortion:
        """Geodesic distortion of the ground truth on ``n_samples`` random vertices of y
        (heat-method geodesics; see :func:`.distortion.geodesic_distortion`)."""
        return geodesic_distortion(self.x.verts.numpy(), self.x.faces.numpy(), self.y.verts.numpy(),
                                   self.y.faces.numpy(), self.p2p_yx.numpy(), np.arange(self.y.n_verts),
                                   n_samples=n_samples, seed=seed)


def _shape(creature: Creature, area: float, config: PairConfig, rng: np.random.Generator) -> PosedShape:
    """Remesh, perturb and pose one shape; raises :class:`NotASphereError` after failed grids."""
    n = int(round(config.n_verts * rng.uniform(1 - config.n_verts_jitter, 1 + config.n_verts_jitter)))
    pose_rng, noise_rng, grid_rng = (np.random.default_rng(s) for s in rng.bit_generator.seed_seq.spawn(3))
    for attempt in range(GRID_ATTEMPTS):
        try:
            rest, faces = remesh_creature(creature, n, grid_rng, area=area, fine_factor=config.fine_factor,
                                          relax_iterations=config.relax_iterations)
            break
        except NotASphereError:
            if attempt == GRID_ATTEMPTS - 1:
                raise
    perturbed = non_isometric_noise(creature, rest, noise_rng, config.noise)
    rotations = random_pose(creature.skeleton, pose_rng, config.pose_strength)
    posed = pose_points(creature, perturbed, rotations, config.skin_smoothness)
    return PosedShape(rest, posed, faces, edge_length_change(rest, posed, faces))


def make_shapes(seed: int, n_shapes: int = 2, config: PairConfig = PairConfig()
                ) -> tuple[Creature, list[PosedShape]]:
    """One creature and ``n_shapes`` independently remeshed and posed shapes of it.

    Deterministic in ``seed`` (and the configuration).

    Raises:
        RuntimeError: no creature with a spherical surface in :data:`MAX_ATTEMPTS` draws.
    """
    # families cycle with the seed, so any seed range is balanced and redraws keep the family
    kind = config.kinds[seed % len(config.kinds)]
    if kind == "human":
        from .human import make_human_shapes

        return make_human_shapes(seed, n_shapes, config)
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([seed, 1, attempt])
        creature = random_creature(rng, (kind,))
        creature = creature.normalised(estimate_area(creature, rng))
        area = estimate_area(creature, rng)
        try:
            shapes = [_shape(creature, area, config, np.random.default_rng([seed, 2 + s, attempt]))
                      for s in range(n_shapes)]
        except NotASphereError:
            continue
        return creature, shapes
    raise RuntimeError(f"seed {seed}: no creature with a closed genus-0 surface in {MAX_ATTEMPTS} draws")


def ground_truth(x: PosedShape, y: PosedShape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(p2p_yx (n_y,), face_yx (n_y,), bary_yx (n_y, 3))`` between two shapes of a creature,
    found by closest points in the rest frame (see :func:`.groundtruth.transfer_points`; humans
    through the shared Anny body, :func:`.human.human_ground_truth`)."""
    if hasattr(x, "body_rest"):
        from .human import human_ground_truth

        return human_ground_truth(x, y)
    return transfer_points(x.rest_verts, x.faces, y.rest_verts)


def make_pair(seed: int, config: PairConfig = PairConfig()) -> SyntheticPair:
    """A near-isometric pair ``(x, y)`` with ground truth, deterministic in ``seed``."""
    creature, (x, y) = make_shapes(seed, 2, config)
    p2p_yx, face_yx, bary_yx = ground_truth(x, y)
    extra = {}
    if hasattr(x, "body_rest"):
        from .human import human_mirror_p2p

        extra = dict(side_x=torch.from_numpy(x.side), side_y=torch.from_numpy(y.side),
                     p2p_sym_yx=torch.from_numpy(human_mirror_p2p(x, y)))
    return SyntheticPair(
        x=TriangleMesh(torch.from_numpy(x.verts), torch.from_numpy(x.faces), name=f"synth{seed}_x"),
        y=TriangleMesh(torch.from_numpy(y.verts), torch.from_numpy(y.faces), name=f"synth{seed}_y"),
        p2p_yx=torch.from_numpy(p2p_yx), face_yx=torch.from_numpy(face_yx),
        bary_yx=torch.from_numpy(bary_yx), seed=seed, kind=creature.kind,
        edge_change_x=x.edge_change, edge_change_y=y.edge_change, **extra)
