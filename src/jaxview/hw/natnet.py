"""OptiTrack Motive's NatNet stream: the drone's rigid body as a base-frame pose.

Library choice. Two PyPI packages were inspected:

* ``motioncapture`` 1.1 (pybind11 bindings of the C++ libmotioncapture): its
  OptiTrack backend is multicast only (it throws on a unicast server), binds
  the data port on every interface and accepts datagrams from any sender,
  blocks in ``waitForNextFrame`` with no timeout (a silent server hangs
  ``close``), parses network bytes with unchecked ``memcpy`` (a truncated
  or hostile packet reads out of bounds in C++: the whole process may crash,
  not just a thread), and its Python API exposes neither the capture
  timestamp nor the tracking-valid flag. Rejected.
* ``natnet`` 0.3.0 (pure Python, one maintainer, no dependencies): its
  ``NatNetClient`` is no better a transport (two non-daemon threads that die on
  the first malformed packet, no sender filtering, ``print`` on odd packets,
  a keep-alive before every receive), but its packet decoders
  (``DataFrame.read_from_buffer``) cover NatNet 2.x-4.x, expose the
  rigid bodies' tracking-valid flag and mean error and the frame suffix's
  ``timestamp`` and camera mid-exposure ticks, and are easy to run against a
  loopback server. Chosen, for its rigid-body and frame-suffix decoders only:
  its ``DataFrame`` walker trusts every count in the packet (a force plate's
  sample count becomes a struct format of that many ``"f"``: one 82-byte
  datagram saying 30 million costs seconds and a gigabyte), so this module walks
  the frame's counted sections itself (`read_frame`).

What this module adds: the transport (one daemon thread, sockets bound to the
configured interface, datagrams accepted only from the server's address,
every exception caught and counted), the NAT_CONNECT -> NAT_SERVERINFO
handshake (protocol version and the server's clock frequency, which ``natnet``
does not decode), unicast keep-alives, a bounded little-endian reader
(`PacketReader`: ``natnet`` reads uint64 with the native ``"L"``, 4 bytes on
Windows; every count is checked against the bytes left before anything is read,
and no struct format is ever built from a packet's numbers), the calibration
into the base frame, and the `PoseGate`. NatNet 3.0-4.x is accepted; older servers are
refused (their frames carry no hi-res capture time).

Transport, as the NatNet SDK's own clients do it: the client sends NAT_CONNECT
from its command socket to the server's command port (1510) and reads the
NAT_SERVERINFO answer there. Unicast: Motive then streams frames to that same
socket, kept alive by NAT_KEEPALIVE every ``keepalive_s``. Multicast: frames
go to the group (239.255.42.99) on the data port (1511); a second socket joins
the group on ``local_ip``. Either way only datagrams whose source address is the
server are read; NAT_CONNECT is repeated every ``retry_s`` until the server
answers, and again after ``reconnect_s`` without a frame.

Capture time: the frame's camera mid-exposure timestamp (server hi-res ticks /
the clock frequency from NAT_SERVERINFO), or, when the server gives no frequency,
the frame's ``timestamp`` (s since Motive started). A `ClockOffset` maps it onto
the local monotonic clock (see `jaxview.hw.gating`), so `latest`'s age is the time
since the cameras exposed the frame, less the fastest transit seen. A Motive that
freezes, or replays a take, stops advancing this time: its frames are refused
("replay") and the age grows.

Frames: Motive streams Y-up by default (its "Up Axis" setting); the calibration
file says which (``mocap_up: y`` or ``z``); `Y_UP_TO_Z_UP` is +90 deg about x, and
any other Y-up -> Z-up convention differs from it by a turn about z, which the
calibration's rotation absorbs. Without a calibration the mocap frame is taken
as the base frame, Z-up: right only for a Motive set to Z-up. The drone's heading is the rigid
body's local +x axis: create the rigid body in Motive with the drone facing the
mocap +x axis (Z-up) or +x (Y-up, where Motive's rigid body axes follow the
world's).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import select
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from jaxview.hw.gating import CaptureGate, ClockOffset, PoseGate
from jaxview.hw.udp import LatestValue, Rejected, resolve_peer
from jaxview.validate import MAX_COORD, numbers, read_yaml

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_FRAMEOFDATA = 7
NAT_KEEPALIVE = 10
MULTICAST_GROUP = "239.255.42.99"  # Motive's default
COMMAND_PORT, DATA_PORT = 1510, 1511  # Motive's defaults
MAX_PACKET_BYTES = 65507  # the largest UDP payload over IPv4
MIN_VERSION, MAX_MAJOR = (3, 0), 4  # the NatNet versions this client reads
ORTHONORMAL_TOL = 1e-3  # |R^T R - I| per entry: four-digit hand-typed entries pass
UNIT_QUATERNION_TOL = 1e-3

# Motive's Y-up world (x, y up, z) in a Z-up frame: +90 deg about x, (x, y, z) -> (x, -z, y)
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class CalibrationError(ValueError):
    """A mocap calibration file or value is malformed; the message names the file and field."""


# ----------------------------------------------------------------------------- geometry
def quaternion_matrix(q) -> np.ndarray:
    """The rotation matrix of a quaternion (qx, qy, qz, qw), normalised first."""
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def heading(R: np.ndarray) -> float:
    """Yaw (rad) about z of the body +x axis of orientation ``R`` (body -> frame)."""
    return math.atan2(R[1, 0], R[0, 0])


@dataclasses.dataclass(frozen=True)
class Calibration:
    """mocap -> base: ``p_base = rotation @ up @ p_mocap + translation`` (m).

    ``up`` turns the mocap world Z-up (`Y_UP_TO_Z_UP` for Motive's default Y-up,
    else identity); ``rotation`` then takes that Z-up mocap frame to the base.
    """

    rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    up: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))

    def pose(self, position, quaternion) -> list[float]:
        """[x, y, z (m), yaw (rad)] in the base frame of a mocap position and orientation (qx, qy, qz, qw)."""
        to_base = self.rotation @ self.up
        p = to_base @ np.asarray(position, float) + self.translation
        body = to_base @ quaternion_matrix(quaternion) @ self.up.T  # body axes Z-up too
        return [float(p[0]), float(p[1]), float(p[2]), heading(body)]


def rotation_from(doc: dict, where: str) -> np.ndarray:
    """The 3x3 rotation under ``rotation`` (rows) or ``quaternion`` ([qx, qy, qz, qw]) of a calibration."""
    if ("rotation" in doc) == ("quaternion" in doc):
        raise CalibrationError(f"{where}: give exactly one of 'rotation' (3x3 rows) or 'quaternion' ([qx, qy, qz, qw])")
    if "quaternion" in doc:
        q = np.array(numbers(doc["quaternion"], 4, where, "quaternion", CalibrationError))
        if abs(np.linalg.norm(q) - 1.0) > UNIT_QUATERNION_TOL:
            raise CalibrationError(f"{where}: field 'quaternion' must be a unit quaternion, norm {np.linalg.norm(q):g}")
        return quaternion_matrix(q)
    rows = doc["rotation"]
    if not isinstance(rows, list) or len(rows) != 3:
        raise CalibrationError(f"{where}: field 'rotation' must be 3 rows of 3 numbers")
    R = np.array([numbers(row, 3, where, "rotation", CalibrationError) for row in rows])
    error = np.abs(R.T @ R - np.eye(3)).max()
    if error > ORTHONORMAL_TOL:
        raise CalibrationError(f"{where}: field 'rotation' is not orthonormal (|R^T R - I| up to {error:.2g})")
    if np.linalg.det(R) < 0:
        raise CalibrationError(f"{where}: field 'rotation' is a reflection (det -1), not a rotation")
    return R


def calibration_from(doc: Any, where: str) -> Calibration:
    """A `Calibration` from a parsed calibration document; `CalibrationError` names ``where`` and the field."""
    if not isinstance(doc, dict):
        raise CalibrationError(f"{where}: a calibration is a mapping (mocap_up, rotation or quaternion, translation)")
    unknown = sorted(map(str, set(doc) - {"mocap_up", "rotation", "quaternion", "translation"}))
    if unknown:
        raise CalibrationError(f"{where}: unknown field(s) {', '.join(map(repr, unknown))}")
    up = doc.get("mocap_up")
    if up not in ("y", "z"):
        raise CalibrationError(f"{where}: field 'mocap_up' must be 'y' (Motive's default) or 'z', got {up!r}")
    if "translation" not in doc:
        raise CalibrationError(f"{where}: field 'translation' (m, the mocap origin in the base frame) is missing")
    t = numbers(doc["translation"], 3, where, "translation", CalibrationError, lo=-MAX_COORD, hi=MAX_COORD)
    return Calibration(rotation_from(doc, where), np.array(t), Y_UP_TO_Z_UP if up == "y" else np.eye(3))


def load_calibration(path) -> Calibration:
    """Read a calibration YAML file (mocap_up, rotation or quaternion, translation in m)::

    mocap_up: y                # Motive streams Y-up by default; z if set to Z-up
    rotation: [[0, -1, 0], [1, 0, 0], [0, 0, 1]]   # Z-up mocap frame -> base (rows)
    translation: [1.0, 2.0, 0.5]                   # the mocap origin in the base frame, m
    """
    return calibration_from(read_yaml(Path(path), "mocap calibration", CalibrationError), str(path))


# ----------------------------------------------------------------------------- packets
def request(message_id: int, payload: bytes = b"") -> bytes:
    """A NatNet command-channel packet: uint16 id, uint16 payload size, payload."""
    return struct.pack("<HH", message_id, len(payload)) + payload


CONNECT = request(NAT_CONNECT, b"Ping\x00")
KEEPALIVE = request(NAT_KEEPALIVE)


@dataclasses.dataclass(frozen=True)
class ServerInfo:
    """The NAT_SERVERINFO answer (sSender_Server)."""

    application: str
    server_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_hz: int = 0  # the server's hi-res clock, ticks/s (NatNet 3+)
    data_port: int | None = None
    multicast: bool | None = None
    multicast_group: str | None = None


def parse_server_info(payload: bytes) -> ServerInfo:
    """Decode a NAT_SERVERINFO payload: name[256], versions[4]x2, then (3.0+) clock Hz u64, data port u16,
    multicast u8, group[4]."""
    if len(payload) < 264:
        raise Rejected("truncated server info")
    name = payload[:256].split(b"\0", 1)[0].decode("utf-8", "replace")
    info = {"application": name, "server_version": tuple(payload[256:260]), "natnet_version": tuple(payload[260:264])}
    if len(payload) >= 272:
        info["clock_hz"] = struct.unpack_from("<Q", payload, 264)[0]
    if len(payload) >= 279:
        port, multicast = struct.unpack_from("<HB", payload, 272)
        info.update(data_port=port, multicast=bool(multicast), multicast_group=socket.inet_ntoa(payload[275:279]))
    return ServerInfo(**info)


def supported(version: tuple[int, ...]) -> bool:
    """Whether this client reads NatNet ``version`` (major, minor, ...)."""
    return MIN_VERSION <= tuple(version[:2]) and version[0] <= MAX_MAJOR


@functools.lru_cache(maxsize=1)
def _natnet():
    try:
        import natnet  # imported on first use: the UDP JSON source needs no extra
    except ImportError as exc:
        raise ImportError("the NatNet receiver needs the natnet package: pip install 'jaxview[hw]'") from exc
    return natnet


_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_F32, _F64 = struct.Struct("<f"), struct.Struct("<d")
_FIXED_ARRAYS = {3: struct.Struct("<3f"), 4: struct.Struct("<4f")}
MAX_NAME_BYTES = 256  # NatNet's MAX_NAMELENGTH, the terminating NUL included
# bytes per item of a NatNet 3.0-4.x frame section (fixed sizes)
RIGID_BODY_BYTES = 38  # id u32, xyz f32, qx qy qz qw f32, mean error f32, params u16
MARKER_BYTES = 12  # xyz f32
LABELED_MARKER_BYTES = 26  # id u32, xyz f32, size f32, params u16, residual f32 (assets' markers too)


class PacketReader:
    """A little-endian reader over one packet, with the ``natnet.PacketBuffer`` methods
    natnet's component decoders call. Every read is checked against the bytes left
    (`struct.error` past the end), every format is fixed (none is built from a number in
    the packet), and `count` refuses a count whose items cannot fit in what remains."""

    def __init__(self, data, pointer: int = 0):
        self.data = memoryview(data)
        self.pointer = pointer

    @property
    def remaining(self) -> int:
        return len(self.data) - self.pointer

    def need(self, n: int) -> None:
        if not 0 <= n <= self.remaining:
            raise struct.error(f"{n} bytes wanted at offset {self.pointer}, {self.remaining} left")

    def skip(self, n: int) -> None:
        """Step over ``n`` bytes, all inside the packet."""
        self.need(n)
        self.pointer += n

    def _unpack(self, fmt: struct.Struct) -> tuple:
        values = fmt.unpack_from(self.data, self.pointer)  # struct.error past the end
        self.pointer += fmt.size
        return values

    def read_uint16(self) -> int:
        return self._unpack(_U16)[0]

    def read_uint32(self) -> int:
        return self._unpack(_U32)[0]

    def read_uint64(self) -> int:
        return self._unpack(_U64)[0]

    def read_float32(self) -> float:
        return self._unpack(_F32)[0]

    def read_float64(self) -> float:
        return self._unpack(_F64)[0]

    def read_float32_array(self, count: int) -> tuple[float, ...]:
        fixed = _FIXED_ARRAYS.get(count)
        if fixed is not None:
            return self._unpack(fixed)
        start = self.pointer
        self.skip(4 * count)  # bounds first, then one fixed float format over that slice
        return tuple(v for (v,) in _F32.iter_unpack(self.data[start : self.pointer]))

    def count(self, item_bytes: int, header_bytes: int = 0) -> int:
        """A u32 count (then ``header_bytes`` more, skipped) of items of at least ``item_bytes``
        each; `struct.error` if those items cannot fit in the rest of the packet."""
        n = self.read_uint32()
        self.skip(header_bytes)
        self.need(n * item_bytes)
        return n

    def skip_string(self) -> None:
        """Step over a NUL-terminated name of at most `MAX_NAME_BYTES`."""
        end = bytes(self.data[self.pointer : self.pointer + MAX_NAME_BYTES]).find(b"\0")
        if end < 0:
            raise struct.error(f"no name terminator within {MAX_NAME_BYTES} bytes of offset {self.pointer}")
        self.pointer += end + 1


@dataclasses.dataclass(frozen=True)
class Frame:
    """What this client uses of a FrameOfData: its number, its rigid bodies
    (``natnet.RigidBody``) and its suffix (``natnet.FrameSuffix``)."""

    frame_number: int
    rigid_bodies: tuple
    suffix: Any


def read_frame(data, version: tuple[int, ...]) -> Frame:
    """Walk a NatNet 3.0-4.x NAT_FRAMEOFDATA packet (header included) in the layout
    ``natnet.DataFrame`` reads: prefix; marker sets, legacy markers, rigid bodies,
    skeletons, assets (4.1+), labeled markers, force plates, devices (each section a u32
    count, from 4.1 on then a u32 byte size, then the items); suffix. The rigid bodies and
    the suffix are decoded, the rest stepped over. Every count is checked against the bytes
    left before its items are read (`struct.error` if they cannot fit), so the work and
    memory are bounded by the packet's size, whatever its numbers say."""
    natnet = _natnet()
    v = natnet.Version(*version[:4])
    r = PacketReader(data, 4)  # past message id and size
    size_field = 4 if tuple(version[:2]) >= (4, 1) else 0  # each section's byte size (unused, as by natnet)

    def channels() -> None:  # one force plate or device: id, channel count, each a sample count and f32s
        r.skip(4)
        for _ in range(r.count(4)):
            r.skip(4 * r.count(4))

    frame_number = r.read_uint32()
    for _ in range(r.count(1 + 4, size_field)):  # marker sets: name, marker count, markers
        r.skip_string()
        r.skip(MARKER_BYTES * r.count(MARKER_BYTES))
    r.skip(MARKER_BYTES * r.count(MARKER_BYTES, size_field))  # legacy unlabeled markers
    n_bodies = r.count(RIGID_BODY_BYTES, size_field)
    bodies = tuple(natnet.RigidBody.read_from_buffer(r, v) for _ in range(n_bodies))
    for _ in range(r.count(4 + 4, size_field)):  # skeletons: id, rigid body count, rigid bodies
        r.skip(4)
        r.skip(RIGID_BODY_BYTES * r.count(RIGID_BODY_BYTES))
    if size_field:
        for _ in range(r.count(4 + 4 + 4, size_field)):  # assets (4.1+): id, rigid bodies, markers
            r.skip(4)
            r.skip(RIGID_BODY_BYTES * r.count(RIGID_BODY_BYTES))
            r.skip(LABELED_MARKER_BYTES * r.count(LABELED_MARKER_BYTES))
    r.skip(LABELED_MARKER_BYTES * r.count(LABELED_MARKER_BYTES, size_field))
    for _ in range(r.count(4 + 4, size_field)):  # force plates
        channels()
    for _ in range(r.count(4 + 4, size_field)):  # devices
        channels()
    return Frame(frame_number, bodies, natnet.FrameSuffix.read_from_buffer(r, v))


@dataclasses.dataclass(frozen=True)
class BodySample:
    """One rigid body of one frame, in the mocap frame (m, unit quaternion qx qy qz qw)."""

    body_id: int
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    mean_error_m: float
    tracking_valid: bool
    t_capture: float  # s on the server's clock
    frame: int


def capture_time(suffix, clock_hz: int) -> float:
    """A frame's capture time (s): mid-exposure ticks / clock_hz, else the frame timestamp."""
    ticks = suffix.stamp_camera_mid_exposure
    if clock_hz > 0 and ticks:
        return ticks / clock_hz
    return float(suffix.timestamp)


def parse_frame(data: bytes, version: tuple[int, ...], clock_hz: int, body_id: int) -> BodySample:
    """Rigid body ``body_id`` of a whole NAT_FRAMEOFDATA packet (header included); `Rejected` otherwise."""
    if not supported(version):
        raise Rejected("unsupported NatNet version")
    try:
        (size,) = struct.unpack_from("<H", data, 2)
        frame = read_frame(memoryview(data)[: 4 + size], version)  # nothing past the header's size
    except (struct.error, UnicodeDecodeError, ValueError, IndexError, TypeError, OverflowError, MemoryError):
        raise Rejected("malformed frame") from None
    body = next((b for b in frame.rigid_bodies if b.id_num == body_id), None)
    if body is None:
        raise Rejected("body not in frame")
    return BodySample(
        body_id=body.id_num,
        position=tuple(body.pos),
        quaternion=tuple(body.rot),
        mean_error_m=float(body.marker_error),
        tracking_valid=bool(body.tracking_valid),
        t_capture=capture_time(frame.suffix, clock_hz),
        frame=frame.frame_number,
    )


def body_pose(sample: BodySample, calibration: Calibration, max_mean_error_m: float | None) -> list[float]:
    """The base-frame [x, y, z, yaw] of a tracked body sample; `Rejected` if it is not usable."""
    if not sample.tracking_valid:
        raise Rejected("tracking lost")
    if not all(math.isfinite(v) for v in (*sample.position, *sample.quaternion, sample.t_capture)):
        raise Rejected("non-finite body")
    if not 0.5 < math.sqrt(sum(v * v for v in sample.quaternion)) < 1.5:
        raise Rejected("degenerate quaternion")
    if max_mean_error_m is not None and not sample.mean_error_m <= max_mean_error_m:
        raise Rejected("marker error too large")
    return calibration.pose(sample.position, sample.quaternion)


# ----------------------------------------------------------------------------- the client
class NatNetPoseReceiver(LatestValue):
    """``latest()`` -> (pose [x, y, z (m), yaw (rad)] in the base frame, age in s since capture), or (None, None).

    ``server``: Motive's address (its "Local Interface"); only datagrams from it are
    read. ``body_id``: the drone's rigid body (Streaming ID). ``multicast``: Motive's
    "Transmission Type" (its default); with False the client asks for unicast
    delivery. ``local_ip``: the interface to bind and, for multicast, join on.
    ``gate``: the `PoseGate` (give it the scene's workspace). ``max_mean_error_m``:
    refuse frames whose mean marker error is larger (m; None: no test).
    """

    def __init__(
        self,
        server: str,
        body_id: int,
        calibration: Calibration | None = None,
        *,
        multicast: bool = True,
        multicast_group: str = MULTICAST_GROUP,
        command_port: int = COMMAND_PORT,
        data_port: int = DATA_PORT,
        local_ip: str = "0.0.0.0",
        gate: PoseGate | None = None,
        clock_offset: ClockOffset | None = None,
        max_mean_error_m: float | None = None,
        clock=time.monotonic,
        retry_s: float = 1.0,
        keepalive_s: float = 1.0,
        reconnect_s: float = 2.0,
    ):
        super().__init__(clock)
        _natnet()  # fail here, not in the thread, when the package is missing
        self.server = (resolve_peer(server)[0], command_port)
        self.body_id = int(body_id)
        self.calibration = calibration or Calibration()
        self.capture = CaptureGate(gate or PoseGate(), clock_offset or ClockOffset())
        self.max_mean_error_m = max_mean_error_m
        self.multicast = multicast
        self.retry_s, self.keepalive_s, self.reconnect_s = retry_s, keepalive_s, reconnect_s
        self.server_info: ServerInfo | None = None
        self.status = "connecting"
        self.command_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.command_sock.bind((local_ip, 0))
        self.sockets = [self.command_sock]
        self.data_sock = None
        if multicast:
            self.data_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.data_sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # other clients on this host
            self.data_sock.bind((multicast_group, data_port))
            membership = socket.inet_aton(multicast_group) + socket.inet_aton(local_ip)
            self.data_sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
            self.sockets.append(self.data_sock)
        for s in self.sockets:
            s.setblocking(False)
        self.port = self.command_sock.getsockname()[1]  # where unicast frames arrive
        self._sent = {"connect": -math.inf, "keepalive": -math.inf}
        self._last_frame = -math.inf
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"natnet:{server}")
        self._thread.start()

    # -- sending
    def _send(self, what: str, packet: bytes, now: float) -> None:
        self._sent[what] = now
        try:
            self.command_sock.sendto(packet, self.server)
        except OSError as exc:  # no route yet, say: try again later
            self.status = f"cannot reach the server: {exc.strerror or exc}"

    def _requests(self, now: float) -> None:
        """NAT_CONNECT until the server answers (and after a silence), unicast keep-alives."""
        silent = now - self._last_frame > self.reconnect_s
        if (self.server_info is None or silent) and now - self._sent["connect"] >= self.retry_s:
            self._send("connect", CONNECT, now)
        if not self.multicast and self.server_info is not None and now - self._sent["keepalive"] >= self.keepalive_s:
            self._send("keepalive", KEEPALIVE, now)

    # -- receiving
    def handle(self, data: bytes, addr: tuple[str, int], arrived: float) -> None:
        """Check and use one datagram; `Rejected` says why it was dropped."""
        if addr[0] != self.server[0]:
            raise Rejected("foreign sender")
        if len(data) > MAX_PACKET_BYTES:
            raise Rejected("oversized")
        if len(data) < 4:
            raise Rejected("truncated")
        message, size = struct.unpack_from("<HH", data)
        if len(data) - 4 < size:
            raise Rejected("truncated")
        if message == NAT_SERVERINFO:
            self._server_info(parse_server_info(data[4 : 4 + size]))
        elif message == NAT_FRAMEOFDATA:
            self._frame(data, arrived)
        # other messages (responses, model definitions, message strings) carry no pose

    def _server_info(self, info: ServerInfo) -> None:
        self.server_info = info
        version = ".".join(map(str, info.natnet_version))
        if not supported(info.natnet_version):
            self.status = f"NatNet {version} is not supported (3.0 to 4.x are)"
        elif info.multicast is not None and info.multicast != self.multicast:
            mode = "multicast" if info.multicast else "unicast"
            self.status = f"the server streams {mode}, the client is set to the other"
        else:
            self.status = f"connected to {info.application} (NatNet {version})"

    def _frame(self, data: bytes, arrived: float) -> None:
        info = self.server_info
        if info is None:
            raise Rejected("no server info yet")
        if not supported(info.natnet_version):
            raise Rejected("unsupported NatNet version")
        self._last_frame = arrived
        sample = parse_frame(data, info.natnet_version, info.clock_hz, self.body_id)
        pose = body_pose(sample, self.calibration, self.max_mean_error_m)
        reason = self.capture.check(pose, sample.t_capture, arrived)
        if reason is not None:
            raise Rejected(reason)
        self._store(pose, self.capture.to_local(sample.t_capture))

    def _drain(self, sock: socket.socket) -> None:
        for _ in range(256):  # bounded: a flood cannot starve the requests
            try:
                data, addr = sock.recvfrom(MAX_PACKET_BYTES + 1)
            except (BlockingIOError, InterruptedError):
                return
            try:
                self.handle(data, addr, self.clock())
            except Rejected as exc:
                self._reject(exc.reason)
            except Exception as exc:  # noqa: BLE001 - nothing a datagram holds may end this thread
                self._reject(f"unexpected {type(exc).__name__}")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._requests(self.clock())
                ready, _, _ = select.select(self.sockets, [], [], 0.05)
                for sock in ready:
                    self._drain(sock)
            except Exception as exc:  # noqa: BLE001 - a socket error: count it, keep going
                self._reject(f"unexpected {type(exc).__name__}")
                self._stop.wait(0.05)

    @property
    def alive(self) -> bool:
        """Whether the receive thread is still running."""
        return self._thread.is_alive()

    def latest(self):
        pose, age = super().latest()
        return (None, None) if pose is None else (list(pose), age)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        for s in self.sockets:
            s.close()
