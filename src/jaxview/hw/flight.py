"""`HardwareRun`: the planner flying a Tello around a Franka, failing safe.

Four threads around one `jaxview.pilot.Pilot` (the loop core the simulator runs):

* **control** (120 Hz): builds a `Health` snapshot (the newest mocap pose and
  its age, the newest planner command and its age, the drone's state-packet age
  and battery, every fault so far, the operator's land request), asks the
  `Supervisor`, and sends the PD's rc, a hover, or asks for the landing;
* **plan** (100 Hz): operator input -> EE goal -> IK -> arm target (refused by
  the arm backend when implausible), then the local step; each command is
  time-stamped, so a stalled planner is a stale command: hover at
  ``command_hover_s``, land at ``command_land_s``;
* **search** (5 Hz): the global search and the alternate bank;
* **watchdog** (the main thread, 100 Hz): polls the operator (a land request
  is honoured even when the planner stalls), watches the control thread's
  heartbeat, the run's duration and the faults; then lands.

From the take-off to the end of the landing the objects alive before it are out of the
cycle collector's reach (`jaxview.hw.heap.freeze_heap`): a full collection of a process
that compiled the planner stops every thread for longer than the heartbeat limit.

Any exception in any thread is a fault: hover, then land. The landing is done
in one place (`shutdown`): stop the control thread's rc, hover, ``land`` until
acknowledged (the driver then sends no rc), with Ctrl-C, SIGTERM and SIGHUP ignored
(the first of them stops the flight, `first_stop_signal_only`), and only then
join the threads with short timeouts.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import signal
import threading
import time
from collections.abc import Callable

import numpy as np

from jaxview.control import TelloPD, safe_rc
from jaxview.hw.heap import freeze_heap, unfreeze_heap
from jaxview.hw.safety import Action, FrozenPose, Health, SafetyLimits, Supervisor, land_reason, outside_geofence
from jaxview.hw.tello import TakeoffAborted
from jaxview.teleop import FLIGHT_FRAMES

log = logging.getLogger("jaxview.hw")

ACTIONS = ("takeoff", "land", "toggle_next", "toggle_prev", "select", "gripper")
TWIST_HOLD_S = 0.2  # an operator twist older than this is zero (input lost: the arm stops)
ARM_FRESH_S = 0.2  # an arm joint state older than this is not followed (the arm holds)


def fresh_arm_state(q, age) -> bool:
    """Whether an arm backend's ``state()`` (joint angles, age s) is fresh enough to act on."""
    return q is not None and age is not None and age <= ARM_FRESH_S


class PreflightError(RuntimeError):
    """The run refused to take off (nothing was flown)."""


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # Ctrl-C, kill, a closed terminal


class ArmLinkLost(RuntimeError):
    """The arm's joint state stopped arriving (raised on the plan thread, whose guard makes it a fault)."""


@contextlib.contextmanager
def stop_signals_handled(handler):
    """``handler`` for Ctrl-C, SIGTERM and SIGHUP inside the block (main thread only; else a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


def stop_signals_ignored(why: str):
    """Ignore Ctrl-C, SIGTERM and SIGHUP inside the block."""
    return stop_signals_handled(lambda signum, frame: log.warning("signal %d ignored: %s", signum, why))


def first_stop_signal_only(
    raising: Callable[[], bool] = lambda: True, noted: Callable[[int], None] = lambda signum: None
):
    """The first Ctrl-C, SIGTERM or SIGHUP raises KeyboardInterrupt (so the flight lands);
    later ones are logged and ignored, so a second one before the landing cannot skip it.
    Without it SIGTERM and SIGHUP would end the process without landing. Once ``raising()``
    is False (the landing has begun) the first one is ignored too.

    ``noted(signum)`` is called before the raise: Python runs a handler wherever the main
    thread is, and an exception raised inside a gc callback, a ``__del__`` or a library's
    ``except BaseException`` is lost there, so the caller must not rely on the raise alone
    (`HardwareRun` raises it again from its loops)."""
    pressed = []

    def handler(signum, frame):
        if pressed or not raising():
            log.warning("signal %d ignored: landing first", signum)
            return
        pressed.append(signum)
        noted(signum)
        raise KeyboardInterrupt(f"signal {signum}")

    return stop_signals_handled(handler)


@dataclasses.dataclass
class Stamped:
    """A value with the time (s, the run's clock) it was produced."""

    value: object = None
    t: float | None = None
    ok: bool = False
    moving: bool = False  # a command of a move to an alternate (the PD's move speed limits)
    t_usable: float | None = None  # when the newest usable command was made


class HardwareRun:
    """The hardware shell around a `jaxview.pilot.Pilot`: sensors in, rc and joint
    targets out. ``tello``: a `TelloDriver`; ``mocap``: anything with ``latest() ->
    (pose, age s)``; ``franka``: an arm backend with ``state() -> (q, age s)`` and
    ``command(q) -> bool`` (None: the arm is held at the scene's q0); ``operator``:
    anything with ``poll()`` returning an input with ``twist``, ``frame`` and
    ``actions`` (a gamepad, a scripted gamepad, the UDP teleop port), or None."""

    def __init__(
        self,
        scene,
        tello,
        mocap,
        franka=None,
        operator=None,
        config=None,
        limits: SafetyLimits | None = None,
        takeoff: bool = True,
        restarts: int = 128,
        pilot=None,
        video=None,
        flight_log: bool = False,
        logger=None,
        clock: Callable[[], float] = time.monotonic,
    ):
        import jax

        import jaxview as jv
        from jaxview.teleop import TeleopState

        self.cfg = jv.Config.resolve_for_scene(scene, config).replace(global_restarts=restarts)
        self.scene, self.tello, self.mocap, self.franka = scene, tello, mocap, franka
        self.operator, self.video, self.clock = operator, video, clock
        self.logger = logger  # a jaxview.viz.RunLogger (its errors are counted, never a fault)
        self.t0 = clock()
        self.log_errors = 0
        self.limits = limits or SafetyLimits()
        if pilot is None:
            devices = jax.devices()  # a second XLA CPU device, when there is one, keeps the search off the step
            pilot = jv.Pilot(scene, self.cfg, search_device=devices[1] if len(devices) > 1 else None)
        self.pilot = pilot
        self.pd = TelloPD(self.cfg.pd)
        self.supervisor = Supervisor(self.limits, geofence=(scene.workspace_min, scene.workspace_max))
        self.frozen_pose = FrozenPose(
            self.limits.pose_frozen_m, (self.cfg.pd.rc_per_mps_h, self.cfg.pd.rc_per_mps_v), self.limits.pose_frozen_s
        )
        self.takeoff = takeoff
        self.q = np.asarray(scene.q0, float)
        p, R = (np.asarray(a, float) for a in self.pilot.arm.ee_pose(np.asarray(self.q, np.float32)))
        self.teleop = TeleopState(p, R)
        self.command = Stamped()
        self.twist = Stamped(np.zeros(6))
        self.twist_frame = "base"
        self.pending: list[str] = []  # operator actions for the plan thread
        self.faults: list[str] = []
        self.land_requested = False
        self.shutdown_reason = ""
        self.lock = threading.Lock()
        self.stop = threading.Event()  # every thread
        self.stop_rc = threading.Event()  # the control thread: no more rc
        self.heartbeat: dict[str, float] = {}
        self.threads: dict[str, threading.Thread] = {}
        # (t s, rc (4,), pose (4,), command (4,)) per control tick, when asked for (~0.5 kB per tick)
        self.flight_log: list[tuple] | None = [] if flight_log else None
        self.ticks = {"control": 0, "plan": 0, "search": 0, "hover": 0, "moving": 0, "arm_refused": 0}
        self._arm_fresh_t = clock()  # the arm's last fresh joint state (the preflight waits for the first)
        self._operator_lost_t: float | None = None  # since when the operator's device reports disconnected
        self._operator_seen = False  # the device reported connected at least once
        self._arm_lock = threading.Lock()  # one arm command at a time against `hold_arm`
        self._arm_held = False  # set by the landing: no more arm targets
        self._ignored_frame = None  # the last operator frame ignored (logged once per change)
        self._operator_failing = False  # the operator's poll raised last time (logged once per run of failures)
        self._shut_down = False  # `shutdown` ran to its end (landed or gave up trying)
        self._signals_raise = True  # a first stop signal raises KeyboardInterrupt (cleared as the landing begins)
        self.stop_signal: int | None = None  # the first stop signal received (its interrupt may have been lost)
        self.froze_heap = False  # `freeze_heap` froze the heap for this flight (`unfreeze_heap` after the landing)

    # ------------------------------------------------------------------ faults
    def fault(self, what: str) -> None:
        """Record a fault: the supervisor lands on the next control tick, the watchdog at once."""
        log.error("fault: %s", what)
        with self.lock:
            self.faults.append(what)

    def _guarded(self, name: str, tick: Callable[[], bool | None], period: float, stop: threading.Event) -> None:
        """Run ``tick`` every ``period`` s until ``stop`` (or it returns False); an exception is a fault."""
        next_t = self.clock()
        while not stop.is_set():
            try:
                if tick() is False:
                    return
            except Exception as exc:
                log.exception("%s thread failed", name)
                self.fault(f"{name} thread: {exc!r}")
                return
            self.heartbeat[name] = self.clock()
            next_t = max(next_t + period, self.clock() - period)  # do not burst to catch up
            stop.wait(max(0.0, next_t - self.clock()))

    # ------------------------------------------------------------------ control (120 Hz)
    def health(self) -> tuple[Health, Stamped]:
        """This tick's `Health` and the command it judged (one snapshot of both)."""
        pose, pose_age = self.mocap.latest()
        with self.lock:
            cmd, faults = self.command, tuple(self.faults)
        now = self.clock()  # after the snapshot: a command stamped while it was taken is not from the future
        return Health(
            command_age=None if cmd.t is None else now - cmd.t,
            command_ok=cmd.ok,
            usable_command_age=None if cmd.t_usable is None else now - cmd.t_usable,
            pose=None if pose is None else np.asarray(pose, float),
            pose_age=pose_age,
            drone_state_age=self.tello.state_age(),
            battery_pct=self.tello.battery(),
            faults=faults,
            land_requested=self.land_requested,
            rc_age=self.tello.rc_age(),
        ), cmd

    def control_tick(self) -> bool:
        """One control period; False once the supervisor decided to land."""
        h, cmd = self.health()
        action = self.supervisor.decide(h, self.clock())
        if action is Action.LAND:
            self.shutdown_reason = self.shutdown_reason or self.supervisor.reason
            return False
        command, moving = cmd.value, cmd.moving
        rc = np.zeros(4)
        # a repeated pose counts as frozen only while its stamps are fresh: a stale one is the age limits' case
        fresh = h.pose_age is not None and h.pose_age <= self.limits.pose_hover_s
        if action is Action.HOVER:
            self.pd.reset()
            self.tello.hover()
            if self.frozen_pose.observe(h.pose, rc, self.clock(), fresh):  # a hover commands no travel, but ages
                return self._frozen_pose_fault(h.pose)
            self.ticks["hover"] += 1
        else:
            rc = self.pd.rc(command, h.pose, moving)
            if not safe_rc(rc)[1]:
                self.tello.hover()
                self.fault(f"the PD gave a non-finite rc {rc!r} (command {command!r}, pose {h.pose!r})")
                return False
            if self.frozen_pose.observe(h.pose, rc, self.clock(), fresh):
                return self._frozen_pose_fault(h.pose)
            self.tello.send(rc)
        if self.flight_log is not None and h.pose is not None:
            mode = 2 if action is Action.HOVER else 1 if moving else 0  # as a sim trajectory's, + 2: a fault's hover
            self.flight_log.append((self.clock(), rc, h.pose, h.pose if command is None else command, mode))
        self.ticks["control"] += 1
        return True

    def _frozen_pose_fault(self, pose) -> bool:
        """Hover and fault (the run lands): the mocap pose stood bitwise still too long."""
        self.tello.hover()
        self.fault(f"the mocap pose {pose!r} {self.frozen_pose.describe()} (a bridge re-sending a stale pose?)")
        return False

    def save_flight_log(self, path, force: bool = False) -> None:
        """The control ticks as an npz: ``t`` (s), ``rc`` (sent, body frame), ``drone``
        (mocap pose) and ``command`` (N, 4), and ``mode`` (N,) (0 tracking, 1 moving to an
        alternate, 2 hovering for a fault: rc 0 whatever the command): input to ``jaxview
        characterize`` (Delta-p from the tracking ticks, and ``--rc`` for the rc calibration)."""
        from jaxview.outputs import atomic_file

        rows = list(self.flight_log or ())
        arrays = {
            "t": np.array([r[0] for r in rows], float),
            **{
                k: np.array([r[i] for r in rows], float).reshape(-1, 4)
                for i, k in ((1, "rc"), (2, "drone"), (3, "command"))
            },
            "mode": np.array([r[4] for r in rows], np.int8),
        }
        with atomic_file(path, force) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    # ------------------------------------------------------------------ operator (watchdog thread)
    def poll_operator(self) -> None:
        """Read the operator's input: land at once; the rest is for the plan thread."""
        if self.operator is None:
            return
        try:
            inp = self.operator.poll()
        except Exception as exc:  # an input device is not worth a crash: the twist expires, the arm stops
            if not self._operator_failing:
                log.error("operator input failed: %r", exc)
            self._operator_failing = True
            self._operator_disconnected()  # its land button is gone as surely as an unplugged one's (a fault hunt)
            return
        self._operator_failing = False
        if inp is None:
            return
        connected = getattr(inp, "connected", True) is not False
        if connected:
            self._operator_seen, self._operator_lost_t = True, None
        else:
            self._operator_disconnected()
        try:
            actions = [a for a in (getattr(inp, "actions", ()) or ()) if a in ACTIONS]
            twist = np.asarray(getattr(inp, "twist", np.zeros(6)), float)
            frame = getattr(inp, "frame", "base") or "base"
        except (TypeError, ValueError) as exc:
            log.error("operator input ignored: %r", exc)
            return
        if "land" in actions:
            self.land_requested = True
        with self.lock:
            if twist.shape == (6,) and np.all(np.isfinite(twist)):
                self.twist = Stamped(twist, self.clock(), True)
                self.twist_frame = frame
            self.pending.extend(a for a in actions if a != "land")

    def _operator_disconnected(self) -> None:
        """The operator's device is unplugged or its poll raised: once that has lasted
        ``operator_lost_s``, a fault (hover, then land). A device never seen connected is
        allowed (a flight without an operator)."""
        if not self._operator_seen:
            return
        now = self.clock()
        self._operator_lost_t = now if self._operator_lost_t is None else self._operator_lost_t
        if now - self._operator_lost_t > self.limits.operator_lost_s:
            self.fault(f"the operator's input device disconnected {now - self._operator_lost_t:.1f} s ago")
            self._operator_seen = False  # one fault

    # ------------------------------------------------------------------ plan (100 Hz)
    def apply_operator(self, pose: np.ndarray) -> None:
        with self.lock:
            actions, self.pending = self.pending, []
            twist, frame = self.twist, self.twist_frame
        fresh = twist.t is not None and self.clock() - twist.t < TWIST_HOLD_S
        if fresh and frame not in FLIGHT_FRAMES:  # e.g. "viewer": no rotation for it here; ignored, not a fault
            if frame != self._ignored_frame:
                log.error("operator twist in frame %r ignored: a flight resolves only %s", frame, FLIGHT_FRAMES)
            self._ignored_frame = frame
        elif fresh and not self.pilot.moving and np.any(twist.value):
            extra = {"drone_yaw": pose[3]} if frame == "drone" else {}
            if frame == "ee":
                extra = {"ee_rotation": self.teleop.rotation}
            self.teleop.apply_twist(twist.value, 1.0 / self.cfg.rates.local_hz, frame, **extra)
        for a in actions:
            if a == "toggle_next":
                self.pilot.toggle(1)
            elif a == "toggle_prev":
                self.pilot.toggle(-1)
            elif a == "select":
                self.select_alternate(pose)
            elif a == "gripper":
                self.teleop.toggle_gripper()

    def select_alternate(self, pose: np.ndarray) -> None:
        """The operator's select: fly to the highlighted alternate, and say in the log which
        one (`Pilot.select` takes the next one when the highlighted one is the drone's own view)."""
        highlighted = self.pilot.highlighted_pose()
        transition = self.pilot.select(pose)
        if transition is None:
            if self.pilot.refused is None:
                log.info("select: no alternate to fly to (none stored, only the drone's own view, or a move under way)")
            return  # else Pilot.select warned: no clear path, the drone stays
        goal = np.round(transition.waypoints[-1], 2).tolist()
        if highlighted is not None and not np.allclose(transition.waypoints[-1], highlighted):
            log.info("select: the highlighted alternate is the drone's own view; flying to the next one, %s", goal)
        else:
            log.info("select: flying to the highlighted alternate %s", goal)

    def follow_arm(self) -> None:
        """Track the operator's EE goal with the arm (frozen while the drone moves)."""
        if self.franka is None:
            return
        q, q_age = self.franka.state()
        if not fresh_arm_state(q, q_age):
            # no fresh joint state: send nothing, the arm holds; the planner would keep avoiding the arm
            # where it last was, so an arm silent for arm_silent_s is a fault (hover, then land)
            if (why := self.arm_silence(q_age)) is not None:
                raise ArmLinkLost(why)
            return
        self._arm_fresh_t = self.clock()
        self.q = np.asarray(q, float)
        if self.pilot.moving or self._arm_held:
            return
        target = self.pilot.follow(self.q, self.teleop.position, self.teleop.rotation)
        with self._arm_lock:  # `hold_arm` waits for a command under way: none leaves after the landing began
            if self._arm_held:
                return
            if not self.franka.command(target):
                self.ticks["arm_refused"] += 1

    def arm_silence(self, q_age) -> str | None:
        """Why the arm's joint state (not fresh now; its age ``q_age``, s, or None) counts as
        lost: silent longer than ``arm_silent_s`` since `_arm_fresh_t`; None while it may
        still come back."""
        if self.clock() - self._arm_fresh_t <= self.limits.arm_silent_s:
            return None
        return f"the arm's joint state is stale ({'none received' if q_age is None else f'{q_age:.2f} s old'})"

    def hold_arm(self) -> None:
        """From now on no target goes to the arm (it holds where it is): the landing's first
        step (a fault hunt: the operator's targets had followed through every land retry, with
        no planner keeping the descending drone clear of the arm). Waits up to 0.1 s for a
        command under way; a driver stuck longer must not delay the landing."""
        locked = self._arm_lock.acquire(timeout=0.1)
        self._arm_held = True
        if locked:
            self._arm_lock.release()
        else:
            log.error("the arm driver is stuck in a command: holding the arm without waiting for it")

    def plan_tick(self) -> None:
        pose, age = self.mocap.latest()
        if pose is None or age is None or age > self.limits.pose_hover_s:
            return  # no new command: it goes stale, and the supervisor hovers
        captured = self.clock() - age  # a command is as old as the pose it was made from
        pose = np.asarray(pose, float)
        self.apply_operator(pose)
        self.follow_arm()
        result = self.pilot.tick(pose, self.q)
        ok = bool(result.ok) and bool(np.all(np.isfinite(result.command)))
        with self.lock:
            t_usable = captured if ok else self.command.t_usable
            self.command = Stamped(np.asarray(result.command, float), captured, ok, self.pilot.moving, t_usable)
        self.ticks["plan"] += 1
        self.ticks["moving"] += self.pilot.moving
        if self.logger is not None:
            self.log_tick(pose, result.command)

    def log_tick(self, pose, command) -> None:
        """Queue this tick for the rerun logger (its own thread does the work); a logging
        failure is counted, never a fault: the flight does not depend on the views."""
        try:
            from jaxview import viz

            keypoints = self.pilot.planner.keypoints(self.q)
            self.logger.tick(viz.pilot_sample(self.clock() - self.t0, self.pilot, pose, command, keypoints))
        except Exception as exc:
            self.log_errors += 1
            if self.log_errors == 1:
                log.error("rerun logging failed (counted, not a fault): %r", exc)

    # ------------------------------------------------------------------ search (5 Hz)
    def search_tick(self) -> None:
        pose, age = self.mocap.latest()
        if pose is not None and age is not None and age < self.limits.pose_hover_s:
            self.pilot.refresh(np.asarray(pose, float), self.q.copy())
            self.ticks["search"] += 1

    # ------------------------------------------------------------------ run
    def preflight(self, pose_wait_s: float = 2.0) -> np.ndarray:
        """Connect, check the battery and the mocap pose, compile; returns the start pose.
        Raises `PreflightError` when the drone must not take off."""
        self.tello.connect()
        deadline = self.clock() + pose_wait_s
        pose, age = self.mocap.latest()
        while (pose is None or age > self.limits.pose_hover_s) and self.clock() < deadline:
            time.sleep(0.02)
            pose, age = self.mocap.latest()
        if self.franka is not None:
            q, q_age = self.franka.state()
            while not fresh_arm_state(q, q_age) and self.clock() < deadline:
                time.sleep(0.02)
                q, q_age = self.franka.state()
        if (why := self.not_ready_reason()) is not None:
            raise PreflightError(f"{why}: not taking off")
        start = np.asarray(pose, float)
        log.info("battery %s %%; compiling", self.tello.battery())
        self.pilot.warm_up(start, self.q)
        self.pilot.refresh(start, self.q)
        return start

    def not_ready_reason(self) -> str | None:
        """Why the drone must not take off now, or None: the preflight's checks (a fresh mocap
        pose, within ``pose_hover_s``; the arm's fresh joint state when an arm is configured; a
        battery reading above ``min_battery_pct``; inside the geofence), which `_take_off`
        repeats just before the take-off (the preflight's compile and video start take seconds)."""
        pose, age = self.mocap.latest()
        if pose is None or age is None or age > self.limits.pose_hover_s:
            return "the motion-capture pose went stale or never came"
        if self.franka is not None and not fresh_arm_state(*self.franka.state()):
            return "the arm's joint state went stale or never came"
        battery = self.tello.battery()
        if battery is None:  # state packets arrive (connect waited for one) but say nothing usable of it
            return "the drone's state packets carry no battery reading"
        if battery <= self.limits.min_battery_pct:
            return f"battery {battery:.0f} %"
        if outside_geofence(pose, *self.supervisor.geofence, self.limits.geofence_margin_m):
            return f"the drone is outside the geofence at {np.round(pose[:3], 2).tolist()}"
        return None

    def takeoff_abort_reason(self) -> str | None:
        """Why a take-off under way must stop and land, or None: asked every 20 ms while the
        drone climbs and its acknowledgement is awaited (up to 20 s, before the supervisor's
        threads start). The operator is polled (its land button, a lost device), and the
        supervisor's land rules apply to the mocap pose (fresh, finite, inside the geofence),
        the drone's state packets, the battery and any fault; there is no planner command or
        rc yet, so their ages are not judged. A lost stop signal is raised again here."""
        self.poll_operator()
        self.raise_lost_stop_signal()
        h, _ = self.health()
        h = dataclasses.replace(h, command_age=None, usable_command_age=None, rc_age=None)
        why = land_reason(h, self.limits, self.supervisor.geofence)
        if why is None and self.franka is not None:  # the plan thread's rule (`arm_silence`)
            q, q_age = self.franka.state()
            if fresh_arm_state(q, q_age):
                self._arm_fresh_t = self.clock()
            else:
                why = self.arm_silence(q_age)
        return why

    def start_threads(self) -> None:
        now = self.clock()
        self._arm_fresh_t = now  # the arm's silence counts from here, not from the compile before
        with self.lock:  # a planner that never delivers a usable command ages this placeholder: land
            self.command = Stamped(None, now, False, False, now)
        specs = {
            "control": (self.control_tick, 1.0 / self.cfg.rates.control_hz, self.stop_rc),
            "plan": (self.plan_tick, 1.0 / self.cfg.rates.local_hz, self.stop),
            "search": (self.search_tick, 1.0 / self.cfg.rates.global_hz, self.stop),
        }
        for name, (tick, period, stop) in specs.items():
            self.heartbeat[name] = now
            self.threads[name] = threading.Thread(
                target=self._guarded, args=(name, tick, period, stop), name=f"jaxview-{name}", daemon=True
            )
            self.threads[name].start()

    def watch(self, duration_s: float) -> None:
        """The watchdog loop (main thread) until something ends the flight."""
        t_end = self.clock() + duration_s
        while True:
            now = self.clock()
            self.poll_operator()
            self.raise_lost_stop_signal()
            with self.lock:
                faults = list(self.faults)
            if faults:
                self.shutdown_reason = self.shutdown_reason or "fault: " + "; ".join(faults)
            elif not self.threads["control"].is_alive():
                self.shutdown_reason = self.shutdown_reason or self.supervisor.reason or "control thread ended"
            elif now - self.heartbeat["control"] > self.limits.heartbeat_s:
                self.fault(f"control thread stalled ({now - self.heartbeat['control']:.2f} s)")
                continue
            elif self.land_requested:
                self.shutdown_reason = "operator asked to land"
            elif now >= t_end:
                self.shutdown_reason = "duration reached"
            if self.shutdown_reason:
                return
            time.sleep(0.01)

    def shutdown(self) -> None:
        """Hover, land until acknowledged, then stop and join everything (Ctrl-C ignored)."""
        with stop_signals_ignored("landing"):
            self.stop_rc.set()
            self.hold_arm()
            control = self.threads.get("control")
            if control is not None:
                control.join(timeout=0.1)
            log.warning("landing: %s", self.shutdown_reason or "stopped")
            self.tello.land(self.limits.land_attempts, self.limits.land_timeout_s)
            self.stop.set()
            for t in self.threads.values():
                t.join(timeout=self.limits.join_timeout_s)
            if self.video is not None:
                with contextlib.suppress(Exception):
                    self.video.stop()
            if self.logger is not None:  # after the landing: a stuck sink must not hang the exit
                from jaxview.viz.logger import CLOSE_TIMEOUT_S  # imported already: the logger is one

                with contextlib.suppress(Exception):
                    self.logger.close(timeout_s=CLOSE_TIMEOUT_S)
            self.tello.close()
            self._shut_down = True

    def _note_stop_signal(self, signum: int) -> None:
        self.stop_signal = signum

    def raise_lost_stop_signal(self) -> None:
        """Raise the first stop signal's KeyboardInterrupt again if it was lost (swallowed where
        the handler happened to run): called by the main thread's loops (the watchdog, the
        take-off's wait) and before the take-off. Once raised it has reached `_run`, which lands."""
        if self.stop_signal is not None:
            signum, self.stop_signal = self.stop_signal, None
            log.error("signal %d: its KeyboardInterrupt was lost where it was raised; raising it again", signum)
            raise KeyboardInterrupt(f"signal {signum}")

    def shutdown_despite_signals(self) -> None:
        """`shutdown`, started again if the first stop signal's KeyboardInterrupt arrives
        before it ignores signals (it would skip the landing). `_run` also stops signals from
        raising as its first step of the landing; CPython runs a signal handler only at a
        call, a function's entry or a backward jump, so none can run before that store."""
        while True:
            try:
                self.shutdown()
                return
            except KeyboardInterrupt:
                if self._shut_down:  # after the landing: the caller sees the interrupt
                    raise
                log.warning("stop signal before the landing began: landing anyway")

    def run(self, duration_s: float) -> dict:
        """Preflight, take off (unless ``takeoff=False``), fly until the duration, a land
        request or a failsafe, then land. Returns the run's summary. The first Ctrl-C (or
        SIGTERM, SIGHUP) stops the flight; later ones are ignored until the landing is done."""
        self._signals_raise, self._shut_down, self.stop_signal = True, False, None
        with first_stop_signal_only(lambda: self._signals_raise, self._note_stop_signal):
            return self._run(duration_s)

    def _run(self, duration_s: float) -> dict:
        try:
            self.preflight()
            if self.video is not None:
                with contextlib.suppress(Exception):
                    self.video.start()
            freeze_heap(self)  # after the compile, until after the landing: no full collection pauses it
            if self._take_off():
                restart = getattr(self.operator, "restart", None)
                if restart is not None:  # a scripted operator's timeline starts at take-off
                    restart()
                self.start_threads()
                self.watch(duration_s)
        except BaseException as exc:  # Ctrl-C, preflight refusals, driver errors: land before re-raising
            self.shutdown_reason = self.shutdown_reason or f"stopped: {exc!r}"
            log.error("stopping: %r", exc)
            raise
        finally:
            self._signals_raise = False  # first, before any call: a signal from here on cannot raise
            try:
                self.shutdown_despite_signals()
            finally:
                unfreeze_heap(self)  # even if the landing raised
        self.raise_lost_stop_signal()  # lost after the watchdog's last look: landed, and still a stop
        return self.summary()

    def _take_off(self) -> bool:
        """Take off (unless ``takeoff=False``), supervised by `takeoff_abort_reason` while
        the drone climbs; False when that stopped it (the run then lands, with the reason)."""
        self.raise_lost_stop_signal()  # one that arrived during the compile
        if not self.takeoff:
            return True
        self._arm_fresh_t = self.clock()  # the climb's arm silence counts from here (fresh, or refused next)
        if (why := self.not_ready_reason() or self.takeoff_abort_reason()) is not None:
            raise PreflightError(f"{why} before the take-off: not taking off")
        try:
            self.tello.takeoff(abort=self.takeoff_abort_reason)
        except TakeoffAborted as exc:
            self.shutdown_reason = self.shutdown_reason or f"{exc} (during the take-off)"
            log.error("take-off stopped: %s", exc)
            return False
        with self.lock:  # what the operator did while the drone climbed is not replayed in flight
            self.pending = []  # (a scripted operator's timeline starts again at the take-off)
        return True

    def summary(self) -> dict:
        return {
            "reason": self.shutdown_reason,
            "landed": bool(self.tello.landed),
            "faults": list(self.faults),
            "events": [list(e) for e in self.supervisor.events],
            "rc_rejected": self.tello.rejected_rc,
            "state_dropped": getattr(self.tello, "state_dropped", 0),
            "log_errors": self.log_errors,
            "mocap_rejections": dict(getattr(self.mocap, "rejections", {})),
            "arm_refusals": dict(getattr(self.franka, "refusals", {})),
            **self.ticks,
        }
