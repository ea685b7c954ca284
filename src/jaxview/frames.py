"""Angles and rotations shared by the core and the shells (numpy, JAX or floats).

Conventions: world frame = manipulator base frame, z up, metres, radians;
yaw is the rotation about world z; rotation matrices map frame to world.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap radians to [-pi, pi). Works on floats, numpy and JAX arrays alike."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def rot_z(yaw: float) -> np.ndarray:
    """(3, 3) rotation by ``yaw`` (rad) about world z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def exp_so3(w: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of the rotation vector ``w`` (rad), Rodrigues' formula."""
    theta = float(np.linalg.norm(w))
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if theta < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta**2 * K @ K


def rpy_matrix(rpy) -> np.ndarray:
    """(3, 3) rotation of roll, pitch, yaw (rad): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    return exp_so3(np.array([0, 0, y])) @ exp_so3(np.array([0, p, 0])) @ exp_so3(np.array([r, 0, 0]))
