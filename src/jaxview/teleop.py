"""Teleoperation frames: a 6-D twist from the operator becomes an EE goal update.

As in the paper's interface, the operator's gamepad twist [vx, vy, vz, wx,
wy, wz] (m/s, rad/s) is expressed in one of four frames: the drone camera
(yaw only: the Tello camera is level), the end effector, the manipulator
base, or a viewer camera (any rotation). Also the gripper's open/close state.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxview.frames import exp_so3, rot_z

FRAMES = ("drone", "ee", "base", "viewer")
# the frames a flight resolves from its own state (`jaxview.hw`): "viewer" needs a viewer rotation that no
# input device gives yet, and a twist in it would fault the plan thread, so the operators offer only these
FLIGHT_FRAMES = ("drone", "ee", "base")


def frame_rotation(
    frame: str,
    drone_yaw: float | None = None,
    ee_rotation: np.ndarray | None = None,
    viewer_rotation: np.ndarray | None = None,
) -> np.ndarray:
    """World-from-frame rotation for a teleoperation frame."""
    if frame == "base":
        return np.eye(3)
    if frame == "drone":
        if drone_yaw is None:
            raise ValueError("the drone frame needs drone_yaw")
        # camera axes: x forward (optical axis), y left, z up; level, rotated by yaw
        return rot_z(drone_yaw)
    if frame == "ee":
        if ee_rotation is None:
            raise ValueError("the ee frame needs ee_rotation")
        return np.asarray(ee_rotation, float)
    if frame == "viewer":
        if viewer_rotation is None:
            raise ValueError("the viewer frame needs viewer_rotation")
        return np.asarray(viewer_rotation, float)
    raise ValueError(f"unknown frame {frame!r}; one of {FRAMES}")


@dataclasses.dataclass
class TeleopState:
    """The EE goal the IK tracks (m, rotation matrix) and the gripper state."""

    position: np.ndarray
    rotation: np.ndarray
    gripper_open: bool = True

    def apply_twist(self, twist, dt: float, frame: str = "base", **frame_args) -> TeleopState:
        """Integrate a twist (m/s, rad/s) given in ``frame`` over dt (s), in place."""
        twist = np.asarray(twist, float)
        if twist.shape != (6,) or not np.all(np.isfinite(twist)):
            raise ValueError(f"a twist is 6 finite numbers, got {twist!r}")
        R = frame_rotation(frame, **frame_args)
        self.position = self.position + R @ twist[:3] * dt
        self.rotation = exp_so3(R @ twist[3:] * dt) @ self.rotation
        return self

    def toggle_gripper(self) -> bool:
        self.gripper_open = not self.gripper_open
        return self.gripper_open
