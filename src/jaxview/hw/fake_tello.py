"""A Tello stand-in that speaks the real SDK's UDP text protocol (tests, dry runs, ``--sim``).

`StandInTello` listens for SDK commands (default UDP 8889), answers ``ok``
(``battery?`` -> the battery), takes ``rc a b c d`` silently, and sends state
strings to the client's port 8890 at 10 Hz. Every command is logged as a JSON
line ``{"t": s since start, "cmd": ..., "answered": bool}``.

With ``dynamics`` (a `jaxview.sim.drone.SimulatedTello`) it also flies: after
``takeoff`` it integrates the newest rc at the drone's control rate, through
the same rc calibration, and with ``mocap_to`` it streams the true pose as the
generic mocap JSON datagrams ``{"t": capture s, "pose": [x, y, z, yaw]}``: the
simulated twin behind ``python -m jaxview.hw.run --sim``. After ``streamon`` a
``video`` factory (``video(host, port)`` -> an object with ``start``/``stop``)
streams to the client's port 11111.

Faults to inject: ``silent_after`` (s: stop answering and sending state, like
a drone that drops out), ``ignore`` (commands never acknowledged, e.g.
``takeoff``), ``land_errors`` (that many ``land`` answered ``error``), ``battery``
and ``drain_pct_per_s``, ``wind`` (m/s, pushes the flying drone), and
``mocap_to = None`` (the mocap falls silent). ``flying=True`` starts it in the air
(a run with ``--no-takeoff``, which sends no ``takeoff``).

As a process, where the drone's address lives (a network namespace in the tests):

    python -m jaxview.hw.fake_tello --log tello.jsonl [--silent-after 5]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import socket
import threading
import time

import numpy as np

STATE = (
    "mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:0;roll:0;yaw:{yaw};vgx:0;vgy:0;vgz:0;templ:60;temph:62;tof:{tof};"
    "h:{h};bat:{bat};baro:0.00;time:{time};agx:0.00;agy:0.00;agz:-1000.00;\r\n"
)


def parse_rc(cmd: str) -> np.ndarray | None:
    """Body-frame [forward, left, up, yaw] from an SDK ``rc lr fb ud yaw`` command, or None."""
    parts = cmd.split()
    if len(parts) != 5 or parts[0] != "rc":
        return None
    try:
        lr, fb, ud, yaw = (int(v) for v in parts[1:])
    except ValueError:
        return None
    return np.array([fb, -lr, ud, -yaw], float)


class StandInTello:
    """The stand-in drone; `start()` runs it on threads, `stop()` ends it."""

    def __init__(
        self,
        host: str = "0.0.0.0",
        port: int = 8889,
        state_port: int = 8890,
        log_path=None,
        silent_after: float | None = None,
        ignore: tuple[str, ...] = (),
        dynamics=None,
        mocap_to: tuple[str, int] | None = None,
        mocap_hz: float = 120.0,
        battery: float = 87.0,
        drain_pct_per_s: float = 0.0,
        video=None,
        wind=(0.0, 0.0, 0.0),
        land_errors: int = 0,
        lifetime: float | None = None,
        flying: bool = False,
        takeoff_reply_s: float = 0.0,
    ):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.state_port, self.silent_after, self.ignore = state_port, silent_after, set(ignore)
        self.dynamics, self.mocap_to, self.mocap_hz = dynamics, mocap_to, mocap_hz
        self.battery0, self.drain = battery, drain_pct_per_s
        self.video_factory, self.video = video, None
        self.lifetime = lifetime
        self.wind = np.asarray(wind, float)  # m/s, world frame: a steady push the PD must fight
        self.land_errors = land_errors  # answer this many ``land`` commands with "error" first
        self.takeoff_reply_s = float(takeoff_reply_s)  # s: "ok" to a take-off this late (a real Tello: after the climb)
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.out.bind((host, 0))  # state and mocap leave from a known address (the mocap's configured peer)
        self.out_address = self.out.getsockname()
        self.log_file = open(log_path, "a", buffering=1) if log_path else None  # noqa: SIM115 (closed in stop)
        self.log: list[dict] = []
        self.client: tuple[str, int] | None = None
        self.flying = False
        self.rc = np.zeros(4)
        self.rc_time: float | None = None
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        if flying:  # already in the air, as for a run with --no-takeoff
            self.answer("takeoff")

    # ------------------------------------------------------------------ state
    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def silent(self) -> bool:
        return self.silent_after is not None and self.elapsed() > self.silent_after

    def battery(self) -> float:
        return max(0.0, self.battery0 - self.drain * self.elapsed())

    def pose(self) -> np.ndarray | None:
        with self._lock:
            return None if self.dynamics is None else self.dynamics.pose.copy()

    def commands(self) -> list[str]:
        return [e["cmd"] for e in self.log]

    def _record(self, cmd: str, answered: bool) -> None:
        entry = {"t": self.elapsed(), "cmd": cmd, "answered": answered}
        self.log.append(entry)
        if self.log_file:
            self.log_file.write(json.dumps(entry) + "\n")

    # ------------------------------------------------------------------ protocol
    def answer(self, cmd: str) -> str | None:
        """Apply one SDK command; the reply, or None for none."""
        rc = parse_rc(cmd)
        if rc is not None:
            with self._lock:
                self.rc, self.rc_time = rc, time.monotonic()
            return None
        if cmd == "takeoff":
            self.flying = True
            if self.dynamics is not None:
                with self._lock:
                    self.dynamics.nominal[2] = max(self.dynamics.nominal[2], 0.8)
        elif cmd == "land" and self.land_errors > 0:
            self.land_errors -= 1
            return "error"
        elif cmd in ("land", "emergency"):
            self.flying = False
            self.rc = np.zeros(4)
        elif cmd == "streamon" and self.video_factory is not None and self.video is None and self.client:
            self.video = self.video_factory(self.client[0], 11111)
            self.video.start()
        elif cmd == "streamoff" and self.video is not None:
            self.video.stop()
            self.video = None
        if cmd in self.ignore:
            return None
        return f"{self.battery():.0f}" if cmd == "battery?" else "ok"

    def _serve(self) -> None:
        while not self._stop.is_set() and (self.lifetime is None or self.elapsed() < self.lifetime):
            try:
                data, addr = self.sock.recvfrom(1024)
            except (TimeoutError, OSError):
                continue
            cmd = data.decode(errors="replace").strip()
            self.client = addr
            silent = self.silent()
            self._record(cmd, not silent and not cmd.startswith("rc ") and cmd not in self.ignore)
            if silent:
                continue
            reply = self.answer(cmd)
            if reply is not None and cmd == "takeoff" and self.takeoff_reply_s > 0:
                self._reply_later(reply, addr, self.takeoff_reply_s)
            elif reply is not None:
                self.sock.sendto(reply.encode(), addr)
        self._stop.set()

    def _reply_later(self, reply: str, addr, delay_s: float) -> None:
        def send():
            if not self._stop.wait(delay_s) and not self.silent():
                with contextlib.suppress(OSError):
                    self.sock.sendto(reply.encode(), addr)

        threading.Thread(target=send, daemon=True).start()

    def _send_state(self) -> None:
        while not self._stop.wait(0.1):
            if self.client and not self.silent():
                pose = self.pose()
                h = 0 if pose is None or not self.flying else int(round(100 * pose[2]))
                yaw = 0 if pose is None else int(round(np.degrees(pose[3])))
                state = STATE.format(yaw=yaw, tof=max(10, h), h=h, bat=int(self.battery()), time=int(self.elapsed()))
                try:
                    self.out.sendto(state.encode(), (self.client[0], self.state_port))
                except OSError:
                    pass

    def _fly(self) -> None:
        dt = 1.0 / self.dynamics.p.rate_hz
        next_mocap, next_t = 0.0, time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                rc = self.rc if self.flying else np.zeros(4)
                if self.flying:
                    self.dynamics.apply_rc(rc)
                    self.dynamics.nominal[:3] += self.wind * dt
                pose = self.dynamics.pose.copy()
            now, target = time.monotonic(), self.mocap_to  # a fault may clear mocap_to at any moment
            if target is not None and now >= next_mocap:
                msg = {"t": now, "pose": pose.tolist()}
                try:
                    self.out.sendto(json.dumps(msg).encode(), target)
                except OSError:
                    pass
                next_mocap = now + 1.0 / self.mocap_hz
            next_t += dt
            time.sleep(max(0.0, next_t - time.monotonic()))

    def start(self) -> StandInTello:
        targets = [self._serve, self._send_state] + ([self._fly] if self.dynamics is not None else [])
        self._threads = [threading.Thread(target=t, daemon=True, name=f"stand-in-{t.__name__}") for t in targets]
        for t in self._threads:
            t.start()
        return self

    def wait(self) -> None:
        self._stop.wait()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        if self.video is not None:
            self.video.stop()
        self.sock.close()
        self.out.close()
        if self.log_file:
            self.log_file.close()

    close = stop  # a driver's name for it (`jaxview.hw.closing`)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", required=True)
    ap.add_argument("--port", type=int, default=8889)
    ap.add_argument("--state-port", type=int, default=8890)
    ap.add_argument("--silent-after", type=float, default=None)
    ap.add_argument("--ignore", nargs="*", default=(), help="commands never acknowledged (e.g. takeoff)")
    ap.add_argument("--lifetime", type=float, default=120.0, help="exit after this many seconds")
    args = ap.parse_args(argv)
    drone = StandInTello(
        port=args.port,
        state_port=args.state_port,
        log_path=args.log,
        silent_after=args.silent_after,
        ignore=tuple(args.ignore),
        lifetime=args.lifetime,
    )
    drone.start().wait()
    drone.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
