"""Random articulated creatures: a skeleton dressed in implicit primitives.

Three families, all with random proportions drawn from one ``numpy.random.Generator``:

- ``"humanoid"``: biped with human proportions (legs longer and thicker than arms, long feet,
  flat hands), arms hanging to raised, sometimes a tail;
- ``"quadruped"``: horizontal spine, four legs, neck and head (sometimes ears), a tail of 0-5
  segments; from dachshund to giraffe proportions;
- ``"freeform"``: one to three body blobs with 2-7 limbs of 1-4 segments, thin tentacles or
  thick stumps, some forking at the tip.

Sizes are drawn in units of about one body length; :meth:`Creature.normalised` then scales a
creature to unit surface area and thickens parts thinner than :data:`MIN_RADIUS`. Parts are laid
out with gaps so that non-adjacent parts do not fuse; the meshing step rejects the rare shape
whose surface is not a sphere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .primitives import Ellipsoid, Primitive, RoundCone
from .skeleton import Skeleton

CREATURE_KINDS = ("humanoid", "quadruped", "freeform")

#: No part of a normalised (unit-area) creature is thinner than this: thinner tubes would need a
#: much finer grid, and would be only a few triangles round at 2k vertices.
MIN_RADIUS = 0.025


@dataclass(frozen=True, eq=False)
class Creature:
    """A procedural body in its rest pose: ``skeleton`` plus the ``primitives`` it moves."""

    kind: str
    skeleton: Skeleton
    primitives: list[Primitive]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World bounding box ``(lo, hi)`` of all primitives, each ``(3,)``."""
        boxes = [p.bounds() for p in self.primitives]
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)

    def normalised(self, area: float, min_radius: float = MIN_RADIUS) -> "Creature":
        """Copy scaled from surface area ``area`` to unit area, no part thinner than ``min_radius``."""
        s = 1.0 / np.sqrt(area)
        skeleton = Skeleton(self.skeleton.joints * s, self.skeleton.parents, self.skeleton.limits)
        return Creature(self.kind, skeleton, [p.scaled(s).thickened(min_radius) for p in self.primitives])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _frame(direction: np.ndarray) -> np.ndarray:
    """``(3, 3)`` orthonormal rows whose first row is ``direction``."""
    x = _unit(direction)
    helper = np.array([0.0, 1.0, 0.0]) if abs(x[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = _unit(np.cross(helper, x))
    return np.stack([x, y, np.cross(x, y)])


def _rotate_towards(direction: np.ndarray, rng: np.random.Generator, max_angle: float) -> np.ndarray:
    """``direction`` turned by a random angle up to ``max_angle`` about a random perpendicular."""
    frame = _frame(direction)
    phi = rng.uniform(0, 2 * np.pi)
    perp = np.cos(phi) * frame[1] + np.sin(phi) * frame[2]
    ang = rng.uniform(0, max_angle)
    return _unit(np.cos(ang) * frame[0] + np.sin(ang) * perp)


class _Builder:
    """Accumulates joints and primitives; every part gets a fillet of ``blend`` times its radius."""

    def __init__(self, blend: float) -> None:
        self.blend = blend
        self.joints: list[np.ndarray] = []
        self.parents: list[int] = []
        self.limits: list[float] = []
        self.primitives: list[Primitive] = []

    def joint(self, position: np.ndarray, parent: int, limit: float) -> int:
        self.joints.append(np.asarray(position, dtype=np.float64))
        self.parents.append(parent)
        self.limits.append(limit)
        return len(self.joints) - 1

    def bone(self, j0: int, j1: int, r0: float, r1: float) -> None:
        """A round cone from joint ``j0`` to ``j1``, moved by ``j0``."""
        self.cone(self.joints[j0], self.joints[j1], r0, r1, owner=j0)

    def cone(self, a: np.ndarray, b: np.ndarray, r0: float, r1: float, owner: int) -> None:
        """A round cone between points ``a`` and ``b`` ``(3,)`` that joint ``owner`` moves."""
        self.primitives.append(RoundCone(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64),
                                         r0, r1, owner=owner, blend=self.blend * min(r0, r1)))

    def blob(self, centre: np.ndarray, radii: np.ndarray, owner: int,
             axes: np.ndarray | None = None) -> None:
        radii = np.asarray(radii, dtype=np.float64)
        self.primitives.append(Ellipsoid(np.asarray(centre, dtype=np.float64),
                                         np.eye(3) if axes is None else axes, radii, owner=owner,
                                         blend=self.blend * float(np.sort(radii)[1])))

    def chain(self, start: int, directions: list[np.ndarray], lengths: list[float],
              radii: list[float], limits: list[float]) -> list[int]:
        """A limb from joint ``start``: ``len(lengths)`` bones; ``radii`` has one more entry.

        ``limits[i]`` is the rotation limit of the joint at the start of bone ``i`` (the first is
        applied to ``start`` itself only if it has none yet). Returns the new joint indices.
        """
        ids = [start]
        self.limits[start] = max(self.limits[start], limits[0])
        for i, (d, length) in enumerate(zip(directions, lengths)):
            limit = limits[i + 1] if i + 1 < len(limits) else 0.0
            ids.append(self.joint(self.joints[ids[-1]] + length * _unit(d), ids[-1], limit))
            self.bone(ids[-2], ids[-1], radii[i], radii[i + 1])
        return ids[1:]

    def build(self, kind: str) -> Creature:
        skeleton = Skeleton(np.array(self.joints), np.array(self.parents, dtype=np.int64),
                            np.array(self.limits))
        return Creature(kind, skeleton, list(self.primitives))


def _humanoid(rng: np.random.Generator) -> Creature:
    """A biped with human proportions (Vitruvian canon, with random spread).

    What tells arms from legs intrinsically is kept as in people: the leg (hip joint to sole) is
    clearly longer than the arm (shoulder to finger tips: 0.72-0.86 of it), the thigh about twice
    as thick as the upper arm, the foot a long forward lever and the hand a flat paddle. Arms are
    laid out anywhere from hanging (-60 deg) to raised (+30 deg) in the rest pose, and the joint
    limits allow bent knees and elbows, so re-posing covers standing, walking and reaching poses.

    Front and back differ as in people (``+z`` is forward): a nose, a chest and buttocks, thumbs on
    the front edge of the hands, heels behind the ankles and feet pointing forward. Without these
    a humanoid is nearly symmetric under a half turn about its vertical axis (the left-right and
    the front-back mirror images composed), an orientation-preserving near-isometry that no
    orientation term can reject: matching then swaps the limbs and turns the body round.
    """
    b = _Builder(blend=rng.uniform(0.5, 0.9))
    fat = rng.uniform(0.75, 1.3)
    leg = rng.uniform(0.44, 0.56)          # hip joint to ankle is 0.95 leg
    torso = rng.uniform(0.27, 0.36)
    r_thigh = rng.uniform(0.05, 0.068) * fat
    hip_w = r_thigh * rng.uniform(1.2, 1.6)
    shoulder_w = rng.uniform(0.13, 0.19) * max(fat, 1.0)
    depth = rng.uniform(0.55, 0.8)
    pelvis = b.joint([0.0, leg + 0.04, 0.0], -1, 0.0)
    spine = b.joint(b.joints[pelvis] + [0, 0.45 * torso, 0], pelvis, np.radians(25))
    chest = b.joint(b.joints[spine] + [0, 0.55 * torso, 0], spine, np.radians(25))
    b.blob(b.joints[pelvis] + [0, 0.02, 0], [hip_w + r_thigh, 0.07 * fat, (hip_w + r_thigh) * depth], pelvis)
    b.bone(pelvis, spine, 0.07 * fat, 0.075 * fat)
    b.blob(b.joints[chest] - [0, 0.25 * torso, 0], [shoulder_w, 0.3 * torso, shoulder_w * depth], spine)
    neck_len, head_r = rng.uniform(0.04, 0.09), rng.uniform(0.068, 0.092)
    neck = b.chain(chest, [np.array([0, 1.0, 0.1 * rng.standard_normal()])], [neck_len],
                   [0.035 * fat, 0.03 * fat], [np.radians(25)])[0]
    b.limits[neck] = np.radians(35)
    head_axes = _frame(np.array([0, 1.0, 0]))
    head_centre = b.joints[neck] + [0, 0.8 * head_r, 0.1 * head_r]
    head_depth = rng.uniform(0.85, 1.05)
    b.blob(head_centre, head_r * np.array([rng.uniform(1.1, 1.35), 1.0, head_depth]), neck, head_axes)
    nose_len = rng.uniform(0.25, 0.45) * head_r
    nose_root = head_centre + head_r * np.array([0, -0.05, 0.8 * head_depth])
    b.cone(nose_root, nose_root + [0, -0.4 * nose_len, head_r * 0.2 * head_depth + nose_len],
           0.22 * head_r, 0.15 * head_r, neck)
    chest_centre = b.joints[chest] - [0, 0.25 * torso, 0]
    r_breast = rng.uniform(0.3, 0.5) * shoulder_w
    hip_r = hip_w + r_thigh
    r_glute = rng.uniform(0.8, 1.05) * r_thigh
    for side in (-1.0, 1.0):
        b.blob(chest_centre + [side * 0.5 * shoulder_w, 0.08 * torso, 0.8 * shoulder_w * depth],
               r_breast * np.array([1.0, 0.85, rng.uniform(0.5, 0.7)]), spine)
        b.blob(b.joints[pelvis] + [side * 0.45 * hip_r, -0.01, -0.75 * hip_r * depth],
               r_glute * np.array([1.0, 1.0, 0.8]), pelvis)
    # shoulder joint to finger tips, against hip joint to sole (0.95 leg + foot height)
    arm_len = rng.uniform(0.72, 0.86) * leg
    r_arm = r_thigh * rng.uniform(0.48, 0.62)
    elevation = np.radians(rng.uniform(-60, 30))
    foot_len = rng.uniform(0.22, 0.3) * leg
    for side in (-1.0, 1.0):
        shoulder = b.joint(b.joints[chest] + [side * shoulder_w * 0.9, -0.03, 0], chest, np.radians(50))
        b.bone(chest, shoulder, 0.05 * fat, r_arm * 1.1)
        up = np.array([side * np.cos(elevation), np.sin(elevation), 0.0])
        up = _rotate_towards(up, rng, np.radians(15))
        fore = _rotate_towards(up, rng, np.radians(30))
        hand = _rotate_towards(fore, rng, np.radians(10))
        ids = b.chain(shoulder, [up, fore], [0.44 * arm_len, 0.36 * arm_len],
                      [r_arm, 0.8 * r_arm, 0.62 * r_arm],
                      [np.radians(75), np.radians(80)])
        wrist = ids[-1]
        b.limits[wrist] = np.radians(35)
        # the hand: a flat paddle (palm and fingers) continuing the forearm
        hand_len = 0.2 * arm_len
        palm_axes = _frame(hand)
        b.blob(b.joints[wrist] + 0.5 * hand_len * hand,
               np.array([0.5 * hand_len, 1.25 * r_arm, 0.45 * r_arm]), wrist, palm_axes)
        # the thumb, on the hand's front edge (the paddle's width lies along the forward axis)
        front = _unit(np.array([0, 0, 1.0]) - hand[2] * hand)
        thumb_root = b.joints[wrist] + 0.25 * hand_len * hand + 0.9 * r_arm * front
        b.cone(thumb_root, thumb_root + 0.5 * hand_len * _unit(hand + front), 0.42 * r_arm, 0.34 * r_arm, wrist)
        hip = b.joint(b.joints[pelvis] + [side * hip_w, -0.02, 0], pelvis, np.radians(55))
        splay = np.radians(rng.uniform(2, 12))
        down = np.array([side * np.sin(splay), -np.cos(splay), 0.0])
        ids = b.chain(hip, [down, down], [0.5 * leg, 0.45 * leg],
                      [r_thigh, 0.72 * r_thigh, 0.48 * r_thigh], [np.radians(55), np.radians(75)])
        ankle = ids[-1]
        b.limits[ankle] = np.radians(25)
        b.chain(ankle, [np.array([0, -0.35, 1.0])], [foot_len],
                [0.5 * r_thigh, 0.4 * r_thigh], [np.radians(25)])
        b.blob(b.joints[ankle] + r_thigh * np.array([0, -0.2, -0.35]), np.full(3, 0.45 * r_thigh), ankle)
    if rng.random() < 0.15:  # a tail
        n_seg = int(rng.integers(2, 5))
        dirs = [_rotate_towards(np.array([0, -0.6, -1.0]), rng, np.radians(30)) for _ in range(n_seg)]
        b.chain(pelvis, dirs, [rng.uniform(0.06, 0.12)] * n_seg,
                list(np.linspace(0.035, 0.012, n_seg + 1) * fat), [0.0] + [np.radians(30)] * n_seg)
    return b.build("humanoid")


def _quadruped(rng: np.random.Generator) -> Creature:
    b = _Builder(blend=rng.uniform(0.5, 0.9))
    body_len = rng.uniform(0.45, 0.8)
    leg = rng.uniform(0.2, 0.55)
    r_body = rng.uniform(0.07, 0.15)
    hips = b.joint([0.0, leg + 0.6 * r_body, 0.0], -1, 0.0)
    mid = b.joint(b.joints[hips] + [0.5 * body_len, rng.uniform(-0.03, 0.05), 0], hips, np.radians(20))
    shoulders = b.joint(b.joints[mid] + [0.5 * body_len, rng.uniform(-0.02, 0.08), 0], mid,
                        np.radians(20))
    b.bone(hips, mid, r_body * rng.uniform(0.8, 1.1), r_body * rng.uniform(0.9, 1.2))
    b.bone(mid, shoulders, r_body * rng.uniform(0.9, 1.2), r_body * rng.uniform(0.8, 1.1))
    neck_angle = np.radians(rng.uniform(15, 70))
    neck_len = rng.uniform(0.1, 0.4)
    r_neck = r_body * rng.uniform(0.45, 0.7)
    neck = b.chain(shoulders, [np.array([np.cos(neck_angle), np.sin(neck_angle), 0])], [neck_len],
                   [r_neck, 0.8 * r_neck], [np.radians(30)])[0]
    b.limits[neck] = np.radians(35)
    head_len = rng.uniform(0.1, 0.22)
    snout_dir = _rotate_towards(np.array([1.0, -0.3, 0.0]), rng, np.radians(15))
    b.chain(neck, [snout_dir], [head_len], [0.9 * r_neck * rng.uniform(1.0, 1.4),
                                            0.45 * r_neck], [np.radians(35)])
    if rng.random() < 0.6:  # ears or horns
        r_ear = 0.25 * r_neck
        for side in (-1.0, 1.0):
            base = b.joint(b.joints[neck] + [0.25 * head_len, 0.6 * r_neck, side * 0.45 * r_neck],
                           neck, 0.0)
            b.bone(neck, base, r_ear, r_ear)
            b.chain(base, [np.array([-0.3, 1.0, side * 0.5])], [rng.uniform(0.04, 0.12)],
                    [r_ear, 0.4 * r_ear], [np.radians(20)])
    r_leg = min(r_body * rng.uniform(0.35, 0.55), 0.06)
    for anchor in (hips, shoulders):
        for side in (-1.0, 1.0):
            top = b.joint(b.joints[anchor] + [0, -0.3 * r_body, side * 0.6 * r_body], anchor, np.radians(40))
            b.bone(anchor, top, r_leg * 1.3, r_leg * 1.1)
            knee_dir = _rotate_towards(np.array([0, -1.0, side * 0.08]), rng, np.radians(12))
            ids = b.chain(top, [knee_dir, np.array([0, -1.0, side * 0.05])],
                          [0.5 * leg, 0.5 * leg], [r_leg * 1.1, 0.75 * r_leg, 0.6 * r_leg],
                          [np.radians(40), np.radians(55)])
            b.limits[ids[-1]] = np.radians(25)
            b.chain(ids[-1], [np.array([1.0, -0.4, 0])], [rng.uniform(0.03, 0.07)],
                    [0.6 * r_leg, 0.5 * r_leg], [np.radians(25)])
    n_tail = int(rng.integers(0, 6))
    if n_tail:
        curl = np.radians(rng.uniform(-25, 25))
        d, dirs = _unit(np.array([-1.0, rng.uniform(-0.3, 0.8), 0.0])), []
        for _ in range(n_tail):
            dirs.append(d)
            d = _unit(d + np.tan(curl) * np.array([-d[1], d[0], 0.0]))
        r_tail = r_body * rng.uniform(0.15, 0.4)
        b.chain(hips, dirs, [rng.uniform(0.05, 0.1)] * n_tail,
                list(np.linspace(r_tail, 0.3 * r_tail, n_tail + 1)), [0.0] + [np.radians(30)] * n_tail)
    return b.build("quadruped")


def _spread_directions(rng: np.random.Generator, n: int, n_candidates: int = 64) -> np.ndarray:
    """``(n, 3)`` unit directions spread over the sphere (farthest-point choice among candidates)."""
    cand = rng.standard_normal((n_candidates, 3))
    cand /= np.linalg.norm(cand, axis=1, keepdims=True)
    chosen = [0]
    best = cand @ cand[0]
    for _ in range(n - 1):
        chosen.append(int(np.argmin(best)))
        best = np.maximum(best, cand @ cand[chosen[-1]])
    return cand[chosen]


def _freeform(rng: np.random.Generator) -> Creature:
    b = _Builder(blend=rng.uniform(0.4, 0.9))
    n_blobs = int(rng.integers(1, 4))
    r_blob = rng.uniform(0.12, 0.22)
    blobs = [b.joint([0.0, 0.0, 0.0], -1, 0.0)]
    heading = np.array([1.0, 0.0, 0.0])
    blob_radii = []
    for i in range(n_blobs):
        radii = r_blob * rng.uniform(0.7, 1.3, size=3)
        blob_radii.append(radii)
        b.blob(b.joints[blobs[-1]], radii, blobs[-1], _frame(heading))
        if i + 1 < n_blobs:
            heading = _rotate_towards(heading, rng, np.radians(40))
            step = 0.9 * (radii[0] + r_blob)
            blobs.append(b.joint(b.joints[blobs[-1]] + step * heading, blobs[-1], np.radians(25)))
            b.bone(blobs[-2], blobs[-1], 0.6 * r_blob, 0.6 * r_blob)
    n_limbs = int(rng.integers(2, 8))
    thin = rng.random() < 0.5
    for d in _spread_directions(rng, n_limbs):
        k = int(rng.integers(0, n_blobs))
        anchor = blobs[k]
        n_seg = int(rng.integers(1, 5))
        r0 = rng.uniform(0.015, 0.04) if thin else rng.uniform(0.04, 0.08)
        profile = np.clip(r0 * np.cumprod(rng.uniform(0.7, 1.15, size=n_seg + 1)), 0.008, None)
        seg_len = rng.uniform(0.08, 0.2)
        dirs, cur = [], d
        for _ in range(n_seg):
            dirs.append(cur)
            cur = _rotate_towards(cur, rng, np.radians(35))
        root = b.joint(b.joints[anchor] + d * 0.7 * float(np.min(blob_radii[k])), anchor, np.radians(35))
        b.bone(anchor, root, profile[0] * 1.2, profile[0])
        tips = b.chain(root, dirs, [seg_len * rng.uniform(0.8, 1.2) for _ in range(n_seg)],
                       list(profile), [np.radians(35)] * (n_seg + 1))
        if rng.random() < 0.3:  # fork at the tip
            tip = tips[-1]
            b.limits[tip] = np.radians(30)
            frame = _frame(cur)
            for s in (-1.0, 1.0):
                branch = _unit(cur + 0.8 * s * frame[1])
                b.chain(tip, [branch], [0.8 * seg_len], [profile[-1], 0.7 * profile[-1]],
                        [np.radians(30)])
    return b.build("freeform")


_FAMILIES = {"humanoid": _humanoid, "quadruped": _quadruped, "freeform": _freeform}


def random_creature_kind(rng: np.random.Generator, kinds: tuple[str, ...] = CREATURE_KINDS) -> str:
    """One of ``kinds``, uniformly."""
    unknown = set(kinds) - set(_FAMILIES)
    if not kinds or unknown:
        raise ValueError(f"kinds must be a non-empty subset of {CREATURE_KINDS}, got {kinds!r}")
    return kinds[int(rng.integers(0, len(kinds)))]


def random_creature(rng: np.random.Generator, kinds: tuple[str, ...] = CREATURE_KINDS) -> Creature:
    """Draw a family uniformly from ``kinds``, then its proportions, from ``rng``."""
    return _FAMILIES[random_creature_kind(rng, kinds)](rng)
