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
import math
import socket
import threading
import time

import numpy as np


class FrankaBridge:
    def __init__(self, bridge: tuple[str, int], listen_port: int = 0, q_min=None, q_max=None,
                 clock=time.monotonic):
        self.bridge = bridge
        self.clock = clock
        self.q_min = None if q_min is None else np.asarray(q_min, float)
        self.q_max = None if q_max is None else np.asarray(q_max, float)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if bridge[0] in ("127.0.0.1", "localhost") else "0.0.0.0", listen_port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self._lock = threading.Lock()
        self._q, self._arrived = None, None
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
            try:
                q = [float(v) for v in json.loads(data.decode())["q"]]
                if len(q) != 7 or not all(math.isfinite(v) for v in q):
                    raise ValueError("bad q")
            except (ValueError, KeyError, TypeError, UnicodeDecodeError):
                self.rejected += 1
                continue
            with self._lock:
                self._q, self._arrived = np.array(q), self.clock()

    def state(self) -> tuple[np.ndarray | None, float | None]:
        """(q, age in s) of the newest joint state, or (None, None)."""
        with self._lock:
            if self._q is None:
                return None, None
            return self._q.copy(), self.clock() - self._arrived

    def command(self, q_cmd) -> bool:
        """Send a joint target; refuses (False) non-finite or out-of-limit targets."""
        q_cmd = np.asarray(q_cmd, float)
        if q_cmd.shape != (7,) or not np.all(np.isfinite(q_cmd)):
            return False
        if self.q_min is not None and (np.any(q_cmd < self.q_min) or np.any(q_cmd > self.q_max)):
            return False
        self.sock.sendto(json.dumps({"q_cmd": q_cmd.tolist()}).encode(), self.bridge)
        return True

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()
