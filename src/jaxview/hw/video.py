"""The Tello's camera: decoded frames, a rerun view and an mp4 recording, never in the way of flight.

`TelloVideo(tello)` sends ``streamon`` and reads frames with djitellopy's own
`Tello.get_frame_read()` (a `BackgroundFrameRead`: PyAV/ffmpeg decoding the raw
H.264 the drone sends to UDP 11111) from a background thread:

    video = TelloVideo(driver.tello, sinks=[RerunSink(rec)]).start()
    frame, age = video.latest()          # HxWx3 uint8 RGB and its age in s, or (None, None)
    video.record("runs/x/camera.mp4")    # decoded frames -> mp4, renamed into place when finished
    video.stop()                         # streamoff, close; bounded, never raises

Without a Tello object (``TelloVideo(port=11111)``) it only listens: no
``streamon``/``streamoff`` is sent. Every failure (no stream, the decoder dying,
a sink or the recorder failing) is logged and counted in `stats()`; the reader
reopens the stream every ``retry_s``. A stream that goes quiet shows as a growing
age in `latest()`. djitellopy's decode thread blocks in its read while no data
arrives and cannot be interrupted; `stop()` does not wait for it (it is a daemon
thread that finishes on the next frame or with the process), so a restart in the
same process may not rebind the port until the stream resumes.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np

log = logging.getLogger("jaxview.hw.video")

CAMERA_ENTITY = "drone/camera/image"
TELLO_VIDEO_PORT = 11111
RECORD_ENCODERS = ("libx264", "mpeg4")  # mp4 encoders, preferred first; ffmpeg always has mpeg4

Sink = Callable[[np.ndarray, float], None]  # (frame HxWx3 uint8 RGB, arrival time.monotonic() s)


def is_placeholder(frame: np.ndarray) -> bool:
    """djitellopy's initial `BackgroundFrameRead.frame`: 300x400 zeros, not a camera frame."""
    return frame.shape == (300, 400, 3) and not frame.any()


class UdpVideoSource:
    """A Tello-shaped source for a raw H.264 UDP stream nobody needs to switch on:
    ``get_frame_read`` gives djitellopy's `BackgroundFrameRead` on ``udp://@host:port``."""

    def __init__(self, port: int = TELLO_VIDEO_PORT, host: str = "0.0.0.0"):
        self.address = f"udp://@{host}:{port}"
        self.background_frame_read = None

    def streamon(self) -> None:
        pass

    def streamoff(self) -> None:
        pass

    def get_frame_read(self, with_queue: bool = False, max_queue_len: int = 32):
        if self.background_frame_read is None:
            from djitellopy.tello import BackgroundFrameRead

            reader = BackgroundFrameRead(self, self.address, with_queue, max_queue_len)
            reader.start()
            self.background_frame_read = reader
        return self.background_frame_read


class RerunSink:
    """Logs frames to rerun at ``entity``, at most ``max_hz`` per second, JPEG-compressed
    (``jpeg_quality`` 1-100; None logs raw `rr.Image`, ~0.2 MB per 320x240 frame, 2 MB at 960x720).

    Frames are logged from the video thread, so they carry rerun's automatic
    ``log_time`` (wall clock); with ``timeline`` they also get that timeline as a
    duration in s since ``t0`` (time.monotonic()).
    """

    def __init__(
        self,
        rec=None,
        entity: str = CAMERA_ENTITY,
        max_hz: float | None = 10.0,
        jpeg_quality: int | None = 75,
        timeline: str | None = None,
        t0: float | None = None,
    ):
        self.rec, self.entity, self.jpeg_quality, self.timeline = rec, entity, jpeg_quality, timeline
        self.min_dt = 1.0 / max_hz if max_hz else 0.0
        self.t0 = time.monotonic() if t0 is None else t0
        self.last_t = -np.inf
        self.logged = 0

    def __call__(self, frame: np.ndarray, t: float) -> None:
        if t - self.last_t < self.min_dt:
            return
        import rerun as rr

        rec = self.rec or rr.get_data_recording()
        if rec is None:
            return
        image = rr.Image(frame, color_model="RGB")
        if self.jpeg_quality is not None:
            image = image.compress(jpeg_quality=self.jpeg_quality)
        if self.timeline:
            rec.set_time(self.timeline, duration=t - self.t0)
        rec.log(self.entity, image)
        self.last_t = t
        self.logged += 1


def record_encoder() -> str:
    """The first of `RECORD_ENCODERS` the installed PyAV has."""
    import av

    return next((name for name in RECORD_ENCODERS if name in av.codecs_available), "mpeg4")


class Mp4Writer:
    """Decoded frames into an mp4 at ``path``, written to a hidden temporary file and
    renamed into place by `close()` (`jaxview.outputs.atomic_file`). The stream takes the
    first frame's size; timestamps are arrival times (ms), so gaps stay gaps."""

    def __init__(self, path: str | Path, force: bool = False, fps: int = 30):
        from jaxview.outputs import atomic_file

        self.path = Path(path)
        self.fps = fps
        self.frames = 0
        self._stack = contextlib.ExitStack()
        self._tmp = self._stack.enter_context(atomic_file(path, force))  # OutputError now if path exists
        self._container = None
        self._stream = None
        self._t0 = None
        self._last_pts = -1

    def _open(self, width: int, height: int) -> None:
        from fractions import Fraction

        import av

        self._container = av.open(str(self._tmp), "w")
        name = record_encoder()
        options = {"preset": "ultrafast", "crf": "23"} if name == "libx264" else {}
        stream = self._container.add_stream(name, rate=self.fps, options=options)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.time_base = Fraction(1, 1000)
        stream.codec_context.time_base = Fraction(1, 1000)
        stream.codec_context.thread_count = 1
        if name == "mpeg4":
            stream.bit_rate = 2_000_000
        self._stream = stream

    def write(self, frame: np.ndarray, t: float) -> None:
        """Append ``frame`` (HxWx3 uint8 RGB) that arrived at ``t`` (time.monotonic(), s)."""
        import av

        if self._stream is None:
            self._open(frame.shape[1], frame.shape[0])
            self._t0 = t
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
        if (vf.width, vf.height) != (self._stream.width, self._stream.height):
            vf = vf.reformat(self._stream.width, self._stream.height)
        pts = max(int(round((t - self._t0) * 1000)), self._last_pts + 1)
        vf.pts = self._last_pts = pts
        for packet in self._stream.encode(vf):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> Path | None:
        """Finish the file and move it into place; the path, or None if no frame was written (no file)."""
        try:
            if self._container is not None:
                for packet in self._stream.encode(None):
                    self._container.mux(packet)
                self._container.close()
        except BaseException as exc:
            self._stack.__exit__(type(exc), exc, exc.__traceback__)  # deletes the temporary file
            raise
        if self.frames == 0:
            self._stack.__exit__(_NothingRecorded, _NothingRecorded(), None)
            return None
        self._stack.close()  # the rename
        return self.path


class _NothingRecorded(Exception):
    pass


class TelloVideo:
    """Frames from a Tello's camera, read in a background thread (see the module docstring).

    ``tello``: a djitellopy `Tello` (or anything with ``streamon``, ``streamoff`` and
    ``get_frame_read(with_queue=..., max_queue_len=...)``); None listens on ``host:port``.
    ``sinks``: callables ``(frame, t)`` called in the video thread for every frame.
    ``retry_s``: wait between attempts to open the stream; ``stop_timeout_s`` bounds `stop()`.
    """

    def __init__(
        self,
        tello=None,
        *,
        port: int = TELLO_VIDEO_PORT,
        host: str = "0.0.0.0",
        sinks: list[Sink] | tuple[Sink, ...] = (),
        retry_s: float = 2.0,
        poll_s: float = 0.01,
        stop_timeout_s: float = 3.0,
        clock=time.monotonic,
    ):
        self.switch_stream = tello is not None
        self.tello = tello if tello is not None else UdpVideoSource(port, host)
        self.sinks: list[Sink] = list(sinks)
        self.retry_s, self.poll_s, self.stop_timeout_s = retry_s, poll_s, stop_timeout_s
        self.clock = clock
        self.counts: Counter[str] = Counter()
        self._lock = threading.Lock()  # the latest frame
        self._rec_lock = threading.Lock()  # the recorder
        self._latest: tuple[np.ndarray, float] | None = None
        self._writer: Mp4Writer | None = None
        self._reader = None
        self._last_obj = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._streaming = False  # streamon sent, streamoff not yet

    # -- the caller's side -------------------------------------------------------------------------------------

    def start(self) -> TelloVideo:
        """Send ``streamon`` (waits for the drone's answer, up to djitellopy's response timeout; a failure
        is logged and counted) and start reading frames; idempotent. Call it before takeoff."""
        if self._thread is not None and self._thread.is_alive():
            return self
        if self.switch_stream and not self._streaming:
            self._command("streamon")
            self._streaming = True  # even if unanswered: the drone may have heard it
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="tello-video", daemon=True)
        self._thread.start()
        return self

    def latest(self) -> tuple[np.ndarray, float] | tuple[None, None]:
        """(the newest frame, HxWx3 uint8 RGB, and its age in s), or (None, None) before the first frame."""
        with self._lock:
            latest = self._latest
        if latest is None:
            return None, None
        frame, t = latest
        return frame, self.clock() - t

    @property
    def frames(self) -> int:
        return self.counts["frames"]

    def stats(self) -> dict[str, int]:
        """Counts: frames, open_failures, reader_lost, sink_errors, record_errors, command_errors, ..."""
        return dict(self.counts)

    def add_sink(self, sink: Sink) -> None:
        self.sinks.append(sink)

    def record(self, path: str | Path, force: bool = False, fps: int = 30) -> None:
        """Record decoded frames to the mp4 ``path`` until `stop_recording()` or `stop()`.
        Raises `jaxview.outputs.OutputError` now if ``path`` exists (unless ``force``)."""
        writer = Mp4Writer(path, force, fps)
        with self._rec_lock:
            old, self._writer = self._writer, writer
        if old is not None:
            self._finish(old)

    def stop_recording(self) -> Path | None:
        """Finish the recording: its path, or None (nothing recorded, or it failed). Never raises."""
        with self._rec_lock:
            writer, self._writer = self._writer, None
        return None if writer is None else self._finish(writer)

    def stop(self) -> Path | None:
        """Send ``streamoff``, stop reading and finish any recording (its path is returned), within about
        ``stop_timeout_s``. Never raises."""
        deadline = self.clock() + self.stop_timeout_s
        self._stop.set()
        try:
            if self._streaming:
                self._streaming = False
                self._command("streamoff", timeout_s=max(0.1, 0.5 * self.stop_timeout_s))
            if self._thread is not None:
                self._thread.join(max(0.0, deadline - self.clock()))
                if self._thread.is_alive():  # inside djitellopy's open (FRAME_GRAB_TIMEOUT): it closes itself
                    log.warning("video thread still opening the stream; left to finish on its own")
            else:
                self._close_reader()
        except Exception as exc:
            log.error("video shutdown: %s", exc)
        return self.stop_recording()

    # -- internals ---------------------------------------------------------------------------------------------

    def _command(self, name: str, timeout_s: float | None = None) -> bool:
        """``tello.streamon()``/``streamoff()``; with ``timeout_s``, in a helper thread waited on that long."""
        ok = [False]

        def call():
            try:
                getattr(self.tello, name)()
                ok[0] = True
            except Exception as exc:  # no answer, an SDK error: the flight goes on without video
                self.counts["command_errors"] += 1
                log.warning("%s failed: %s", name, exc)

        if timeout_s is None:
            call()
        else:
            worker = threading.Thread(target=call, name=f"tello-{name}", daemon=True)
            worker.start()
            worker.join(timeout_s)
            if worker.is_alive():
                self.counts["command_errors"] += 1
                log.warning("%s: no answer within %.1f s", name, timeout_s)
        return ok[0]

    def _run(self) -> None:
        failing = False
        reader = None
        while not self._stop.is_set():
            try:
                if reader is None:
                    reader = self._reader = self.tello.get_frame_read(with_queue=True)  # blocks while probing
                    self._last_obj = None
                    if failing:
                        log.info("video stream open again")
                    failing = False
                    continue
                frame = self._pull(reader)
                if frame is not None:
                    self._deliver(frame, self.clock())
                elif not reader.worker.is_alive():  # djitellopy's decoder gave up (e.g. too few frames)
                    self.counts["reader_lost"] += 1
                    log.warning("video decoder stopped; reopening")
                    self._close_reader()
                    reader = None
                else:
                    self._stop.wait(self.poll_s)
            except Exception as exc:
                self.counts["open_failures"] += 1
                (log.debug if failing else log.warning)("video stream not available: %s", exc)
                failing = True
                self._close_reader()
                reader = None
                self._stop.wait(self.retry_s)
        self._close_reader()

    def _pull(self, reader) -> np.ndarray | None:
        """The next new frame from ``reader``, or None."""
        frame = reader.frame  # with a queue: pops the oldest queued frame (or None)
        if getattr(reader, "with_queue", False) or frame is None:
            return frame
        if frame is self._last_obj:  # a reader made without a queue: only new objects are new frames
            return None
        first, self._last_obj = self._last_obj is None, frame
        return None if first and is_placeholder(frame) else frame

    def _deliver(self, frame: np.ndarray, t: float) -> None:
        self.counts["frames"] += 1
        with self._lock:
            self._latest = (frame, t)
        with self._rec_lock:
            writer = self._writer
            if writer is not None:
                try:
                    writer.write(frame, t)
                except Exception as exc:
                    self.counts["record_errors"] += 1
                    log.error("recording failed, stopped: %s", exc)
                    self._writer = None
                    threading.Thread(target=self._finish, args=(writer,), daemon=True).start()
        for sink in self.sinks:
            try:
                sink(frame, t)
            except Exception as exc:
                self.counts["sink_errors"] += 1
                if self.counts["sink_errors"] == 1:
                    log.error("video sink %r failed: %s", sink, exc)

    def _close_reader(self) -> None:
        """Stop djitellopy's reader; close its container when its thread has ended (else it closes itself)."""
        reader, self._reader = self._reader, None
        if reader is None:
            return
        try:
            reader.stop()
            if getattr(self.tello, "background_frame_read", None) is reader:
                self.tello.background_frame_read = None  # so a later get_frame_read opens the stream anew
            worker = getattr(reader, "worker", None)
            if worker is not None and not worker.is_alive() and worker.ident is not None:
                reader.container.close()
        except Exception as exc:
            log.debug("closing the video reader: %s", exc)

    def _finish(self, writer: Mp4Writer) -> Path | None:
        try:
            path = writer.close()
            if path is None:
                log.warning("%s: no frames recorded, no file written", writer.path)
            else:
                log.info("%s: %d frames recorded", path, writer.frames)
            return path
        except Exception as exc:
            self.counts["record_errors"] += 1
            log.error("%s: recording not finished: %s", writer.path, exc)
            return None
