"""Near-isometric re-posing by skinning, and optional non-isometric noise.

A pose is one rotation per joint, bending the bones below it (twist about the bone is kept
small, since skinning handles it badly). Surface points follow their parts through smooth
skinning weights: a softmax over the primitives of the negative signed distances, with a
temperature proportional to each part's radius, so weights blend over about one radius around
every joint. Points are moved by dual-quaternion skinning, which keeps bent joints from
collapsing as linear blending does.

All functions act on rest-pose positions and are defined by the creature alone (never by a
mesh), so two remeshings of one creature deform consistently.
"""

from __future__ import annotations

import numpy as np

from .creatures import Creature
from .primitives import primitive_distances
from .skeleton import Skeleton


def axis_angle_matrices(axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: ``(J, 3, 3)`` rotations from unit ``axes`` ``(J, 3)`` and ``angles`` ``(J,)``."""
    k = np.zeros((len(axes), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
    k = k - k.transpose(0, 2, 1)
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def random_pose(skeleton: Skeleton, rng: np.random.Generator, strength: float = 1.0,
                twist: float = 0.15) -> np.ndarray:
    """Random joint rotations within the skeleton's limits.

    Each joint bends about a random axis perpendicular to the mean direction of its child bones
    (plus a ``twist`` fraction along it) by an angle uniform in ``±strength · limit``.

    Returns:
        ``(J, 3, 3)`` local rotations (identity where the limit is 0).
    """
    n = skeleton.n_joints
    along = skeleton.child_directions()
    axes = rng.standard_normal((n, 3))
    axes -= np.einsum("jd,jd->j", axes, along)[:, None] * along
    axes /= np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-12)
    axes += twist * rng.uniform(-1, 1, size=(n, 1)) * along
    axes /= np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-12)
    angles = strength * skeleton.limits * rng.uniform(-1, 1, size=n)
    return axis_angle_matrices(axes, angles)


def skinning_weights_per_primitive(creature: Creature, points: np.ndarray,
                                   smoothness: float = 0.5) -> np.ndarray:
    """Soft assignment of rest-pose points to primitives.

    Args:
        creature: the body.
        points: ``(n, 3)`` rest positions.
        smoothness: softmax temperature in units of each primitive's radius.

    Returns:
        ``(n, P)`` non-negative weights, rows summing to 1.
    """
    dist = primitive_distances(creature.primitives, points)  # (n, P)
    temperature = smoothness * np.array([p.radius for p in creature.primitives])
    logits = -dist / temperature
    logits -= logits.max(axis=1, keepdims=True)
    w = np.exp(logits)
    return w / w.sum(axis=1, keepdims=True)


def skinning_weights(creature: Creature, points: np.ndarray, smoothness: float = 0.5) -> np.ndarray:
    """Per-joint skinning weights ``(n, J)`` of ``(n, 3)`` rest points (rows sum to 1): the
    primitive weights of :func:`skinning_weights_per_primitive` summed over each joint's parts."""
    w = skinning_weights_per_primitive(creature, points, smoothness)
    owners = np.array([p.owner for p in creature.primitives])
    joint_w = np.zeros((points.shape[0], creature.skeleton.n_joints))
    np.add.at(joint_w.T, owners, w.T)
    return joint_w


def _quaternions(rotations: np.ndarray) -> np.ndarray:
    """``(J, 4)`` unit quaternions ``(w, x, y, z)`` of ``(J, 3, 3)`` rotations."""
    r = rotations
    w = np.sqrt(np.maximum(1 + r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2], 0)) / 2
    x = np.sqrt(np.maximum(1 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2], 0)) / 2
    y = np.sqrt(np.maximum(1 - r[:, 0, 0] + r[:, 1, 1] - r[:, 2, 2], 0)) / 2
    z = np.sqrt(np.maximum(1 - r[:, 0, 0] - r[:, 1, 1] + r[:, 2, 2], 0)) / 2
    x = np.copysign(x, r[:, 2, 1] - r[:, 1, 2])
    y = np.copysign(y, r[:, 0, 2] - r[:, 2, 0])
    z = np.copysign(z, r[:, 1, 0] - r[:, 0, 1])
    q = np.stack([w, x, y, z], axis=1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of ``(..., 4)`` quaternions."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def dual_quaternion_skinning(points: np.ndarray, weights: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Blend rigid joint transforms as dual quaternions (Kavan et al. 2007).

    Args:
        points: ``(n, 3)`` rest positions.
        weights: ``(n, J)`` skinning weights.
        transforms: ``(J, 4, 4)`` rigid joint transforms.

    Returns:
        ``(n, 3)`` posed positions.
    """
    real = _quaternions(transforms[:, :3, :3])  # (J, 4)
    t = np.concatenate([np.zeros((len(real), 1)), transforms[:, :3, 3]], axis=1)
    dual = 0.5 * _quat_mul(t, real)
    # antipodality: align every joint's quaternion with the dominant joint of each point
    ref = real[np.argmax(weights, axis=1)]  # (n, 4)
    sign = np.sign(ref @ real.T)  # (n, J)
    sign[sign == 0] = 1
    w = weights * sign
    b_real, b_dual = w @ real, w @ dual  # (n, 4)
    norm = np.linalg.norm(b_real, axis=1, keepdims=True)
    b_real, b_dual = b_real / norm, b_dual / norm
    conj = b_real * np.array([1, -1, -1, -1])
    p = np.concatenate([np.zeros((len(points), 1)), points], axis=1)
    rotated = _quat_mul(_quat_mul(b_real, p), conj)[:, 1:]
    translation = 2 * _quat_mul(b_dual, conj)[:, 1:]
    return rotated + translation


def pose_points(creature: Creature, points: np.ndarray, local_rotations: np.ndarray,
                smoothness: float = 0.5) -> np.ndarray:
    """Move rest-pose points ``(n, 3)`` into the pose given by ``(J, 3, 3)`` joint rotations."""
    transforms = creature.skeleton.forward_kinematics(local_rotations)
    weights = skinning_weights(creature, points, smoothness)
    return dual_quaternion_skinning(points, weights, transforms)


def non_isometric_noise(creature: Creature, points: np.ndarray, rng: np.random.Generator,
                        amount: float, n_bumps: int = 8) -> np.ndarray:
    """Smooth non-isometric displacement of rest-pose points: part thickness changes and bumps.

    Every primitive gets a random relative thickness change ``N(0, amount)``: points move away
    from or towards its core (axis or centre), blended by the skinning weights. ``n_bumps``
    Gaussian bumps, centred in random parts, push the surface out or in along the same radial
    direction by up to about ``amount`` times their width. Everything is a function of the rest
    position (and ``rng``), never of a mesh.

    Args:
        points: ``(n, 3)`` rest positions.
        amount: noise level; 0 returns ``points`` unchanged. 0.05 is mild, 0.2 strong.

    Returns:
        ``(n, 3)`` displaced rest positions.
    """
    if amount <= 0:
        return points
    prims = creature.primitives
    w = skinning_weights_per_primitive(creature, points)  # (n, P)
    offsets = np.stack([points - p.core(points) for p in prims], axis=1)  # (n, P, 3)
    scale = rng.normal(0.0, amount, size=len(prims))
    move = np.einsum("np,p,npd->nd", w, scale, offsets)
    radial = np.einsum("np,npd->nd", w, offsets)
    radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-12)
    lo, hi = creature.bounds()
    size = float(np.linalg.norm(hi - lo))
    for _ in range(n_bumps):
        part = prims[int(rng.integers(0, len(prims)))]
        p_lo, p_hi = part.bounds()
        centre = rng.uniform(p_lo, p_hi)
        width = size * rng.uniform(0.03, 0.1)
        height = amount * width * rng.normal()
        r2 = np.einsum("nd,nd->n", points - centre, points - centre)
        move += (height * np.exp(-0.5 * r2 / width**2))[:, None] * radial
    return points + move
