"""Motion-capture poses over UDP.

A small bridge on the mocap PC (OptiTrack/NatNet, Vicon, ...) forwards the
drone's rigid body as JSON datagrams ``{"t": seconds, "pose": [x, y, z, yaw]}``
in the manipulator base frame. `UdpPoseReceiver` keeps the latest valid one
and its arrival time; malformed or non-finite datagrams are counted and
ignored, never used.
"""

from __future__ import annotations

import time

from jaxview.hw.udp import LatestDatagram, parse_floats


def parse_pose(data: bytes) -> list[float] | None:
    return parse_floats(data, "pose", 4)


class UdpPoseReceiver(LatestDatagram):
    """``latest()`` -> (pose [x, y, z, yaw], age in s), or (None, None)."""

    def __init__(self, port: int, host: str = "127.0.0.1", clock=time.monotonic):
        super().__init__(parse_pose, port, host, clock)

    def latest(self):
        pose, age = super().latest()
        return (None, None) if pose is None else (list(pose), age)
