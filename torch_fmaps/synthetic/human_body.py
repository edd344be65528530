"""The Anny body model (optional ``anny`` package): loading once per process, the watertight
body component, per-vertex annotations, posing and a self-intersection measure.

Only Anny's own topology is used (its watertight body; the eyes and the mouth's inner parts are
dropped), never a code path of anny that downloads data. The first load on a machine builds
anny's data cache (minutes, once); later loads take a second or two.
"""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..geometry import vertex_normals
from .human_pose import pose_rotvecs, random_pose_angles, rig_axes, rotvecs_to_transforms

#: Pose draws per shape before the least self-intersecting one is kept.
POSE_ATTEMPTS = 6
#: Largest accepted depth of one body part inside another, in body heights.
MAX_PENETRATION = 0.012

_INSTALL_HINT = ('the "human" synthetic family needs the anny body model: pip install -e ".[humans]" '
                 '(or pip install "anny>=0.6")')


def _import_anny():
    try:
        import anny
    except ImportError as exc:
        raise ImportError(_INSTALL_HINT) from exc
    return anny


def _anny_cache_is_empty() -> bool:
    """No built model data in anny's cache directory yet (the next ``anny.Anny()`` builds it)."""
    from anny.models.model_data import CURRENT_DATA_VERSION
    from anny.paths import get_anny_cache_path

    root = get_anny_cache_path()
    return root is None or not any(
        (Path(root) / f"v{CURRENT_DATA_VERSION}").glob("build_compact_model_data_*.safetensors"))


def _build_model(anny) -> Any:
    """``anny.Anny()`` (plain linear blend skinning, no warp kernels); when anny's data cache is
    empty, say that the one-time build runs and show the elapsed time while it does."""
    def construct():
        return anny.Anny(skinning_method="lbs")

    if not _anny_cache_is_empty():
        return construct()
    print("building anny's data cache (once per machine; several minutes on a loaded machine) ...",
          file=sys.stderr, flush=True)
    from tqdm.auto import tqdm

    result: dict[str, Any] = {}

    def run() -> None:
        try:
            result["model"] = construct()
        except BaseException as exc:  # re-raised in the caller's thread
            result["error"] = exc

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    with tqdm(desc="anny cache", unit="s", bar_format="{desc}: {elapsed} elapsed") as bar:
        while worker.is_alive():
            worker.join(1.0)
            bar.update(1)
    if "error" in result:
        raise result["error"]
    return result["model"]


@dataclass(frozen=True, eq=False)
class AnnyBody:
    """The Anny model with its watertight body component and per-vertex annotations.

    Attributes:
        model: the ``anny.Anny`` module.
        vertices: ``(n,)`` Anny vertex index of each body vertex (the largest component).
        faces: ``(m, 3)`` int64 body faces in body-vertex indices (outward, genus 0).
        side: ``(n,)`` right minus left skinning weight of each body vertex, in ``[-1, 1]``.
        mirror: ``(n,)`` the body vertex at the mirror image of each template vertex.
        segment: ``(n,)`` body part of each vertex (for the self-intersection test).
        axes: rotation axes of the rig (:func:`.human_pose.rig_axes`).
    """

    model: Any
    vertices: np.ndarray
    faces: np.ndarray
    side: np.ndarray
    mirror: np.ndarray
    segment: np.ndarray
    axes: dict[str, np.ndarray]

    @property
    def bone_labels(self) -> list[str]:
        return list(self.model.bone_labels)

    def pose(self, phenotype: dict[str, float], rotvecs: np.ndarray) -> np.ndarray:
        """Body vertices ``(B, n, 3)`` (Anny frame, metres) of one phenotype in ``B`` poses given
        as rotation vectors ``(B, n_bones, 3)``."""
        import torch

        deltas = torch.from_numpy(rotvecs_to_transforms(rotvecs))
        with torch.no_grad():
            out = self.model(pose_parameters=deltas,
                             phenotype_kwargs={k: torch.tensor([float(v)], dtype=torch.float64)
                                               for k, v in phenotype.items()})
        return out["vertices"].numpy()[:, self.vertices]


_BODY: list[AnnyBody] = []
_BODY_LOCK = threading.Lock()

# Anny bones (the side suffix dropped) grouped into body parts for the self-intersection test.
_SEGMENTS = {
    "torso": ("root", "pelvis", "spine05", "spine04", "spine03", "spine02", "spine01", "clavicle"),
    "head": ("neck01", "neck02", "neck03", "head", "eye"),
    "upper_arm": ("shoulder01", "upperarm01", "upperarm02"),
    "forearm": ("lowerarm01", "lowerarm02", "wrist", "finger", "metacarpal"),
    "thigh": ("upperleg01", "upperleg02"),
    "shin": ("lowerleg01", "lowerleg02", "foot", "toe"),
}


def _segment_of_bone(label: str) -> int:
    """Index of a body part: 0 torso, 1 head, then left/right pairs of the limb parts."""
    base, _, side = label.partition(".")
    stem = base.split("-")[0].rstrip("0123456789") if base.startswith(("finger", "toe", "metacarpal")) else base
    for i, (name, bones) in enumerate(_SEGMENTS.items()):
        if stem in bones or base in bones:
            if i < 2:
                return i
            return 2 + 2 * (i - 2) + (1 if side == "R" else 0)
    raise KeyError(label)


def anny_body() -> AnnyBody:
    """The process's Anny body (loaded on the first call, then reused)."""
    with _BODY_LOCK:
        if not _BODY:
            _BODY.append(_load_body())
        return _BODY[0]


def _load_body() -> AnnyBody:
    anny = _import_anny()
    import torch

    model = _build_model(anny)
    faces = model.faces.numpy().astype(np.int64)
    n = model.template_vertices.shape[0]
    adjacency = sp.coo_matrix((np.ones(faces.size), (faces.ravel(), np.roll(faces, 1, axis=1).ravel())),
                              shape=(n, n))
    _, label = connected_components(adjacency, directed=False)
    body = int(np.argmax(np.bincount(label)))
    vertices = np.flatnonzero(label == body)
    remap = np.full(n, -1)
    remap[vertices] = np.arange(len(vertices))
    body_faces = remap[faces[np.all(label[faces] == body, axis=1)]]

    labels = list(model.bone_labels)
    weights = model.vertex_bone_weights.numpy()[vertices]
    bones = model.vertex_bone_indices.numpy()[vertices]
    bone_side = np.array([1.0 if b.endswith(".R") else -1.0 if b.endswith(".L") else 0.0 for b in labels])
    side = np.sum(weights * bone_side[bones], axis=1)
    bone_segment = np.array([_segment_of_bone(b) for b in labels])
    segment = bone_segment[bones[np.arange(len(vertices)), np.argmax(weights, axis=1)]]

    with torch.no_grad():
        rest = model()
    template = rest["vertices"].numpy()[0][vertices]
    _, mirror = cKDTree(template).query(template * np.array([-1.0, 1.0, 1.0]))
    heads = rest["rest_bone_heads"].numpy()[0]
    axes = rig_axes({b: heads[i] for i, b in enumerate(labels)})
    return AnnyBody(model, vertices, body_faces, side, mirror.astype(np.int64), segment, axes)


# Pairs of body parts allowed to touch: joints between them.
_ADJACENT = {(0, 1), (0, 2), (0, 3), (0, 6), (0, 7), (2, 4), (3, 5), (6, 8), (7, 9), (6, 7)}


def penetration_depth(body: AnnyBody, verts: np.ndarray, reach: float) -> float:
    """Deepest point of one body part inside another that it does not join.

    Over the vertices of each part within ``reach`` of another part (not joined to it), the
    largest distance behind that part's surface, along its vertex normal.

    Args:
        verts: ``(n, 3)`` posed body vertices.
        reach: search radius, in the units of ``verts``.

    Returns:
        The depth, in the units of ``verts`` (0 when nothing intersects).
    """
    normals = vertex_normals(verts, body.faces)
    parts = [np.flatnonzero(body.segment == s) for s in range(10)]
    trees = [cKDTree(verts[p]) for p in parts]
    deepest = 0.0
    for a in range(10):
        for b in range(10):
            if a == b or (min(a, b), max(a, b)) in _ADJACENT:
                continue
            dist, near = trees[b].query(verts[parts[a]], distance_upper_bound=reach)
            hit = np.isfinite(dist)
            if not hit.any():
                continue
            nb = parts[b][near[hit]]
            depth = -np.einsum("nd,nd->n", verts[parts[a]][hit] - verts[nb], normals[nb])
            deepest = max(deepest, float(depth.max()))
    return deepest


def draw_pose(body: AnnyBody, phenotype: dict[str, float], rng: np.random.Generator, height: float,
              strength: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A random pose and its posed body ``(rotvecs (n_bones, 3), verts (n, 3) Anny frame)``:
    the first of :data:`POSE_ATTEMPTS` draws whose self-intersection (:func:`penetration_depth`)
    stays under :data:`MAX_PENETRATION` times the body's ``height``, else the least
    intersecting draw."""
    best = None
    for _ in range(POSE_ATTEMPTS):
        left, right = random_pose_angles(rng, strength)
        rotvecs = pose_rotvecs(left, right, body.bone_labels, body.axes)
        verts = body.pose(phenotype, rotvecs[None])[0]
        depth = penetration_depth(body, verts, 0.03 * height) / height
        if best is None or depth < best[0]:
            best = (depth, rotvecs, verts)
        if depth < MAX_PENETRATION:
            break
    return best[1], best[2]
