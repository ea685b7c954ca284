"""The safety supervisor: what the drone may do this tick. Pure logic, tested alone.

Modelled on PX4's offboard-loss and ArduPilot's guided-timeout failsafes:
anything that commands hardware fails safe, first hover (rc 0 0 0 0), then land.
Every tick the control loop hands the supervisor a `Health` snapshot and gets
an `Action` back:

* **land** (final for the run; the run script always hovers first, then sends
  ``land`` until acknowledged) when the operator asked; a thread raised or
  stalled (``faults``); the drone's state packets are older than
  ``drone_silent_s``, or no rc has left for the drone without an error for as
  long; a reading is not a finite non-negative number; the newest planner command is older than
  ``command_land_s``; the mocap pose is missing or older than ``pose_land_s``;
  the drone left the geofence (the scene workspace plus ``geofence_margin_m``);
  or the battery fell to ``min_battery_pct`` (or its reading went missing);
* **hover** when the mocap pose is older than ``pose_hover_s``, the newest
  command is older than ``command_hover_s`` or is not usable (held, NaN);
* **track** otherwise.

Each change of action is recorded in ``events`` with its reason and time (and
logged), so a flight log says why the drone hovered or landed.

`FrozenPose` is the control loop's own check (it needs the rc just computed): a
pose that stands bitwise still while the rc commands ``pose_frozen_m`` of travel,
or for ``pose_frozen_s`` whatever the rc, is a fault, so the run lands.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import logging
import math

import numpy as np

log = logging.getLogger("jaxview.hw.safety")


class Action(enum.Enum):
    TRACK = "track"
    HOVER = "hover"
    LAND = "land"


# The largest value each limit may take (s, %, m, count): above these a fail-safe would in effect be off.
LIMIT_MAX = {
    "command_hover_s": 2.0,
    "command_land_s": 5.0,
    "pose_hover_s": 2.0,
    "pose_land_s": 5.0,
    "drone_silent_s": 5.0,
    "heartbeat_s": 5.0,
    "min_battery_pct": 100.0,
    "geofence_margin_m": 2.0,
    "land_timeout_s": 30.0,
    "land_attempts": 100,
    "join_timeout_s": 10.0,
    "arm_silent_s": 5.0,
    "operator_lost_s": 10.0,
    "hover_land_s": 30.0,
    "pose_frozen_m": 1.0,
    "pose_frozen_s": 5.0,
}
# s: the most the landing may spend re-sending ``land`` (land_attempts x land_timeout_s; each limit
# alone allowed up to 50 min). A Tello lands itself 15 s after its last command, so retrying far
# longer only keeps the process from reporting.
LAND_BUDGET_MAX_S = 120.0
MAX_FROZEN_TICK_S = 0.05  # s: one control tick counts at most this long toward a frozen pose's travel


@dataclasses.dataclass(frozen=True)
class SafetyLimits:
    """Failsafe thresholds (s, %, m)."""

    command_hover_s: float = 0.1  # newest planner command older: hover
    command_land_s: float = 1.0  # ... and land
    pose_hover_s: float = 0.15  # newest mocap pose older: hover
    pose_land_s: float = 1.0  # ... and land
    drone_silent_s: float = 0.5  # newest drone state packet older, or no rc sent without error this long: land
    heartbeat_s: float = 0.25  # the control thread's heartbeat older: the watchdog lands
    min_battery_pct: float = 15.0  # battery at or below: land
    geofence_margin_m: float = 0.3  # outside the workspace by more: land
    land_timeout_s: float = 3.0  # wait for the drone's acknowledgement of each ``land``
    land_attempts: int = 5  # ``land`` is re-sent until acknowledged, this many times at most
    join_timeout_s: float = 0.5  # threads are joined after landing, this long each
    arm_silent_s: float = 0.5  # the arm's newest joint state older (with an arm configured): land
    operator_lost_s: float = 1.0  # the operator's input device reports disconnected this long: land
    # hovering for a fault (a stale pose or command, an unusable command) without a break this long: land.
    # A planner that answers every 0.1-1 s (hover, not land) or a command that stays unusable would
    # otherwise hold the drone in the air until the duration or the battery ends the flight.
    hover_land_s: float = 3.0
    # the rc has commanded this much travel (m) while the mocap pose stood bitwise still: land. A
    # bridge re-sending its last pose with fresh time stamps passes every age check
    pose_frozen_m: float = 0.1
    # ... or for this long (s) whatever the rc: a flying drone's live pose is never bitwise still
    # this long (mocap noise alone changes it every frame), so this catches a freeze at rc 0 too
    pose_frozen_s: float = 1.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"safety: {f.name} must be a positive finite number, got {v!r}")
            if v > LIMIT_MAX[f.name]:  # a huge limit would switch its fail-safe off
                raise ValueError(f"safety: {f.name} must be at most {LIMIT_MAX[f.name]:g}, got {v!r}")
        if not isinstance(self.land_attempts, int):
            raise ValueError(f"safety: land_attempts must be a whole number, got {self.land_attempts!r}")
        if self.land_attempts * self.land_timeout_s > LAND_BUDGET_MAX_S:
            raise ValueError(
                f"land_attempts x land_timeout_s must be at most {LAND_BUDGET_MAX_S:g} s, got "
                f"{self.land_attempts} x {self.land_timeout_s!r} s (a Tello lands itself 15 s after its last command)"
            )
        if self.command_hover_s >= self.command_land_s or self.pose_hover_s >= self.pose_land_s:
            raise ValueError("safety: each hover threshold must be below its land threshold")


@dataclasses.dataclass
class FrozenPose:
    """Whether the mocap pose of a flying drone stood bitwise still for too long.

    A live motion-capture stream never repeats a flown drone's pose exactly (its noise alone
    changes every frame); a bridge or a replay that re-sends its last pose with fresh time
    stamps does, and passes every age and jump check. Two limits, whichever comes first:

    * ``limit_m``: the travel the rc commanded while the pose stood still, the rc's velocity
      (rc / ``rc_per_mps``: (horizontal, vertical) rc per m/s) summed over the ticks: a drone
      flown at 0.2 m/s trips 0.1 m in 0.5 s, one settled on its view (rc ~5, 5 cm/s) in 2 s;
    * ``limit_s``: the time the pose stood still whatever the rc, so a freeze while the drone
      holds its view at rc 0 is caught too (a hovering Tello still sways by millimetres).

    Each tick counts at most `MAX_FROZEN_TICK_S` toward both, so a stalled loop does not trip
    them, and a tick whose pose is not ``fresh`` (its stamp already too old: the age limits'
    business, which may be set longer than ``limit_s``) counts toward neither. Call it every
    control tick while flying, with the rc sent (zeros while hovering).
    """

    limit_m: float
    rc_per_mps: tuple[float, float] = (100.0, 100.0)
    limit_s: float = math.inf
    travel_m: float = 0.0  # commanded since the pose last changed
    still_s: float = 0.0  # counted since the pose last changed
    _pose: tuple | None = None
    _last_t: float | None = None

    def observe(self, pose, rc, now: float, fresh: bool = True) -> bool:
        """Record this tick's pose (4,) and the rc (4,) sent with it; True once frozen."""
        dt = 0.0 if self._last_t is None else min(max(now - self._last_t, 0.0), MAX_FROZEN_TICK_S)
        self._last_t = now
        if not fresh:
            dt = 0.0
        key = None if pose is None else tuple(np.asarray(pose, float).tolist())
        if key is None or key != self._pose:
            self._pose, self.travel_m, self.still_s = key, 0.0, 0.0
            return False
        h, v = self.rc_per_mps
        vel = np.asarray(rc, float)[:3] / np.array([h, h, v])
        self.travel_m += float(np.linalg.norm(vel)) * dt
        self.still_s += dt
        return self.travel_m >= self.limit_m or self.still_s >= self.limit_s

    def describe(self) -> str:
        """Why it tripped, for the fault message."""
        return f"stood still for {self.still_s:.2f} s while the rc flew the drone {self.travel_m:.2f} m"


@dataclasses.dataclass(frozen=True)
class Health:
    """One control tick's view of the system. Ages in s; None means never received."""

    command_age: float | None = None
    command_ok: bool = False
    usable_command_age: float | None = None  # age of the newest usable command (None: none yet)
    pose: np.ndarray | None = None  # [x, y, z, yaw] of the newest accepted mocap pose
    pose_age: float | None = None
    drone_state_age: float | None = None
    battery_pct: float | None = None
    faults: tuple[str, ...] = ()  # "plan thread: ValueError(...)", "non-finite rc", ...
    land_requested: bool = False
    rc_age: float | None = None  # since an rc last reached the drone's socket without an error (None: none tried)


def outside_geofence(pose, lo, hi, margin: float) -> bool:
    """Whether the position of ``pose`` lies outside the box [lo, hi] grown by ``margin`` (m)."""
    p = np.asarray(pose, float)[:3]
    return bool(np.any(p < np.asarray(lo) - margin) or np.any(p > np.asarray(hi) + margin))


AGE_JITTER_S = 0.05  # s: an age this far below zero is clock jitter between threads, not garbage


def _finite_non_negative(v) -> bool:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return False
    return math.isfinite(f) and f >= -AGE_JITTER_S


def land_reason(h: Health, limits: SafetyLimits, geofence=None) -> str | None:
    """Why the drone must land now, or None."""
    if h.land_requested:
        return "operator asked to land"
    if h.faults:
        return "fault: " + "; ".join(h.faults)
    for name in ("command_age", "usable_command_age", "pose_age", "drone_state_age", "rc_age", "battery_pct"):
        v = getattr(h, name)
        if v is not None and not _finite_non_negative(v):
            return f"unusable health reading {name} = {v!r}"
    if h.pose is not None and not np.all(np.isfinite(np.asarray(h.pose, float))):
        return f"unusable mocap pose {h.pose!r}"
    if h.drone_state_age is None or h.drone_state_age > limits.drone_silent_s:
        age = "none received" if h.drone_state_age is None else f"{h.drone_state_age:.2f} s old"
        return f"the drone stopped answering (state packets: {age})"
    if h.battery_pct is None:  # the packets arrive but say nothing usable of the battery (a fault hunt)
        return "no battery reading in the drone's state packets"
    if h.rc_age is not None and h.rc_age > limits.drone_silent_s:
        return f"rc commands are not reaching the drone (none sent without an error for {h.rc_age:.2f} s)"
    if h.pose_age is None or h.pose_age > limits.pose_land_s:
        return "no motion-capture pose" if h.pose_age is None else f"mocap pose {h.pose_age:.2f} s old"
    if h.command_age is not None and h.command_age > limits.command_land_s:
        return f"planner command {h.command_age:.2f} s old (planner stalled)"
    if h.usable_command_age is not None and h.usable_command_age > limits.command_land_s:
        return f"no usable planner command for {h.usable_command_age:.2f} s"
    if geofence is not None and h.pose is not None and outside_geofence(h.pose, *geofence, limits.geofence_margin_m):
        return f"left the geofence at {np.round(np.asarray(h.pose)[:3], 2).tolist()}"
    if h.battery_pct is not None and h.battery_pct <= limits.min_battery_pct:
        return f"battery {h.battery_pct:.0f} %"
    return None


def hover_reason(h: Health, limits: SafetyLimits) -> str | None:
    """Why the drone must hold still now (and not track), or None."""
    if h.pose_age is not None and h.pose_age > limits.pose_hover_s:
        return f"mocap pose {h.pose_age:.2f} s old"
    if h.command_age is None:
        return "no planner command yet"
    if h.command_age > limits.command_hover_s:
        return f"planner command {h.command_age:.2f} s old"
    if not h.command_ok:
        return "planner command not usable"
    return None


@dataclasses.dataclass
class Supervisor:
    """Turns `Health` into an `Action`; landing is final. ``geofence`` is (lo, hi) (m)."""

    limits: SafetyLimits = dataclasses.field(default_factory=SafetyLimits)
    geofence: tuple | None = None
    landed: bool = False
    reason: str = ""
    action: Action | None = None
    events: collections.deque = dataclasses.field(default_factory=lambda: collections.deque(maxlen=1000))
    # (t s, action value, reason) of each change of action, the newest 1000
    hover_since: float | None = None  # s (the ``now`` of `decide`): when the current unbroken hover began

    def decide(self, h: Health, now: float = 0.0) -> Action:
        """The action for this tick (``now``, s: stamps the events and times an unbroken hover)."""
        if self.landed:
            return Action.LAND
        why = land_reason(h, self.limits, self.geofence)
        if why is not None:
            self.landed = True
            return self._record(Action.LAND, why, now)
        why = hover_reason(h, self.limits)
        if why is None:
            self.hover_since = None
            return self._record(Action.TRACK, "", now)
        if self.hover_since is None:
            self.hover_since = now
        elif now - self.hover_since > self.limits.hover_land_s:
            self.landed = True
            return self._record(Action.LAND, f"hovering for {now - self.hover_since:.1f} s without a break: {why}", now)
        return self._record(Action.HOVER, why, now)

    def _record(self, action: Action, why: str, now: float) -> Action:
        if action is not self.action:  # log changes of action, not every tick
            self.events.append((now, action.value, why))
            (log.info if action is Action.TRACK else log.warning)("%s%s", action.value, f": {why}" if why else "")
        self.action, self.reason = action, why
        return action
