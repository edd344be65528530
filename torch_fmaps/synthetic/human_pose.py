"""Random human poses for the Anny rig: anatomical degrees of freedom, pose families, limits.

A pose is one rotation vector per Anny bone, in Anny's ``local-ref`` convention: the rotation of
the bone about its head, in world-aligned axes of the rest pose, composed with its parents'. The
Anny frame has ``+z`` up, ``-y`` forward and ``+x`` to the body's left; the rest pose is an A
pose (arms about 48 degrees below horizontal, elbows bent about 43 degrees, fingers pointing
forward).

Each degree of freedom (:data:`DOFS`) is an angle about one axis with anatomical limits in
degrees, written for the left side (and the midline); the right side gets the mirror image of
the left's rotation (the rotation vector ``(a, b, c)`` becomes ``(a, -b, -c)``), so one angle
means the same movement on both sides. A pose is drawn as a family per body region (arms:
down, A, T, up, forward, overhead, hands on hips, folded in front, behind the back; legs:
standing, spread, walking, lunge, crouch, kneel, one leg raised, sitting; torso bend and twist;
head turn, nod and tilt), then a random perturbation, then clipped to the limits; a small
share of poses is uniform within the limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .deform import axis_angle_matrices


@dataclass(frozen=True)
class Dof:
    """One angle of a pose.

    Attributes:
        name: e.g. ``"shoulder_abduct"``.
        bones: Anny bones turned by it, with ``.L`` for a sided one (its ``.R`` twin is mirrored).
        axis: the rotation axis in the rest frame (left side), or the name of an axis computed
            from the rig (:func:`rig_axes`).
        lo, hi: limits in degrees.
        split: the bones share the angle equally (a spine bending over its five bones); when
            false each bone turns by the whole angle (the phalanges of curled fingers).
    """

    name: str
    bones: tuple[str, ...]
    axis: tuple[float, float, float] | str
    lo: float
    hi: float
    split: bool = True

    @property
    def sided(self) -> bool:
        return self.bones[0].endswith(".L")


_X, _Y, _Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
_SPINE = ("spine05", "spine04", "spine03", "spine02", "spine01")
_NECK = ("neck01", "neck02", "neck03", "head")
_FINGERS = tuple(f"finger{f}-{p}.L" for f in range(2, 6) for p in range(1, 4))
_THUMB = tuple(f"finger1-{p}.L" for p in range(1, 4))

#: Signs in the rest frame: +X bends the torso and head forward, +Y bends them to the left and
#: lowers the left arm, -X raises the arm forward and the thigh forward, +X bends the knee and
#: points the toes down, -Y spreads the left thigh; a positive shoulder twist turns the bent
#: forearm inwards (towards the belly).
DOFS: tuple[Dof, ...] = (
    Dof("spine_bend", _SPINE, _X, -30, 80),
    Dof("spine_side", _SPINE, _Y, -35, 35),
    Dof("spine_twist", _SPINE, _Z, -50, 50),
    Dof("head_nod", _NECK, _X, -40, 55),
    Dof("head_tilt", _NECK, _Y, -35, 35),
    Dof("head_turn", _NECK, _Z, -75, 75),
    Dof("clavicle_raise", ("clavicle.L",), _Y, -25, 10),
    Dof("clavicle_forward", ("clavicle.L",), _Z, -20, 15),
    Dof("shoulder_abduct", ("upperarm01.L",), _Y, -135, 40),
    Dof("shoulder_flex", ("upperarm01.L",), _X, -160, 50),
    Dof("shoulder_twist", ("upperarm01.L",), "upper_arm", -70, 70),
    Dof("elbow", ("lowerarm01.L",), "elbow", -40, 100),
    Dof("forearm_twist", ("lowerarm02.L",), "forearm", -40, 40),
    Dof("wrist_flex", ("wrist.L",), "elbow", -50, 50),
    Dof("wrist_side", ("wrist.L",), "palm", -20, 20),
    Dof("finger_curl", _FINGERS, "finger", -10, 75, split=False),
    Dof("thumb_curl", _THUMB, "thumb", -10, 35, split=False),
    Dof("hip_flex", ("upperleg01.L",), _X, -120, 25),
    Dof("hip_abduct", ("upperleg01.L",), _Y, -45, 20),
    Dof("hip_twist", ("upperleg01.L",), _Z, -35, 35),
    Dof("knee", ("lowerleg01.L",), _X, 0, 140),
    Dof("ankle", ("foot.L",), _X, -25, 45),
)
_INDEX = {d.name: i for i, d in enumerate(DOFS)}

# Families: for each angle they name, a uniform range (degrees) for its value. "L" and "R"
# entries of arm and leg families are drawn per side.
_ARMS = {
    "down": {"shoulder_abduct": (25, 38), "shoulder_flex": (-15, 15), "elbow": (-40, 0)},
    "a_pose": {"shoulder_abduct": (-15, 15), "shoulder_flex": (-20, 20), "elbow": (-40, 20)},
    "t_pose": {"shoulder_abduct": (-58, -38), "shoulder_flex": (-15, 15), "elbow": (-40, 0),
               "shoulder_twist": (-30, 30)},
    "up": {"shoulder_abduct": (-135, -100), "shoulder_flex": (-30, 10), "elbow": (-40, 30),
           "clavicle_raise": (-25, -10)},
    "forward": {"shoulder_flex": (-100, -60), "shoulder_abduct": (-10, 20), "elbow": (-40, 40)},
    "overhead": {"shoulder_flex": (-155, -115), "shoulder_abduct": (-20, 10), "elbow": (-40, 20),
                 "clavicle_raise": (-25, -10)},
    "on_hip": {"shoulder_abduct": (-20, 0), "shoulder_flex": (15, 35), "shoulder_twist": (60, 90),
               "elbow": (45, 75)},
    "folded": {"shoulder_flex": (-45, -30), "shoulder_abduct": (-5, 25), "shoulder_twist": (75, 90),
               "elbow": (65, 85)},
    "behind": {"shoulder_flex": (20, 45), "shoulder_abduct": (15, 30), "elbow": (20, 60)},
}
_LEGS = {
    "stand": {"L": {"hip_flex": (-10, 10), "hip_abduct": (-8, 5), "knee": (0, 10)},
              "R": {"hip_flex": (-10, 10), "hip_abduct": (-8, 5), "knee": (0, 10)}},
    "spread": {"L": {"hip_abduct": (-35, -15), "knee": (0, 10)},
               "R": {"hip_abduct": (-35, -15), "knee": (0, 10)}},
    "walk": {"L": {"hip_flex": (-40, -20), "knee": (10, 45)},
             "R": {"hip_flex": (5, 20), "knee": (0, 30), "ankle": (-10, 20)}},
    "lunge": {"L": {"hip_flex": (-90, -60), "knee": (70, 100)},
              "R": {"hip_flex": (10, 25), "knee": (0, 25), "ankle": (10, 35)}},
    "crouch": {"L": {"hip_flex": (-120, -90), "hip_abduct": (-25, -5), "knee": (110, 140),
                     "ankle": (-25, -10)},
               "R": {"hip_flex": (-120, -90), "hip_abduct": (-25, -5), "knee": (110, 140),
                     "ankle": (-25, -10)},
               "spine_bend": (10, 35)},
    "kneel": {"L": {"hip_flex": (-20, 5), "knee": (85, 120), "ankle": (20, 45)},
              "R": {"hip_flex": (-20, 5), "knee": (85, 120), "ankle": (20, 45)}},
    "one_leg": {"L": {"hip_flex": (-100, -50), "knee": (20, 110)},
                "R": {"hip_flex": (-5, 5), "knee": (0, 10)}},
    "sit": {"L": {"hip_flex": (-100, -80), "knee": (80, 100)},
            "R": {"hip_flex": (-100, -80), "knee": (80, 100)}},
}
#: Standard deviation (degrees) of the perturbation added to every angle.
PERTURBATION = 8.0
#: Share of poses drawn uniformly within the limits instead of from the families.
UNIFORM_SHARE = 0.05


def rig_axes(heads: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Rotation axes (left side, unit ``(3,)``) computed from rest bone heads of the rig.

    ``upper_arm`` and ``forearm`` lie along the bones; ``elbow`` is the normal of the plane of
    the (bent) rest arm, oriented so that a positive angle bends the elbow further; ``palm`` is
    the hand's side-to-side axis; ``finger`` and ``thumb`` are the normals of the bent rest
    fingers, oriented to curl them towards the palm.
    """
    def unit(v: np.ndarray) -> np.ndarray:
        return v / np.linalg.norm(v)

    upper = unit(heads["lowerarm01.L"] - heads["upperarm01.L"])
    fore = unit(heads["wrist.L"] - heads["lowerarm01.L"])
    elbow = unit(np.cross(upper, fore))  # rotating ``upper`` about it moves it towards ``fore``
    across = unit(heads["finger5-1.L"] - heads["finger2-1.L"])
    palm = unit(np.cross(fore, across))

    def curl_axis(prefix: str) -> np.ndarray:
        a, b, c = (heads[f"{prefix}-{p}.L"] for p in (1, 2, 3))
        return unit(np.cross(b - a, c - b))

    finger = curl_axis("finger3")
    thumb = curl_axis("finger1")
    return {"upper_arm": upper, "forearm": fore, "elbow": elbow, "palm": palm,
            "finger": finger, "thumb": thumb}


def mirror_rotvecs(rotvecs: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` of the mirror images under ``x -> -x``."""
    return rotvecs * np.array([1.0, -1.0, -1.0])


def _draw_family_angles(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``(angles_left, angles_right)`` ``(len(DOFS),)`` in degrees, before perturbation."""
    left = np.zeros(len(DOFS))
    right = np.zeros(len(DOFS))

    def set_from(ranges: dict, target: np.ndarray) -> None:
        for name, (lo, hi) in ranges.items():
            target[_INDEX[name]] = rng.uniform(lo, hi)

    # neutral spread for everything; families overwrite
    for target in (left, right):
        set_from({"spine_bend": (-10, 20), "spine_side": (-15, 15), "spine_twist": (-20, 20),
                  "head_nod": (-20, 30), "head_tilt": (-15, 15), "head_turn": (-45, 45),
                  "shoulder_twist": (-20, 20), "forearm_twist": (-30, 30), "wrist_flex": (-30, 30),
                  "wrist_side": (-15, 15), "finger_curl": (0, 45), "thumb_curl": (0, 20),
                  "hip_twist": (-15, 15), "ankle": (-10, 15), "clavicle_raise": (-8, 5),
                  "clavicle_forward": (-8, 8)}, target)
    arm_names = list(_ARMS)
    arm_l = arm_names[int(rng.integers(len(arm_names)))]
    arm_r = arm_l if rng.random() < 0.4 else arm_names[int(rng.integers(len(arm_names)))]
    set_from(_ARMS[arm_l], left)
    set_from(_ARMS[arm_r], right)
    legs = _LEGS[list(_LEGS)[int(rng.integers(len(_LEGS)))]]
    sides = (left, right) if rng.random() < 0.5 else (right, left)  # which leg leads
    set_from(legs["L"], sides[0])
    set_from(legs["R"], sides[1])
    for name, value_range in legs.items():
        if name not in ("L", "R"):
            set_from({name: value_range}, left)
    if rng.random() < 0.3:  # a marked torso twist or bend, head turn
        set_from({"spine_twist": (-50, 50), "spine_side": (-30, 30), "head_turn": (-75, 75)}, left)
    # midline angles come from the left draw
    for d in DOFS:
        if not d.sided:
            right[_INDEX[d.name]] = left[_INDEX[d.name]]
    return left, right


def random_pose_angles(rng: np.random.Generator, strength: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Random ``(angles_left, angles_right)`` ``(len(DOFS),)`` in degrees within the limits.

    Args:
        strength: multiplies every angle (0: the rest A pose).
    """
    lo = np.array([d.lo for d in DOFS])
    hi = np.array([d.hi for d in DOFS])
    if rng.random() < UNIFORM_SHARE:
        left, right = rng.uniform(lo, hi), rng.uniform(lo, hi)
        sided = np.array([d.sided for d in DOFS])
        right = np.where(sided, right, left)
    else:
        left, right = _draw_family_angles(rng)
        noise = rng.normal(0.0, PERTURBATION, size=(2, len(DOFS)))
        sided = np.array([d.sided for d in DOFS])
        left, right = left + noise[0], right + np.where(sided, noise[1], noise[0])
    left, right = np.clip(left, lo, hi), np.clip(right, lo, hi)
    return strength * left, strength * right


def pose_rotvecs(angles_left: np.ndarray, angles_right: np.ndarray, bone_labels: list[str],
                 axes: dict[str, np.ndarray]) -> np.ndarray:
    """``(n_bones, 3)`` rotation vectors (radians, rest frame) of a pose given by its angles."""
    rotvecs = np.zeros((len(bone_labels), 3))
    index = {b: i for i, b in enumerate(bone_labels)}
    for d, a_l, a_r in zip(DOFS, angles_left, angles_right):
        axis = np.asarray(axes[d.axis] if isinstance(d.axis, str) else d.axis, dtype=np.float64)
        share = 1.0 / len(d.bones) if d.split else 1.0
        for bone in d.bones:
            rotvecs[index[bone]] += np.radians(a_l) * share * axis
            if d.sided:
                rotvecs[index[bone[:-2] + ".R"]] += np.radians(a_r) * share * mirror_rotvecs(axis)
    return rotvecs


def rotvecs_to_transforms(rotvecs: np.ndarray) -> np.ndarray:
    """``(..., n_bones, 4, 4)`` delta transforms (rotation only) of rotation vectors ``(..., n_bones, 3)``."""
    flat = rotvecs.reshape(-1, 3)
    angles = np.linalg.norm(flat, axis=1)
    axes = flat / np.maximum(angles, 1e-12)[:, None]
    axes[angles < 1e-12] = (1.0, 0.0, 0.0)
    out = np.tile(np.eye(4), (len(flat), 1, 1))
    out[:, :3, :3] = axis_angle_matrices(axes, angles)
    return out.reshape(*rotvecs.shape[:-1], 4, 4)
