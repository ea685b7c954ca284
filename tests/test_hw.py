"""Hardware shells against real peers: UDP mocap and Franka bridge on loopback, and
djitellopy talking the Tello SDK protocol to a stand-in drone at the Tello's own
address inside a network namespace made for the test."""

import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from helpers import reset_pilot
from jaxview.hw.franka import FrankaBridge
from jaxview.hw.mocap import UdpPoseReceiver, parse_pose
from jaxview.hw.safety import Action, FrozenPose, Health, SafetyLimits, Supervisor

# one worker flies every Tello test: djitellopy binds the fixed UDP ports 8890 and 11111
pytestmark = pytest.mark.xdist_group("tello")


def test_frozen_pose_sums_the_travel_the_rc_commanded_while_the_pose_stood_still():
    frozen = FrozenPose(limit_m=0.1, rc_per_mps=(100.0, 50.0))
    pose, ticks = [1.0, 2.0, 1.0, 0.5], np.arange(0, 5, 0.01)
    assert not any(frozen.observe(pose, [0, 0, 0, 40], t) for t in ticks)  # hovering (yaw only): no travel
    assert frozen.travel_m == 0.0
    settled = [3, 4, 0, 0]  # rc 5 in all: 0.05 m/s, so 0.1 m takes 2 s
    trips = [t for t in np.arange(5, 8, 0.01) if frozen.observe(pose, settled, t)]
    assert trips[0] == pytest.approx(7.0, abs=0.011)
    assert not frozen.observe(np.add(pose, [1e-7, 0, 0, 0]), settled, 8.0)  # a live pose moves: the sum restarts
    assert frozen.travel_m == 0.0
    climb = [0, 0, 10, 0]  # 10 of 50 per m/s vertically: 0.2 m/s, 0.1 m in 0.5 s
    trips = [t for t in np.arange(8.01, 9, 0.01) if frozen.observe(np.add(pose, [1e-7, 0, 0, 0]), climb, t)]
    assert trips[0] == pytest.approx(8.5, abs=0.011)
    stalled = FrozenPose(limit_m=0.1)
    stalled.observe(pose, [0, 100, 0, 0], 0.0)
    assert not stalled.observe(pose, [0, 100, 0, 0], 10.0)  # a stalled loop's gap counts one tick (0.05 s) only
    assert not stalled.observe(None, [0, 100, 0, 0], 10.01)  # no pose: the age checks' business
    with pytest.raises(ValueError, match="pose_frozen_m"):
        SafetyLimits(pose_frozen_m=5.0)  # at most 1 m: a huge limit would switch the check off


def test_frozen_pose_trips_on_still_time_whatever_the_rc():
    """A freeze while the drone holds its view at rc 0 commands no travel; ``limit_s`` catches it."""
    frozen = FrozenPose(limit_m=0.1, limit_s=1.0)
    pose, ticks = [1.0, 2.0, 1.0, 0.5], np.arange(0, 2, 0.01)
    trip = next(t for t in ticks if frozen.observe(pose, [0, 0, 0, 0], t))
    assert trip == pytest.approx(1.0, abs=0.011) and frozen.travel_m == 0.0
    assert "stood still for 1.0" in frozen.describe()
    live = FrozenPose(limit_m=0.1, limit_s=1.0)  # a live stream's noise restarts the count every frame
    rng = np.random.default_rng(0)
    assert not any(live.observe(np.add(pose, rng.normal(0, 2e-4, 4)), [0, 0, 0, 0], t) for t in ticks)
    stalled = FrozenPose(limit_m=0.1, limit_s=1.0)
    stalled.observe(pose, [0, 0, 0, 0], 0.0)
    assert not stalled.observe(pose, [0, 0, 0, 0], 10.0)  # a stalled loop's gap counts one tick (0.05 s) only
    with pytest.raises(ValueError, match="pose_frozen_s"):
        SafetyLimits(pose_frozen_s=60.0)  # at most 5 s
    # a stale pose (its stamp already too old) repeats by nature: the age limits' case, which may be
    # set longer (pose_land_s up to 5 s) and must not be cut short by this rule (found by a review)
    stale = FrozenPose(limit_m=0.1, limit_s=1.0)
    assert not any(stale.observe(pose, [0, 0, 0, 0], t, fresh=False) for t in ticks)
    assert stale.still_s == 0.0


def test_supervisor_fails_safe():
    lim = SafetyLimits()
    fresh = dict(command_age=0.01, command_ok=True, pose=np.array([0, 0, 1.0, 0]), pose_age=0.01, drone_state_age=0.05)
    fresh["battery_pct"] = 80.0
    s = Supervisor(lim, geofence=((-1, -1, 0), (1, 1, 2)))
    assert s.decide(Health(**fresh)) is Action.TRACK
    assert s.decide(Health(**{**fresh, "command_ok": False})) is Action.HOVER  # a held / NaN command
    assert s.decide(Health(**{**fresh, "command_age": 0.2})) is Action.HOVER  # a stalled planner: hover first
    assert s.decide(Health(**{**fresh, "pose_age": 0.5})) is Action.HOVER  # stale mocap: hover first
    assert s.decide(Health(**fresh)) is Action.TRACK  # fresh again
    assert s.decide(Health(**{**fresh, "pose_age": 1.5})) is Action.LAND  # stale for too long: land
    assert s.decide(Health(**fresh)) is Action.LAND and "old" in s.reason  # landing is final
    assert [e[1] for e in s.events] == ["track", "hover", "track", "land"]
    cases = {
        "answering": {"drone_state_age": 0.6},
        "state packets: none": {"drone_state_age": None},
        "no motion-capture": {"pose_age": None},
        "stalled": {"command_age": 1.2},
        "operator": {"land_requested": True},
        "fault: plan thread": {"faults": ("plan thread: ValueError()",)},
        "geofence": {"pose": np.array([1.5, 0, 1.0, 0])},
        "battery": {"battery_pct": 14.0},
        "no battery reading": {"battery_pct": None},
        "no usable planner command": {"command_ok": False, "usable_command_age": 1.5},
        "not reaching the drone": {"rc_age": 0.6},
        "unusable health reading pose_age": {"pose_age": float("nan")},
        "unusable health reading command_age": {"command_age": -100.0},
        "unusable health reading battery_pct": {"battery_pct": float("nan")},
        "unusable health reading drone_state_age": {"drone_state_age": float("inf")},
        "unusable mocap pose": {"pose": np.array([np.nan, 0, 1.0, 0])},
    }
    for why, change in cases.items():
        s = Supervisor(lim, geofence=((-1, -1, 0), (1, 1, 2)))
        assert s.decide(Health(**{**fresh, **change})) is Action.LAND and why in s.reason, why
    # a hover without a break lands after hover_land_s; a tick of tracking starts the count again
    s = Supervisor(lim)
    slow = Health(**{**fresh, "command_age": 0.5})  # between the hover (0.1 s) and land (1 s) limits
    assert [s.decide(slow, now=t) for t in (10.0, 11.0, 12.0, 13.0)] == [Action.HOVER] * 4
    assert s.decide(Health(**fresh), now=13.5) is Action.TRACK
    assert [s.decide(slow, now=t) for t in (14.0, 16.0, 17.0)] == [Action.HOVER] * 3
    assert s.decide(slow, now=17.1) is Action.LAND and "hovering for 3.1 s" in s.reason
    inside_margin = Supervisor(lim, geofence=((-1, -1, 0), (1, 1, 2)))
    assert inside_margin.decide(Health(**{**fresh, "pose": np.array([1.2, 0, 1, 0])})) is Action.TRACK
    with pytest.raises(ValueError, match="below its land"):
        SafetyLimits(command_hover_s=2.0)
    with pytest.raises(ValueError, match="positive"):
        SafetyLimits(pose_land_s=float("nan"))
    with pytest.raises(ValueError, match="positive"):
        SafetyLimits(land_attempts=True)
    # a huge limit would switch its fail-safe off (a land timeout of 1e9 s never re-sends the land)
    for field, value in (("land_timeout_s", 1e9), ("drone_silent_s", 1e6), ("geofence_margin_m", 1e6)):
        with pytest.raises(ValueError, match="at most"):
            SafetyLimits(**{field: value})
    # each within its own bound, the landing's retries together at most LAND_BUDGET_MAX_S (was 50 min)
    with pytest.raises(ValueError, match=r"land_attempts x land_timeout_s must be at most 120 s, got 100 x 30\.0 s"):
        SafetyLimits(land_attempts=100, land_timeout_s=30.0)
    assert SafetyLimits(land_attempts=40, land_timeout_s=3.0).land_attempts == 40  # 120 s: allowed
    with pytest.raises(ValueError, match="whole number"):
        SafetyLimits(land_attempts=2.5)


def test_driver_rc_age_counts_from_the_last_rc_that_left():
    """`TelloDriver.rc_age`: None before any rc; the time since the newest rc written without
    an error (since the first try when none was); one log line per run of failures."""
    from jaxview.hw.tello import TelloDriver

    class Stub:
        fail = False
        sent = []

        def get_current_state(self):
            return {"bat": 80}

        def send_command_without_return(self, cmd):
            if self.fail:
                raise OSError("down")
            self.sent.append(cmd)

    now = [0.0]
    stub = Stub()
    driver = TelloDriver(tello=stub, clock=lambda: now[0])
    assert driver.rc_age() is None
    assert driver.send((10, 0, 0, 0)) and driver.rc_age() == 0.0
    now[0] = 0.3
    assert driver.rc_age() == pytest.approx(0.3)
    stub.fail = True
    assert not driver.send((10, 0, 0, 0)) and not driver.send((10, 0, 0, 0))
    now[0] = 1.0
    assert driver.rc_age() == pytest.approx(1.0) and driver.failed_rc == 2
    stub.fail = False
    assert driver.send((0, 0, 0, 0)) and driver.rc_age() == 0.0 and driver.ok
    never = TelloDriver(tello=type("S", (Stub,), {"fail": True})(), clock=lambda: now[0])
    never.send((0, 0, 0, 0))
    now[0] = 2.0
    assert never.rc_age() == pytest.approx(1.0)  # since the first try


def test_mocap_receiver_keeps_valid_poses_only():
    rx = UdpPoseReceiver(0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert rx.latest() == (None, None)
        tx.sendto(json.dumps({"t": 0, "pose": [1, 2, 3, 0.5]}).encode(), ("127.0.0.1", rx.port))
        for bad in (b"garbage", json.dumps({"pose": [1, 2, 3]}).encode(), b'{"pose": [NaN, 0, 0, 0]}'):
            tx.sendto(bad, ("127.0.0.1", rx.port))
        time.sleep(0.3)
        pose, age = rx.latest()
        assert pose == [1, 2, 3, 0.5] and 0 <= age < 1.0 and rx.rejected == 3
        time.sleep(0.2)
        assert rx.latest()[1] > age  # the age keeps growing: staleness is visible
    finally:
        rx.close()
        tx.close()
    assert parse_pose(b'{"pose": [0, 0, 0, Infinity]}') is None


def test_franka_bridge_round_trip_and_refusals():
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(1.0)
    lo, hi = -np.ones(7), np.ones(7)
    bridge = FrankaBridge(peer.getsockname(), 0, lo, hi)
    try:
        peer.sendto(json.dumps({"q": [0.1] * 7}).encode(), ("127.0.0.1", bridge.port))
        peer.sendto(b'{"q": [1, 2]}', ("127.0.0.1", bridge.port))
        time.sleep(0.3)
        q, age = bridge.state()
        np.testing.assert_allclose(q, 0.1)
        assert 0 <= age < 1.0
        assert bridge.rejected == 1
        assert bridge.command(np.full(7, 0.2))
        assert json.loads(peer.recv(4096).decode())["q_cmd"] == [0.2] * 7
        assert not bridge.command(np.full(7, 2.0))  # outside the limits: refused, nothing sent
        assert not bridge.command([np.nan] * 7)
        with pytest.raises(socket.timeout):
            peer.recv(4096)
    finally:
        bridge.close()
        peer.close()


# --------------------------------------------------------------------------- the Tello protocol
TELLO_IP, HOST_IP = "192.168.10.1", "192.168.10.2"


def _ip(*args, ns=None):
    cmd = ["ip", "netns", "exec", ns, "ip", *args] if ns else ["ip", *args]
    subprocess.run(cmd, check=True, capture_output=True)


def _can_make_namespaces() -> str | None:
    """Why network-namespace tests cannot run here, or None when they can."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2's ip is not installed"
    return None


@pytest.fixture
def tello_netns(tmp_path):
    """A network namespace holding the Tello's address, with a veth link to this one."""
    why = _can_make_namespaces()
    if why:
        pytest.skip(why)
    tag = str(os.getpid() % 100000)
    ns, host_if, ns_if = f"jvtello{tag}", f"jvh{tag}", f"jvt{tag}"
    _ip("netns", "add", ns)
    try:
        _ip("link", "add", host_if, "type", "veth", "peer", "name", ns_if)
        _ip("link", "set", ns_if, "netns", ns)
        _ip("addr", "add", f"{HOST_IP}/24", "dev", host_if)
        _ip("link", "set", host_if, "up")
        _ip("addr", "add", f"{TELLO_IP}/24", "dev", ns_if, ns=ns)
        _ip("link", "set", ns_if, "up", ns=ns)
        _ip("link", "set", "lo", "up", ns=ns)
        procs = []

        def start(*extra):
            logfile = tmp_path / f"tello{len(procs)}.jsonl"
            p = subprocess.Popen(
                [
                    "ip",
                    "netns",
                    "exec",
                    ns,
                    sys.executable,
                    "-m",
                    "jaxview.hw.fake_tello",
                    "--log",
                    str(logfile),
                    "--lifetime",
                    "60",
                    *extra,
                ]
            )
            procs.append(p)
            deadline = time.monotonic() + 15.0  # the stand-in opens its log once its socket is bound
            while not logfile.exists() and time.monotonic() < deadline and p.poll() is None:
                time.sleep(0.05)
            assert logfile.exists(), "the stand-in Tello did not start"
            return logfile

        yield start
    finally:
        for p in locals().get("procs", []):
            p.kill()
            p.wait()
        subprocess.run(["ip", "link", "del", host_if], capture_output=True)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def read_log(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


class MocapSender:
    """Streams a pose at 100 Hz to a receiver until stopped, with a live system's jitter (0.2 mm,
    0.2 mrad): a bitwise constant pose under a flying rc is the frozen-pose fault, and lands."""

    def __init__(self, port, pose, stop_after=None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port, self.pose, self.stop_after = port, pose, stop_after
        self.rng = np.random.default_rng(0)
        self.done = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        t0 = time.monotonic()
        while not self.done.is_set():
            if self.stop_after is None or time.monotonic() - t0 < self.stop_after:  # set to 0.0: silent
                pose = (np.asarray(self.pose, float) + self.rng.normal(0.0, 2e-4, 4)).tolist()
                self.sock.sendto(json.dumps({"t": time.monotonic(), "pose": pose}).encode(), ("127.0.0.1", self.port))
            time.sleep(0.01)

    def close(self):
        self.done.set()
        self.thread.join()
        self.sock.close()


def _hardware_run(panel_scene, pilot, mocap_stop_after=None, duration=4.0, log=None):
    """Run the hardware loop; with mocap_stop_after, the mocap falls silent that long after takeoff."""
    from jaxview.hw.run import HardwareRun
    from jaxview.hw.tello import TelloDriver

    mocap = UdpPoseReceiver(0)
    sender = MocapSender(mocap.port, list(panel_scene.drone_start))
    if mocap_stop_after is not None:

        def silence_after_takeoff():
            while not (log.exists() and "takeoff" in log.read_text()):
                time.sleep(0.02)
            time.sleep(mocap_stop_after)
            sender.stop_after = 0.0

        threading.Thread(target=silence_after_takeoff, daemon=True).start()
    try:
        reset_pilot(pilot)
        run = HardwareRun(panel_scene, TelloDriver(TELLO_IP, response_timeout_s=1.0), mocap, pilot=pilot)
        return run.run(duration)
    finally:
        sender.close()
        mocap.close()


def test_djitellopy_flies_the_loop_and_lands(tello_netns, panel_scene, flight_pilot):
    log = tello_netns()
    result = _hardware_run(panel_scene, flight_pilot)
    cmds = [e["cmd"] for e in read_log(log)]
    assert cmds[0] == "command" and "takeoff" in cmds
    rcs = [c for c in cmds if c.startswith("rc ")]
    assert len(rcs) > 100  # ~120 Hz for a few seconds
    assert all(len(c.split()) == 5 and all(-100 <= int(v) <= 100 for v in c.split()[1:]) for c in rcs)
    assert cmds[-1] == "land" and cmds.index("takeoff") < cmds.index("land")
    assert result["plan"] > 100 and result["search"] >= 5


def test_stale_mocap_hovers_then_lands(tello_netns, panel_scene, flight_pilot):
    log = tello_netns()
    result = _hardware_run(panel_scene, flight_pilot, mocap_stop_after=1.0, duration=10.0, log=log)
    entries = read_log(log)
    cmds = [e["cmd"] for e in entries]
    assert "land" in cmds
    t_land = next(e["t"] for e in entries if e["cmd"] == "land")
    t_takeoff = next(e["t"] for e in entries if e["cmd"] == "takeoff")
    assert t_land - t_takeoff < 6.0  # landed on its own, well before the 10 s run ended
    before_land = [c for c in cmds[: cmds.index("land")] if c.startswith("rc ")]
    assert before_land[-1] == "rc 0 0 0 0"  # hovering when it decided to land
    assert result["hover"] > 0 and "old" in result["reason"]


def test_drone_that_stops_answering_is_landed_without_a_crash(tello_netns, panel_scene):
    from jaxview.hw.tello import TelloDriver

    log = tello_netns("--silent-after", "2.0")
    drone = TelloDriver(TELLO_IP, response_timeout_s=0.5)
    drone.connect()
    drone.takeoff()
    time.sleep(2.5)
    assert drone.hover()  # rc commands are fire-and-forget: still "sent"
    assert drone.land(attempts=2) is False  # no acknowledgement: reported, not raised
    cmds = [e["cmd"] for e in read_log(log)]
    assert cmds.count("land") >= 1 and "takeoff" in cmds
