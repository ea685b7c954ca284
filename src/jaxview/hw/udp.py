"""The newest valid datagram from a UDP port, kept by a background thread.

Both the mocap and the Franka bridges receive small JSON datagrams and need
only the latest valid one and how old it is; invalid ones are counted, never used.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections.abc import Callable
from typing import Any


def parse_floats(data: bytes, key: str, n: int) -> list[float] | None:
    """The list of ``n`` finite floats under ``key`` of a JSON datagram, or None."""
    try:
        values = [float(v) for v in json.loads(data.decode())[key]]
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        return None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        return None
    return values


class LatestDatagram:
    def __init__(
        self,
        parse: Callable[[bytes], Any | None],
        port: int = 0,
        host: str = "127.0.0.1",
        clock: Callable[[], float] = time.monotonic,
    ):
        self.parse, self.clock = parse, clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self._lock = threading.Lock()
        self._value, self._arrived = None, None
        self.rejected = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            value = self.parse(data)
            if value is None:
                self.rejected += 1
                continue
            with self._lock:
                self._value, self._arrived = value, self.clock()

    def latest(self) -> tuple[Any | None, float | None]:
        """(value, age in s) of the newest valid datagram, or (None, None)."""
        with self._lock:
            if self._value is None:
                return None, None
            return self._value, self.clock() - self._arrived

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()
