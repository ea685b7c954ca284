"""The Franka Panda through a UDP bridge.

A bridge on the robot's real-time PC (libfranka or franka_ros) sends the joint
state as JSON ``{"t": s, "q": [7 rad]}`` and accepts joint targets
``{"q_cmd": [7 rad]}``; its own joint impedance controller tracks them and
holds position when targets stop. `FrankaBridge` keeps the latest state,
refuses to send non-finite or out-of-limit targets, and reports the state's age
so the run script can freeze the arm when the bridge falls silent.
"""

from __future__ import annotations

import json
import time

import numpy as np

from jaxview.hw.udp import LatestDatagram, parse_floats


def parse_state(data: bytes) -> np.ndarray | None:
    q = parse_floats(data, "q", 7)
    return None if q is None else np.array(q)


class FrankaBridge:
    def __init__(self, bridge: tuple[str, int], listen_port: int = 0, q_min=None, q_max=None, clock=time.monotonic):
        self.bridge = bridge
        self.q_min = None if q_min is None else np.asarray(q_min, float)
        self.q_max = None if q_max is None else np.asarray(q_max, float)
        local = "127.0.0.1" if bridge[0] in ("127.0.0.1", "localhost") else "0.0.0.0"
        self.rx = LatestDatagram(parse_state, listen_port, local, clock)
        self.port = self.rx.port

    @property
    def rejected(self) -> int:
        return self.rx.rejected

    def state(self) -> tuple[np.ndarray | None, float | None]:
        """(q, age in s) of the newest joint state, or (None, None)."""
        q, age = self.rx.latest()
        return (None, None) if q is None else (q.copy(), age)

    def command(self, q_cmd) -> bool:
        """Send a joint target; refuses (False) non-finite or out-of-limit targets."""
        q_cmd = np.asarray(q_cmd, float)
        if q_cmd.shape != (7,) or not np.all(np.isfinite(q_cmd)):
            return False
        if self.q_min is not None and (np.any(q_cmd < self.q_min) or np.any(q_cmd > self.q_max)):
            return False
        self.rx.sock.sendto(json.dumps({"q_cmd": q_cmd.tolist()}).encode(), self.bridge)
        return True

    def close(self) -> None:
        self.rx.close()
