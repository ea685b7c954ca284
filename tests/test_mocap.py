"""Motion-capture input: the pose gate and the capture clock alone, the calibration
files, and both receivers (UDP JSON, OptiTrack NatNet) against real senders on
loopback. The NatNet server here speaks the protocol byte for byte (NAT_CONNECT ->
NAT_SERVERINFO handshake, FrameOfData packets of NatNet 3.0 and 4.1 built with
struct, unicast keep-alives, multicast to a group on lo with TTL 0)."""

import importlib.util
import json
import math
import socket
import struct
import threading
import time

import numpy as np
import pytest

from jaxview.hw.gating import CaptureGate, ClockOffset, PoseGate
from jaxview.hw.mocap import UdpPoseReceiver, parse_pose, parse_stamped_pose
from jaxview.hw.natnet import (
    Y_UP_TO_Z_UP,
    CalibrationError,
    NatNetPoseReceiver,
    calibration_from,
    load_calibration,
    parse_frame,
    parse_server_info,
)
from jaxview.hw.udp import LatestDatagram, Rejected, json_object

needs_natnet = pytest.mark.skipif(importlib.util.find_spec("natnet") is None, reason="natnet (the hw extra) missing")

FOREIGN_IP = "127.0.0.2"  # also loopback on Linux: a second sender with another address
BOX = {"workspace_min": (-2.0, -2.0, 0.0), "workspace_max": (2.0, 2.0, 2.0)}


def wait_until(condition, timeout=2.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


def udp_socket(host="127.0.0.1"):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    return s


# =============================================================================== PoseGate
def test_gate_refuses_non_finite_outside_and_replays():
    g = PoseGate(**BOX)
    assert g.check([0, 0, 1, 0], 0.0) is None
    assert g.check([math.nan, 0, 1, 0], 0.1) == "non-finite pose"
    assert g.check([0, 0, 1, math.inf], 0.1) == "non-finite pose"
    assert g.check([0, 0, 1], 0.1) == "not a pose"
    assert g.check([0, 0, 1, 0], math.nan) == "non-finite capture time"
    assert g.check([0, 0, 1.01, 0], 0.01) is None  # confirms the anchor
    assert g.check([2.6, 0, 1, 0], 0.02) == "outside workspace"  # beyond max + 0.5 m margin
    assert g.check([0, 0, -0.6, 0], 0.02) == "outside workspace"
    assert g.check([0, 0, 1.01, 0], 0.01) == "replay"  # the same capture time again
    assert g.check([0, 0, 1.0, 0], 0.005) == "replay"  # an older one
    assert g.check([0, 0, 1, 0], 10.0, t_now=9.0) == "future timestamp"
    assert g.anchor.t == 0.01
    with pytest.raises(ValueError, match="below"):
        PoseGate(workspace_min=(0, 0, 0), workspace_max=(0, 1, 1))
    with pytest.raises(ValueError, match="both"):
        PoseGate(workspace_min=(0, 0, 0))


def test_gate_speed_and_yaw_rate_limits():
    g = PoseGate(max_speed_mps=3.0, position_noise_m=0.05, max_yaw_rate_rps=3.5, yaw_noise_rad=0.1)
    assert g.check([0, 0, 1, 0], 0.0) is None
    assert g.check([0.2, 0, 1, 0], 0.1) is None  # 2 m/s: flyable
    assert g.check([0.6, 0, 1, 0], 0.2) == "jump"  # 0.4 m in 0.1 s: 4 m/s
    assert g.check([0.2, 0, 1, 0.5], 0.2) == "jump"  # 0.5 rad in 0.1 s
    assert g.check([0.2, 0, 1, math.pi - 0.01], 0.15) == "jump"
    assert g.check([0.2, 0, 1, 0.3], 0.2) is None  # 3 rad/s
    assert g.anchor.pose == (0.2, 0, 1, 0.3)  # refused poses never became the anchor
    g = PoseGate()
    assert g.check([0, 0, 1, math.pi - 0.05], 0.0) is None
    assert g.check([0, 0, 1, -math.pi + 0.05], 0.01) is None  # through +-pi: 0.1 rad, not a 2 pi turn


def test_gate_one_bad_pose_is_refused_and_never_becomes_the_anchor():
    g = PoseGate()
    for i in range(3):
        assert g.check([0.01 * i, 0, 1, 0], 0.01 * i) is None
    assert g.check([1.5, 0, 1, 0], 0.03) == "jump"  # a mislabelled frame
    assert g.check([0.03, 0, 1, 0], 0.04) is None  # the true pose goes on


def test_gate_reanchors_after_a_gap_only_on_agreeing_poses():
    g = PoseGate(confirm=3)
    assert g.check([0, 0, 1, 0], 0.0) is None
    assert g.check([0, 0, 1, 0], 0.01) is None
    # a 2 s dropout; the drone has moved 1.5 m. One stray pose cannot take over ...
    assert g.check([-1.8, 1.8, 0.3, 2.0], 2.0) == "unconfirmed after a gap"
    assert g.check([1.5, 0, 1, 0], 2.01) == "unconfirmed after a gap"  # disagrees with the stray: a new chain
    assert g.check([1.51, 0, 1, 0], 2.02) == "unconfirmed after a gap"
    assert g.anchor.t == 0.01
    assert g.check([1.52, 0, 1, 0], 2.03) is None  # three agreeing poses: re-anchored at the last
    assert g.anchor.pose[0] == pytest.approx(1.52) and g.confirmed
    assert g.check([1.53, 0, 1, 0], 2.04) is None
    assert g.check([0, 0, 1, 0], 2.05) == "jump"  # the old place is now a jump


def test_gate_a_persistent_offset_is_refused_for_good():
    """The tracked position moves 1.2 m and stays (a rigid body swapped onto other markers), poses
    arriving all the while. Found by a fault hunt: the anchor's reach, growing at 3 m/s, let it in
    after 0.4 s and the drone flew on it. Now the reach grows at burst_speed_mps while poses are
    refused, and once they have been refused for reanchor_after_s, every pose is refused for good."""
    g = PoseGate(confirm=3, reanchor_after_s=0.5)
    for i in range(3):
        assert g.check([0.01 * i, 0, 1, 0], 0.01 * i) is None
    reasons = [g.check([1.2 + 0.001 * i, 0, 1, 0], 0.03 + 0.01 * i) for i in range(200)]
    assert set(reasons[:49]) == {"jump"}  # within reanchor_after_s of the anchor (t = 0.02 s)
    assert set(reasons[50:]) == {"persistent jump"}
    assert g.anchor.pose == (0.02, 0, 1, 0)
    assert g.check([0.021, 0, 1, 0], 2.5) == "persistent jump"  # even the old place: stale until landed


def test_gate_a_burst_of_wrong_solves_does_not_lock_out_the_true_poses():
    """A 0.2 s burst of wrong solves while the drone flies on at 0.4 m/s, then its true poses:
    accepted again (reviewed: a first version refused everything after ten jumps)."""
    g = PoseGate()
    t, x = 0.0, 0.0
    for _ in range(10):
        assert g.check([x, 0, 1, 0], t) is None
        t, x = t + 0.01, x + 0.004
    for _ in range(20):
        assert g.check([x + 1.5, 0, 1, 0], t) == "jump"
        t, x = t + 0.01, x + 0.004
    assert g.check([x, 0, 1, 0], t) is None and g.jumps == 0


def test_gate_first_pose_is_provisional():
    g = PoseGate(confirm=3)
    assert g.check([1.9, 1.9, 1.9, 0], 0.0) is None  # a bad first pose is served at once ...
    assert not g.confirmed
    reasons = [g.check([0, 0, 1 + 0.001 * i, 0], 0.01 * (i + 1)) for i in range(3)]
    assert reasons == ["disagrees with the first pose"] * 2 + [None]  # ... but cannot lock out the truth
    assert g.anchor.pose[2] == pytest.approx(1.002) and g.confirmed


# =============================================================================== ClockOffset
def test_clock_offset_is_a_min_filter_that_refuses_the_future():
    c = ClockOffset(max_lead_s=0.02, drift=2e-4, confirm=3)
    assert c.observe(100.0, 5.30) is None  # first datagram: 0.3 s slow, say
    assert c.offset == pytest.approx(-94.70)
    assert c.observe(100.1, 5.39) is None  # 10 ms faster: within the lead, the offset drops
    assert c.offset == pytest.approx(-94.71)
    assert c.observe(100.2, 5.60) is None  # a slow one does not raise it
    assert c.offset == pytest.approx(-94.71, abs=1e-4)
    assert c.to_local(100.2) == pytest.approx(5.49, abs=1e-4)  # 0.11 s old on arrival
    assert c.observe(150.0, 5.7) == "future timestamp"  # one bad time stamp cannot drag it down
    assert c.observe(100.3, 5.71) is None
    assert c.offset == pytest.approx(-94.71, abs=1e-4)


def test_clock_offset_reanchors_on_agreeing_future_datagrams_and_creeps_slowly():
    c = ClockOffset(max_lead_s=0.02, drift=2e-4, confirm=3)
    c.observe(1.0, 11.5)  # the first datagram was 0.5 s late: true offset 10.0
    reasons = [c.observe(1.0 + 0.1 * i, 11.0 + 0.1 * i + 0.001 * i) for i in range(1, 4)]
    assert reasons == ["future timestamp", "future timestamp", None]
    assert c.offset == pytest.approx(10.001)
    # no faster datagram for 100 s: the estimate may rise by drift only (a stale sender stays stale)
    assert c.estimate(11.303 + 100.0) - c.offset == pytest.approx(0.02)


def test_capture_gate_future_datagram_does_not_reach_the_gate():
    cg = CaptureGate(PoseGate(), ClockOffset())
    assert cg.check([0, 0, 1, 0], 0.0, 50.0) is None
    assert cg.check([0, 0, 1, 0], 30.0, 50.01) == "future timestamp"
    assert cg.gate.anchor.t == 0.0  # not a replay lock-out for the true times that follow
    assert cg.check([0, 0, 1, 0], 0.01, 50.011) is None
    assert cg.to_local(0.01) == pytest.approx(50.01)


# =============================================================================== JSON parsing
def test_json_parsing_refuses_the_thread_killers():
    for killer, reason in [
        (b"[" * 2000 + b"]" * 2000, "nested too deeply"),  # json.loads: RecursionError
        (b'{"t": 1, "pose": [' + b"9" * 400 + b", 0, 0, 0]}", "integer too long"),  # float(): OverflowError
        (b'{"t": ' + b"1" * 5000 + b', "pose": [0, 0, 0, 0]}', "integer too long"),  # int(): digit limit
        (b"\xff\xfe", "not UTF-8"),
        (b"[1, 2]", "not a JSON object"),
    ]:
        with pytest.raises(Rejected) as exc:
            parse_stamped_pose(killer)
        assert exc.value.reason == reason
    for bad in (b'{"t": 1, "pose": [1e999, 0, 0, 0]}', b'{"t": 1, "pose": [' + b"9" * 400 + b".0, 0, 0, 0]}"):
        with pytest.raises(Rejected, match="not finite"):
            parse_stamped_pose(bad)
    with pytest.raises(Rejected, match="not a number"):
        parse_stamped_pose(b'{"t": true, "pose": [0, 0, 0, 0]}')
    with pytest.raises(Rejected, match="not a number"):
        parse_stamped_pose(b'{"t": 1, "pose": ["1", 0, 0, 0]}')
    with pytest.raises(Rejected, match="no capture time"):
        parse_stamped_pose(b'{"pose": [0, 0, 0, 0]}')
    assert parse_stamped_pose(b'{"t": 2.5, "pose": [1, 2, 3, 0.5]}') == (2.5, [1.0, 2.0, 3.0, 0.5])
    assert parse_pose(b'{"pose": [0, 0, 0, NaN]}') is None
    assert json_object(b'{"a": [1]}') == {"a": [1]}


# =============================================================================== UDP JSON receiver
def pose_datagram(t, pose):
    return json.dumps({"t": t, "pose": pose}).encode()


def test_udp_receiver_survives_malformed_datagrams():
    rx = UdpPoseReceiver(0)
    tx = udp_socket()
    killers = [
        b"[" * 2000 + b"]" * 2000,
        b'{"t": 1, "pose": [' + b"9" * 400 + b", 0, 0, 0]}",
        b'{"t": 1, "pose": [' + b"9" * 400 + b".5, 0, 0, 0]}",
        b"x" * 60000,
        b"\xff" * 10,
        b"",
    ]
    try:
        for data in killers:
            tx.sendto(data, ("127.0.0.1", rx.port))
        assert wait_until(lambda: rx.rejected == len(killers))
        tx.sendto(pose_datagram(1.0, [1, 2, 1, 0.5]), ("127.0.0.1", rx.port))
        assert wait_until(lambda: rx.latest()[0] is not None)
        assert rx.alive and rx.latest()[0] == [1, 2, 1, 0.5]
        r = rx.rejections
        assert r["nested too deeply"] == 1 and r["integer too long"] == 1 and r["oversized"] == 1
        assert r["pose is not finite"] == 1 and r["not UTF-8"] == 1 and r["malformed JSON"] == 1
    finally:
        rx.close()
        tx.close()


def test_udp_receiver_accepts_only_its_peer():
    good, foreign = udp_socket(), udp_socket(FOREIGN_IP)
    rx = UdpPoseReceiver(0, peer="127.0.0.1")
    rx_port = LatestDatagram(lambda d: d, 0, peer=("127.0.0.1", good.getsockname()[1]))
    try:
        for dst in (rx.port, rx_port.port):
            foreign.sendto(pose_datagram(1.0, [9, 9, 1, 0]), ("127.0.0.1", dst))
        other = udp_socket()  # right host, wrong port
        other.sendto(b"x", ("127.0.0.1", rx_port.port))
        other.close()
        assert wait_until(lambda: rx.rejections.get("foreign sender") == 1)
        assert wait_until(lambda: rx_port.rejections.get("foreign sender") == 2)
        good.sendto(pose_datagram(1.0, [1, 1, 1, 0]), ("127.0.0.1", rx.port))
        good.sendto(b"hello", ("127.0.0.1", rx_port.port))
        assert wait_until(lambda: rx.latest()[0] == [1, 1, 1, 0] and rx_port.latest()[0] == b"hello")
    finally:
        rx.close()
        rx_port.close()
        good.close()
        foreign.close()


def test_udp_receiver_ages_come_from_capture_times():
    rx = UdpPoseReceiver(0, gate=PoseGate(**BOX))
    tx = udp_socket()
    base = 1000.0 - time.monotonic()  # the sender's clock: another origin

    def send(t, pose=(0, 0, 1, 0)):
        tx.sendto(pose_datagram(t, list(pose)), ("127.0.0.1", rx.port))
        return t

    try:
        for _ in range(5):
            last = send(time.monotonic() + base)
            time.sleep(0.01)
        assert wait_until(lambda: rx.accepted == 5)
        assert rx.latest()[1] < 0.05
        # the bridge freezes and re-sends its last datagram: refused, and the age grows
        send(last - 0.5)  # an old capture time replayed
        for _ in range(35):
            send(last)
            time.sleep(0.01)
        assert wait_until(lambda: rx.rejections.get("replay", 0) == 36)
        assert rx.accepted == 5 and rx.latest()[1] > 0.3
        # capture times that lag real time: accepted, yet the age shows the lag
        t0, s0 = time.monotonic(), time.monotonic() + base
        for i in range(40):
            send(s0 + 0.5 * (time.monotonic() - t0), (0.001 * i, 0, 1, 0))
            time.sleep(0.01)
        assert wait_until(lambda: rx.latest()[0] == [0.039, 0, 1, 0])
        assert rx.latest()[1] > 0.15  # ~0.2 s behind after 0.4 s at half speed
        # a pose far outside the workspace, with a fresh time: refused
        send(time.monotonic() + base, (9, 0, 1, 0))
        assert wait_until(lambda: rx.rejections.get("outside workspace") == 1)
        assert rx.alive
    finally:
        rx.close()
        tx.close()


# =============================================================================== calibration
ROT_Z90 = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]


def test_calibration_maps_y_up_mocap_to_base_analytically(tmp_path):
    path = tmp_path / "cal.yaml"
    path.write_text(f"mocap_up: y\nrotation: {ROT_Z90}\ntranslation: [1.0, 2.0, 0.5]\n")
    cal = load_calibration(path)
    # Y-up mocap (0.3, 1.2, -0.4) -> Z-up (0.3, 0.4, 1.2) -> rotated 90 deg (-0.4, 0.3, 1.2) -> + t
    s15, c15 = math.sin(math.radians(15)), math.cos(math.radians(15))  # 30 deg about Motive's up (y)
    pose = cal.pose([0.3, 1.2, -0.4], [0, s15, 0, c15])
    np.testing.assert_allclose(pose, [0.6, 2.3, 1.7, math.radians(120)], atol=1e-12)
    s45 = math.sin(math.radians(45))  # the same rotation as a quaternion: 90 deg about z
    cal_q = calibration_from({"mocap_up": "y", "quaternion": [0, 0, s45, s45], "translation": [1, 2, 0.5]}, "doc")
    np.testing.assert_allclose(cal_q.pose([0.3, 1.2, -0.4], [0, s15, 0, c15]), pose, atol=1e-12)
    z_up = calibration_from({"mocap_up": "z", "rotation": np.eye(3).tolist(), "translation": [0, 0, 0]}, "doc")
    assert z_up.pose([1, 2, 3], [0, 0, 0, 1]) == [1, 2, 3, 0]
    np.testing.assert_allclose(Y_UP_TO_Z_UP @ [0, 1, 0], [0, 0, 1])  # Motive's up is base up


@pytest.mark.parametrize(
    "text, message",
    [
        ("mocap_up: y\nrotation: [[1, 0, 0], [0, 2, 0], [0, 0, 1]]\ntranslation: [0, 0, 0]", "not orthonormal"),
        ("mocap_up: y\nrotation: [[1, 0, 0], [0, 1, 0], [0, 0, -1]]\ntranslation: [0, 0, 0]", "reflection"),
        ("mocap_up: y\nrotation: [[1, 0, 0], [0, 1, 0]]\ntranslation: [0, 0, 0]", "3 rows"),
        ("mocap_up: y\nrotation: [[1, 0], [0, 1], [0, 0]]\ntranslation: [0, 0, 0]", "must have 3 numbers"),
        ("mocap_up: y\nrotation: [[.nan, 0, 0], [0, 1, 0], [0, 0, 1]]\ntranslation: [0, 0, 0]", "non-finite"),
        ("mocap_up: y\nquaternion: [0, 0, 0, 1]\ntranslation: [0, .nan, 0]", "non-finite"),
        ("mocap_up: y\nquaternion: [0, 0, 1, 1]\ntranslation: [0, 0, 0]", "unit quaternion"),
        ("mocap_up: y\nquaternion: [0, 0, 1]\ntranslation: [0, 0, 0]", "must have 4 numbers"),
        (
            "mocap_up: y\nquaternion: [0, 0, 0, 1]\nrotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n"
            "translation: [0, 0, 0]",
            "exactly one",
        ),
        ("mocap_up: y\ntranslation: [0, 0, 0]", "exactly one"),
        ("mocap_up: x\nquaternion: [0, 0, 0, 1]\ntranslation: [0, 0, 0]", "mocap_up"),
        ("quaternion: [0, 0, 0, 1]\ntranslation: [0, 0, 0]", "mocap_up"),
        ("mocap_up: y\nquaternion: [0, 0, 0, 1]", "translation"),
        ("mocap_up: y\nquaternion: [0, 0, 0, 1]\ntranslation: [0, 0, 1e9]", "translation"),
        ("mocap_up: y\nquaternion: [0, 0, 0, 1]\ntranslation: [0, 0, 0]\nscale: 1", "unknown field"),
        ("[1, 2, 3]", "mapping"),
        ("mocap_up: [y", "not valid YAML"),
    ],
)
def test_calibration_file_errors_name_file_and_field(tmp_path, text, message):
    path = tmp_path / "cal.yaml"
    path.write_text(text)
    with pytest.raises(CalibrationError, match=message) as exc:
        load_calibration(path)
    assert str(path) in str(exc.value)


def test_calibration_missing_file(tmp_path):
    with pytest.raises(CalibrationError, match="not found"):
        load_calibration(tmp_path / "nope.yaml")


# =============================================================================== NatNet packets
CLOCK_HZ = 10_000_000


def packet(message_id, payload):
    return struct.pack("<HH", message_id, len(payload)) + payload


def server_info_payload(natnet=(4, 1, 0, 0), clock_hz=CLOCK_HZ, data_port=1511, multicast=False, group="239.255.42.99"):
    """sSender_Server: szName[256], Version[4], NatNetVersion[4], HighResClockFrequency u64, DataPort u16,
    IsMulticast u8, MulticastGroupAddress[4]: 279 bytes."""
    name = b"Motive".ljust(256, b"\0")
    return (
        name
        + bytes((3, 1, 0, 0))
        + bytes(natnet)
        + struct.pack("<QHB", clock_hz, data_port, multicast)
        + socket.inet_aton(group)
    )


def rigid_body(body_id, pos, quat, error=0.0005, valid=True):
    """NatNet 3.0+: ID i32, x y z f32, qx qy qz qw f32, mean error f32, params i16 (bit 0: tracking valid)."""
    return struct.pack("<i3f4ffh", body_id, *pos, *quat, error, 1 if valid else 0)


def section(items, version):
    """count u32, then (NatNet 4.1+) the section's byte size u32, then the items."""
    body = b"".join(items)
    head = struct.pack("<I", len(items)) + (struct.pack("<I", len(body)) if version >= (4, 1) else b"")
    return head + body


def frame_packet(frame, bodies, t_capture, version=(4, 1), timestamp=None):
    """A whole NAT_FRAMEOFDATA: prefix, marker sets, legacy markers, rigid bodies, skeletons, assets (4.1+),
    labeled markers, force plates, devices, suffix. One marker set and one labeled marker ride along."""
    ticks = round(t_capture * CLOCK_HZ)
    marker_set = b"drone\0" + struct.pack("<I", 3) + struct.pack("<9f", *range(9))
    labeled = struct.pack("<I3ffhf", 0x10001, 0.1, 0.2, 0.3, 0.014, 0, 0.0002)  # id, pos, size, params, residual
    payload = struct.pack("<I", frame)
    payload += section([marker_set], version) + section([], version)
    payload += section([rigid_body(*b) for b in bodies], version) + section([], version)  # skeletons
    if version >= (4, 1):
        payload += section([], version)  # assets
    payload += section([labeled], version) + section([], version) + section([], version)  # force plates, devices
    ts = t_capture if timestamp is None else timestamp
    payload += struct.pack("<IIdQQQ", 0, 0, ts, ticks, ticks + 20_000, ticks + 30_000)  # timecode, sub, stamps
    if version >= (4, 1):
        payload += struct.pack("<II", int(ts), 0)  # precision timestamp (s, fraction)
    payload += struct.pack("<h", 0)  # frame params
    return packet(7, payload)


S30, C30 = math.sin(math.radians(30)), math.cos(math.radians(30))


@needs_natnet
def test_natnet_frames_are_byte_exact_and_decode():
    bodies = [(3, (5.0, 5.0, 5.0), (0, 0, 0, 1)), (7, (0.25, -0.5, 1.0), (0, 0, S30, C30), 0.001, False)]
    f41 = frame_packet(42, bodies, 1234.5678)
    marker_sets = 8 + 6 + 4 + 36
    rigid_bodies = 8 + 2 * 38
    empty = 8
    suffix = 4 + 4 + 8 + 3 * 8 + 8 + 2
    assert len(f41) == 4 + 4 + marker_sets + empty + rigid_bodies + empty + empty + (8 + 26) + 2 * empty + suffix
    assert struct.unpack_from("<HH", f41) == (7, len(f41) - 4)
    s = parse_frame(f41, (4, 1, 0, 0), CLOCK_HZ, 7)
    assert (s.body_id, s.frame, s.tracking_valid) == (7, 42, False)
    np.testing.assert_allclose(s.position, [0.25, -0.5, 1.0])
    np.testing.assert_allclose(s.quaternion, [0, 0, S30, C30], atol=1e-7)
    assert s.mean_error_m == pytest.approx(0.001) and s.t_capture == pytest.approx(1234.5678, abs=1e-7)
    f30 = frame_packet(43, bodies, 99.0, version=(3, 0), timestamp=12.25)
    assert len(f30) == len(f41) - 7 * 4 - 8 - 8  # no section sizes, no assets, no precision timestamp
    s = parse_frame(f30, (3, 0, 0, 0), CLOCK_HZ, 3)
    assert s.position == (5.0, 5.0, 5.0) and s.tracking_valid and s.t_capture == pytest.approx(99.0)
    assert parse_frame(f30, (3, 0, 0, 0), 0, 3).t_capture == 12.25  # no clock frequency: the frame timestamp
    with pytest.raises(Rejected, match="body not in frame"):
        parse_frame(f41, (4, 1, 0, 0), CLOCK_HZ, 8)
    with pytest.raises(Rejected, match="malformed frame"):
        parse_frame(f41[:-30], (4, 1, 0, 0), CLOCK_HZ, 7)
    info = parse_server_info(server_info_payload(multicast=True))
    assert (info.natnet_version, info.clock_hz, info.data_port, info.multicast) == ((4, 1, 0, 0), CLOCK_HZ, 1511, True)
    assert info.application == "Motive" and info.multicast_group == "239.255.42.99"
    assert parse_server_info(server_info_payload()[:264]).clock_hz == 0


def counted_frame(version=(4, 1), stamps=True, **lies):
    """A whole NAT_FRAMEOFDATA with one item in every section and every nested count (marker set,
    legacy marker, rigid body 7, skeleton, asset (4.1+), labeled marker, force plate, device);
    ``lies`` sets a count by name to another number, the items left as they are. ``stamps=False``:
    a zero suffix (so a parser that reads it as counts reads small ones)."""

    def count(name, real):
        return struct.pack("<I", lies.get(name, real))

    def sec(name, items):
        body = b"".join(items)
        return count(name, len(items)) + (struct.pack("<I", len(body)) if version >= (4, 1) else b"") + body

    marker = struct.pack("<3f", 0.0, 0.0, 0.0)
    labeled = struct.pack("<I3ffhf", 0x10001, 0.0, 0.0, 0.0, 0.0, 0, 0.0)
    home = rigid_body(9, (0, 0, 0), (0, 0, 0, 1))
    payload = struct.pack("<I", 42)
    payload += sec("marker_sets", [b"drone\0" + count("set_markers", 1) + marker])
    payload += sec("markers", [marker])
    payload += sec("rigid_bodies", [rigid_body(7, (0.25, -0.5, 1.0), (0, 0, S30, C30))])
    payload += sec("skeletons", [struct.pack("<I", 5) + count("skeleton_bodies", 1) + home])
    if version >= (4, 1):
        asset = struct.pack("<I", 6) + count("asset_bodies", 1) + home + count("asset_markers", 1) + labeled
        payload += sec("assets", [asset])
    payload += sec("labeled_markers", [labeled])
    for name in ("plate", "device"):
        item = struct.pack("<I", 8) + count(f"{name}_channels", 1) + count(f"{name}_samples", 2) + bytes(8)
        payload += sec(f"{name}s", [item])
    ticks = round(99.0 * CLOCK_HZ) if stamps else 0
    payload += struct.pack("<IIdQQQh", 0, 0, 12.25 if stamps else 0.0, ticks, ticks and ticks + 20_000, ticks, 0)
    return packet(7, payload)


COUNTS = ["marker_sets", "set_markers", "markers", "rigid_bodies", "skeletons", "skeleton_bodies", "assets"]
COUNTS += ["asset_bodies", "asset_markers", "labeled_markers", "plates", "plate_channels", "plate_samples"]
COUNTS += ["devices", "device_channels", "device_samples"]


@needs_natnet
@pytest.mark.parametrize("version", [(3, 0), (4, 1)])
def test_natnet_frame_walk_reads_what_natnet_reads(version):
    import natnet

    data = counted_frame(version)
    s = parse_frame(data, (*version, 0, 0), CLOCK_HZ, 7)
    assert (s.body_id, s.frame, s.tracking_valid) == (7, 42, True) and s.t_capture == pytest.approx(99.0)
    np.testing.assert_allclose(s.quaternion, [0, 0, S30, C30], atol=1e-7)
    buffer = natnet.PacketBuffer(data)  # natnet's own walker (native sizes: right on 64-bit Linux)
    buffer.pointer = 4
    reference = natnet.DataFrame.read_from_buffer(buffer, natnet.Version(*version))
    assert len(reference.skeletons) == len(reference.force_plates) == len(reference.devices) == 1
    assert [b.id_num for b in reference.rigid_bodies] == [s.body_id]
    assert reference.suffix.stamp_camera_mid_exposure == round(99.0 * CLOCK_HZ) and reference.suffix.timestamp == 12.25
    with pytest.raises(Rejected, match="unsupported NatNet version"):
        parse_frame(data, (2, 9, 0, 0), CLOCK_HZ, 7)


@needs_natnet
@pytest.mark.parametrize("name", COUNTS)
def test_natnet_counts_past_the_packet_are_refused_at_once(name):
    """Fault: one 82-byte frame whose force plate said 30 million samples made natnet build a
    format of that many "f" (cached by the buffer): seconds and ~1 GB per datagram, for good.
    Every count in the frame is now checked against the bytes left before anything is read."""
    import tracemalloc

    version = (3, 0) if name == "plate_samples" else (4, 1)  # 3.0: the layout of the report
    lie = 1_000_000 if name.endswith("_samples") else 0xFFFFFFFF
    data = counted_frame(version, stamps=False, **{name: lie})
    tracemalloc.start()
    try:
        with pytest.raises(Rejected, match="malformed frame"):
            parse_frame(data, (*version, 0, 0), CLOCK_HZ, 7)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64_000, f"{peak} bytes allocated to refuse a {len(data)}-byte frame"


class FakeMotive:
    """A NatNet server on loopback: answers NAT_CONNECT with NAT_SERVERINFO, counts keep-alives, and
    streams frames to the client (unicast: to the socket that connected) or to a multicast group on lo."""

    def __init__(self, multicast=False, group="239.255.42.99", clock_offset=5000.0):
        self.cmd = udp_socket()
        self.cmd.settimeout(0.05)
        self.port = self.cmd.getsockname()[1]
        self.multicast, self.group, self.data_port = multicast, group, None
        self.clock_offset = clock_offset  # the server's clock: another origin than ours
        self.client, self.connects, self.keepalives = None, 0, 0
        self.mc = None
        if multicast:
            self.mc = udp_socket()
            self.mc.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
            self.mc.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)  # never leaves this host
            self.mc.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        self.frame = 0
        self.done = threading.Event()
        self.thread = threading.Thread(target=self.serve, daemon=True)
        self.thread.start()

    def now(self):
        return time.monotonic() + self.clock_offset

    def serve(self):
        while not self.done.is_set():
            try:
                data, addr = self.cmd.recvfrom(2048)
            except (TimeoutError, OSError):
                continue
            message = struct.unpack_from("<H", data)[0]
            if message == 0:  # NAT_CONNECT
                self.client, self.connects = addr, self.connects + 1
                info = server_info_payload(data_port=self.data_port or 1511, multicast=self.multicast)
                self.cmd.sendto(packet(1, info), addr)
            elif message == 10:
                self.keepalives += 1

    def send(self, data):
        if self.multicast:
            self.mc.sendto(data, (self.group, self.data_port))
        else:
            self.cmd.sendto(data, self.client)

    def send_body(self, body_id, pos, quat=(0, 0, 0, 1), valid=True, t=None):
        self.frame += 1
        t = self.now() if t is None else t
        self.send(frame_packet(self.frame, [(99, (0, 0, 0), (0, 0, 0, 1)), (body_id, pos, quat, 0.0005, valid)], t))
        return t

    def close(self):
        self.done.set()
        self.thread.join()
        self.cmd.close()
        if self.mc:
            self.mc.close()


def natnet_receiver(motive, calibration=None, **kw):
    return NatNetPoseReceiver(
        "127.0.0.1",
        7,
        calibration,
        multicast=motive.multicast,
        command_port=motive.port,
        local_ip="127.0.0.1",
        retry_s=0.05,
        keepalive_s=0.05,
        **kw,
    )


@needs_natnet
def test_natnet_pose_in_the_base_frame_through_the_calibration(tmp_path):
    path = tmp_path / "cal.yaml"
    path.write_text(f"mocap_up: y\nrotation: {ROT_Z90}\ntranslation: [1.0, 2.0, 0.5]\n")
    motive = FakeMotive()
    rx = natnet_receiver(motive, load_calibration(path))
    try:
        assert wait_until(lambda: motive.client is not None and rx.server_info is not None)
        assert motive.client[1] == rx.port and "connected to Motive (NatNet 4.1.0.0)" in rx.status
        s15, c15 = math.sin(math.radians(15)), math.cos(math.radians(15))
        motive.send_body(7, (0.3, 1.2, -0.4), (0, s15, 0, c15))  # 30 deg about Motive's y (up)
        assert wait_until(lambda: rx.latest()[0] is not None)
        pose, age = rx.latest()
        np.testing.assert_allclose(pose, [0.6, 2.3, 1.7, math.radians(120)], atol=1e-6)
        assert 0 <= age < 0.1
        assert wait_until(lambda: motive.keepalives >= 2)  # unicast: kept alive
        assert rx.rejected == 0
    finally:
        rx.close()
        motive.close()


@needs_natnet
def test_natnet_refuses_foreign_invalid_gated_stale_and_malformed_frames():
    motive = FakeMotive()
    rx = natnet_receiver(motive, gate=PoseGate(**BOX))
    foreign = udp_socket(FOREIGN_IP)

    def settle(reason, n=1):
        assert wait_until(lambda: rx.rejections.get(reason, 0) >= n), (reason, rx.rejections)

    try:
        assert wait_until(lambda: rx.server_info is not None)
        t_first = motive.send_body(7, (0.5, 0.5, 1.0))
        motive.send_body(7, (0.5, 0.5, 1.0))
        assert wait_until(lambda: rx.accepted == 2)
        good = rx.latest()[0]
        # another host sends a perfect frame to the client's port
        foreign.sendto(frame_packet(1, [(7, (1.0, 1.0, 1.0), (0, 0, 0, 1))], motive.now()), ("127.0.0.1", rx.port))
        settle("foreign sender")
        motive.send_body(7, (0.6, 0.5, 1.0), valid=False)  # Motive lost the body
        settle("tracking lost")
        motive.send_body(7, (-1.0, 0.5, 1.0))  # 1.5 m in a few ms
        settle("jump")
        motive.send_body(7, (0.5, 0.5, 3.0))  # above the workspace + margin (teleported)
        settle("outside workspace")
        motive.send_body(7, (0.5, 0.5, 1.0), t=t_first)  # an old frame again
        settle("replay")
        motive.send_body(7, (0.5, 0.5, 1.0), t=motive.now() + 30.0)  # a clock 30 s ahead
        settle("future timestamp")
        whole = frame_packet(5, [(7, (0.5, 0.5, 1.0), (0, 0, 0, 1))], motive.now())
        for data in (whole[:-30], b"\x07\x00", b"", bytes(range(256)) * 4):
            motive.send(data)
        settle("truncated", 3)
        cut = bytearray(whole[:-30])
        cut[2:4] = struct.pack("<H", len(cut) - 4)  # a consistent header over a cut body
        motive.send(bytes(cut))
        garbage = packet(7, b"\xff" * 40)
        motive.send(garbage)
        settle("malformed frame", 2)
        assert rx.latest()[0] == good and rx.alive
        for _ in range(5):  # the true pose still gets through (re-anchored if the steps above took > 0.5 s)
            motive.send_body(7, (0.52, 0.5, 1.0))
            if wait_until(lambda: rx.latest()[0][0] == pytest.approx(0.52), timeout=0.2):
                break
        assert rx.latest()[0][0] == pytest.approx(0.52)
        # Motive freezes: the same frame over and over. Refused, and the age grows
        t_frozen = motive.now()
        motive.send_body(7, (0.53, 0.5, 1.0), t=t_frozen)
        assert wait_until(lambda: rx.latest()[0][0] == pytest.approx(0.53))
        for _ in range(35):
            motive.send_body(7, (0.53, 0.5, 1.0), t=t_frozen)
            time.sleep(0.01)
        settle("replay", 36)
        assert rx.latest()[1] > 0.3 and rx.alive
    finally:
        rx.close()
        motive.close()
        foreign.close()


@needs_natnet
def test_natnet_multicast_on_loopback():
    motive = FakeMotive(multicast=True)
    rx = natnet_receiver(motive, data_port=0)
    motive.data_port = rx.data_sock.getsockname()[1]
    foreign = udp_socket(FOREIGN_IP)
    foreign.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    foreign.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    try:
        assert wait_until(lambda: rx.server_info is not None) and "connected" in rx.status
        foreign.sendto(frame_packet(1, [(7, (1, 1, 1), (0, 0, 0, 1))], motive.now()), (motive.group, motive.data_port))
        assert wait_until(lambda: rx.rejections.get("foreign sender") == 1)
        motive.send_body(7, (0.1, 0.2, 0.3), (0, 0, S30, C30))  # no calibration: Z-up mocap = base
        assert wait_until(lambda: rx.latest()[0] is not None)
        np.testing.assert_allclose(rx.latest()[0], [0.1, 0.2, 0.3, math.radians(60)], atol=1e-6)
        assert motive.keepalives == 0  # multicast needs none
    finally:
        rx.close()
        motive.close()
        foreign.close()
