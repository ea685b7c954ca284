"""Fault injection: the hardware run script against its simulated twins, one fault per flight.

Every flight is real down to the wire: djitellopy speaks the SDK's UDP protocol to
the stand-in Tello (which flies the simulator's drone model from the rc it
receives and streams its pose as mocap datagrams), the `HardwareRun` threads and
the supervisor are the production ones. The stand-in's log of every command it
received, with its arrival time, is the evidence: each case asserts the outcome
(hover within 0.2 s of the fault, land within 1.5 s, no rc after the land, no
non-finite or out-of-range rc ever).
"""

import dataclasses
import gc
import json
import logging
import os
import signal
import socket
import threading
import time
import types

import numpy as np
import pytest

import jaxview as jv
from helpers import reset_pilot
from jaxview.hw.config import HardwareConfig
from jaxview.hw.fake_tello import parse_rc
from jaxview.hw.flight import HardwareRun, PreflightError
from jaxview.hw.safety import SafetyLimits
from jaxview.hw.twin import simulated_twins

# one worker flies every Tello test: djitellopy binds the fixed UDP ports 8890 and 11111
pytestmark = pytest.mark.xdist_group("tello")

LIMITS = SafetyLimits(land_attempts=2, land_timeout_s=1.0)
HOVER_S, LAND_S = 0.2, 1.5  # the issue's bounds, from the fault to the stand-in receiving it


@pytest.fixture
def pilot(flight_pilot):
    """The session's compiled pilot (conftest); `fly` resets its state."""
    return flight_pilot


@dataclasses.dataclass
class Flight:
    log: list  # the stand-in's {"t", "cmd", "answered"} entries
    summary: dict | None
    t_fault: float | None  # on the stand-in's clock
    error: BaseException | None = None

    @property
    def cmds(self) -> list[str]:
        return [e["cmd"] for e in self.log]

    def first(self, cmd: str, after: float = -1.0) -> float | None:
        return next((e["t"] for e in self.log if e["cmd"] == cmd and e["t"] >= after), None)

    def rcs(self) -> list[str]:
        return [c for c in self.cmds if c.startswith("rc ")]


class Operator:
    """A scripted operator: actions at given seconds after take-off."""

    def __init__(self):
        self.script: list[tuple[float, str]] = []
        self.t0: float | None = None

    def poll(self):
        if self.t0 is None:
            self.t0 = time.monotonic()
        now = time.monotonic() - self.t0
        due = [a for t, a in self.script if t <= now]
        self.script = [(t, a) for t, a in self.script if t > now]
        return types.SimpleNamespace(twist=np.zeros(6), frame="base", actions=due)


def fly(
    scene,
    pilot,
    duration=3.0,
    fault_at=1.0,
    inject=None,
    stand_in=None,
    run_options=None,
    operator=None,
    limits=LIMITS,
    linger=0.0,
):
    """One flight; ``inject(run, twins)`` is called ``fault_at`` s after take-off; the
    stand-in keeps listening ``linger`` s after the run returns."""
    reset_pilot(pilot)
    hw = HardwareConfig()
    twins = simulated_twins(scene, pilot.config, hw, stand_in_options=stand_in)
    run = HardwareRun(
        scene,
        twins.tello,
        twins.mocap,
        twins.franka,
        operator,
        pilot.config,
        limits,
        pilot=pilot,
        **(run_options or {}),
    )
    t_fault = {}

    def injector():
        deadline = time.monotonic() + 30
        while "takeoff" not in twins.stand_in.commands() and time.monotonic() < deadline:
            if run.stop.is_set():
                return
            time.sleep(0.005)
        time.sleep(fault_at)
        t_fault["t"] = twins.stand_in.elapsed()
        inject(run, twins)

    def mark():  # an injected failure calls this when it actually happens
        t_fault.setdefault("happened", twins.stand_in.elapsed())

    run.mark_fault = mark

    if inject is not None:
        threading.Thread(target=injector, daemon=True).start()
    summary, error = None, None
    try:
        summary = run.run(duration)
    except BaseException as exc:  # noqa: BLE001 (the test inspects it)
        error = exc
    finally:
        time.sleep(linger)
        twins.close()
    flight = Flight(list(twins.stand_in.log), summary, t_fault.get("happened", t_fault.get("t")), error)
    check_rc_stream(flight)
    return flight


def check_rc_stream(f: Flight) -> None:
    """Always: every rc is four integers in -100..100, and none follows the first land."""
    for c in f.rcs():
        rc = parse_rc(c)
        assert rc is not None and np.all(np.abs(rc) <= 100), c
    if "land" in f.cmds:
        after = f.cmds[f.cmds.index("land") :]
        assert not [c for c in after if c.startswith("rc ")], "an rc command followed the land"


def assert_fail_safe(f: Flight, hover=True, land_s=LAND_S):
    assert f.t_fault is not None, "the fault was never injected"
    t_land = f.first("land", f.t_fault)
    assert t_land is not None, f"no land after the fault: {f.cmds[-5:]}"
    assert t_land - f.t_fault <= land_s, f"landed {t_land - f.t_fault:.2f} s after the fault"
    if hover and t_land - f.t_fault > HOVER_S:  # (a land within HOVER_S is itself preceded by a hover)
        # the supervisor hovers: every rc from HOVER_S after the fault to the land is zero
        late = [e["cmd"] for e in f.log if e["cmd"].startswith("rc ") and f.t_fault + HOVER_S <= e["t"] <= t_land]
        assert late and all(c == "rc 0 0 0 0" for c in late), f"not hovering {HOVER_S} s after the fault: {late[:5]}"
    # the last rc before the land is a hover
    before = [c for c in f.cmds[: f.cmds.index("land")] if c.startswith("rc ")]
    assert before[-1] == "rc 0 0 0 0"


# --------------------------------------------------------------------------- nominal
def test_nominal_flight_tracks_and_lands(panel_scene, pilot):
    """A flight as planned; in flight the cycle collector walks only the flight's own objects
    (the heap alive at take-off is frozen: a full collection of it paused a suite flight
    0.67 s, past the 0.25 s heartbeat) and gets the heap back after the landing."""
    assert gc.get_freeze_count() == 0
    alive_before = len(gc.get_objects())  # what a full collection walks (not the frozen ones)
    in_flight = {}
    f = fly(
        panel_scene,
        pilot,
        duration=2.5,
        inject=lambda run, twins: in_flight.update(frozen=gc.get_freeze_count(), walked=len(gc.get_objects())),
    )
    assert f.error is None and f.summary["reason"] == "duration reached" and f.summary["landed"]
    assert f.cmds[0] == "command" and "takeoff" in f.cmds and f.cmds[-1] == "land"
    assert len(f.rcs()) > 150  # ~120 Hz for 2.5 s
    assert f.summary["plan"] > 100 and f.summary["search"] >= 3 and not f.summary["faults"]
    assert in_flight["walked"] < alive_before / 10 < in_flight["frozen"], (alive_before, in_flight)
    assert gc.get_freeze_count() == 0


# --------------------------------------------------------------------------- the planner
def slow_planner(pilot, seconds: float, mark: bool = True):
    """An ``inject`` for `fly` that makes every plan tick of ``pilot`` sleep ``seconds`` first
    (calling ``run.mark_fault`` when one does, with ``mark``), and the tick to restore after."""
    tick = pilot.tick

    def inject(run, twins):
        def slow_tick(*a, **k):
            if mark:
                run.mark_fault()
            time.sleep(seconds)
            return tick(*a, **k)

        run.pilot.tick = slow_tick

    return inject, tick


def test_stalled_planner_hovers_then_lands(panel_scene, pilot):
    """Fault: planner stalls 6 s."""
    stall, tick = slow_planner(pilot, 6.0)
    try:
        f = fly(panel_scene, pilot, duration=8.0, inject=stall)
    finally:
        pilot.tick = tick
    assert_fail_safe(f)
    assert "planner" in f.summary["reason"]


def test_a_slow_planner_hovers_then_lands_after_an_unbroken_hover(panel_scene, pilot):
    """Fault: every plan tick takes 0.4 s (a planner that answers, too late: each command is
    stamped with its pose's capture time, so it arrives 0.4 s old). It never goes stale enough
    to land (1 s), so the drone hovered until the duration ended; now it lands once it has
    hovered without a break for safety.hover_land_s (3 s)."""
    slow, tick = slow_planner(pilot, 0.4)
    try:
        f = fly(panel_scene, pilot, duration=8.0, inject=slow)
    finally:
        pilot.tick = tick
    hover_land_s = LIMITS.hover_land_s
    assert_fail_safe(f, land_s=hover_land_s + 0.6)
    assert f.first("land", f.t_fault) - f.t_fault >= hover_land_s  # not sooner: the hover came first
    assert "hovering for" in f.summary["reason"] and "planner command" in f.summary["reason"]


def test_land_request_is_obeyed_during_a_planner_stall(panel_scene, pilot):
    """Fault: land requested while the planner stalls."""
    stall, tick = slow_planner(pilot, 6.0, mark=False)
    op = Operator()

    def stall_then_ask(run, twins):
        stall(run, twins)
        op.script.append((0.0, "land"))

    try:
        f = fly(panel_scene, pilot, duration=8.0, inject=stall_then_ask, operator=op)
    finally:
        pilot.tick = tick
    assert_fail_safe(f, hover=False, land_s=0.3)
    assert f.summary["reason"] == "operator asked to land"


@pytest.mark.parametrize("where", ["plan", "search"])
def test_an_exception_in_a_thread_lands(panel_scene, pilot, where):
    """Fault: an exception in the plan or the search thread."""
    name = {"plan": "tick", "search": "refresh"}[where]
    original = getattr(pilot, name)

    def boom(run, twins):
        def raising(*a, **k):
            run.mark_fault()
            raise RuntimeError(f"injected {where} failure")

        setattr(run.pilot, name, raising)

    try:
        f = fly(panel_scene, pilot, duration=5.0, inject=boom)
    finally:
        setattr(pilot, name, original)
    assert_fail_safe(f)
    assert f"{where} thread" in f.summary["reason"]


def test_non_finite_pd_output_hovers_then_lands(panel_scene, pilot):
    """Fault: the PD gives NaN (e.g. a NaN gain, a 1e308 pose)."""

    def poison(run, twins):
        def nan_rc(*args):
            run.mark_fault()
            return np.full(4, np.nan)

        run.pd.rc = nan_rc

    f = fly(panel_scene, pilot, duration=5.0, inject=poison)
    assert_fail_safe(f)
    assert "non-finite rc" in f.summary["reason"]


def test_a_nan_gain_is_refused_before_flight():
    """Fault: a NaN gain in the config."""
    with pytest.raises(ValueError, match="k_h"):
        jv.Config().replace(k_h=float("nan"))


# --------------------------------------------------------------------------- the control thread
def test_control_thread_exception_lands(panel_scene, pilot):
    """Fault: exception in the control thread."""

    def boom(run, twins):
        def raising():
            run.mark_fault()
            raise OSError("injected driver failure")

        run.tello.state_age = raising

    f = fly(panel_scene, pilot, duration=5.0, inject=boom)
    assert_fail_safe(f, hover=False, land_s=0.3)
    assert "control thread" in f.summary["reason"]


def test_stalled_control_thread_is_landed_by_the_watchdog(panel_scene, pilot):
    """Fault: the control thread stalls."""

    def stall(run, twins):
        send = run.tello.tello.send_command_without_return

        def stuck(cmd):
            if cmd.startswith("rc ") and threading.current_thread().name == "jaxview-control":
                run.tello.tello.send_command_without_return = send
                run.mark_fault()
                time.sleep(0.6)  # inside the driver's lock: the land must not wait for it
            return send(cmd)

        run.tello.tello.send_command_without_return = stuck

    f = fly(panel_scene, pilot, duration=6.0, inject=stall, linger=1.0)  # the woken thread's rc would be logged
    assert_fail_safe(f, hover=False)
    assert "stalled" in f.summary["reason"]


# --------------------------------------------------------------------------- the drone
def test_silent_drone_is_landed(panel_scene, pilot):
    """Fault: the drone stops answering."""

    def silence(run, twins):
        twins.stand_in.silent_after = twins.stand_in.elapsed()

    f = fly(panel_scene, pilot, duration=6.0, inject=silence)
    assert_fail_safe(f, hover=False)  # the state packets arrive at 10 Hz: 0.5 s of silence to be sure
    assert "stopped answering" in f.summary["reason"]
    assert f.cmds.count("land") == LIMITS.land_attempts  # re-sent until acknowledged, within the budget
    assert not f.summary["landed"]


def test_malformed_state_datagrams_are_dropped_and_the_flight_goes_on(panel_scene, pilot):
    """Fault: datagrams from the drone's address that are not state lines (not ASCII, or
    ASCII garbage) arrive on the state port. djitellopy's own receiver thread ended for good
    on the first non-ASCII one, and the drone was landed on its stale state; the driver's
    receiver (`jaxview.hw.tello_state`) drops them and reads on."""
    from jaxview.hw import tello_state

    def garble(run, twins):
        stand_in = twins.stand_in
        for payload in (b"\xff\xfe\x00pitch:0;", b"bat:\xe9;", b"\x80" * 300, b"pitch:;;:;bat:abc;"):
            stand_in.out.sendto(payload, (stand_in.client[0], stand_in.state_port))
            time.sleep(0.05)

    dropped_before = sum(tello_state.dropped.values())
    f = fly(panel_scene, pilot, duration=2.5, inject=garble)
    assert f.error is None and f.summary["reason"] == "duration reached" and not f.summary["faults"], f.summary
    receivers = tello_state._running_receivers()
    assert receivers["ours"] and not receivers["djitellopy"]  # the process's first Tello was the driver's
    assert f.summary["state_dropped"] == 4 and sum(tello_state.dropped.values()) - dropped_before == 4


def test_unacknowledged_takeoff_still_lands(panel_scene, pilot, monkeypatch):
    """Fault: take-off not acknowledged."""
    from jaxview.hw import tello

    monkeypatch.setattr(tello, "TAKEOFF_TIMEOUT_S", 1.0)
    f = fly(panel_scene, pilot, stand_in={"ignore": ("takeoff",)})
    assert f.error is not None  # the take-off raised ...
    assert "takeoff" in f.cmds and f.cmds[-1] == "land"  # ... and the land was sent anyway


def test_a_land_pressed_during_a_slow_takeoff_lands_at_once(panel_scene, pilot):
    """Fault: the operator presses land while the drone climbs. A real Tello acknowledges the
    take-off after its climb (about 5 s; djitellopy waits up to 20 s) and nothing supervised
    that wait: a land pressed 0.5 s in went out when it ended (a fault hunt: 20 s later)."""
    op = Operator()
    op.script = [(0.5, "land")]
    f = fly(panel_scene, pilot, duration=3.0, operator=op, stand_in={"takeoff_reply_s": 5.0})
    assert f.error is None and "operator asked to land (during the take-off)" == f.summary["reason"]
    t_land = f.first("land")
    assert t_land is not None and t_land - f.first("takeoff") < 0.5 + LAND_S and f.cmds[-1] == "land"
    assert f.summary["landed"] and not f.rcs()[1:]  # the hover before the land, no tracking rc


def test_a_mocap_pose_that_goes_stale_during_the_takeoff_lands(panel_scene, pilot):
    """Fault: the motion capture stops while the drone climbs (the supervisor's land rules
    apply to the climb too)."""

    def stop_mocap(run, twins):
        twins.stand_in.mocap_to = None

    f = fly(panel_scene, pilot, duration=3.0, fault_at=0.3, inject=stop_mocap, stand_in={"takeoff_reply_s": 5.0})
    assert f.error is None and "mocap pose" in f.summary["reason"] and "take-off" in f.summary["reason"]
    assert f.first("land") - f.t_fault < LIMITS.pose_land_s + LAND_S and f.cmds[-1] == "land"


@pytest.mark.parametrize("dies", ["mocap", "arm"])
def test_a_feed_that_dies_during_the_compile_is_caught_before_the_takeoff(panel_scene, pilot, monkeypatch, dies):
    """Fault: the motion capture, or the arm's joint state, stops while the preflight compiles
    (seconds on a cold cache): its check was passed before, so the drone took off, then
    landed at once (a fault hunt)."""
    real = HardwareRun.preflight

    def preflight_then_a_feed_dies(run):
        start = real(run)
        if dies == "mocap":
            run.mocap.latest = lambda: (start, 0.5)  # its newest pose, 0.5 s old by the take-off
        else:
            run.franka.state = lambda: (None, None)
        return start

    monkeypatch.setattr(HardwareRun, "preflight", preflight_then_a_feed_dies)
    f = fly(panel_scene, pilot, duration=2.0)
    what = "motion-capture pose" if dies == "mocap" else "arm's joint state"
    assert isinstance(f.error, PreflightError) and f"{what} went stale" in str(f.error) and "takeoff" not in f.cmds


def test_no_takeoff_run_still_lands(panel_scene, pilot):
    """Fault: --no-takeoff (the drone already flying)."""
    f = fly(panel_scene, pilot, duration=1.5, run_options={"takeoff": False}, stand_in={"flying": True})
    assert "takeoff" not in f.cmds and f.cmds[-1] == "land" and f.summary["landed"]
    assert f.summary["reason"] == "duration reached" and not f.summary["faults"]  # flew: its pose moved


def test_low_battery_lands(panel_scene, pilot):
    """Fault: low battery."""
    f = fly(panel_scene, pilot, duration=8.0, stand_in={"battery": 17.0, "drain_pct_per_s": 0.5})
    assert f.error is None and "takeoff" in f.cmds  # it flew: the preflight did not refuse
    assert "battery" in f.summary["reason"] and f.cmds[-1] == "land"
    # djitellopy reports whole percents every 0.1 s: landed within a state packet of reaching 15 %
    t_land = f.first("land")
    assert t_land < (17.0 - 15.0) / 0.5 + 0.5


def test_wind_out_of_the_geofence_lands(panel_scene, pilot):
    """Fault: pushed out of the geofence."""
    f = fly(
        panel_scene,
        pilot,
        duration=30.0,
        fault_at=0.5,
        inject=lambda run, twins: setattr(twins.stand_in, "wind", np.array([0.6, 0.0, 0.0])),
    )
    assert "geofence" in f.summary["reason"] and f.cmds[-1] == "land"
    assert f.summary["events"][-1][1] == "land"


def test_refused_preflight_never_takes_off(panel_scene, pilot):
    """Fault: no mocap pose before take-off."""
    f = fly(panel_scene, pilot, stand_in={"mocap_to": None})
    assert isinstance(f.error, PreflightError) and "takeoff" not in f.cmds


# --------------------------------------------------------------------------- the mocap
def test_stale_mocap_hovers_then_lands(panel_scene, pilot):
    """Fault: the mocap falls silent."""
    f = fly(panel_scene, pilot, duration=6.0, inject=lambda run, twins: setattr(twins.stand_in, "mocap_to", None))
    assert_fail_safe(f, hover=False)
    t_hover = f.first("rc 0 0 0 0", f.t_fault)
    assert t_hover - f.t_fault <= LIMITS.pose_hover_s + 0.1  # hover once the pose is 0.15 s old
    assert "mocap" in f.summary["reason"] and "stood still" not in f.summary["reason"]  # the age rule landed it


# --------------------------------------------------------------------------- shutdown
def test_ctrl_c_lands_and_a_second_ctrl_c_does_not_skip_it(panel_scene, pilot):
    """Fault: Ctrl-C, then Ctrl-C again while landing."""

    def interrupt(run, twins):
        os.kill(os.getpid(), signal.SIGINT)
        deadline = time.monotonic() + 5
        while "land" not in twins.stand_in.commands() and time.monotonic() < deadline:
            time.sleep(0.005)
        os.kill(os.getpid(), signal.SIGINT)  # while the (unacknowledged) land is being retried

    f = fly(panel_scene, pilot, duration=10.0, inject=interrupt, stand_in={"ignore": ("land",)})
    assert isinstance(f.error, KeyboardInterrupt)
    assert_fail_safe(f, hover=False, land_s=0.3)
    assert f.cmds.count("land") == LIMITS.land_attempts  # the second Ctrl-C did not cut the retries


@pytest.mark.parametrize("when", ["in flight", "climbing"])
def test_a_ctrl_c_whose_interrupt_is_swallowed_still_lands(panel_scene, pilot, when):
    """Fault: the first Ctrl-C's handler runs where its KeyboardInterrupt is lost (a suite run
    caught one inside JAX's gc callback; a device library's ``except BaseException`` does the
    same). Every later signal is ignored until the landing, so the flight flew on to its
    duration; the run now raises it again from its own loops."""
    swallowed = []

    class Swallowing(Operator):  # polled by the main thread, where signal handlers run
        def poll(self):
            out = super().poll()
            if not swallowed and time.monotonic() - self.t0 > (0.3 if when == "climbing" else 1.0):
                try:
                    signal.raise_signal(signal.SIGINT)
                    time.sleep(0.01)
                except KeyboardInterrupt as exc:
                    swallowed.append(exc)
            return out

    stand_in = {"takeoff_reply_s": 3.0} if when == "climbing" else None
    f = fly(panel_scene, pilot, duration=8.0, operator=Swallowing(), stand_in=stand_in)
    assert len(swallowed) == 1 and isinstance(f.error, KeyboardInterrupt), (swallowed, f.error, f.summary)
    t_land = f.first("land")
    assert t_land is not None and f.cmds[-1] == "land"
    assert t_land < f.first("takeoff") + (2.5 if when == "climbing" else 3.0)  # not the 8 s duration


def test_a_stop_signal_lost_after_the_watchdogs_last_look_still_ends_the_run_as_stopped(panel_scene, pilot):
    """The other window: the flight's end (here its duration) and a first Ctrl-C whose
    interrupt was lost after the watchdog last looked. The drone lands as for the duration;
    the run then raises the stop (the run script's exit 130), instead of forgetting it."""

    def note_late(run, twins):  # what the handler notes just before its (lost) raise
        land = run.tello.land

        def noted_then_land(*a, **k):
            run.stop_signal = signal.SIGINT
            return land(*a, **k)

        run.tello.land = noted_then_land

    f = fly(panel_scene, pilot, duration=1.5, fault_at=0.2, inject=note_late)
    assert isinstance(f.error, KeyboardInterrupt) and f.cmds[-1] == "land"
    assert "takeoff" in f.cmds


def test_a_stop_signal_as_the_landing_begins_does_not_skip_it(panel_scene, pilot, monkeypatch):
    """Fault: the first Ctrl-C arrives in the instant between the flight's end and the
    landing ignoring signals (injected there: its KeyboardInterrupt used to skip the land)."""
    from jaxview.hw import flight

    real, calls = flight.stop_signals_ignored, []

    def signal_first(why):
        calls.append(why)
        if len(calls) == 1:
            raise KeyboardInterrupt("signal 2")  # what the first stop signal's handler raises
        return real(why)

    monkeypatch.setattr(flight, "stop_signals_ignored", signal_first)
    f = fly(panel_scene, pilot, duration=1.5)
    assert calls == ["landing", "landing"] and f.error is None
    assert f.summary["landed"] and f.cmds[-1] == "land" and "takeoff" in f.cmds


def test_once_the_landing_begins_a_first_stop_signal_cannot_raise():
    """The other half of the window above: `_run` clears ``raising`` as its landing's first step."""
    from jaxview.hw.flight import first_stop_signal_only

    allowed = [False]
    with first_stop_signal_only(lambda: allowed[0]):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)  # the handler ran (at the sleep's call) and raised nothing
        allowed[0] = True
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)


def test_a_blocked_stderr_does_not_stall_the_landing(panel_scene, pilot):
    """Fault: stderr stops being read mid-flight (a pipe nobody reads, once full, blocks every
    write). Python's logging writes on the calling thread: the control and plan threads and
    the landing (which logs before it sends ``land``) would wait in it; the run script logs
    through `nonblocking_logging`, as this flight does."""
    from helpers import BlockingStream
    from jaxview.hw.logs import nonblocking_logging

    stream, box = BlockingStream(), {}

    def flight():
        with nonblocking_logging(stream, logging.INFO) as handler:
            box["handler"] = handler
            box["flight"] = fly(panel_scene, pilot, duration=3.0, inject=lambda run, twins: stream.block())

    worker = threading.Thread(target=flight, daemon=True)
    worker.start()
    worker.join(60.0)  # a 3 s flight (with a plain StreamHandler it never ends: measured, still flying at 40 s)
    stream.release()
    assert not worker.is_alive(), "the flight stalled behind the blocked stream"
    f, handler = box["flight"], box["handler"]
    assert f.error is None and f.summary["landed"] and f.cmds[-1] == "land"
    assert f.summary["reason"] == "duration reached"
    assert stream.waiting == 1  # the landing's "landing: duration reached" (at least) waited in the queue
    assert handler.dropped == 0


def test_rc_is_never_non_finite():
    """Fault: a non-finite rc handed to the driver."""
    from jaxview.hw.tello import TelloDriver

    sent = []
    fake = types.SimpleNamespace(get_current_state=dict, send_command_without_return=sent.append)
    d = TelloDriver(tello=fake)
    for bad in ([np.nan, 0, 0, 0], [1e400, 0, 0, 0], "rc 100 100 100 100", [10**400, 0, 0, 0]):
        assert not d.send(bad)
    assert sent == ["rc 0 0 0 0"] * 4 and d.rejected_rc == 4
    assert d.send([30.4, -250, 7, 0]) and sent[-1] == "rc 100 30 7 0"  # the SDK's order, clipped


def test_mocap_sender_survives_malformed_datagrams(panel_scene, pilot):
    """Fault: malformed mocap datagrams mid-flight."""

    def spam(run, twins):
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for bad in (b"[" * 100000, b'{"t": 1, "pose": [' + b"9" * 400 + b", 0, 0, 0]}", b"\xff\xfe", b"{}" * 5000):
            tx.sendto(bad[:60000], ("127.0.0.1", run.mocap.port))
        tx.close()

    f = fly(panel_scene, pilot, duration=2.5, inject=spam)
    assert f.summary["reason"] == "duration reached" and not f.summary["faults"]
    assert f.summary["hover"] <= 0.05 * f.summary["control"]  # kept tracking


# --------------------------------------------------------------------------- injected and implausible poses
def _from_peer(twins, pose, t):
    """A datagram from the configured mocap sender's own address (the worst case: a spoofed source)."""
    twins.stand_in.out.sendto(json.dumps({"t": t, "pose": list(pose)}).encode(), twins.stand_in.mocap_to)


def test_absurd_pose_is_refused_and_flight_continues(panel_scene, pilot):
    """Fault: a finite but absurd pose (1e308)."""

    def absurd(run, twins):
        for _ in range(5):
            _from_peer(twins, [1e308, 0.0, 1.0, 0.0], time.monotonic())
            time.sleep(0.01)

    f = fly(panel_scene, pilot, duration=2.5, inject=absurd)
    assert f.summary["reason"] == "duration reached" and not f.summary["faults"]
    assert f.summary["mocap_rejections"].get("outside workspace", 0) + f.summary["mocap_rejections"].get("jump", 0) >= 5


def test_foreign_sender_is_ignored(panel_scene, pilot):
    """Fault: a frozen pose injected from another host/port."""

    def foreign(run, twins):
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for _ in range(50):
            tx.sendto(
                json.dumps({"t": time.monotonic(), "pose": [0.0, 0.0, 1.0, 0.0]}).encode(), twins.stand_in.mocap_to
            )
            time.sleep(0.005)
        tx.close()

    f = fly(panel_scene, pilot, duration=2.5, inject=foreign)
    assert f.summary["reason"] == "duration reached"
    assert f.summary["mocap_rejections"].get("foreign sender", 0) >= 50


def test_replayed_frozen_pose_is_stale(panel_scene, pilot):
    """Fault: the mocap stream replaced by a replay of its last pose."""

    def replay(run, twins):
        twins.stand_in.mocap_to, target = None, twins.stand_in.mocap_to
        pose, t = list(twins.stand_in.pose()), time.monotonic()
        for _ in range(300):  # 3 s of the same capture replayed at 100 Hz, or until the flight ends
            if run.stop.is_set():
                return
            twins.stand_in.out.sendto(json.dumps({"t": t, "pose": pose}).encode(), target)
            time.sleep(0.01)

    f = fly(panel_scene, pilot, duration=6.0, inject=replay)
    assert_fail_safe(f, hover=False)
    assert "mocap" in f.summary["reason"] and "stood still" not in f.summary["reason"]  # the age rule landed it
    assert f.summary["mocap_rejections"].get("replay", 0) > 50


def freeze_mocap(run, twins):
    """An ``inject``: the mocap bridge re-sends the drone's pose of now, with fresh time stamps."""
    twins.stand_in.mocap_to, target = None, twins.stand_in.mocap_to
    pose = list(twins.stand_in.pose())
    while not run.stop.is_set():
        twins.stand_in.out.sendto(json.dumps({"t": time.monotonic(), "pose": pose}).encode(), target)
        time.sleep(0.01)


def test_a_frozen_pose_with_fresh_stamps_lands(panel_scene, pilot):
    """Fault: the mocap bridge keeps re-sending its last pose with fresh time stamps (found by a
    review: it passed every age, replay and jump check, and the drone flew blind on it). Frozen
    2.5 s after take-off, when the drone has settled on its view: the rc is small there, but
    not zero, and its commanded travel adds up to `safety.pose_frozen_m`."""

    f = fly(panel_scene, pilot, duration=12.0, fault_at=2.5, inject=freeze_mocap)
    assert_fail_safe(f, hover=False, land_s=6.0)  # measured: 0.87-0.94 s (the rc still ~0.1 m/s there)
    assert "stood still" in " ".join(f.summary["faults"])


def test_a_frozen_pose_at_rest_lands_on_still_time(panel_scene, pilot):
    """Fault: the same freeze with a travel limit the rc would take many seconds to command
    (`pose_frozen_m` 1 m), as for a drone holding its view at rc 0: the pose standing still
    for `pose_frozen_s` (1 s) lands it."""

    limits = dataclasses.replace(LIMITS, pose_frozen_m=1.0)
    f = fly(panel_scene, pilot, duration=12.0, fault_at=2.5, inject=freeze_mocap, limits=limits)
    assert_fail_safe(f, hover=False, land_s=2.0)
    faults = " ".join(f.summary["faults"])
    assert "stood still for 1.0" in faults, faults


def test_a_frozen_pose_while_hovering_for_a_slow_planner_lands(panel_scene, pilot):
    """Fault: the freeze while the supervisor hovers (a planner whose every tick takes 0.4 s, so
    its commands arrive too old: hover, and land only after hover_land_s of it). The hover
    branch counts the still time too: it lands 1 s into the freeze, not after 3 s of hover."""
    slow, tick = slow_planner(pilot, 0.4)

    def slow_and_frozen(run, twins):
        slow(run, twins)
        freeze_mocap(run, twins)

    try:
        f = fly(panel_scene, pilot, duration=8.0, inject=slow_and_frozen)
    finally:
        pilot.tick = tick
    assert_fail_safe(f, land_s=2.0)
    assert f.first("land", f.t_fault) - f.t_fault < LIMITS.hover_land_s  # the still time, not the long hover
    assert "stood still for 1.0" in " ".join(f.summary["faults"]), f.summary


def test_poses_alternating_0_3_m_apart_are_refused(panel_scene, pilot):
    """Fault: poses alternating 0.3 m apart at 200 Hz."""

    def alternate(run, twins):
        for i in range(200):
            pose = np.asarray(twins.stand_in.pose()) + [0.3 * (i % 2), 0, 0, 0]
            _from_peer(twins, pose, time.monotonic())
            time.sleep(0.005)

    f = fly(panel_scene, pilot, duration=3.0, fault_at=0.5, inject=alternate)
    assert f.summary["reason"] == "duration reached" and f.summary["hover"] <= 0.05 * f.summary["control"]
    # every offset pose is refused as a jump, so the PD never sees them (the first release: 78 rc sign flips;
    # the forward rc's own hover chatter, about 13 flips/s at rc +-1, is the same with and without them)
    assert f.summary["mocap_rejections"].get("jump", 0) >= 95


def test_a_persistent_mocap_offset_hovers_then_lands(panel_scene, pilot):
    """Fault: every mocap pose shifted 1.2 m and staying there, inside the workspace (a rigid body
    swapped onto other markers). Found by a fault hunt: the gate's reach, growing at 3 m/s from
    the last accepted pose, let the offset in after 0.4 s and the drone flew 1.2 m off. Now the
    jumps in a row are refused for good: the pose goes stale, hover, land."""

    class Offset:
        def __init__(self, sock):
            self.sock = sock

        def sendto(self, data, addr):
            if b'"pose"' in data:
                msg = json.loads(data)
                msg["pose"][0] += 1.2
                data = json.dumps(msg).encode()
            return self.sock.sendto(data, addr)

        def __getattr__(self, name):
            return getattr(self.sock, name)

    def shift(run, twins):
        twins.stand_in.out = Offset(twins.stand_in.out)

    f = fly(panel_scene, pilot, duration=6.0, inject=shift)
    assert "mocap" in f.summary["reason"]
    assert f.summary["mocap_rejections"].get("persistent jump", 0) >= 10
    assert_fail_safe(f, hover=False, land_s=LIMITS.pose_land_s + LAND_S)


def test_spoofed_arm_state_is_refused(panel_scene, pilot):
    """Fault: an arm target 1.18 rad from the measured joint state."""

    def spoof(run, twins):
        arm = twins.franka
        q = arm.state()[0]
        arm.command(q + np.r_[1.18, np.zeros(6)])  # far from the measured state: refused, not sent

    f = fly(panel_scene, pilot, duration=2.0, inject=spoof)
    assert f.summary["reason"] == "duration reached"
    assert f.summary["arm_refusals"].get("jump", 0) >= 1


def test_an_operator_flood_is_read_in_bounded_polls_and_keeps_the_land():
    """Fault: a flood of garbage datagrams with a land behind it (found by a fault hunt: one
    poll drained the whole flood, 0.9 s in which the watchdog checked nothing, and the land
    was dropped by the kernel). Each poll reads at most MAX_PER_POLL datagrams; the land is
    delivered within the polls that drain the burst (a burst that fits the kernel's buffer, which
    net.core.rmem_max caps: 400 datagrams fit the stock limit)."""
    from jaxview.hw.teleop_udp import MAX_PER_POLL, UdpOperator

    op = UdpOperator(0, peer="127.0.0.1")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        burst = 400
        for _ in range(burst):
            tx.sendto(b'{"twist": [NaN, 0, 0, 0, 0, 0]}', ("127.0.0.1", op.port))
        tx.sendto(json.dumps({"land": True}).encode(), ("127.0.0.1", op.port))
        time.sleep(0.1)
        actions, polls = [], 0
        while "land" not in actions and polls < 2 * burst // MAX_PER_POLL:
            before = op.rejected
            actions += op.poll().actions
            assert op.rejected - before <= MAX_PER_POLL
            polls += 1
        assert "land" in actions
        assert polls >= 2  # the burst took several polls, not one
    finally:
        tx.close()
        op.close()


def test_a_udp_operator_that_falls_silent_lands_with_a_heartbeat_configured(panel_scene, pilot):
    """Fault: the UDP operator's sender dies (found by a review: the link always reported itself
    connected, so the drone flew on until the duration). With operator.heartbeat_s the silence
    reads as a lost link: land after heartbeat_s + safety.operator_lost_s. Without it, as the
    protocol has no rate, a silent sender is still a connected one."""
    from jaxview.hw.teleop_udp import UdpOperator

    quiet = UdpOperator(0, peer="127.0.0.1")
    quiet.last_event_t = quiet.clock() - 60.0  # heard once, a minute ago
    assert quiet.poll().connected
    quiet.close()
    op = UdpOperator(0, peer="127.0.0.1", heartbeat_s=0.3)
    assert op.poll().connected  # before the first datagram: nothing heard, nothing lost
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    alive = threading.Event()
    alive.set()

    def sender():
        while alive.is_set():
            tx.sendto(b'{"heartbeat": true}', ("127.0.0.1", op.port))
            time.sleep(0.05)

    def die(run, twins):
        alive.clear()
        run.mark_fault()

    threading.Thread(target=sender, daemon=True).start()
    try:
        f = fly(panel_scene, pilot, duration=6.0, inject=die, operator=op)
    finally:
        alive.clear()
        tx.close()
        op.close()
    assert op.rejected == 0  # the heartbeats are valid datagrams
    lost_s = 0.3 + LIMITS.operator_lost_s
    assert_fail_safe(f, hover=False, land_s=lost_s + 0.6)
    assert f.first("land", f.t_fault) - f.t_fault >= lost_s - 0.1
    assert "operator's input device disconnected" in f.summary["reason"]


def test_operator_datagrams_never_kill_the_input():
    """Fault: malformed, non-finite and foreign operator datagrams."""
    from jaxview.hw.teleop_udp import UdpOperator

    op = UdpOperator(0, peer="127.0.0.1", hold_s=1.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        bad = [b"[" * 3000, b'{"twist": [' + b"9" * 400 + b", 0, 0, 0, 0, 0]}", b'{"twist": [NaN, 0, 0, 0, 0, 0]}']
        bad += [b'{"twist": [1, 2]}', b'{"twist": [0, 0, 0, 0, 0, 0], "frame": "moon"}', b"\xff", b"x" * 5000, b"[]"]
        for data in bad:
            tx.sendto(data, ("127.0.0.1", op.port))
        tx.sendto(json.dumps({"twist": [0.1, 0, 0, 0, 0, 0.2], "frame": "drone"}).encode(), ("127.0.0.1", op.port))
        for msg in ({"toggle": -1}, {"select": True}, {"land": True}, {"gripper": "toggle"}):
            tx.sendto(json.dumps(msg).encode(), ("127.0.0.1", op.port))
        time.sleep(0.1)
        inp = op.poll()
        assert op.rejected == len(bad)
        np.testing.assert_allclose(inp.twist, [0.1, 0, 0, 0, 0, 0.2])
        assert inp.frame == "drone" and inp.actions == ("toggle_prev", "select", "land", "gripper")
        assert op.poll().actions == ()  # actions fire once
        time.sleep(1.1)
        assert not np.any(op.poll().twist)  # a twist without a successor expires: the arm stops
    finally:
        tx.close()
        op.close()


def test_land_is_retried_until_acknowledged(panel_scene, pilot):
    """Fault: the drone answers the first lands with an error."""
    f = fly(panel_scene, pilot, duration=1.5, stand_in={"land_errors": 1})
    assert f.summary["landed"] and f.cmds.count("land") == 2 and f.cmds[-1] == "land"


def test_land_attempts_are_spaced_when_sending_fails_at_once():
    """Fault: the link is down (every send raises at once): the attempts still span their timeouts."""
    from jaxview.hw.tello import TelloDriver

    def down(*a, **k):
        raise OSError("Network is unreachable")

    fake = types.SimpleNamespace(
        get_current_state=dict, send_command_without_return=down, get_own_udp_object=lambda: {"responses": []}
    )
    d = TelloDriver(tello=fake, response_timeout_s=0.2)
    t0 = time.monotonic()
    assert d.land(attempts=3) is False
    assert time.monotonic() - t0 >= 3 * 0.2 - 0.05 and d.landing and not d.send([10, 0, 0, 0])


class SdkFake:
    """The part of djitellopy the driver's commands use: each command sent is recorded, and
    ``reply(cmd)`` (None: no reply) is queued as the drone's answer."""

    def __init__(self, reply=lambda cmd: "ok", responses=None):
        self.sent, self.reply = [], reply
        self.responses = [] if responses is None else responses

    def get_current_state(self):
        return {}

    def get_own_udp_object(self):
        return {"responses": self.responses}

    def send_command_without_return(self, cmd):
        self.sent.append(cmd)
        if (r := self.reply(cmd)) is not None:
            self.responses.append(r.encode())


def test_an_ok_after_an_interrupted_takeoff_is_not_taken_for_the_landing():
    """Fault: Ctrl-C during the take-off. Its "ok" may arrive late, while the land waits for its
    own reply (found by a fault hunt: the land's retries stopped on it with the drone still in
    the air). The first "ok" after an unanswered take-off is not trusted: land is sent again."""
    from jaxview.hw.tello import TelloDriver

    def interrupt():
        raise KeyboardInterrupt

    fake = SdkFake(reply=lambda cmd: None if cmd == "takeoff" else "ok")
    d = TelloDriver(tello=fake, response_timeout_s=0.05)
    with pytest.raises(KeyboardInterrupt):
        d.takeoff(abort=interrupt)
    assert d.land(attempts=3) is True and fake.sent.count("land") == 2
    answered = TelloDriver(tello=SdkFake())
    answered.takeoff()
    assert answered.land(attempts=3) is True and answered.tello.sent.count("land") == 1  # answered: one land


def test_a_stale_reply_is_not_taken_for_the_land_acknowledgement():
    """Fault: a late "ok" of an earlier command waits in djitellopy's reply queue."""
    from jaxview.hw.tello import TelloDriver

    fake = SdkFake(reply=lambda cmd: None, responses=[b"ok"])  # e.g. the take-off's, after a Ctrl-C cut its wait
    d = TelloDriver(tello=fake, response_timeout_s=0.1)
    assert d.land(attempts=2) is False and not d.landed and fake.sent.count("land") == 2


def test_the_land_leaves_when_djitellopys_reply_queue_is_gone():
    """djitellopy drops a host's reply queue when another client of that host ends (its
    ``__del__``); the land must still be sent (a review: the lookup came first and raised)."""
    from jaxview.hw.tello import TelloDriver

    fake = SdkFake(reply=lambda cmd: None)

    def gone():
        raise KeyError("127.0.0.1")

    fake.get_own_udp_object = gone
    d = TelloDriver(tello=fake, response_timeout_s=0.05)
    assert d.land(attempts=2) is False and fake.sent == ["rc 0 0 0 0", "land", "land"]


def test_a_wall_clock_stepped_back_does_not_stretch_the_landing(monkeypatch):
    """Fault: the wall clock steps back an hour while land waits for its reply. djitellopy's
    wait runs on time.time(), so land(attempts=2, timeout 1 s) took 32 s for a 30 s step (a
    fault hunt), an hour for an hour, with signals ignored; the driver waits on its own
    monotonic clock. The real djitellopy client, against a drone that answers nothing."""
    from djitellopy import Tello
    from djitellopy import tello as djt

    from jaxview.hw.tello import TelloDriver
    from jaxview.hw.tello_state import ensure_state_receiver

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))  # the "drone": receives, never answers
    try:
        ensure_state_receiver()  # as `TelloDriver` does: were this the process's first client
        client = Tello(host="127.0.0.1", retry_count=1)
        client.address = sink.getsockname()
        wall = [time.time()]

        def stepped_back():  # each reading an hour before the last
            wall[0] -= 3600.0
            return wall[0]

        monkeypatch.setattr(djt.time, "time", stepped_back)
        d = TelloDriver(tello=client, response_timeout_s=0.2)
        t0 = time.monotonic()
        assert d.land(attempts=2) is False
        assert time.monotonic() - t0 < 2.0  # two attempts of 0.2 s, not an hour each
        sink.settimeout(1.0)
        assert sink.recvfrom(64)[0] == b"rc 0 0 0 0" and sink.recvfrom(64)[0] == b"land"
    finally:
        sink.close()


def test_a_battery_reading_that_goes_missing_lands():
    """Fault: the state packets stop carrying a usable battery reading (djitellopy drops a
    field it cannot parse, so `battery()` was None, which the supervisor took for fine: a
    fault hunt flew a drone at 3 % that way). The last reading holds for BATTERY_HOLD_S,
    then the supervisor lands; the preflight refuses a drone with no reading at all."""
    from jaxview.hw.safety import Health, Supervisor, land_reason
    from jaxview.hw.tello import BATTERY_HOLD_S, TelloDriver

    now = [0.0]
    packets = [{"bat": 50}]
    fake = types.SimpleNamespace(get_current_state=lambda: packets[-1], send_command_without_return=lambda c: None)
    d = TelloDriver(tello=fake, clock=lambda: now[0])
    assert d.battery() == 50.0
    packets.append({"bat_garbled": "abc"})  # a new packet (a new dict), without the field
    now[0] = BATTERY_HOLD_S / 2
    assert d.battery() == 50.0  # held
    now[0] = BATTERY_HOLD_S * 1.5
    assert d.battery() is None
    fresh = dict(command_age=0.01, command_ok=True, pose=np.array([0, 0, 1.0, 0]), pose_age=0.01, drone_state_age=0.05)
    assert land_reason(Health(**fresh, battery_pct=None), LIMITS) == "no battery reading in the drone's state packets"
    assert Supervisor(LIMITS).decide(Health(**fresh, battery_pct=60.0)).value == "track"


# --------------------------------------------------------------------------- faults found by a fault hunt
def test_rc_that_stops_reaching_the_drone_lands(panel_scene, pilot):
    """Fault: every rc write raises (the socket refuses it) while the drone's state packets
    still arrive: the drone would fly on its last rc; the supervisor lands once no rc has
    left without an error for drone_silent_s."""

    def refuse_rc(run, twins):
        send = run.tello.tello.send_command_without_return

        def boom(cmd):  # the rc writes (the land, too, leaves through this call since it waits on our clock)
            if cmd.startswith("rc "):
                raise OSError(105, "No buffer space available")
            send(cmd)

        run.tello.tello.send_command_without_return = boom

    f = fly(panel_scene, pilot, duration=6.0, inject=refuse_rc)
    assert "not reaching the drone" in f.summary["reason"]
    t_land = f.first("land", f.t_fault)
    assert t_land is not None and t_land - f.t_fault <= LIMITS.drone_silent_s + LAND_S


def test_an_arm_that_falls_silent_lands(panel_scene, pilot):
    """Fault: the arm's joint state stops arriving; the planner would keep avoiding the arm
    where it last was."""

    def silence_arm(run, twins):
        run.franka.state = lambda: (None, None)

    f = fly(panel_scene, pilot, duration=6.0, inject=silence_arm)
    assert "arm's joint state is stale" in f.summary["reason"]
    assert_fail_safe(f, hover=False, land_s=LIMITS.arm_silent_s + LAND_S)


def test_an_operator_device_whose_poll_keeps_failing_lands(panel_scene, pilot):
    """Fault: the input device raises on every poll after working for a second. Its land
    button is gone as surely as an unplugged one's, but the failure was only logged, so the
    flight went on to its duration (a fault hunt: up to 600 s)."""

    class Failing(Operator):
        def poll(self):
            inp = super().poll()
            if time.monotonic() - self.t0 > 1.0:
                raise OSError(19, "No such device")
            return inp

    f = fly(panel_scene, pilot, duration=8.0, operator=Failing())
    assert "disconnected" in f.summary["reason"] and f.cmds[-1] == "land"
    t_land = f.first("land")
    assert t_land is not None and t_land - f.first("takeoff") < 1.0 + LIMITS.operator_lost_s + LAND_S


def test_the_arm_holds_while_the_drone_lands(panel_scene, pilot):
    """Fault: Ctrl-C mid-flight with a land that goes unacknowledged. The plan thread kept
    sending the arm the operator's targets through every land attempt, with no planner
    keeping the descending drone clear of it (a fault hunt: 1503 targets in 15 s)."""
    sent = []

    def interrupt(run, twins):
        command = run.franka.command
        run.franka.command = lambda q: sent.append(twins.stand_in.elapsed()) or command(q)
        time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGINT)

    f = fly(panel_scene, pilot, duration=10.0, inject=interrupt, stand_in={"ignore": ("land",)})
    assert isinstance(f.error, KeyboardInterrupt) and f.cmds.count("land") == LIMITS.land_attempts
    t_land = f.first("land")
    assert len(sent) > 10 and t_land is not None  # it followed before the landing ...
    assert [t for t in sent if t > t_land] == []  # ... and not once the land was sent


def test_a_disconnected_operator_device_lands(panel_scene, pilot):
    """Fault: the gamepad is unplugged (its land button with it)."""

    class Unplugged(Operator):
        def poll(self):
            inp = super().poll()
            inp.connected = time.monotonic() - self.t0 < 1.0
            return inp

    f = fly(panel_scene, pilot, duration=6.0, operator=Unplugged())
    assert "disconnected" in f.summary["reason"]
    assert f.cmds[-1] == "land" and f.first("land") is not None
