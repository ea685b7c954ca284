"""The hardware run script: the planner flying a real Tello around a real Franka.

    python -m jaxview.hw.run --scene panel_workspace \\
        --tello 192.168.10.1 --mocap-port 5005 --franka 172.16.0.2:5006 --teleop-port 5007

Threads: the drone control loop (120 Hz: safety supervisor, PD, rc commands),
the planning loop (100 Hz: teleoperation -> IK -> Franka, local step), the
global search (5 Hz, on a second XLA CPU device so it does not stall the local
step). Operator input arrives as JSON datagrams on the teleop port:
``{"twist": [vx, vy, vz, wx, wy, wz], "frame": "drone"}``, ``{"toggle": 1}``,
``{"select": true}``, ``{"gripper": "toggle"}``, ``{"land": true}``.
Any failure, Ctrl-C or the end of ``--duration``: hover, then land.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import socket
import threading
import time

import numpy as np

log = logging.getLogger("jaxview.hw")


class HardwareRun:
    """The hardware shell around a `jaxview.pilot.Pilot`: sensors in, rc and joint
    targets out, three threads. The loop logic (IK, local step, transition,
    search, bank) is the pilot's, the same code the simulator runs."""

    def __init__(
        self,
        scene,
        tello,
        mocap,
        franka=None,
        teleop_port: int | None = None,
        config=None,
        takeoff: bool = True,
        restarts: int = 128,
    ):
        import jax

        import jaxview as jv
        from jaxview.control import TelloPD
        from jaxview.hw.safety import Action, Supervisor
        from jaxview.teleop import TeleopState

        self.Action = Action
        self.cfg = (config or jv.Config.for_scene(scene)).replace(global_restarts=restarts)
        self.scene, self.tello, self.mocap, self.franka = scene, tello, mocap, franka
        devices = jax.devices()
        # a second XLA CPU device when there is one, so the search does not stall the step
        self.pilot = jv.Pilot(scene, self.cfg, search_device=devices[1] if len(devices) > 1 else None)
        self.pd = TelloPD(self.cfg.pd)
        self.supervisor = Supervisor()
        self.takeoff = takeoff
        self.q = np.asarray(scene.q0, float)
        p, R = (np.asarray(a, float) for a in self.pilot.arm.ee_pose(np.asarray(self.q, np.float32)))
        self.teleop = TeleopState(p, R)
        self.command = None
        self.command_ok = False
        self.land_requested = False
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.teleop_sock = None
        if teleop_port is not None:
            self.teleop_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.teleop_sock.bind(("127.0.0.1", teleop_port))
            self.teleop_sock.setblocking(False)
        self.ticks = {"control": 0, "plan": 0, "search": 0, "hover": 0}

    # ------------------------------------------------------------------ threads
    def control_loop(self) -> None:
        period = 1.0 / self.cfg.rates.control_hz
        next_t = time.monotonic()
        while not self.stop.is_set():
            pose, age = self.mocap.latest()
            with self.lock:
                cmd, ok = self.command, self.command_ok
            action = self.supervisor.decide(age, ok and cmd is not None, self.tello.ok, self.land_requested)
            if action is self.Action.LAND:
                log.warning("landing: %s", self.supervisor.reason)
                self.tello.land()
                self.stop.set()
                break
            if action is self.Action.HOVER:
                self.pd.reset()
                self.tello.hover()
                self.ticks["hover"] += 1
            else:
                self.tello.send(self.pd.rc(cmd, np.asarray(pose)))
            self.ticks["control"] += 1
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))

    def search_loop(self) -> None:
        period = 1.0 / self.cfg.rates.global_hz
        while not self.stop.is_set():
            t0 = time.monotonic()
            pose, age = self.mocap.latest()
            if pose is not None and age is not None and age < self.supervisor.stale_hover_s:
                try:
                    self.pilot.refresh(pose, self.q.copy())
                    self.ticks["search"] += 1
                except Exception as exc:  # alternates are optional: log, keep flying on the local step
                    log.error("global search failed: %r", exc)
            time.sleep(max(0.0, period - (time.monotonic() - t0)))

    def handle_teleop(self, pose) -> None:
        if self.teleop_sock is None:
            return
        while True:
            try:
                data = self.teleop_sock.recv(4096)
            except BlockingIOError:
                return
            try:
                msg = json.loads(data.decode())
                frame = msg.get("frame", "base")
                if "twist" in msg and not self.pilot.moving:
                    self.teleop.apply_twist(
                        msg["twist"],
                        1.0 / self.cfg.rates.local_hz,
                        frame,
                        **({"drone_yaw": pose[3]} if frame == "drone" else {}),
                    )
                if "toggle" in msg:
                    self.pilot.toggle(int(msg["toggle"]))
                if msg.get("select"):
                    self.pilot.select(pose)
                if msg.get("gripper") == "toggle":
                    self.teleop.toggle_gripper()
                if msg.get("land"):
                    self.land_requested = True
            except (ValueError, KeyError, TypeError) as exc:
                log.warning("ignored teleop message %r: %s", data[:80], exc)

    def plan_tick(self) -> None:
        pose, age = self.mocap.latest()
        if pose is None or age is None or age > self.supervisor.stale_hover_s:
            with self.lock:
                self.command_ok = False
            return
        pose = np.asarray(pose)
        self.handle_teleop(pose)
        if self.franka is not None:
            q, q_age = self.franka.state()
            if q is not None and q_age < 0.2:
                self.q = q
                if not self.pilot.moving:  # the arm is frozen while moving to an alternate
                    self.franka.command(self.pilot.follow(q, self.teleop.position, self.teleop.rotation))
        result = self.pilot.tick(pose, self.q)
        with self.lock:
            self.command, self.command_ok = result.command, result.ok
        self.ticks["plan"] += 1

    # ------------------------------------------------------------------ run
    def run(self, duration_s: float) -> dict:
        self.tello.connect()
        log.info("battery %s%%", self.tello.battery())
        # compile before flying
        pose, _ = self.mocap.latest()
        start = np.asarray(pose if pose is not None else self.scene.drone_start, float)
        self.pilot.warm_up(start, self.q)
        self.pilot.refresh(start, self.q)
        threads = []
        try:
            if self.takeoff:
                self.tello.takeoff()
            threads = [
                threading.Thread(target=self.control_loop, daemon=True),
                threading.Thread(target=self.search_loop, daemon=True),
            ]
            for t in threads:
                t.start()
            period = 1.0 / self.cfg.rates.local_hz
            t_end = time.monotonic() + duration_s
            next_t = time.monotonic()
            while not self.stop.is_set() and time.monotonic() < t_end:
                self.plan_tick()
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
        except BaseException as exc:  # Ctrl-C, driver errors, anything: land before re-raising
            log.error("stopping: %r", exc)
            raise
        finally:
            self.stop.set()
            for t in threads:
                t.join(timeout=30.0)
            self.tello.hover()
            self.tello.land()
            self.tello.close()
        return {"reason": self.supervisor.reason or "duration reached", **self.ticks}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m jaxview.hw.run", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--scene", default="panel_workspace", help="scene YAML or bundled scene name")
    ap.add_argument("--tello", default="192.168.10.1")
    ap.add_argument("--mocap-port", type=int, default=5005)
    ap.add_argument("--franka", help="host:port of the Franka UDP bridge (omit: arm held at q0)")
    ap.add_argument("--franka-listen", type=int, default=5006)
    ap.add_argument("--teleop-port", type=int, default=5007)
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--restarts", type=int, default=128)
    ap.add_argument("--no-takeoff", action="store_true", help="for a drone already flying or a bench test")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    from jaxview import xla_flags

    xla_flags.configure()
    import jaxview as jv
    from jaxview.hw.franka import FrankaBridge
    from jaxview.hw.mocap import UdpPoseReceiver
    from jaxview.hw.tello import TelloDriver

    scene = jv.load_scene(args.scene)
    mocap = UdpPoseReceiver(args.mocap_port, host="0.0.0.0")
    franka = None
    if args.franka:
        host, port = args.franka.rsplit(":", 1)
        arm = jv.Arm(scene.arm_model)
        franka = FrankaBridge((host, int(port)), args.franka_listen, arm.q_min, arm.q_max)
    run = HardwareRun(
        scene,
        TelloDriver(args.tello),
        mocap,
        franka,
        args.teleop_port,
        restarts=args.restarts,
        takeoff=not args.no_takeoff,
    )
    result = run.run(args.duration)
    print(json.dumps(result))
    mocap.close()
    if franka:
        franka.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
