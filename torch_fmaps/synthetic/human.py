"""The ``human`` synthetic family: shapes and pairs of bodies of the Anny model.

For a seed: a random phenotype (gender, age from children to the elderly, muscle, weight,
height, proportions), and for each shape an independent random pose within anatomical limits
(:mod:`.human_pose`) and an independent remeshing to a random vertex count in
``PairConfig.human_n_verts`` (3k-15k by default, log-uniform; :mod:`.mesh_remesh`).

Every vertex of a remeshed shape is a point of the Anny body (a face and barycentric
coordinates), so the shape is posed exactly with the body, and ground truth goes through the
shared Anny topology: a vertex of y is carried as that Anny point into x's body, where its
closest point on x's mesh is found. Meshing and ground truth happen in one canonical pose
(:data:`REMESH_POSE`: thighs and arms a little apart, so that no two body parts are within an
edge); each shape's own pose then moves its vertices with the body. The Anny point mirrored
(the template is left-right symmetric) gives the mirror ground truth, and Anny's ``.L`` / ``.R``
bones give each vertex a body side (:func:`side_labels`).

Random streams: ``default_rng([seed, 1])`` draws the phenotype, ``default_rng([seed, 2 + s])``
shape ``s``'s vertex count, pose and remeshing. ``PairConfig.noise + PairConfig.human_noise``
perturbs each shape's phenotype by ``N(0, noise + human_noise)`` (a non-isometric pair: two people
of related build). ``PairConfig.human_shared_mesh`` gives every shape of a seed one remeshing,
drawn from ``default_rng([seed, 0])`` (as registrations to a template share one connectivity).

Frames: ``+y`` up, ``+z`` forward and the body's left at ``+x`` (the creatures' convention),
scaled so that the body has unit surface area in the canonical pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import surface_area
from .distortion import edge_length_change
from .groundtruth import transfer_points
from .human_body import AnnyBody, anny_body, draw_pose
from .human_pose import DOFS, pose_rotvecs
from .mesh_remesh import remesh_mesh
from .pairs import PairConfig, PosedShape
from .remesh import NotASphereError

HUMAN_KIND = "human"
#: Phenotype parameters drawn for each body (anny's names), all in ``[0, 1]``.
PHENOTYPE_LABELS = ("gender", "age", "muscle", "weight", "height", "proportions")
#: Anny's frame (``+z`` up, ``-y`` forward) to the library's (``+y`` up, ``+z`` forward).
ANNY_TO_LIBRARY = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
#: The canonical pose (angles in degrees, both sides) in which shapes are meshed and ground
#: truth is found.
REMESH_POSE = {"hip_abduct": -12.0, "shoulder_abduct": -15.0, "elbow": -25.0}
#: Remeshing attempts (fresh jitter) before giving up.
REMESH_ATTEMPTS = 10
#: Side weight (right minus left skinning weight) beyond which a point is on a side.
SIDE_THRESHOLD = 0.5
#: Body-side labels.
LEFT, MIDLINE, RIGHT = -1, 0, 1


@dataclass(frozen=True)
class HumanSubject:
    """One body. ``kind`` is ``"human"`` (as a :class:`~.creatures.Creature`'s is its family)."""

    phenotype: dict[str, float]
    kind: str = field(default=HUMAN_KIND)


@dataclass(frozen=True, eq=False)
class HumanShape(PosedShape):
    """A remeshed, posed human (``rest_verts`` are in the canonical pose).

    Attributes:
        face: ``(n,)`` the Anny body face holding each vertex.
        bary: ``(n, 3)`` its barycentric coordinates there.
        body_rest: ``(n_body, 3)`` the Anny body of this shape in the canonical pose.
        side: ``(n,)`` int8 body side of each vertex (:data:`LEFT`, :data:`MIDLINE`, :data:`RIGHT`).
    """

    face: np.ndarray
    bary: np.ndarray
    body_rest: np.ndarray
    side: np.ndarray


def random_phenotype(rng: np.random.Generator) -> dict[str, float]:
    """A random body: each parameter uniform in ``[0, 1]``, except age: a child (0.1-0.5) one
    time in five, otherwise an adult from young to old (0.5-1)."""
    values = {name: float(rng.uniform(0.0, 1.0)) for name in PHENOTYPE_LABELS}
    values["age"] = float(rng.uniform(0.1, 0.5) if rng.random() < 0.2 else rng.uniform(0.5, 1.0))
    return values


def _surface_points(verts: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    return np.einsum("qc,qcd->qd", bary, verts[faces[face]])


def side_labels(body: AnnyBody, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """``(q,)`` int8 body side of Anny points (faces and barycentric coordinates): the side whose
    bones hold more than :data:`SIDE_THRESHOLD` of the interpolated skinning weight, else
    :data:`MIDLINE`."""
    weight = np.einsum("qc,qc->q", bary, body.side[body.faces[face]])
    return np.where(weight > SIDE_THRESHOLD, RIGHT, np.where(weight < -SIDE_THRESHOLD, LEFT, MIDLINE)
                    ).astype(np.int8)


def _n_verts(config: PairConfig, rng: np.random.Generator) -> int:
    lo, hi = config.human_n_verts
    return int(round(np.exp(rng.uniform(np.log(lo), np.log(hi)))))


def _canonical_rotvecs(body: AnnyBody) -> np.ndarray:
    angles = np.array([REMESH_POSE.get(d.name, 0.0) for d in DOFS])
    return pose_rotvecs(angles, angles, body.bone_labels, body.axes)


def _to_library(canonical: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(3, 3)``: Anny's frame to the library's, scaled so that ``canonical`` has unit area."""
    return ANNY_TO_LIBRARY.T / np.sqrt(surface_area(canonical, faces))


def _remesh(body: AnnyBody, body_rest: np.ndarray, n: int, config: PairConfig, rng: np.random.Generator
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(faces, face, bary)`` of a remeshing of ``body_rest`` ``(n_body, 3)`` to ``n`` vertices
    (:func:`.mesh_remesh.remesh_mesh`, redrawn on a failed decimation)."""
    for _ in range(REMESH_ATTEMPTS - 1):
        try:
            return remesh_mesh(body_rest, body.faces, n, rng, relax_iterations=config.relax_iterations)
        except NotASphereError:
            pass
    return remesh_mesh(body_rest, body.faces, n, rng, relax_iterations=config.relax_iterations)  # or raise


def _shape(body: AnnyBody, phenotype: dict[str, float], canonical: np.ndarray, config: PairConfig,
           rng: np.random.Generator, mesh: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
           ) -> HumanShape:
    """One shape; ``canonical`` ``(n_body, 3)`` is the body in the canonical pose (Anny frame);
    ``mesh``: ``(faces, face, bary)`` to use instead of a remeshing of the shape's own."""
    n = _n_verts(config, rng)
    pose_rng, mesh_rng, noise_rng = (np.random.default_rng(s) for s in rng.bit_generator.seed_seq.spawn(3))
    to_library = _to_library(canonical, body.faces)  # the subject's scale, before the noise
    height = float(np.ptp(canonical[:, 2]))
    sigma = config.noise + config.human_noise
    if sigma > 0:
        phenotype = {k: float(np.clip(v + noise_rng.normal(0.0, sigma), 0.0, 1.0))
                     for k, v in phenotype.items()}
        canonical = body.pose(phenotype, _canonical_rotvecs(body)[None])[0]
    _, posed = draw_pose(body, phenotype, pose_rng, height, config.pose_strength)
    body_rest, body_posed = canonical @ to_library, posed @ to_library
    faces, face, bary = _remesh(body, body_rest, n, config, mesh_rng) if mesh is None else mesh
    rest = _surface_points(body_rest, body.faces, face, bary)
    verts = _surface_points(body_posed, body.faces, face, bary)
    return HumanShape(rest, verts, faces, edge_length_change(rest, verts, faces), face=face, bary=bary,
                      body_rest=body_rest, side=side_labels(body, face, bary))


def make_human_shapes(seed: int, n_shapes: int = 2, config: PairConfig = PairConfig()
                      ) -> tuple[HumanSubject, list[HumanShape]]:
    """One random body and ``n_shapes`` independently posed and remeshed shapes of it.

    With ``config.human_shared_mesh`` every shape has one connectivity, a remeshing of the
    subject's body drawn from ``default_rng([seed, 0])``. Deterministic in ``seed`` (and the
    configuration). Loads anny on the first call.
    """
    body = anny_body()
    phenotype = random_phenotype(np.random.default_rng([seed, 1]))
    canonical = body.pose(phenotype, _canonical_rotvecs(body)[None])[0]
    mesh = None
    if config.human_shared_mesh:
        mesh_rng = np.random.default_rng([seed, 0])
        mesh = _remesh(body, canonical @ _to_library(canonical, body.faces), _n_verts(config, mesh_rng), config,
                       mesh_rng)
    shapes = [_shape(body, phenotype, canonical, config, np.random.default_rng([seed, 2 + s]), mesh)
              for s in range(n_shapes)]
    return HumanSubject(phenotype), shapes


def human_ground_truth(x: HumanShape, y: HumanShape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(p2p_yx (n_y,), face_yx (n_y,), bary_yx (n_y, 3))`` between two shapes of a body.

    Each vertex of y, an Anny point, is placed on x's body in the canonical pose and its closest
    point on x's mesh taken there (the mirrored ground truth: :func:`human_mirror_p2p`).
    """
    points = _surface_points(x.body_rest, anny_body().faces, y.face, y.bary)
    return transfer_points(x.rest_verts, x.faces, points)


def human_mirror_p2p(x: HumanShape, y: HumanShape) -> np.ndarray:
    """``(n_y,)`` the vertex of x nearest to the mirror image of each vertex of y (left and right
    swapped), on x's body in the canonical pose."""
    points = _surface_points(x.body_rest, anny_body().faces, y.face, y.bary) * np.array([-1.0, 1.0, 1.0])
    return cKDTree(x.rest_verts).query(points)[1].astype(np.int64)
