"""Rigid transforms as 4x4 homogeneous matrices, and the roll-pitch-yaw angles URDF writes them in
(``R = Rz(yaw) Ry(pitch) Rx(roll)``, fixed axes x, then y, then z)."""

from __future__ import annotations

import numpy as np


def rotation(axis: int, angle: float) -> np.ndarray:
    """3x3 rotation by ``angle`` about coordinate axis ``axis`` (0 = x, 1 = y, 2 = z)."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def axis_rotation(axis, angle: float) -> np.ndarray:
    """3x3 rotation by ``angle`` about the unit vector ``axis`` (Rodrigues)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return rotation(2, yaw) @ rotation(1, pitch) @ rotation(0, roll)


def matrix_rpy(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) of a rotation matrix, the inverse of :func:`rpy_matrix` (pitch in
    [-pi/2, pi/2]; at gimbal lock yaw is set to 0)."""
    pitch = np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0]))
    if np.hypot(R[0, 0], R[1, 0]) < 1e-12:
        return np.array([np.arctan2(-R[1, 2], R[1, 1]), pitch, 0.0])
    return np.array([np.arctan2(R[2, 1], R[2, 2]), pitch, np.arctan2(R[1, 0], R[0, 0])])


def pose(translation=(0.0, 0.0, 0.0), R=None) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = translation
    if R is not None:
        T[:3, :3] = R
    return T


def pose_xyz_rpy(values) -> np.ndarray:
    """4x4 pose from ``[x, y, z, roll, pitch, yaw]``."""
    return pose(values[:3], rpy_matrix(*values[3:6]))


def xyz_rpy(T: np.ndarray) -> np.ndarray:
    """``[x, y, z, roll, pitch, yaw]`` of a 4x4 pose."""
    return np.concatenate([T[:3, 3], matrix_rpy(T[:3, :3])])


def inverse(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return pose(-R.T @ t, R.T)


def screw(axis: int, angle: float = 0.0, offset: float = 0.0) -> np.ndarray:
    """Rotation by ``angle`` about and translation by ``offset`` along coordinate axis ``axis``."""
    T = pose(R=rotation(axis, angle))
    T[axis, 3] = offset
    return T
