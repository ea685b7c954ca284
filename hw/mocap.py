"""Motion-capture poses over UDP.

A small bridge on the mocap PC (OptiTrack/NatNet, Vicon, ...) forwards the
drone's rigid body as JSON datagrams ``{"t": seconds, "pose": [x, y, z, yaw]}``
in the manipulator base frame. `UdpPoseReceiver` keeps the latest valid one
and its arrival time; malformed or non-finite datagrams are counted and
ignored, never used.
"""

from __future__ import annotations

import json
import math
import time

from hw.udp import LatestDatagram


def parse_pose(data: bytes) -> list[float] | None:
    try:
        pose = [float(v) for v in json.loads(data.decode())["pose"]]
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        return None
    if len(pose) != 4 or not all(math.isfinite(v) for v in pose):
        return None
    return pose


class UdpPoseReceiver(LatestDatagram):
    """``latest()`` -> (pose [x, y, z, yaw], age in s), or (None, None)."""

    def __init__(self, port: int, host: str = "127.0.0.1", clock=time.monotonic):
        super().__init__(parse_pose, port, host, clock)

    def latest(self):
        pose, age = super().latest()
        return (None, None) if pose is None else (list(pose), age)
