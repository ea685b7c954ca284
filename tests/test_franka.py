"""The arm backends: the target gate, measured-state plausibility, the UDP bridge with a
gate on loopback, the MuJoCo dry run against closed-form ramps, and what can honestly be
tested of the franky backend without a robot (its import and failing connections)."""

import itertools
import json
import socket
import sys
import threading
import time

import numpy as np
import pytest

from jaxview.arm import Arm
from jaxview.hw import franka as fr
from jaxview.hw.franka import (
    ArmBackend,
    ArmConnectionError,
    DryRunArm,
    FrankaBridge,
    JointTargetGate,
    StampFreshness,
    call_with_timeout,
)
from jaxview.scene import Scene

Q0 = np.array(Scene.q0)


class FakeClock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm()


@pytest.fixture(scope="module")
def gate(arm) -> JointTargetGate:
    return JointTargetGate.for_arm(arm)


# --------------------------------------------------------------------------- the gate
def test_gate_refuses_unsafe_targets(arm, gate):
    np.testing.assert_allclose(gate.max_step, arm.qd_max * 0.03)  # three 10 ms ticks at the velocity limits
    assert gate.check(Q0 + 0.022, Q0, 0.01) is None  # one IK step: accepted
    assert gate.check(Q0, Q0, 0.0) is None
    spoofed = Q0.copy()
    spoofed[0] += 1.18  # a spoofed state 1.18 rad away from where the arm is
    assert gate.check(Q0, spoofed, 0.01) == fr.JUMP
    assert gate.check(spoofed, Q0, 0.01) == fr.JUMP
    out = Q0.copy()
    out[3] = 0.0  # joint 4's upper limit is -0.0698
    assert gate.check(out, out, 0.01) == fr.LIMITS
    assert gate.check([np.nan] + [0.0] * 6, Q0, 0.01) == fr.NON_FINITE
    assert gate.check(Q0[:6], Q0, 0.01) == fr.SHAPE
    assert gate.check(Q0, None, None) == fr.NO_STATE
    assert gate.check(Q0, Q0, 0.5) == fr.STALE_STATE
    assert gate.check(Q0, Q0, float("nan")) == fr.STALE_STATE
    near = arm.q_max - 0.005
    assert gate.check(near, near, 0.0) is None
    assert JointTargetGate.for_arm(arm, margin=0.01).check(near, near, 0.0) == fr.LIMITS
    with pytest.raises(ValueError):
        JointTargetGate(arm.q_min, arm.q_max, arm.qd_max[:6])


def test_gate_flags_states_faster_than_the_joints(gate):
    assert gate.state_reason(None, Q0, 0.0) is None
    moved = Q0 + gate.qd_max * 0.01  # 10 ms at the velocity limits
    assert gate.state_reason(Q0, moved, 0.01) is None
    jumped = Q0.copy()
    jumped[0] += 1.18
    why = gate.state_reason(Q0, jumped, 0.01)
    assert why and "joint 1 jumped 1.18 rad" in why
    assert gate.state_reason(Q0, jumped, 1.0) is None  # possible in 1 s at 2.175 rad/s
    out = Q0.copy()
    out[5] = -0.5
    assert "outside its limits" in gate.state_reason(None, out, 0.0)
    assert gate.state_reason(None, Q0 * np.nan, 0.0)


# --------------------------------------------------------------------------- the UDP bridge
def _wait(cond, timeout=2.0):
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("timed out")
        time.sleep(0.01)


_BRIDGE_T = itertools.count()


def _send_state(sock, port, q, times=1):
    """``times`` datagrams of ``q``, each with the next bridge stamp (a bridge's first stamp
    is trusted only once it advances: a first state needs two)."""
    for _ in range(times):
        sock.sendto(json.dumps({"t": float(next(_BRIDGE_T)), "q": list(map(float, q))}).encode(), ("127.0.0.1", port))


def test_bridge_with_gate_streams_and_refuses_spoofed_and_stale_states(gate):
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(0.3)
    clock = FakeClock()
    bridge = FrankaBridge(peer.getsockname(), 0, clock=clock, gate=gate)
    try:
        assert isinstance(bridge, ArmBackend)
        assert not bridge.command(Q0) and bridge.refusals[fr.NO_STATE] == 1
        _send_state(peer, bridge.port, Q0, times=2)
        _wait(lambda: bridge.state()[0] is not None)
        q, age = bridge.state()
        np.testing.assert_allclose(q, Q0)
        assert age == 0.0
        assert bridge.command(Q0 + 0.02)
        np.testing.assert_allclose(json.loads(peer.recv(4096))["q_cmd"], Q0 + 0.02)
        assert not bridge.command(Q0 + 0.2) and bridge.refusals[fr.JUMP] == 1
        clock.t += 0.5  # the bridge fell silent: its last state is 0.5 s old
        assert bridge.state()[1] == pytest.approx(0.5)
        assert not bridge.command(Q0) and bridge.refusals[fr.STALE_STATE] == 1
        spoofed = Q0.copy()
        spoofed[0] += 1.18  # arrives 0 s after the last one on our clock
        clock.t -= 0.5
        _send_state(peer, bridge.port, spoofed)
        _wait(lambda: bridge.state()[0] is None)  # state() checks each new measurement
        assert "joint 1 jumped" in bridge.fault and bridge.refusals[fr.IMPLAUSIBLE_STATE] == 1
        assert bridge.state() == (None, None)
        assert not bridge.command(spoofed) and bridge.refusals[fr.FAULT] == 1
        with pytest.raises(socket.timeout):
            peer.recv(4096)  # nothing was sent after the refusals
        bridge.reset()  # a person checked the arm: the next state is trusted afresh
        np.testing.assert_allclose(bridge.state()[0], spoofed)
    finally:
        bridge.close()
        peer.close()


def _send_stamped(sock, port, q, t):
    sock.sendto(json.dumps({"t": t, "q": list(map(float, q))}).encode(), ("127.0.0.1", port))


def test_bridge_state_ages_while_its_stamp_stands_still(gate):
    """A bridge that keeps re-sending a cached state (the same ``t``) is as stale as a silent one."""
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    clock = FakeClock()
    bridge = FrankaBridge(peer.getsockname(), 0, clock=clock, gate=gate)
    try:
        _send_stamped(peer, bridge.port, Q0, 7.0)  # a first stamp: perhaps repeated for an hour already
        _wait(lambda: bridge.rx.accepted == 1)
        assert bridge.state() == (None, None) and not bridge.command(Q0) and bridge.refusals[fr.NO_STATE] == 1
        clock.t += 0.1
        _send_stamped(peer, bridge.port, Q0, 6.9)  # it moved (a bridge restarted its clock): fresh
        _wait(lambda: bridge.state()[0] is not None)
        assert bridge.state()[1] == 0.0 and bridge.command(Q0)
        _send_stamped(peer, bridge.port, Q0, 7.0)
        _wait(lambda: bridge.rx.accepted == 3)
        for _ in range(3):  # 0.3 s of fresh datagrams repeating the bridge's stamp 7.0
            clock.t += 0.1
            before = bridge.rx.accepted
            _send_stamped(peer, bridge.port, Q0, 7.0)
            _wait(lambda before=before: bridge.rx.accepted > before)
        assert bridge.rx.accepted == 6  # datagrams keep arriving, each just now ...
        assert bridge.state()[1] == pytest.approx(0.3)  # ... but the measurement is 0.3 s old
        assert not bridge.command(Q0) and bridge.refusals[fr.STALE_STATE] == 1
        before = bridge.rx.accepted
        _send_stamped(peer, bridge.port, Q0, 7.3)  # the stamp advances again: fresh
        _wait(lambda: bridge.rx.accepted > before)
        assert bridge.state()[1] == 0.0 and bridge.command(Q0)
        before = bridge.rx.accepted
        peer.sendto(json.dumps({"t": "late", "q": Q0.tolist()}).encode(), ("127.0.0.1", bridge.port))
        _wait(lambda: bridge.rejected == 1)  # a stamp that is not a number drops the datagram
        assert bridge.rx.accepted == before
    finally:
        bridge.close()
        peer.close()


def test_bridge_without_stamps_counts_arrivals():
    """``t`` is optional: then every datagram is a new measurement, aged from its arrival."""
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    clock = FakeClock()
    bridge = FrankaBridge(peer.getsockname(), 0, clock=clock)
    try:
        for _ in range(2):
            before = bridge.rx.accepted
            peer.sendto(json.dumps({"q": Q0.tolist()}).encode(), ("127.0.0.1", bridge.port))
            _wait(lambda before=before: bridge.rx.accepted > before)
            np.testing.assert_allclose(bridge.state()[0], Q0)
            assert bridge.state()[1] == 0.0
            clock.t += 0.5
        assert bridge.state()[1] == pytest.approx(0.5)
    finally:
        bridge.close()
        peer.close()


def test_bridge_accepts_states_only_from_its_peer_when_asked():
    import inspect

    from jaxview.hw.udp import LatestDatagram

    robot, stranger = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    robot.bind(("127.0.0.1", 0))
    if "peer" not in inspect.signature(LatestDatagram).parameters:
        with pytest.raises(TypeError, match="peer"):
            FrankaBridge(robot.getsockname(), 0, peer=robot.getsockname())
        return
    bridge = FrankaBridge(robot.getsockname(), 0, peer=robot.getsockname())
    try:
        _send_state(stranger, bridge.port, Q0 + 0.1)
        _send_state(robot, bridge.port, Q0, times=2)
        _wait(lambda: bridge.state()[0] is not None and bridge.rejected == 1)
        np.testing.assert_allclose(bridge.state()[0], Q0)
    finally:
        bridge.close()
        robot.close()
        stranger.close()


# --------------------------------------------------------------------------- the dry run
def test_dry_run_ramps_at_the_velocity_limits(arm):
    clock = FakeClock(0.0)
    sim = DryRunArm(Q0, arm, JointTargetGate.for_arm(arm, factor=100.0), clock)  # allow far targets
    assert isinstance(sim, ArmBackend)
    delta = np.array([0.5, -0.3, 0.8, -0.4, 1.0, 0.6, -1.2])
    assert sim.command(Q0 + delta)
    for t in (0.05, 0.1, 0.25, 0.4, 0.6):
        clock.t = t
        q, age = sim.state()
        expected = Q0 + np.sign(delta) * np.minimum(np.abs(delta), arm.qd_max * t)
        np.testing.assert_allclose(q, expected, atol=1e-12)
        assert age == 0.0


def test_dry_run_follows_a_100hz_stream_through_the_default_gate(arm, gate):
    clock = FakeClock(0.0)
    sim = DryRunArm(Q0, arm, gate, clock)
    step = np.zeros(7)
    step[0] = 0.022  # the IK's per-tick bound: 2.2 rad/s, above joint 1's 2.175 rad/s
    for _ in range(50):
        q, _ = sim.state()
        assert sim.command(q + step)
        clock.t += 0.01
    q, _ = sim.state()
    np.testing.assert_allclose(q[0], Q0[0] + 50 * 2.175 * 0.01, atol=1e-12)  # velocity-limited
    np.testing.assert_allclose(q[1:], Q0[1:])
    assert not sim.refusals
    np.testing.assert_allclose(sim.ee_position(), arm.mujoco_keypoints(q)[-1], atol=1e-12)


def test_dry_run_never_leaves_the_joint_limits(arm, rng):
    clock = FakeClock(0.0)
    start = arm.q_max - 0.03
    sim = DryRunArm(start, arm, JointTargetGate.for_arm(arm, factor=100.0), clock)
    assert sim.command(arm.q_max)
    clock.t = 10.0  # a long gap: the ramp ends on the limit, not past it
    q, _ = sim.state()
    np.testing.assert_array_equal(q, arm.q_max)
    beyond = arm.q_max + 0.01
    assert not sim.command(beyond) and sim.refusals[fr.LIMITS] == 1
    clock.t = 20.0
    np.testing.assert_array_equal(sim.state()[0], arm.q_max)
    for _ in range(300):  # random targets near the limits, random tick lengths
        q, _ = sim.state()
        target = np.clip(q + rng.uniform(-0.07, 0.07, 7), arm.q_min - 0.02, arm.q_max + 0.02)
        sim.command(target)
        clock.t += rng.uniform(0.0, 0.05)
        q = sim.data.qpos[:7]
        assert np.all(q >= arm.q_min) and np.all(q <= arm.q_max)
    assert sim.refusals[fr.LIMITS] > 1
    with pytest.raises(Exception, match="outside its limits"):
        DryRunArm(arm.q_max + 0.1, arm)


# --------------------------------------------------------------------------- franky and its helpers
def test_connect_helper_and_stamp_freshness():
    assert call_with_timeout(lambda: 3, 1.0, "x") == 3
    with pytest.raises(KeyError):
        call_with_timeout(lambda: {}["k"], 1.0, "x")
    release = threading.Event()
    t0 = time.monotonic()
    with pytest.raises(ArmConnectionError, match="no answer within 0.2 s") as err:
        call_with_timeout(lambda: release.wait(5), 0.2, "slow")
    assert time.monotonic() - t0 < 1.0
    release.set()
    err.value.worker.join(2.0)
    assert not err.value.worker.is_alive()
    f = StampFreshness()
    assert f.observe(1.0, 10.0) is None  # a first stamp may have been repeated for an hour: not yet trusted
    assert f.observe(1.0, 10.5) is None
    assert f.observe(1.001, 10.6) == 10.6  # it advanced: fresh
    assert f.observe(1.001, 11.0) == 10.6  # the robot's stamp stalled: the state ages
    assert f.observe(1.002, 11.1) == 11.1


def test_franky_backend_says_how_to_install_it(monkeypatch, gate):
    monkeypatch.setitem(sys.modules, "franky", None)
    with pytest.raises(ImportError, match="pip install franky-control"):
        fr.FrankyArm("127.0.0.1", gate)


FCI_PORT = 1337  # libfranka's fixed command port


def test_franky_connection_failures_are_clear_and_bounded(gate):
    franky = pytest.importorskip("franky", reason="franky-control is not installed")
    assert hasattr(franky, "Robot") and hasattr(franky, "JointMotion")
    t0 = time.monotonic()
    with pytest.raises(ArmConnectionError, match=r"127\.77\.0\.2.*refused"):
        fr.FrankyArm("127.77.0.2", gate, connect_timeout_s=5.0)  # nothing listens there
    assert time.monotonic() - t0 < 5.0
    silent = socket.socket()  # accepts the TCP connection (backlog) and never answers
    try:
        silent.bind(("127.77.0.1", FCI_PORT))
    except OSError as exc:
        silent.close()
        pytest.skip(f"cannot listen on 127.77.0.1:{FCI_PORT}: {exc}")
    silent.listen(1)
    t0 = time.monotonic()
    try:
        with pytest.raises(ArmConnectionError, match="no answer within 0.5 s") as err:
            fr.FrankyArm("127.77.0.1", gate, connect_timeout_s=0.5, realtime=False)
        assert time.monotonic() - t0 < 2.0
    finally:
        silent.close()  # resets the pending connection: libfranka's connect thread ends
    err.value.worker.join(5.0)
    assert not err.value.worker.is_alive()


# --------------------------------------------------------------------------- the hardware YAML
def test_hardware_config_needs_the_arms_host_and_bounds_its_timeouts():
    """Fault: ``franka: {kind: bridge}`` was accepted with host None: the first command raised
    TypeError deep in the bridge, and with no peer it trusted joint states from any sender.
    And ``tello.response_timeout_s: 1e9`` passed: djitellopy would wait that long on a silent drone."""
    from jaxview.hw.config import FrankaSection, HardwareConfig, HardwareConfigError

    for kind in ("bridge", "libfranka"):
        needs_host = f"lab.yaml: franka: field franka.host is required for kind {kind}"
        with pytest.raises(HardwareConfigError, match=needs_host):
            HardwareConfig.from_dict({"franka": {"kind": kind}}, "lab.yaml")
        with pytest.raises(HardwareConfigError, match="franka.host"):
            HardwareConfig().replace(franka=FrankaSection(kind=kind)).checked("the command line")
    hw = HardwareConfig.from_dict({"franka": {"kind": "bridge", "host": "172.16.0.2"}})
    assert (hw.franka.host, hw.franka.port) == ("172.16.0.2", 5006)
    assert HardwareConfig.from_dict({"franka": {"kind": "dry_run"}}).franka.host is None  # needs none
    for doc, field in (
        ({"tello": {"response_timeout_s": 1e9}}, "response_timeout_s"),
        ({"tello": {"response_timeout_s": 0}}, "response_timeout_s"),
        ({"duration_s": 1e9}, "duration_s"),
        ({"mocap": {"rigid_body": 2**40}}, "rigid_body"),
        ({"operator": {"port": 70000}}, "port"),
    ):
        with pytest.raises(HardwareConfigError, match=rf"field '{field}' must be"):
            HardwareConfig.from_dict(doc, "lab.yaml")
    assert HardwareConfig.from_dict({"tello": {"response_timeout_s": 10}}).tello.response_timeout_s == 10.0
