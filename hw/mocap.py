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
import socket
import threading
import time


class UdpPoseReceiver:
    def __init__(self, port: int, host: str = "127.0.0.1", clock=time.monotonic):
        self.clock = clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self._lock = threading.Lock()
        self._pose = None
        self._arrived = None
        self.rejected = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(4096)
            except (socket.timeout, OSError):
                continue
            pose = parse_pose(data)
            if pose is None:
                self.rejected += 1
                continue
            with self._lock:
                self._pose, self._arrived = pose, self.clock()

    def latest(self) -> tuple[list[float] | None, float | None]:
        """(pose, age in s) of the newest valid pose, or (None, None)."""
        with self._lock:
            if self._pose is None:
                return None, None
            return list(self._pose), self.clock() - self._arrived

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


def parse_pose(data: bytes) -> list[float] | None:
    try:
        msg = json.loads(data.decode())
        pose = [float(v) for v in msg["pose"]]
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        return None
    if len(pose) != 4 or not all(math.isfinite(v) for v in pose):
        return None
    return pose
