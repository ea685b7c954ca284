"""Operator input as JSON datagrams on a UDP port (a generic bridge for any input device).

Messages (one per datagram; `jaxview.hw.gamepad.OperatorInput.to_teleop_messages`
writes the same ones): ``{"twist": [vx, vy, vz, wx, wy, wz], "frame": "drone"}``
(m/s, rad/s; frames as in `jaxview.teleop`), ``{"toggle": 1}`` / ``{"toggle": -1}``,
``{"select": true}``, ``{"gripper": "toggle"}``, ``{"takeoff": true}``,
``{"land": true}``, ``{"heartbeat": true}`` (nothing but "I am here").
`UdpOperator.poll()` drains the socket without blocking and returns one
`OperatorInput` (the newest twist, every action in order). A twist holds for
``hold_s`` (0.2 s) after its datagram, then is zero: a sender that dies stops
the arm instead of driving it on. Malformed datagrams, non-finite twists, twists
beyond `MAX_LINEAR_MPS` / `MAX_ANGULAR_RADPS`, unknown frames and foreign senders
are counted in ``rejected`` and ignored, never raised.

Twist limits: each linear component at most `MAX_LINEAR_MPS` (2.0 m/s) and each
angular one at most `MAX_ANGULAR_RADPS` (6.0 rad/s) in magnitude, the gamepad's own
full-deflection bounds (`jaxview.hw.gamepad.MAX_SCALE`), so every twist a gamepad's
mapping can produce (``to_teleop_messages``) passes. Beyond them (the Panda's
end effector tops out near 1.7 m/s and 2.5 rad/s) a twist is a sender's bug or a
hostile datagram: one 0.01 s tick of 1e6 m/s would put the arm's goal 10 km away.
The datagram is refused whole (its actions too), not clipped.

With ``heartbeat_s`` (the hardware YAML's ``operator.heartbeat_s``; off by default, as
the protocol has no rate), the link counts as lost once a sender that was heard has
sent no valid datagram for that long: ``poll()`` reports ``connected=False`` and the
flight lands after ``safety.operator_lost_s`` more. Its sender must then send at least
every ``heartbeat_s`` (a twist stream or ``{"heartbeat": true}``); without it, a dead
sender leaves the drone flying on its own until the flight's duration ends.
"""

from __future__ import annotations

import contextlib
import json
import logging
import socket
import time

import numpy as np

from jaxview.hw.gamepad import MAX_SCALE, OperatorInput
from jaxview.teleop import FLIGHT_FRAMES as FRAMES

log = logging.getLogger("jaxview.hw.teleop_udp")

MAX_DATAGRAM = 4096
MAX_PER_POLL = 256  # datagrams read per poll
RECV_BUFFER = 1 << 20  # bytes asked of the kernel for the socket's queue
MAX_LINEAR_MPS = MAX_SCALE["v"]  # |vx|, |vy|, |vz| (m/s) at most: the gamepad's bound
MAX_ANGULAR_RADPS = MAX_SCALE["w"]  # |wx|, |wy|, |wz| (rad/s) at most: the gamepad's bound


def parse_message(data: bytes) -> tuple[np.ndarray | None, str | None, list[str]] | None:
    """(twist or None, frame or None, actions) of one datagram, or None if it is malformed.

    A ``"land": true`` is kept even when the rest of its datagram is refused (a twist out of
    bounds, an unknown frame): ``(None, None, ["land"])``, so a sender that bundles its land
    with a bad twist still lands the drone."""
    if len(data) > MAX_DATAGRAM:
        return None
    try:
        msg = json.loads(data.decode())
    except (ValueError, UnicodeDecodeError, RecursionError):
        return None
    if not isinstance(msg, dict):
        return None
    parsed = _parse_fields(msg)
    if parsed is None and msg.get("land") is True:
        return None, None, ["land"]
    return parsed


def _parse_fields(msg: dict) -> tuple[np.ndarray | None, str | None, list[str]] | None:
    twist = frame = None
    actions: list[str] = []
    try:
        if "twist" in msg:
            twist = np.array([float(v) for v in msg["twist"]], float)
            if twist.shape != (6,) or not np.all(np.isfinite(twist)):
                return None
            if np.abs(twist[:3]).max() > MAX_LINEAR_MPS or np.abs(twist[3:]).max() > MAX_ANGULAR_RADPS:
                return None
            frame = msg.get("frame", "base")
            if frame not in FRAMES:
                return None
        if "toggle" in msg:
            actions.append("toggle_next" if float(msg["toggle"]) >= 0 else "toggle_prev")
    except (TypeError, ValueError, OverflowError):
        return None
    for key, action in (("select", "select"), ("takeoff", "takeoff"), ("land", "land")):
        if msg.get(key) is True:
            actions.append(action)
    if msg.get("gripper") == "toggle":
        actions.append("gripper")
    if twist is None and not actions and msg.get("heartbeat") is not True:
        return None
    return twist, frame, actions


class UdpOperator:
    """Operator datagrams on ``host:port``; ``peer`` (host) is the only sender accepted."""

    def __init__(
        self,
        port: int,
        host: str = "127.0.0.1",
        peer: str | None = None,
        hold_s: float = 0.2,
        clock=time.monotonic,
        heartbeat_s: float | None = None,
    ):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with contextlib.suppress(OSError):  # room for a burst, so a land behind it is not dropped by the kernel
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER)
        # Linux caps it at net.core.rmem_max (stock 212992, doubled for bookkeeping): a longer flood still
        # drops datagrams, so an operator's sender should repeat a land until the flight ends
        self.recv_buffer = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        if self.recv_buffer < RECV_BUFFER:
            log.warning("operator socket: the kernel gave %d of %d receive bytes", self.recv_buffer, RECV_BUFFER)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.peer, self.clock = peer, clock
        self.twist, self.frame = np.zeros(6), "base"
        self.hold_s, self.twist_t = hold_s, None
        self.rejected = 0
        self.last_event_t: float | None = None
        self.heartbeat_s = heartbeat_s  # s: silent this long after being heard = disconnected (None: never)

    def poll(self) -> OperatorInput:
        """The newest twist and the actions of the datagrams waiting, at most `MAX_PER_POLL` of them
        (a flood must not keep the watchdog thread, which polls, from its other checks: the rest
        wait for the next poll)."""
        actions: list[str] = []
        for _ in range(MAX_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.rejected += 1
                break
            parsed = None if self.peer is not None and addr[0] != self.peer else parse_message(data)
            if parsed is None:
                self.rejected += 1
                continue
            twist, frame, acts = parsed
            if twist is not None:
                self.twist, self.frame, self.twist_t = twist, frame, self.clock()
            actions.extend(acts)
            self.last_event_t = self.clock()
        now = self.clock()
        if self.twist_t is None or now - self.twist_t > self.hold_s:
            self.twist = np.zeros(6)
        return OperatorInput(self.twist, self.frame, tuple(actions), self.connected(now), True, now)

    def connected(self, now: float) -> bool:
        """False once a heard sender has been silent for over ``heartbeat_s`` (never without it,
        nor before the first datagram: the flight lands only on a link it has seen)."""
        if self.heartbeat_s is None or self.last_event_t is None:
            return True
        return now - self.last_event_t <= self.heartbeat_s

    def close(self) -> None:
        self.sock.close()
