"""`RunLogger`: a run (simulated or flown) into a recording at reduced rates, off the loop's thread.

The 100 Hz loop hands one `TickSample` per tick to `RunLogger.tick` (a queue put, tens of
microseconds); a worker thread does the rest at the `LogRates`:

* every tick: the weighted cost terms c1..c9 and fov (evaluated in batches, vmapped, at the
  drone's pose with c8, c9 of the step to the command), the view cost and the flags, sent as
  columns every ``flush_s``;
* ``pose_hz``: the drone (body frame, true box), the commanded collision cuboid, the arm's
  collision and occlusion hulls, the viewing hull (as columns every ``flush_s``); the alternates
  and the move path when they change;
* ``image_hz``: the drone camera's RGB render (and an arm camera's) from a `CameraRenderer`;
* ``map_hz``: the cost map at EE height, as an image with markers and as a textured plane.

Nothing is dropped unless ``drop_when_full`` (the hardware's choice): a full queue then loses
samples (counted) instead of blocking the loop. `close` drains the queue and flushes the recording.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
import rerun as rr

from jaxview import objectives as ob
from jaxview.viz import log as L
from jaxview.viz import paths as P
from jaxview.viz.blueprint import TIMELINE
from jaxview.viz.stream import close, flush

CLOSE_TIMEOUT_S = 5.0  # s: a close that must not hang (after a landing, a failed run) waits this long for the worker

CHUNK = 64  # ticks per vmapped cost-term evaluation (the last chunk is padded: one compiled shape)
LIVE_FLUSH_S = 0.2  # s: how stale the 3-D view and the plots may be in a live viewer


@dataclasses.dataclass(frozen=True)
class LogRates:
    """How often each stream is logged (Hz of run time) and how big the images are."""

    pose_hz: float = 10.0  # 3-D geometry
    image_hz: float = 10.0  # camera images
    map_hz: float = 1.0  # the cost map (image and textured plane)
    map_resolution: int = 40  # cells per side (10 cm over the default 4 m workspace)
    image_width: int = 320  # px of the rendered camera images (the design Camera scaled: same field of view)
    jpeg_quality: int = 75
    flush_s: float = 0.5  # time series and 3-D poses are sent in columns this often (s of run time)
    queue_ticks: int = 256  # samples the worker may lag behind


@dataclasses.dataclass(frozen=True)
class TickSample:
    """What the operator's views show at one tick (world frame, m, rad)."""

    t: float  # s on the recording's timeline
    drone: np.ndarray  # (4,) the drone's pose (simulation: the true one)
    command: np.ndarray  # (4,) the command sent
    keypoints: np.ndarray  # (K, 3) the arm polyline, base .. EE
    measured: np.ndarray | None = None  # (4,) the pose the planner was given (default: drone)
    qpos: np.ndarray | None = None  # the MuJoCo world's qpos, for the camera renders (simulation)
    alternates: np.ndarray | None = None  # (A, 4) the bank, best first
    alternate_costs: np.ndarray | None = None  # (A,)
    selected: int | None = None  # the highlighted alternate
    waypoints: np.ndarray | None = None  # (M, 4) the move under way, if any
    waypoint: int = 0  # its current waypoint
    metrics: dict = dataclasses.field(default_factory=dict)  # name -> float: visible, occluded, view_cost, ...


def pilot_sample(t: float, pilot, drone, command, keypoints, *, measured=None, qpos=None, metrics=None) -> TickSample:
    """A `TickSample` with the `jaxview.Pilot`'s alternate bank (best first, the highlighted one) and
    its move under way, read under the pilot's lock."""
    with pilot.lock:
        bank = pilot.bank
        poses, costs, cursor = bank.poses, bank.costs, (bank.cursor if len(bank) else None)
    move = pilot.transition
    return TickSample(
        float(t),
        np.asarray(drone, float),
        np.asarray(command, float),
        np.asarray(keypoints),
        measured=None if measured is None else np.asarray(measured, float),
        qpos=qpos,
        alternates=poses,
        alternate_costs=costs,
        selected=cursor,
        waypoints=None if move is None else move.waypoints,
        waypoint=0 if move is None else int(move.index),
        metrics=metrics or {},
    )


def terms_kernel(x, current, keypoints, planes, cost):
    """(10,) weighted terms (`objectives.TERMS` order) of pose ``x`` with ``current`` for c8, c9."""
    _, br = ob.weighted_cost(x, ob.Context(planes, keypoints, current), cost, ob.TERMS)
    return jnp.stack([br[k] for k in ob.TERMS])


class _Every:
    """True once per period of ``hz`` (Hz) of sample time, at the first sample of each period."""

    def __init__(self, hz: float):
        self.hz, self.next = float(hz), 0

    def __call__(self, t: float) -> bool:
        if self.hz <= 0 or t * self.hz + 1e-6 < self.next:
            return False
        self.next = math.floor(t * self.hz + 1e-6) + 1
        return True


class RunLogger:
    """Logs `TickSample`s of one run to ``rec`` (see the module docstring).

    ``planner``: the `ViewpointPlanner` whose costs, planes and hulls are shown (its scene is
    logged at once). ``renderer``: a `CameraRenderer` (made on the loop's thread: it copies the
    world's model; its GL context opens in the worker, which closes it), or None (hardware: the
    video sink logs the images). ``threaded=False`` logs inside `tick` (tests, notebooks).
    ``image_size`` (width, height) px of the drone camera's images, for its pinhole: default the
    renders' (`LogRates.image_width`); the Tello streams 960 x 720."""

    def __init__(
        self,
        rec: rr.RecordingStream,
        planner,
        *,
        rates: LogRates | None = None,
        renderer=None,
        timeline: str = TIMELINE,
        threaded: bool = True,
        drop_when_full: bool = False,
        image_size: tuple[int, int] | None = None,
    ):
        self.rec, self.planner, self.rates, self.timeline = rec, planner, rates or LogRates(), timeline
        self.cost = planner.config.cost
        self._cost_dev = jax.tree.map(lambda v: jnp.asarray(v, planner.dtype), self.cost)
        self._terms = jax.jit(jax.vmap(terms_kernel, in_axes=(0, 0, 0, None, None)))
        self._renderer = renderer
        self.drop_when_full = drop_when_full
        self.counts = {"ticks": 0, "poses": 0, "images": 0, "maps": 0, "dropped": 0}
        self.main_s = self.worker_cpu_s = self.close_s = 0.0
        self.closed = False  # close() has been called
        self.cpu_s = dict.fromkeys(("poses", "images", "maps", "series"), 0.0)
        self.busy_s = dict.fromkeys(self.cpu_s, 0.0)
        self._every = {k: _Every(getattr(self.rates, f"{k}_hz")) for k in ("pose", "image", "map")}
        self._flush = _Every(1.0 / self.rates.flush_s)
        self._rows: list[TickSample] = []
        self._last_alts = self._last_move = None
        self._poses: list[TickSample] = []
        self._error: BaseException | None = None
        self._warm_up()
        L.log_scene(rec, planner.scene)
        L.log_styles(rec, self.cost)
        L.log_pinhole(rec, self.cost.camera, resolution=image_size or self._image_size())
        L.log_series_styles(rec)
        self._queue: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._queue = queue.Queue(maxsize=self.rates.queue_ticks)
            self._ready = threading.Event()
            self._thread = threading.Thread(target=self._run, name="jaxview-rerun", daemon=True)
            self._thread.start()
            self._ready.wait(60.0)  # the renderer's GL context and first frame (0.2 s) before the loop starts
        else:
            self._warm_renderer()

    # ------------------------------------------------------------------ the loop's side
    def _image_size(self) -> tuple[int, int]:
        cam = self.cost.camera.scaled(self.rates.image_width)
        return cam.width, cam.height

    def _warm_up(self) -> None:
        """Compile the term kernel and the cost map before the loop starts."""
        pts = self.planner.keypoints(np.asarray(self.planner.scene.q0))  # the loop hands keypoints
        z = np.zeros((CHUNK, 4), pts.dtype)
        self._terms(z, z, np.repeat(pts[None], CHUNK, axis=0), self.planner.planes, self._cost_dev).block_until_ready()
        if self.rates.map_hz > 0:
            self.planner.cost_map(pts, resolution=self.rates.map_resolution)

    def tick(self, sample: TickSample) -> None:
        """Hand one tick over (the worker logs it); raises if the worker has failed."""
        t0 = time.perf_counter()
        if self._error is not None:
            raise RuntimeError(f"rerun logging failed: {self._error!r}") from self._error
        if self._queue is None:
            self._process(sample)
        elif self.drop_when_full:
            try:
                self._queue.put_nowait(sample)
            except queue.Full:
                self.counts["dropped"] += 1
        else:
            while True:  # block (never lose a sample) but notice a dead worker
                try:
                    self._queue.put(sample, timeout=1.0)
                    break
                except queue.Full:
                    if self._error is not None or not self._thread.is_alive():
                        raise RuntimeError(f"rerun logging failed: {self._error!r}") from self._error
        self.main_s += time.perf_counter() - t0

    def close(self, disconnect: bool = True, timeout_s: float | None = None) -> dict:
        """Log what is queued, flush the recording to its sinks (and ``disconnect`` them: files are
        then complete) and return the logging statistics: counts per stream and milliseconds per
        tick on the loop's thread and in the worker. ``timeout_s``: wait at most this long for the
        worker (a stuck sink: a dead viewer, a full disk), then raise instead of hanging."""
        t0 = time.perf_counter()
        self.closed = True
        if self._thread is not None:
            self._queue.put(None, timeout=timeout_s)  # queue.Full when the worker takes nothing
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise RuntimeError(f"rerun logging did not finish within {timeout_s} s (a stuck sink?)")
        else:
            self._finish()
            self._close_renderer()
        if disconnect:
            close(self.rec)
        else:
            flush(self.rec)
        self.close_s = time.perf_counter() - t0
        if self._error is not None:
            raise RuntimeError(f"rerun logging failed: {self._error!r}") from self._error
        n = max(self.counts["ticks"], 1)
        return {
            **self.counts,
            "main_ms_per_tick": 1e3 * self.main_s / n,  # wall time in `tick`, on the loop's thread
            "worker_cpu_ms_per_tick": 1e3 * self.worker_cpu_s / n,  # CPU time of the logging itself
            "close_s": self.close_s,  # draining the queue and flushing at the end
            "cpu_ms_per_tick": {k: 1e3 * v / n for k, v in self.cpu_s.items()},  # by stream, this thread's CPU
            "busy_ms_per_tick": {k: 1e3 * v / n for k, v in self.busy_s.items()},  # wall, with XLA's and GL's threads
        }

    # ------------------------------------------------------------------ the worker
    def _warm_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.render(self._renderer.data.qpos.copy())

    def _run(self) -> None:
        try:
            try:
                self._warm_renderer()
            finally:
                self._ready.set()
            while (sample := self._queue.get()) is not None:
                self._process(sample)
        except BaseException as exc:  # reported by the next tick or close
            self._error = exc
            while self._queue.get() is not None:  # keep draining so the loop never blocks
                pass
        finally:
            if self._error is None:
                try:
                    self._finish()
                except BaseException as exc:
                    self._error = exc
            self._close_renderer()

    def _finish(self) -> None:
        t0 = time.thread_time()
        self._send_series()
        self.worker_cpu_s += time.thread_time() - t0

    def _close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _process(self, s: TickSample) -> None:
        t0 = time.thread_time()
        if self._flush(s.t) and self._rows:  # the batch so far; this tick opens the next
            self._timed("series", self._send_series)
        self.counts["ticks"] += 1
        self._rows.append(s)
        self.rec.set_time(self.timeline, duration=float(s.t))
        if self._every["pose"](s.t):
            self._timed("poses", self._log_pose, s)
        if self._every["image"](s.t) and s.qpos is not None and self._renderer is not None:
            self._timed("images", self._log_images, s)
        if self._every["map"](s.t):
            self._timed("maps", self._log_map, s)
        self.worker_cpu_s += time.thread_time() - t0

    def _timed(self, stream: str, fn, *args) -> None:
        t0, w0 = time.thread_time(), time.perf_counter()
        fn(*args)
        self.cpu_s[stream] += time.thread_time() - t0
        self.busy_s[stream] += time.perf_counter() - w0

    def _log_pose(self, s: TickSample) -> None:
        """Buffer the geometry (sent in columns with the time series); the alternates and the move
        path are logged now, when they change."""
        self._poses.append(s)
        alts = None if s.alternates is None else (np.asarray(s.alternates), np.asarray(s.alternate_costs), s.selected)
        if alts is not None and not _same(alts, self._last_alts):
            L.log_alternates(self.rec, *alts)
            self._last_alts = alts
        move = None if s.waypoints is None else (np.asarray(s.waypoints), s.waypoint)
        if not _same(move, self._last_move):
            L.log_transition(self.rec, *(move or (None,)))
            self._last_move = move
        self.counts["poses"] += 1

    def _log_images(self, s: TickSample) -> None:
        frames = self._renderer.render(s.qpos)
        q = self.rates.jpeg_quality
        if "drone" in frames:
            L.log_image(self.rec, P.DRONE_IMAGE, frames["drone"].image, q)
        if "ee" in frames:
            f = frames["ee"]
            L.log_arm_camera(self.rec, f.position, f.rotation, self._renderer.ee_camera, f.image, q)
        self.counts["images"] += 1

    def _log_map(self, s: TickSample) -> None:
        pts = np.asarray(s.keypoints, np.dtype(self.planner.dtype))
        grid = self.planner.cost_map(pts, resolution=self.rates.map_resolution)
        search = self.planner.config.search
        lo, hi = search.workspace_min, search.workspace_max
        rgb = L.log_cost_map(self.rec, grid)
        L.log_cost_plane(self.rec, rgb, lo, hi, float(pts[-1, 2]))
        iy, ix = np.unravel_index(int(np.argmin(grid)), grid.shape)
        res_y, res_x = grid.shape
        cheapest = (lo[0] + ix * (hi[0] - lo[0]) / (res_x - 1), lo[1] + iy * (hi[1] - lo[1]) / (res_y - 1))
        L.log_cost_map_marks(
            self.rec,
            grid.shape,
            lo,
            hi,
            drone=s.drone[:2],
            command=s.command[:2],
            ee=pts[-1, :2],
            cheapest=cheapest,
            alternates=s.alternates,
            selected=s.selected,
        )
        self.counts["maps"] += 1

    def _send_series(self) -> None:
        """The buffered ticks' 3-D poses, cost terms and metrics as columns."""
        poses, self._poses = self._poses, []
        if poses:
            stack = [np.stack([getattr(r, k) for r in poses]) for k in ("drone", "command", "keypoints")]
            L.send_poses(self.rec, self.timeline, [r.t for r in poses], *stack, self.cost)
        rows, self._rows = self._rows, []
        if not rows:
            return
        dt = np.dtype(self.planner.dtype)
        x = np.stack([np.asarray(r.drone if r.measured is None else r.measured, dt) for r in rows])
        cur = np.stack([np.asarray(r.command, dt) for r in rows])
        pts = np.stack([np.asarray(r.keypoints, dt) for r in rows])
        terms = np.concatenate([self._term_chunk(x[i : i + CHUNK], cur[i : i + CHUNK], pts[i : i + CHUNK])
                                for i in range(0, len(rows), CHUNK)])  # fmt: skip
        series = {P.term(k): terms[:, j] for j, k in enumerate(ob.TERMS)}
        names = sorted({k for r in rows for k in r.metrics})
        for k in names:
            series[P.metric(k)] = np.array([float(r.metrics.get(k, np.nan)) for r in rows])
        L.send_scalars(self.rec, self.timeline, [r.t for r in rows], series)

    def _term_chunk(self, x, cur, pts) -> np.ndarray:
        n = len(x)
        pad = CHUNK - n

        def padded(a):
            return np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a

        out = self._terms(padded(x), padded(cur), padded(pts), self.planner.planes, self._cost_dev)
        return np.asarray(out)[:n]


def _same(a, b) -> bool:
    """Equal snapshots (tuples of arrays and scalars, or None)."""
    if a is None or b is None:
        return a is b
    return all(
        np.array_equal(u, v, equal_nan=True) if isinstance(u, np.ndarray) else u == v for u, v in zip(a, b, strict=True)
    )


def sim_logger(path, planner, world=None, rates: LogRates | None = None, sinks: dict | None = None) -> RunLogger:
    """The simulator's logger: a recording to ``path`` (.rrd, and ``sinks``: `recording`'s ``save``,
    ``spawn``, ``connect``) with the operator's blueprint, camera renders of ``world`` (a
    `GroundTruthWorld`, or None for no images). Streaming live, the 3-D poses and time series are
    sent every `LIVE_FLUSH_S` instead of ``LogRates.flush_s`` (unless ``rates`` says otherwise)."""
    from jaxview.viz.blueprint import operator_blueprint
    from jaxview.viz.render import CameraRenderer
    from jaxview.viz.stream import recording

    live = bool(sinks and (sinks.get("spawn") or sinks.get("connect")))
    rates = rates or LogRates(flush_s=LIVE_FLUSH_S if live else LogRates.flush_s)
    renderer = None if world is None else CameraRenderer(world.model, planner.config.cost.camera, rates.image_width)
    blueprint = operator_blueprint(ee_camera=renderer is not None and renderer.ee_camera is not None)
    rec = recording(path, blueprint=blueprint, **(sinks or {}))
    return RunLogger(rec, planner, rates=rates, renderer=renderer)
