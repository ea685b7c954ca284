"""The newest valid datagram from a UDP port, kept by a background thread.

Both the mocap and the Franka bridges receive small JSON datagrams and need
only the latest valid one and how old it is; invalid ones are counted per
reason (`LatestValue.rejections`), never used.

Hardening: the receive thread survives anything a datagram can hold. Every
exception raised while handling one is caught and counted; a datagram longer
than ``max_bytes`` is refused unread; JSON is parsed by `json_object`, which
refuses deep nesting, integers of more than `MAX_INT_DIGITS` digits and
NaN/Infinity before they can raise RecursionError, OverflowError or
ValueError. With ``peer`` set, only datagrams from that host (and port) count.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

MAX_DATAGRAM_BYTES = 4096  # a pose or a joint state is < 300 bytes
MAX_JSON_CONTAINERS = 16  # '[' and '{' per datagram: a flat object with a few lists
MAX_INT_DIGITS = 15  # beyond this an integer is not a coordinate or a timestamp


class Rejected(Exception):
    """A datagram (or frame) that is dropped and counted under ``reason``."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise Rejected("integer too long")
    return int(text)


def _no_constant(name: str):
    raise Rejected("non-finite number")


def json_object(data: bytes) -> dict:
    """The JSON object a datagram holds; `Rejected` for anything else."""
    if data.count(b"[") + data.count(b"{") > MAX_JSON_CONTAINERS:
        raise Rejected("nested too deeply")
    try:
        doc = json.loads(data.decode("utf-8"), parse_int=_bounded_int, parse_constant=_no_constant)
    except UnicodeDecodeError:
        raise Rejected("not UTF-8") from None
    except (ValueError, RecursionError):  # json.JSONDecodeError is a ValueError
        raise Rejected("malformed JSON") from None
    if not isinstance(doc, dict):
        raise Rejected("not a JSON object")
    return doc


def finite_number(value: Any, what: str) -> float:
    """``value`` as a finite float; a bool, a string or a huge/NaN number is `Rejected`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise Rejected(f"{what} is not a number")
    try:
        v = float(value)
    except OverflowError:
        raise Rejected(f"{what} is not finite") from None
    if not math.isfinite(v):
        raise Rejected(f"{what} is not finite")
    return v


def float_list(doc: dict, key: str, n: int) -> list[float]:
    """The ``n`` finite numbers under ``key``; `Rejected` otherwise."""
    if key not in doc:
        raise Rejected(f"no {key!r}")
    values = doc[key]
    if not isinstance(values, list) or len(values) != n:
        raise Rejected(f"{key!r} is not a list of {n} numbers")
    return [finite_number(v, key) for v in values]


def parse_floats(data: bytes, key: str, n: int) -> list[float] | None:
    """The list of ``n`` finite floats under ``key`` of a JSON datagram, or None."""
    try:
        return float_list(json_object(data), key, n)
    except Rejected:
        return None


def resolve_peer(peer: str | tuple[str, int] | None) -> tuple[str, int | None] | None:
    """``peer`` as (IPv4 address, port or None); a host name is resolved once, here."""
    if peer is None:
        return None
    host, port = (peer, None) if isinstance(peer, str) else (peer[0], int(peer[1]))
    return socket.gethostbyname(host), port


def from_peer(addr: tuple[str, int], peer: tuple[str, int | None] | None) -> bool:
    """Whether a datagram's source ``addr`` is the configured ``peer`` (any source when None)."""
    return peer is None or (addr[0] == peer[0] and (peer[1] is None or addr[1] == peer[1]))


class LatestValue:
    """The newest accepted value with its local time stamp, and rejection counts; thread-safe."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        self.clock = clock
        self._lock = threading.Lock()
        self._value, self._stamp = None, None
        self._rejections: dict[str, int] = {}
        self.accepted = 0

    def _store(self, value: Any, stamp: float) -> None:
        with self._lock:
            self._value, self._stamp = value, stamp
            self.accepted += 1

    def _reject(self, reason: str) -> None:
        with self._lock:
            self._rejections[reason] = self._rejections.get(reason, 0) + 1

    @property
    def rejections(self) -> dict[str, int]:
        """How many datagrams were dropped, per reason (a copy)."""
        with self._lock:
            return dict(self._rejections)

    @property
    def rejected(self) -> int:
        """How many datagrams were dropped in all."""
        with self._lock:
            return sum(self._rejections.values())

    def latest(self) -> tuple[Any | None, float | None]:
        """(value, age in s) of the newest accepted value, or (None, None)."""
        with self._lock:
            if self._value is None:
                return None, None
            return self._value, self.clock() - self._stamp

    def latest_stamped(self) -> tuple[Any | None, float | None]:
        """(value, its local time stamp in s on ``clock``) of the newest accepted value, or (None, None)."""
        with self._lock:
            return self._value, self._stamp


class LatestDatagram(LatestValue):
    """Receives datagrams on ``host:port`` in a daemon thread; keeps the newest one ``parse`` accepts.

    ``parse(data) -> value`` returns None or raises `Rejected` to drop a datagram.
    Subclasses may override `admit` to check a parsed value and choose its time stamp.
    """

    def __init__(
        self,
        parse: Callable[[bytes], Any | None],
        port: int = 0,
        host: str = "127.0.0.1",
        clock: Callable[[], float] = time.monotonic,
        *,
        peer: str | tuple[str, int] | None = None,
        max_bytes: int = MAX_DATAGRAM_BYTES,
    ):
        super().__init__(clock)
        self.parse, self.max_bytes = parse, max_bytes
        self.peer = resolve_peer(peer)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"udp:{self.port}")
        self._thread.start()

    def admit(self, value: Any, arrived: float) -> tuple[Any, float]:
        """(value to keep, its local time stamp in s); raise `Rejected` to drop it. Default: stamped on arrival."""
        return value, arrived

    def handle(self, data: bytes, addr: tuple[str, int], arrived: float) -> None:
        """Check, parse and keep one datagram; `Rejected` says why not."""
        if not from_peer(addr, self.peer):
            raise Rejected("foreign sender")
        if len(data) > self.max_bytes:
            raise Rejected("oversized")
        value = self.parse(data)
        if value is None:
            raise Rejected("malformed")
        self._store(*self.admit(value, arrived))

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(self.max_bytes + 1)
            except TimeoutError:
                continue
            except OSError:  # closed under us, or a transient socket error
                self._stop.wait(0.01)
                continue
            try:
                self.handle(data, addr, self.clock())
            except Rejected as exc:
                self._reject(exc.reason)
            except Exception as exc:  # noqa: BLE001 - nothing a datagram holds may end this thread
                self._reject(f"unexpected {type(exc).__name__}")

    @property
    def alive(self) -> bool:
        """Whether the receive thread is still running."""
        return self._thread.is_alive()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()
