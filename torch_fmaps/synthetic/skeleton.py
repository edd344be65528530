"""Kinematic trees: joints with rest positions, parents and rotation limits; forward kinematics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Skeleton:
    """A tree of joints in its rest pose.

    Attributes:
        joints: ``(J, 3)`` rest positions.
        parents: ``(J,)`` parent index of each joint, ``-1`` for the root; ``parents[j] < j``.
        limits: ``(J,)`` largest rotation angle (radians) a pose may apply at each joint; 0 for
            joints that never bend (the root, leaf tips).
    """

    joints: np.ndarray
    parents: np.ndarray
    limits: np.ndarray

    def __post_init__(self) -> None:
        j = np.arange(len(self.parents))
        if self.parents[0] != -1 or np.any(self.parents[1:] >= j[1:]) or np.any(self.parents[1:] < 0):
            raise ValueError("Skeleton: joint 0 must be the root and parents[j] < j for j > 0.")

    @property
    def n_joints(self) -> int:
        return int(self.joints.shape[0])

    def child_directions(self) -> np.ndarray:
        """``(J, 3)`` unit mean direction from each joint to its children (0 for leaves)."""
        d = np.zeros_like(self.joints)
        child = np.arange(1, self.n_joints)
        np.add.at(d, self.parents[child], self.joints[child] - self.joints[self.parents[child]])
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        return np.divide(d, norm, out=np.zeros_like(d), where=norm > 0)

    def forward_kinematics(self, local_rotations: np.ndarray) -> np.ndarray:
        """World transforms of every joint's frame for a pose.

        A rotation at joint ``j`` turns the whole subtree below ``j`` about the rest position of
        ``j``; transforms compose from the root down.

        Args:
            local_rotations: ``(J, 3, 3)`` rotation applied at each joint.

        Returns:
            ``(J, 4, 4)`` homogeneous transforms mapping rest-pose points attached to each joint
            to their posed positions.
        """
        n = self.n_joints
        world = np.zeros((n, 4, 4))
        for j in range(n):  # J is a few dozen; the tree order makes this a scan
            local = np.eye(4)
            local[:3, :3] = local_rotations[j]
            local[:3, 3] = self.joints[j] - local_rotations[j] @ self.joints[j]
            world[j] = local if self.parents[j] < 0 else world[self.parents[j]] @ local
        return world
