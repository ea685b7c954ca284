"""The Franka arm side of the hardware layer: one interface, three backends.

Every backend answers the same calls (`ArmBackend`): ``state() -> (q (7,) rad, age s)``
or ``(None, None)``, ``command(q_cmd) -> bool`` (False: refused, nothing sent),
``close()`` and ``refusals``, a count by reason. The shared base `GatedArm` puts
every measured state through a plausibility check and every target through a
`JointTargetGate` before a backend sees it:

* `FrankaBridge`: a UDP bridge on the robot's real-time PC (libfranka or
  franka_ros) sends ``{"t": s, "q": [7 rad]}`` and tracks ``{"q_cmd": [7 rad]}``
  with its own joint impedance controller, holding position when targets stop.
  ``t`` is the measurement's time in s on the bridge's clock (a JSON number of at
  most 15 digits: seconds, not integer nanoseconds) and must advance with every new
  measurement: a bridge that keeps re-sending a cached state (the same ``t``) ages
  like a silent one and its state goes stale, and no state is trusted before ``t``
  has advanced once; without ``t`` each datagram's arrival counts;
* `FrankyArm`: the robot's FCI directly through franky (``franky-control``);
* `DryRunArm`: no robot, the bundled Panda's MuJoCo model moved toward each
  accepted target at the joint velocity limits (``python -m jaxview.hw.run --sim``).

A measured state that moved faster than the joint velocity limits allow since the
previous one (or lies outside the joint limits) latches `GatedArm.fault`: from then
on ``state()`` is ``(None, None)`` and every target is refused until `reset()`.
"""

from __future__ import annotations

import inspect
import json
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from jaxview.hw.udp import LatestDatagram, Rejected, finite_number, float_list, json_object

N_JOINTS = 7

# Refusal reasons (keys of `GatedArm.refusals`).
SHAPE, NON_FINITE, LIMITS = "shape", "non_finite", "limits"
NO_STATE, STALE_STATE, JUMP = "no_state", "stale_state", "jump"
IMPLAUSIBLE_STATE, FAULT, BACKEND_ERROR = "implausible_state", "fault", "backend_error"


@runtime_checkable
class ArmBackend(Protocol):
    """What the run script needs from an arm."""

    refusals: Counter

    def state(self) -> tuple[np.ndarray | None, float | None]: ...

    def command(self, q_cmd) -> bool: ...

    def close(self) -> None: ...


# --------------------------------------------------------------------------- pure checks
def target_shape_reason(q_cmd: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> str | None:
    """Why a target is not a finite in-limit joint vector, or None."""
    if q_cmd.shape != q_min.shape:
        return SHAPE
    if not np.all(np.isfinite(q_cmd)):
        return NON_FINITE
    if np.any(q_cmd < q_min) or np.any(q_cmd > q_max):
        return LIMITS
    return None


def ramp_toward(q: np.ndarray, target: np.ndarray, max_step: np.ndarray, q_min, q_max) -> np.ndarray:
    """``q`` moved toward ``target`` by at most ``max_step`` per joint (rad), kept in [q_min, q_max]."""
    return np.clip(q + np.clip(target - q, -max_step, max_step), q_min, q_max)


@dataclass(frozen=True, eq=False)
class JointTargetGate:
    """Refuses joint targets (rad) the arm must not be sent, and flags implausible measured states.

    A target passes when it has the joint count, is finite, lies within [q_min + margin,
    q_max - margin], and the last measured state is present, at most ``max_state_age`` s
    old and within ``qd_max * dt_max * factor`` of the target on every joint: what the arm
    can move in ``factor`` planning ticks of ``dt_max`` s. With the defaults (100 Hz,
    3 ticks) that is 0.065 rad on joints 1-4 and 0.078 rad on 5-7, three times the
    planner's ~0.022 rad per-tick step.

    Two measured states ``dt`` s apart are plausible when no joint moved more than
    ``qd_max * (dt + state_slack_s) + state_tol`` (``state_slack_s`` absorbs network
    jitter) and both lie within the joint limits widened by ``state_tol``.
    """

    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray  # rad/s
    margin: float = 0.0  # rad, shrinks the limits for targets
    dt_max: float = 0.01  # s, one planning tick
    factor: float = 3.0  # ticks of motion a target may lead the measured state by
    max_state_age: float = 0.1  # s
    state_slack_s: float = 0.02  # s
    state_tol: float = 0.005  # rad

    def __post_init__(self):
        for name in ("q_min", "q_max", "qd_max"):
            object.__setattr__(self, name, np.array(getattr(self, name), float))
        if not (self.q_min.shape == self.q_max.shape == self.qd_max.shape) or self.q_min.ndim != 1:
            raise ValueError("q_min, q_max and qd_max must be equal-length vectors")
        if np.any(self.q_max - self.q_min <= 2 * self.margin) or np.any(self.qd_max <= 0):
            raise ValueError("need q_max - q_min > 2 margin and qd_max > 0")

    @classmethod
    def for_arm(cls, arm, **kw) -> JointTargetGate:
        """The gate for a `jaxview.arm.Arm` (its joint and joint velocity limits)."""
        return cls(arm.q_min, arm.q_max, arm.qd_max, **kw)

    @property
    def max_step(self) -> np.ndarray:
        """Largest per-joint distance (rad) a target may lie from the measured state."""
        return self.qd_max * self.dt_max * self.factor

    def check(self, q_cmd, q_meas: np.ndarray | None, age: float | None) -> str | None:
        """The refusal reason for sending ``q_cmd`` given the last measured state, or None."""
        q_cmd = np.asarray(q_cmd, float)
        reason = target_shape_reason(q_cmd, self.q_min + self.margin, self.q_max - self.margin)
        if reason:
            return reason
        if q_meas is None or age is None:
            return NO_STATE
        if not age <= self.max_state_age:  # NaN ages are stale too
            return STALE_STATE
        if np.any(np.abs(q_cmd - q_meas) > self.max_step):
            return JUMP
        return None

    def state_reason(self, q_prev: np.ndarray | None, q_new: np.ndarray, dt: float) -> str | None:
        """Why the measured state ``q_new``, ``dt`` s after ``q_prev``, cannot be trusted, or None."""
        q_new = np.asarray(q_new, float)
        if q_new.shape != self.q_min.shape or not np.all(np.isfinite(q_new)):
            return "not a finite joint vector"
        out = np.flatnonzero((q_new < self.q_min - self.state_tol) | (q_new > self.q_max + self.state_tol))
        if out.size:
            return f"joint {out[0] + 1} at {q_new[out[0]]:.4g} rad is outside its limits"
        if q_prev is None:
            return None
        reach = self.qd_max * (max(dt, 0.0) + self.state_slack_s) + self.state_tol
        fast = np.flatnonzero(np.abs(q_new - q_prev) > reach)
        if fast.size:
            i = fast[0]
            return (
                f"joint {i + 1} jumped {abs(q_new[i] - q_prev[i]):.3g} rad in {dt:.3g} s "
                f"(at most {reach[i]:.3g} rad at {self.qd_max[i]:.3g} rad/s)"
            )
        return None


# --------------------------------------------------------------------------- shared base
class GatedArm:
    """Base of the backends: state plausibility, the target gate, refusal counts, a lock.

    Subclasses implement ``_read() -> (q, t)`` (the newest measurement and when it was
    made on ``clock``, or (None, None)) and ``_send(q) -> bool``. ``gate=None`` only
    checks shape, finiteness and ``q_min``/``q_max`` (the original bridge's checks).
    """

    def __init__(self, gate: JointTargetGate | None, clock: Callable[[], float], q_min=None, q_max=None):
        self.gate, self.clock = gate, clock
        self.q_min = gate.q_min if gate else (None if q_min is None else np.asarray(q_min, float))
        self.q_max = gate.q_max if gate else (None if q_max is None else np.asarray(q_max, float))
        self.refusals: Counter = Counter()
        self.fault: str | None = None
        self._last: tuple[np.ndarray, float] | None = None  # last trusted (q, t)
        self._lock = threading.RLock()

    def _read(self) -> tuple[np.ndarray | None, float | None]:
        raise NotImplementedError

    def _send(self, q: np.ndarray) -> bool:
        raise NotImplementedError

    def reset(self) -> None:
        """Clear a latched fault (a person has checked the arm); the next state is trusted afresh."""
        with self._lock:
            self.fault, self._last = None, None

    def state(self) -> tuple[np.ndarray | None, float | None]:
        """(q (7,) rad, age s) of the newest trusted measurement, or (None, None)."""
        with self._lock:
            if self.fault:
                return None, None
            q, t = self._read()
            if q is None:
                return None, None
            q = np.array(q, float)
            if self.gate is not None:  # every read: a changed q with an unchanged stamp is checked too
                prev, t_prev = self._last if self._last else (None, t)
                why = self.gate.state_reason(prev, q, t - t_prev)
                if why:
                    self.fault = f"implausible measured state: {why}"
                    self.refusals[IMPLAUSIBLE_STATE] += 1
                    return None, None
            self._last = (q, t)
            return q.copy(), self.clock() - t

    def command(self, q_cmd) -> bool:
        """Send a joint target (rad); False (nothing sent, reason counted in `refusals`) if refused."""
        with self._lock:
            q_cmd = np.asarray(q_cmd, float)
            if self.gate is not None:
                q, age = self.state()
                reason = FAULT if self.fault else self.gate.check(q_cmd, q, age)
            else:
                lo = np.full(N_JOINTS, -np.inf) if self.q_min is None else self.q_min
                hi = np.full(N_JOINTS, np.inf) if self.q_max is None else self.q_max
                reason = target_shape_reason(q_cmd, lo, hi)
            if reason:
                self.refusals[reason] += 1
                return False
            if not self._send(q_cmd.copy()):
                self.refusals[BACKEND_ERROR] += 1
                return False
            return True

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class StampFreshness:
    """When (on our clock) the robot's own state timestamp last advanced: a stalled stream ages.

    The first stamp seen says nothing of its age (a bridge may have repeated it for an hour),
    so `observe` returns None (no trusted state) until the stamp has advanced once.
    """

    stamp: float | None = None
    seen_at: float | None = None

    def observe(self, stamp: float, now: float) -> float | None:
        if self.stamp is not None and stamp != self.stamp:
            self.seen_at = now
        self.stamp = stamp
        return self.seen_at


# --------------------------------------------------------------------------- the UDP bridge
def parse_stamped_state(data: bytes) -> tuple[np.ndarray, float | None] | None:
    """(q (7,) rad, the bridge's ``t`` s or None when absent) of a bridge datagram, or None.

    A ``t`` that is present but not a finite number drops the datagram.
    """
    try:
        doc = json_object(data)
        q = np.array(float_list(doc, "q", N_JOINTS))
        t = finite_number(doc["t"], "t") if "t" in doc else None
    except Rejected:
        return None
    return q, t


class BridgeStates(LatestDatagram):
    """The bridge's newest joint state, time-stamped (on our clock) when its ``t`` last advanced.

    Stamped here, on the receive thread, datagram by datagram: however rarely ``state()`` is
    read, a stamp that stops advancing ages from the first datagram that carried it. The kept
    value is (q, trusted): False until the bridge's first stamp has advanced once.
    """

    def __init__(self, *args, **kw):
        super().__init__(parse_stamped_state, *args, **kw)
        self.freshness = StampFreshness()

    def admit(self, value, arrived: float):
        q, t = value
        if t is None:  # a bridge without stamps: each datagram is a new measurement
            return (q, True), arrived
        seen_at = self.freshness.observe(t, arrived)
        return (q, seen_at is not None), arrived if seen_at is None else seen_at


class FrankaBridge(GatedArm):
    """The arm through a UDP bridge at ``bridge`` = (host, port), receiving states on ``listen_port``.

    ``gate`` (recommended: ``JointTargetGate.for_arm(arm)``) adds the state-age,
    distance-to-measured-state and measured-state plausibility checks; without it only
    non-finite and out-of-[q_min, q_max] targets are refused. ``peer`` is passed to
    `LatestDatagram` (accept states only from that sender) when that supports it.
    """

    def __init__(
        self,
        bridge: tuple[str, int],
        listen_port: int = 0,
        q_min=None,
        q_max=None,
        clock=time.monotonic,
        gate: JointTargetGate | None = None,
        peer: Any = None,
    ):
        super().__init__(gate, clock, q_min, q_max)
        self.bridge = bridge
        local = "127.0.0.1" if bridge[0] in ("127.0.0.1", "localhost") else "0.0.0.0"
        kw = {}
        if peer is not None:
            if "peer" not in inspect.signature(LatestDatagram).parameters:
                raise TypeError("this jaxview's LatestDatagram cannot filter by peer")
            kw["peer"] = peer
        self.rx = BridgeStates(listen_port, local, clock, **kw)
        self.port = self.rx.port

    @property
    def rejected(self) -> int:
        """Malformed or non-finite state datagrams received (never used)."""
        return self.rx.rejected

    def _read(self):
        value, stamp = self.rx.latest_stamped()
        if value is None or not value[1]:  # nothing yet, or a first stamp that has not advanced
            return None, None
        return value[0], stamp

    def _send(self, q: np.ndarray) -> bool:
        try:
            self.rx.sock.sendto(json.dumps({"q_cmd": q.tolist()}).encode(), self.bridge)
        except OSError:
            return False
        return True

    def close(self) -> None:
        self.rx.close()


# --------------------------------------------------------------------------- franky (real robot)
class ArmConnectionError(ConnectionError):
    """The robot could not be reached or connected to; ``worker``: the connect thread left running on a timeout."""

    def __init__(self, message: str, worker: threading.Thread | None = None):
        super().__init__(message)
        self.worker = worker


def call_with_timeout(fn: Callable[[], Any], timeout_s: float, what: str) -> Any:
    """``fn()`` run in a daemon thread, or ArmConnectionError after ``timeout_s``.

    libfranka's connect cannot be cancelled and waits without bound (over 100 s here)
    on a peer that accepts TCP and never answers; the thread is left to finish and a
    late result is dropped.
    """
    done, box = threading.Event(), {}
    abandoned = threading.Event()

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # handed to the caller
            box["error"] = exc
        if abandoned.is_set():
            box.clear()  # nobody will use a late connection: let it disconnect
        done.set()

    worker = threading.Thread(target=run, name=f"connect {what}", daemon=True)
    worker.start()
    if not done.wait(timeout_s):
        abandoned.set()
        raise ArmConnectionError(f"{what}: no answer within {timeout_s:g} s", worker)
    if "error" in box:
        raise box["error"]
    return box["value"]


def import_franky():
    """The ``franky`` module, or ImportError saying how to install it."""
    try:
        import franky
    except ImportError as exc:
        raise ImportError("the FrankyArm backend needs franky: pip install franky-control") from exc
    return franky


class FrankyArm(GatedArm):
    """The arm through Franka's FCI with franky (``pip install franky-control``).

    Why franky rather than pylibfranka (Franka's own bindings, 0.21.x): both wheels
    bundle libfranka and need no system packages, but pylibfranka streams joint
    positions only through ``start_joint_position_control`` and ``readOnce``/``writeOnce``
    from a Python loop that must answer every 1 ms (GIL and GC pauses trip the robot's
    ``communication_constraints_violation`` reflex), it does not bind libfranka's
    ``limitRate``/low-pass filter, and its ``AsyncPositionControlHandler`` is a
    point-to-point goal seeker. franky runs libfranka's 1 kHz control loop in its own
    C++ thread outside the GIL; ``move(motion, asynchronous=True)`` returns at once, and
    a new `JointMotion` preempts the running one with a Ruckig trajectory re-planned
    from the current position, velocity and acceleration within the robot's velocity,
    acceleration and jerk limits (scaled by ``dynamics_factor``). ``limit_rate`` and
    ``cutoff_hz`` are passed to libfranka's rate limiter and first-order low-pass filter.
    Real-time kernel: with ``realtime=True`` (libfranka's ``RealtimeConfig.Enforce``, the
    default) libfranka refuses to start control without a real-time kernel and SCHED_FIFO
    rights (connecting works without them); ``realtime=False`` runs anyway, with more
    jitter (risking that reflex). Each target is a rest-to-rest Ruckig goal (zero target
    velocity): smooth at every stop, but a stream of small steps may lag the stream; how
    much has to be measured on the robot.

    Robot model: the PyPI wheels (franky-control 2.0.0, libfranka 0.21.2) talk to a
    Franka Research 3 only; a Franka Emika Robot ("Panda") needs libfranka < 0.10,
    i.e. a franky build against libfranka 0.9.x from franky's own wheel index. Pass a
    gate with that robot's joint limits (the FR3's differ from the bundled Panda's).

    Tested here: the import and that connecting to an address with no FCI fails with
    ArmConnectionError within ``connect_timeout_s``. Not tested against a robot:
    reading states, streaming targets, `close`.
    """

    def __init__(
        self,
        host: str,
        gate: JointTargetGate | None = None,
        *,
        dynamics_factor: float = 0.2,
        realtime: bool = True,
        limit_rate: bool = True,
        cutoff_hz: float = 100.0,
        connect_timeout_s: float = 5.0,
        clock=time.monotonic,
    ):
        franky = import_franky()
        if gate is None:
            from jaxview.arm import Arm

            gate = JointTargetGate.for_arm(Arm())
        super().__init__(gate, clock)
        self._franky, self.host = franky, host
        self.limit_rate, self.cutoff_hz = limit_rate, cutoff_hz
        rt = franky.RealtimeConfig.Enforce if realtime else franky.RealtimeConfig.Ignore
        try:
            self.robot = call_with_timeout(
                lambda: franky.Robot(host, relative_dynamics_factor=dynamics_factor, realtime_config=rt),
                connect_timeout_s,
                f"Franka FCI at {host}",
            )
        except franky.Exception as exc:
            hint = ""
            if isinstance(exc, franky.IncompatibleVersionException):
                hint = " (a Panda needs franky built against libfranka 0.9.x; PyPI's wheels are for the FR3)"
            raise ArmConnectionError(f"Franka FCI at {host}: {exc}{hint}") from exc
        self._fresh = StampFreshness()
        self._read()  # the first stamp, so that the preflight's first read can already be fresh

    def _read(self):
        try:
            s = self.robot.state
        except self._franky.Exception:
            return None, None
        seen_at = self._fresh.observe(s.time.to_sec(), self.clock())
        if seen_at is None:  # the first state read: fresh only once the robot's time advances
            return None, None
        return np.asarray(s.q, float).reshape(-1), seen_at

    def _send(self, q: np.ndarray) -> bool:
        f = self._franky
        try:
            motion = f.JointMotion(f.JointState(q), return_when_finished=False)
            self.robot.move(motion, asynchronous=True, limit_rate=self.limit_rate, cutoff_frequency=self.cutoff_hz)
        except f.Exception as exc:  # e.g. a reflex aborted the running motion
            self.fault = f"robot error: {exc}"
            return False
        return True

    def close(self) -> None:
        """Decelerate to a stop and wait for it (up to 2 s)."""
        f = self._franky
        try:
            if self.robot.is_in_control:
                self.robot.move(f.JointStopMotion(), asynchronous=True)
                self.robot.join_motion(timeout=2.0)
        except f.Exception:
            try:
                self.robot.stop()
            except f.Exception:
                pass  # the connection is gone: the robot holds or has stopped itself


# --------------------------------------------------------------------------- dry run
class DryRunArm(GatedArm):
    """The bundled Panda's MuJoCo model standing in for the arm.

    Each joint moves toward the last accepted target at its velocity limit
    (``arm.qd_max``, rad/s) over the time elapsed on ``clock``, inside the joint
    limits; ``state()`` integrates up to now, so its age is 0. Targets go through the
    same `JointTargetGate` a real arm uses. ``data`` is the `mujoco.MjData` holding
    ``qpos``; `ee_position` runs ``mj_kinematics`` on it.
    """

    def __init__(self, q0=None, arm=None, gate: JointTargetGate | None = None, clock=time.monotonic):
        import mujoco

        if arm is None:
            from jaxview.arm import Arm

            arm = Arm()
        if q0 is None:
            from jaxview.scene import Scene

            q0 = Scene.q0
        q0 = np.array(q0, float)
        arm.check_joints(q0, "DryRunArm")
        super().__init__(gate if gate is not None else JointTargetGate.for_arm(arm), clock)
        self.arm, self._mujoco = arm, mujoco
        self.data = mujoco.MjData(arm.mj_model)
        self.n = arm.n_joints
        self.data.qpos[: self.n] = q0
        self.target, self._t = q0.copy(), clock()
        self._ee = arm.site_ids[-1]

    def _advance(self) -> None:
        now = self.clock()
        dt = max(now - self._t, 0.0)
        q = self.data.qpos[: self.n]
        self.data.qpos[: self.n] = ramp_toward(q, self.target, self.arm.qd_max * dt, self.arm.q_min, self.arm.q_max)
        self._t = now

    def _read(self):
        self._advance()
        return self.data.qpos[: self.n].copy(), self._t

    def _send(self, q: np.ndarray) -> bool:
        self._advance()
        self.target = q
        return True

    def ee_position(self) -> np.ndarray:
        """EE site position (3,) in m at the current joint state."""
        with self._lock:
            self._advance()
            self._mujoco.mj_kinematics(self.arm.mj_model, self.data)
            return self.data.site_xpos[self._ee].copy()
