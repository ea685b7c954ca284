"""Motion-capture poses over UDP as JSON: the generic source.

A small bridge on the mocap PC (any system) forwards the drone's rigid body as
JSON datagrams ``{"t": capture time in s on the sender's clock, "pose": [x, y,
z (m), yaw (rad)]}`` in the manipulator base frame. `UdpPoseReceiver` keeps the
latest pose that passes its `PoseGate`; every other datagram is counted under a
reason (`rejections`) and ignored. For OptiTrack, `jaxview.hw.natnet` reads
Motive's own stream instead.

Staleness comes from the capture times, not from arrival: a `ClockOffset` maps
the sender's clock onto the local monotonic clock with the lowest
(arrival - t) seen, so the age `latest` reports is the time since capture
(less the fastest transit seen). A bridge that keeps sending a frozen pose with
an old ``t`` is refused as a replay and its age keeps growing; one whose ``t``
lags shows the lag. The sender must stamp ``t`` with a monotonic clock: a sender
restarted with its clock reset is refused (replays) until the receiver is
restarted too, which is the safe side.
"""

from __future__ import annotations

import time

from jaxview.hw.gating import CaptureGate, ClockOffset, PoseGate
from jaxview.hw.udp import LatestDatagram, Rejected, finite_number, float_list, json_object


def parse_stamped_pose(data: bytes) -> tuple[float, list[float]]:
    """(capture time in s, [x, y, z, yaw]) of a JSON pose datagram; `Rejected` otherwise."""
    doc = json_object(data)
    pose = float_list(doc, "pose", 4)
    if "t" not in doc:
        raise Rejected("no capture time")
    return finite_number(doc["t"], "t"), pose


def parse_pose(data: bytes) -> list[float] | None:
    """The [x, y, z, yaw] of a JSON pose datagram, or None."""
    try:
        return float_list(json_object(data), "pose", 4)
    except Rejected:
        return None


class UdpPoseReceiver(LatestDatagram):
    """``latest()`` -> (pose [x, y, z, yaw], age in s since capture), or (None, None).

    ``peer``: the bridge's host (or (host, port)); datagrams from anyone else are
    refused as "foreign sender". ``gate``: the `PoseGate` to apply (default: no
    workspace test, the default speed limits); give it the scene's workspace.
    """

    def __init__(
        self,
        port: int,
        host: str = "127.0.0.1",
        clock=time.monotonic,
        *,
        peer: str | tuple[str, int] | None = None,
        gate: PoseGate | None = None,
        clock_offset: ClockOffset | None = None,
    ):
        self.capture = CaptureGate(gate or PoseGate(), clock_offset or ClockOffset())
        super().__init__(parse_stamped_pose, port, host, clock, peer=peer)

    def admit(self, value, arrived):
        t, pose = value
        reason = self.capture.check(pose, t, arrived)
        if reason is not None:
            raise Rejected(reason)
        return pose, self.capture.to_local(t)

    def latest(self):
        pose, age = super().latest()
        return (None, None) if pose is None else (list(pose), age)
