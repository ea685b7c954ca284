"""The Tello video path end to end on loopback, no drone: a test pattern encoded to H.264
and sent as the Tello sends it (UDP datagrams of raw NAL units), decoded by djitellopy's
own `BackgroundFrameRead` (PyAV), then checked, recorded to mp4 and logged to rerun."""

import socket
import subprocess
import sys
import time

import numpy as np
import pytest

av = pytest.importorskip("av")
djitellopy = pytest.importorskip("djitellopy")

from jaxview.hw.pattern_stream import (  # noqa: E402
    BARS,
    MAX_DATAGRAM,
    PatternStreamer,
    bar_means,
    datagrams,
    h264_encoder,
    pattern_frame,
    read_counter,
)
from jaxview.hw.video import CAMERA_ENTITY, RerunSink, TelloVideo  # noqa: E402
from jaxview.outputs import OutputError  # noqa: E402

ENCODER = h264_encoder()
needs_h264 = pytest.mark.skipif(ENCODER is None, reason=f"PyAV {av.__version__} has no H.264 encoder (libx264)")
W, H = 320, 240
COLOUR_TOL = 24  # per channel, 0-255: YUV 4:2:0 round trip and compression


def free_udp_port() -> int:
    """A free UDP port (not 11111: parallel test runs on one host must not share it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LoopbackTello:
    """The video half of a Tello: djitellopy's own `get_frame_read` (so `BackgroundFrameRead`
    and its PyAV decode are the real ones) on a loopback port, and a `PatternStreamer` that
    ``streamon`` starts and ``streamoff`` stops, as the stand-in drone does."""

    VS_UDP_IP = "0.0.0.0"
    get_udp_video_address = djitellopy.Tello.get_udp_video_address
    get_frame_read = djitellopy.Tello.get_frame_read

    def __init__(self, port: int):
        self.vs_udp_port = port
        self.background_frame_read = None
        self.streamer = PatternStreamer("127.0.0.1", port, width=W, height=H, fps=30)
        self.commands: list[str] = []

    def streamon(self):
        self.commands.append("streamon")
        self.streamer.start()

    def streamoff(self):
        self.commands.append("streamoff")
        self.streamer.stop()
        if self.background_frame_read is not None:
            self.background_frame_read.stop()
            self.background_frame_read = None


def wait_for(cond, timeout_s: float, step_s: float = 0.02):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        value = cond()
        if value:
            return value
        time.sleep(step_s)
    return cond()


def test_pattern_reads_back_exactly():
    for n in (0, 1, 5, 1234, 65535):
        img = pattern_frame(n, W, H)
        assert img.shape == (H, W, 3) and img.dtype == np.uint8
        assert read_counter(img) == n
        np.testing.assert_allclose(bar_means(img), BARS)
    assert not np.array_equal(pattern_frame(1, W, H), pattern_frame(2, W, H))  # it moves
    chunks = datagrams(bytes(5000))
    assert [len(c) for c in chunks] == [MAX_DATAGRAM] * 3 + [5000 - 3 * MAX_DATAGRAM]


@needs_h264
def test_stream_is_tello_shaped():
    """Datagrams of at most 1460 bytes of Annex-B H.264, SPS+PPS before every keyframe (twice a second)."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    streamer = PatternStreamer("127.0.0.1", rx.getsockname()[1], width=W, height=H, fps=30).start()
    chunks = []
    try:
        t_end = time.monotonic() + 1.2
        while time.monotonic() < t_end:
            chunks.append(rx.recv(65536))
    finally:
        streamer.stop()
        rx.close()
    assert not streamer.running and 30 <= streamer.frames <= 45
    assert chunks and max(len(c) for c in chunks) <= MAX_DATAGRAM
    stream = b"".join(chunks)
    assert stream.startswith(b"\x00\x00\x00\x01")
    nal_types = [stream[i + 3] & 0x1F for i in range(len(stream) - 3) if stream[i : i + 3] == b"\x00\x00\x01"]
    assert nal_types.count(7) >= 2 and nal_types.count(8) >= 2 and nal_types.count(5) >= 2  # SPS, PPS, IDR


@needs_h264
def test_video_end_to_end(tmp_path):
    tello = LoopbackTello(free_udp_port())
    rrd, mp4 = tmp_path / "camera.rrd", tmp_path / "camera.mp4"
    import rerun as rr

    rec = rr.RecordingStream("jaxview_video_test")
    rec.save(str(rrd))
    sink = RerunSink(rec, max_hz=5.0, timeline="video_time")

    def broken_sink(frame, t):
        raise RuntimeError("a sink that fails")

    video = TelloVideo(tello, sinks=[sink, broken_sink], stop_timeout_s=2.0)
    try:
        assert video.latest() == (None, None)
        video.start()
        video.record(mp4)
        with pytest.raises(OutputError):
            TelloVideo(tello).record(tmp_path / "camera.rrd", force=False)  # exists: refused before any work
        assert wait_for(lambda: video.latest()[0] is not None, 10.0), video.stats()
        time.sleep(0.3)
        frame, age = video.latest()
        assert frame.shape == (H, W, 3) and frame.dtype == np.uint8 and 0 <= age < 0.5
        assert np.abs(bar_means(frame) - BARS).max() < COLOUR_TOL
        first = read_counter(frame)
        assert wait_for(lambda: read_counter(video.latest()[0]) >= first + 10, 3.0)  # frames keep coming
        assert first <= tello.streamer.frames
        assert video.stats()["sink_errors"] >= 1  # counted, not raised

        tello.streamer.stop()  # the drone's video drops out: the age grows, nothing raises
        time.sleep(0.5)
        assert video.latest()[1] > 0.3
    finally:
        t0 = time.monotonic()
        path = video.stop()
        stop_s = time.monotonic() - t0
    assert stop_s < 2.5, stop_s
    assert video.stop() is None  # twice is fine
    assert tello.commands == ["streamon", "streamoff"]
    assert video.frames > 20 and video.stats().get("open_failures", 0) == 0

    assert path == mp4 and mp4.exists() and not list(tmp_path.glob(".*partial*"))
    with av.open(str(mp4)) as container:
        decoded = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(decoded) > 20 and decoded[-1].shape == (H, W, 3)
    assert np.abs(bar_means(decoded[-1]) - BARS).max() < COLOUR_TOL
    counters = [read_counter(f) for f in decoded]
    assert counters[-1] > counters[0]

    rec.flush()
    rec.disconnect()
    assert sink.logged >= 2
    out = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "print", "--verbose", str(rrd)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.count(f"/{CAMERA_ENTITY}@EncodedImage:blob") == sink.logged  # one JPEG per logged frame


class DeadTello:
    """A Tello that does not answer and streams nothing."""

    background_frame_read = None

    def streamon(self):
        raise OSError("no answer")

    streamoff = streamon

    def get_frame_read(self, with_queue=False, max_queue_len=32):
        raise OSError("no stream")


def test_stop_is_bounded_and_quiet_without_a_stream():
    video = TelloVideo(DeadTello(), retry_s=0.05, stop_timeout_s=1.0).start()
    time.sleep(0.3)
    assert video.latest() == (None, None)
    t0 = time.monotonic()
    assert video.stop() is None
    assert time.monotonic() - t0 < 1.5
    stats = video.stats()
    assert stats["command_errors"] == 2 and stats["open_failures"] >= 2

    # listening only, nothing sent: djitellopy's open waits for data; stop does not wait for it
    video = TelloVideo(port=free_udp_port(), stop_timeout_s=0.5).start()
    time.sleep(0.2)
    t0 = time.monotonic()
    video.stop()
    assert time.monotonic() - t0 < 1.0
