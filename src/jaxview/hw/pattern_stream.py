"""A moving test pattern streamed as raw H.264 over UDP, the way the Tello streams its camera.

The real Tello, after ``streamon``, sends Annex-B H.264 (960x720, ~30 fps) to the
client's UDP port 11111 in datagrams of at most 1460 bytes. `PatternStreamer`
does the same with a small synthetic picture, so the whole decode path
(djitellopy's `BackgroundFrameRead`, PyAV, ffmpeg's h264 decoder) runs without a
drone:

    streamer = PatternStreamer("127.0.0.1", 11111)   # on ``streamon``
    streamer.start()
    ...
    streamer.stop()                                  # on ``streamoff``

The picture (`pattern_frame`): eight colour bars (`BARS`) over the top
`BAR_FRACTION` of the frame; below them a row of `COUNTER_BITS` black/white
cells holding the frame number in binary (most significant bit first,
`read_counter` reads it back from a decoded frame); a white block that moves one
cell per frame along the bottom row. Every keyframe (each ``gop`` frames,
default 0.5 s) carries SPS and PPS, so a decoder joining late starts within a GOP.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from fractions import Fraction

import numpy as np

log = logging.getLogger("jaxview.hw.pattern_stream")

TELLO_VIDEO_PORT = 11111
MAX_DATAGRAM = 1460  # bytes: the Tello's video datagram size
H264_ENCODERS = ("libx264", "libopenh264")  # software encoders a PyAV wheel may carry, preferred first

# White, yellow, cyan, green, magenta, red, blue, black (RGB, 0-255).
BARS = np.array(
    [[255, 255, 255], [255, 255, 0], [0, 255, 255], [0, 255, 0], [255, 0, 255], [255, 0, 0], [0, 0, 255], [0, 0, 0]],
    dtype=np.uint8,
)
BAR_FRACTION = 0.6  # of the height: colour bars
COUNTER_FRACTION = 0.2  # of the height: the counter row, below the bars; the moving block fills the rest
COUNTER_BITS = 16


def _bands(height: int) -> tuple[int, int]:
    """Row where the bars end and row where the counter row ends (pixels)."""
    bars_end = int(round(height * BAR_FRACTION))
    return bars_end, bars_end + int(round(height * COUNTER_FRACTION))


def pattern_frame(n: int, width: int = 320, height: int = 240) -> np.ndarray:
    """Frame number ``n`` of the test pattern, HxWx3 uint8 RGB."""
    img = np.zeros((height, width, 3), dtype=np.uint8)
    bars_end, counter_end = _bands(height)
    cols = np.arange(width) * len(BARS) // width
    img[:bars_end] = BARS[cols][None]
    bits = (n >> np.arange(COUNTER_BITS - 1, -1, -1)) & 1
    img[bars_end:counter_end] = (bits[np.arange(width) * COUNTER_BITS // width] * 255).astype(np.uint8)[None, :, None]
    cell = width // COUNTER_BITS
    x0 = (n % COUNTER_BITS) * cell
    img[counter_end:, x0 : x0 + cell] = 255
    return img


def bar_means(frame: np.ndarray) -> np.ndarray:
    """Mean RGB of the middle half of each colour bar, (len(BARS), 3) float."""
    height, width = frame.shape[:2]
    bars_end, _ = _bands(height)
    rows = frame[bars_end // 4 : 3 * bars_end // 4].astype(float)
    out = []
    for i in range(len(BARS)):
        lo, hi = i * width // len(BARS), (i + 1) * width // len(BARS)
        q = (hi - lo) // 4
        out.append(rows[:, lo + q : hi - q].mean(axis=(0, 1)))
    return np.array(out)


def read_counter(frame: np.ndarray) -> int:
    """The frame number written into a (decoded) pattern frame."""
    height, width = frame.shape[:2]
    bars_end, counter_end = _bands(height)
    mid = (bars_end + counter_end) // 2
    band = frame[mid - 2 : mid + 3].astype(float).mean(axis=(0, 2))
    value = 0
    for i in range(COUNTER_BITS):
        lo, hi = i * width // COUNTER_BITS, (i + 1) * width // COUNTER_BITS
        q = (hi - lo) // 4
        value = (value << 1) | int(band[lo + q : hi - q].mean() > 128)
    return value


def datagrams(payload: bytes, size: int = MAX_DATAGRAM) -> list[bytes]:
    """``payload`` split into chunks of at most ``size`` bytes."""
    return [payload[i : i + size] for i in range(0, len(payload), size)]


def h264_encoder() -> str | None:
    """Name of a software H.264 encoder in the installed PyAV that opens, or None."""
    import av

    for name in H264_ENCODERS:
        if name not in av.codecs_available:
            continue
        try:
            ctx = av.CodecContext.create(name, "w")
            ctx.width, ctx.height, ctx.pix_fmt, ctx.time_base = 64, 64, "yuv420p", Fraction(1, 30)
            ctx.open()
            return name
        except Exception as exc:  # a wheel may list an encoder it cannot open
            log.debug("encoder %s unusable: %s", name, exc)
    return None


def open_encoder(width: int, height: int, fps: int, gop: int, name: str | None = None):
    """An opened PyAV H.264 encoder context: Annex-B output, SPS+PPS before every keyframe, no B-frames."""
    import av

    name = name or h264_encoder()
    if name is None:
        raise RuntimeError(f"no H.264 encoder in PyAV {av.__version__} (tried {', '.join(H264_ENCODERS)})")
    ctx = av.CodecContext.create(name, "w")
    ctx.width, ctx.height, ctx.pix_fmt = width, height, "yuv420p"
    ctx.time_base = Fraction(1, fps)
    ctx.framerate = Fraction(fps, 1)
    ctx.gop_size = gop
    ctx.max_b_frames = 0
    ctx.thread_count = 1
    ctx.bit_rate = 400_000
    if name == "libx264":
        # no global header: libx264 writes Annex-B and repeats SPS/PPS on every IDR
        ctx.options = {
            "preset": "ultrafast",
            "tune": "zerolatency",
            "x264-params": f"keyint={gop}:min-keyint={gop}:scenecut=0:repeat-headers=1",
        }
    ctx.open()
    return ctx


class PatternStreamer:
    """Streams `pattern_frame` as H.264 over UDP to ``(host, port)`` from a thread.

    ``start()`` and ``stop()`` are idempotent and never block for long; ``frames``
    counts frames sent, ``errors`` failed sends (a missing listener is not an error).
    """

    def __init__(
        self,
        host: str,
        port: int = TELLO_VIDEO_PORT,
        width: int = 320,
        height: int = 240,
        fps: int = 30,
        gop: int | None = None,
        encoder: str | None = None,
    ):
        self.addr = (host, port)
        self.width, self.height, self.fps = width, height, fps
        self.gop = gop or max(1, fps // 2)
        self.encoder = encoder
        self.frames = 0
        self.errors = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> PatternStreamer:
        """Open the encoder (raises RuntimeError if there is none) and start streaming."""
        if self.running:
            return self
        ctx = open_encoder(self.width, self.height, self.fps, self.gop, self.encoder)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(ctx,), name="pattern-streamer", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self._thread = None

    def _send(self, sock: socket.socket, payload: bytes) -> None:
        for chunk in datagrams(payload):
            try:
                sock.sendto(chunk, self.addr)
            except ConnectionRefusedError:  # ICMP from a port nobody listens on yet
                pass
            except OSError as exc:
                self.errors += 1
                log.debug("video send failed: %s", exc)

    def _run(self, ctx) -> None:
        import av

        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        period = 1.0 / self.fps
        next_t = time.monotonic()
        n = 0
        try:
            while not self._stop.is_set():
                frame = av.VideoFrame.from_ndarray(pattern_frame(n, self.width, self.height), format="rgb24")
                frame = frame.reformat(format="yuv420p")
                frame.pts = n
                for packet in ctx.encode(frame):
                    self._send(sock, bytes(packet))
                self.frames = n = n + 1
                next_t += period
                delay = next_t - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
                else:
                    next_t = time.monotonic()  # fell behind: do not burst to catch up
        except Exception as exc:
            log.error("pattern streamer stopped: %s", exc)
        finally:
            sock.close()
