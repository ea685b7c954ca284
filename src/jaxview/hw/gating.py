"""Plausibility gates for motion-capture poses. Pure logic, tested alone.

Units: positions in m (manipulator base frame, z up), yaw in rad, times in s,
speeds in m/s, yaw rates in rad/s.

`PoseGate` judges one pose [x, y, z, yaw] with its capture time against the
last pose it ACCEPTED (the anchor): non-finite values, positions outside the
workspace plus a margin, moves faster than the drone can fly, capture times
that do not increase (a replay or a frozen sender) and, given the current time,
capture times in the future are refused with a reason.

After a gap longer than ``reanchor_after_s`` the drone really has moved, so the
jump test is not made against the old anchor; instead ``confirm`` consecutive
poses that agree with each other (each within flight range of the one before)
are needed, and only the last of them becomes the new anchor: one bad pose
after a dropout is never trusted. While poses are refused as jumps, the anchor's
reach stops growing (it would let a persistent offset in within a fraction of a
second), and true poses near the anchor still pass; a gap that the gate's own jump
refusals made (poses kept arriving for ``reanchor_after_s``, none near the anchor)
is not a dropout but the tracked position moving: from then on every pose is
refused ("persistent jump"), so the pose goes stale and the drone hovers, then
lands, instead of flying on an offset position. The very first pose is accepted at once but
only provisionally: until a second pose agrees with it, poses that disagree
with it may replace it the same way, so a bad first pose cannot lock out the
true one.

`ClockOffset` maps a sender's capture clock onto the local monotonic clock for
staleness, and `CaptureGate` runs both in the order the receivers need.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

from jaxview.frames import wrap_angle


@dataclasses.dataclass(frozen=True)
class StampedPose:
    pose: tuple[float, float, float, float]  # x, y, z (m), yaw (rad)
    t: float  # capture time (s)


def within_reach(a: StampedPose, b: StampedPose, gate: PoseGate, travel_m: float | None = None) -> bool:
    """Whether the drone can get from ``a`` to ``b`` (b later) at the gate's speed and yaw-rate limits;
    ``travel_m``: how far (m) it may have flown instead of ``max_speed_mps`` times the time between."""
    dt = b.t - a.t
    step = math.dist(a.pose[:3], b.pose[:3])
    turn = abs(wrap_angle(b.pose[3] - a.pose[3]))
    travel = gate.max_speed_mps * dt if travel_m is None else travel_m
    return step <= travel + gate.position_noise_m and turn <= gate.max_yaw_rate_rps * dt + gate.yaw_noise_rad


@dataclasses.dataclass
class PoseGate:
    """Accepts or refuses poses one at a time; `check` returns None (accepted) or the reason."""

    workspace_min: Sequence[float] | None = None  # m; None: no workspace test
    workspace_max: Sequence[float] | None = None  # m
    margin_m: float = 0.5  # the drone may be this far outside the workspace (it takes off from the floor)
    max_speed_mps: float = 3.0  # faster than a Tello flies under rc control
    position_noise_m: float = 0.05  # allowed on top of the speed limit: mocap noise and jitter
    max_yaw_rate_rps: float = 3.5  # rad/s, ~200 deg/s
    yaw_noise_rad: float = 0.1
    reanchor_after_s: float = 0.5  # a longer gap since the last accepted pose: re-anchor
    confirm: int = 3  # consecutive agreeing poses that re-anchor
    max_lead_s: float = 0.05  # a capture time this far past ``t_now`` is in the future
    burst_speed_mps: float = 1.0  # the reach's growth while poses are refused as jumps (a Tello tracks at 0.4)

    anchor: StampedPose | None = dataclasses.field(default=None, init=False)
    confirmed: bool = dataclasses.field(default=False, init=False)  # a later pose agreed with the anchor
    jumps: int = dataclasses.field(default=0, init=False)  # poses refused as jumps since the anchor
    _first_jump_t: float = dataclasses.field(default=0.0, init=False, repr=False)  # capture time of the first
    _chain: list[StampedPose] = dataclasses.field(default_factory=list, init=False, repr=False)

    def __post_init__(self):
        if (self.workspace_min is None) != (self.workspace_max is None):
            raise ValueError("PoseGate: give both workspace_min and workspace_max, or neither")
        if self.workspace_min is not None:
            self.workspace_min = tuple(float(v) for v in self.workspace_min)
            self.workspace_max = tuple(float(v) for v in self.workspace_max)
            if len(self.workspace_min) != 3 or len(self.workspace_max) != 3:
                raise ValueError("PoseGate: the workspace bounds are 3 numbers (m) each")
            if not all(lo < hi for lo, hi in zip(self.workspace_min, self.workspace_max, strict=True)):
                raise ValueError("PoseGate: workspace_min must be below workspace_max")
        speeds = ("max_speed_mps", "burst_speed_mps", "max_yaw_rate_rps")
        for name in ("margin_m", "position_noise_m", "yaw_noise_rad", *speeds):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"PoseGate: {name} must be a finite number >= 0")
        if not (self.reanchor_after_s > 0 and self.max_lead_s >= 0 and self.confirm >= 1):
            raise ValueError("PoseGate: reanchor_after_s > 0, max_lead_s >= 0 and confirm >= 1 are needed")

    def static_reason(self, pose: Sequence[float]) -> str | None:
        """Why ``pose`` is refused on its own (shape, finiteness, workspace), or None."""
        if len(pose) != 4:
            return "not a pose"
        if not all(math.isfinite(v) for v in pose):
            return "non-finite pose"
        if self.workspace_min is not None:
            m = self.margin_m
            for v, lo, hi in zip(pose[:3], self.workspace_min, self.workspace_max, strict=True):
                if v < lo - m or v > hi + m:
                    return "outside workspace"
        return None

    def check(self, pose: Sequence[float], t_capture: float, t_now: float | None = None) -> str | None:
        """None if ``pose`` (captured at ``t_capture`` s) is accepted, else why not.

        ``t_now``: the current time on the capture clock, when the caller knows it.
        """
        reason = self.static_reason(pose)
        if reason is not None:
            return reason
        if not math.isfinite(t_capture):
            return "non-finite capture time"
        if t_now is not None and t_capture > t_now + self.max_lead_s:
            return "future timestamp"
        sample = StampedPose(tuple(float(v) for v in pose), float(t_capture))
        if self.anchor is None:
            return self._accept(sample, confirmed=False)
        if sample.t <= self.anchor.t:
            return "replay"
        recent = sample.t - self.anchor.t <= self.reanchor_after_s
        if self.jumps and not recent:
            # poses kept arriving for reanchor_after_s, none near the anchor: not a dropout to recover
            # from but the tracked position moving (a rigid body swapped onto other markers, a
            # calibration glitch). Refused for good: the pose goes stale, the supervisor hovers, then lands
            return "persistent jump"
        if recent and self._reachable(sample):
            return self._accept(sample, confirmed=True)
        if recent and self.confirmed:
            if not self.jumps:
                self._first_jump_t = sample.t
            self.jumps += 1
            return "jump"
        return self._extend_chain(sample)

    def _reachable(self, sample: StampedPose) -> bool:
        """Within reach of the anchor. While poses are being refused as jumps, the reach grows at
        ``burst_speed_mps`` only, not ``max_speed_mps`` (which would let a persistent offset in
        within a fraction of a second); true poses of a drone flying on through the burst still pass."""
        if not self.jumps:
            return within_reach(self.anchor, sample, self)
        travel = self.max_speed_mps * (self._first_jump_t - self.anchor.t)
        travel += self.burst_speed_mps * (sample.t - self._first_jump_t)
        return within_reach(self.anchor, sample, self, travel_m=travel)

    def _accept(self, sample: StampedPose, confirmed: bool) -> None:
        self.anchor, self.confirmed, self.jumps = sample, confirmed, 0
        self._chain.clear()
        return None

    def _extend_chain(self, sample: StampedPose) -> str | None:
        """Re-anchoring: ``confirm`` consecutive agreeing poses replace the anchor."""
        last = self._chain[-1] if self._chain else None
        if last is not None and sample.t <= last.t:
            return "replay"
        if last is not None and sample.t - last.t <= self.reanchor_after_s and within_reach(last, sample, self):
            self._chain.append(sample)
        else:
            self._chain[:] = [sample]
        if len(self._chain) >= self.confirm:
            return self._accept(sample, confirmed=True)
        return "unconfirmed after a gap" if self.confirmed else "disagrees with the first pose"


@dataclasses.dataclass
class ClockOffset:
    """Maps a sender's capture clock onto the local monotonic clock: local = capture + `offset` (s).

    The offset is the lowest (local arrival - capture time) seen: the one datagram
    that travelled fastest. Capture times mapped with it are never later than their
    arrival, and a sender that freezes, or replays a pose with an old capture time,
    shows up as an age that keeps growing, however fresh its datagrams are. The
    estimate may creep up by ``drift`` s per s (two quartz clocks drift apart by up
    to ~1e-4 s/s), far too slowly to hide a stale sender.

    A capture time more than ``max_lead_s`` ahead of the estimate is "in the future"
    and refused, so one bad time stamp cannot drag the offset (and every later age)
    down. ``confirm`` consecutive such datagrams that agree with each other mean the
    first datagram was slow or the sender's clock stepped: the offset is re-anchored
    to them (which only ever makes ages larger, the safe direction).
    """

    max_lead_s: float = 0.02
    drift: float = 2e-4
    confirm: int = 3

    offset: float | None = dataclasses.field(default=None, init=False)
    _updated: float = dataclasses.field(default=0.0, init=False, repr=False)
    _ahead: list[float] = dataclasses.field(default_factory=list, init=False, repr=False)

    def estimate(self, arrived: float) -> float | None:
        """The offset (s) allowed at local time ``arrived``, before any new datagram."""
        if self.offset is None:
            return None
        return self.offset + self.drift * max(0.0, arrived - self._updated)

    def observe(self, t_capture: float, arrived: float) -> str | None:
        """Take one datagram's (capture time, local arrival time) in s; None, or "future timestamp"."""
        if not (math.isfinite(t_capture) and math.isfinite(arrived)):
            return "non-finite capture time"
        candidate = arrived - t_capture
        predicted = self.estimate(arrived)
        if predicted is None or candidate >= predicted - self.max_lead_s:
            self._set(candidate if predicted is None else min(predicted, candidate), arrived)
            return None
        if self._ahead and abs(candidate - self._ahead[-1]) <= self.max_lead_s:
            self._ahead.append(candidate)
        else:
            self._ahead[:] = [candidate]
        if len(self._ahead) >= self.confirm:
            self._set(min(self._ahead), arrived)
            return None
        return "future timestamp"

    def _set(self, offset: float, arrived: float) -> None:
        self.offset, self._updated = offset, arrived
        self._ahead.clear()

    def to_local(self, t_capture: float) -> float:
        """``t_capture`` (sender clock, s) on the local clock (s)."""
        return t_capture + self.offset


@dataclasses.dataclass
class CaptureGate:
    """A `PoseGate` on a sender's capture clock plus the `ClockOffset` that dates its poses locally."""

    gate: PoseGate = dataclasses.field(default_factory=PoseGate)
    clock: ClockOffset = dataclasses.field(default_factory=ClockOffset)

    def check(self, pose: Sequence[float], t_capture: float, arrived: float) -> str | None:
        """None if accepted (then `to_local` dates it), else the reason.

        Order: the pose on its own, then the clock (future time stamps), then the
        gate's replay and jump tests on the sender's clock.
        """
        reason = self.gate.static_reason(pose) or self.clock.observe(t_capture, arrived)
        return reason or self.gate.check(pose, t_capture)

    def to_local(self, t_capture: float) -> float:
        return self.clock.to_local(t_capture)


def scene_gate(scene) -> PoseGate:
    """The gate for a scene's workspace (m), with the default speed and noise limits."""
    return PoseGate(scene.workspace_min, scene.workspace_max)
