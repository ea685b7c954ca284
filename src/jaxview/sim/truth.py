"""The simulator's ground truth, measured off the control loop's thread.

Every tick the loop hands the true state (joint angles, drone pose) to a
`GroundTruthWorker`. Its one worker thread owns the `GroundTruthWorld` and the
`CameraJudge`, and measures each state in order: the one-ray check, contacts,
clearance, the keypoints, and at judged ticks the camera render. None of this
feeds the planner, and MuJoCo releases the GIL while it collides and renders,
so on two cores it overlaps the loop's local step instead of adding to it.

The scripted operator does react to the judge: it sees a judged frame when the
next one is taken (one judge period, 0.1 s at 10 Hz, later), the way an
operator sees the drone's video with a link's latency. The loop waits for that
frame at that fixed tick, so a run is the same for a seed however the threads
are scheduled.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from jaxview.sim.judge import JUDGE_WIDTH, CameraJudge, ViewJudgement
from jaxview.sim.world import GroundTruthWorld

UNSEEN = ViewJudgement(0.0, 0.0, 0, 0)  # before the first judged frame


@dataclasses.dataclass(frozen=True)
class Truth:
    """What MuJoCo says of one tick's true state."""

    visible: bool  # the EE in the field of view and the ray to it clear
    collision: bool  # the true drone box touches a world geom or an arm link
    clearance: float  # m, the drone box's smallest distance to them (capped at 1 m)
    keypoints: np.ndarray  # (K, 3) m, the arm's keypoint polyline
    ee: np.ndarray  # (3,) m
    qpos: np.ndarray  # the world's qpos (arm and drone), for the recording's renders
    view: ViewJudgement  # the latest judged frame (this tick's when judged)


def read_truth(world: GroundTruthWorld, drone: np.ndarray, view: ViewJudgement = UNSEEN) -> Truth:
    """The ground truth of the world's current state (`GroundTruthWorld.set_state` first), with the
    judged frame ``view`` the caller holds (the judge renders only at its own rate)."""
    return Truth(
        visible=world.visible(drone),
        collision=world.in_collision(),
        clearance=world.clearance(),
        keypoints=world.keypoints,
        ee=world.ee,
        qpos=world.data.qpos.copy(),
        view=view,
    )


def measure(world: GroundTruthWorld, q: np.ndarray, drone: np.ndarray, view: ViewJudgement = UNSEEN) -> Truth:
    """Set the world to a state and read its ground truth (`read_truth`)."""
    world.set_state(q, drone)
    return read_truth(world, drone, view)


class GroundTruthWorker:
    """Measures states on one thread, in the order they are submitted.

    The thread owns the `CameraJudge` (made with ``judge_width``): its GL contexts are
    created, made current and released on that thread, as EGL and GLX require (OSMesa
    does not mind). ``submit`` returns a future of the tick's `Truth`; with
    ``judge=True`` the judge renders it, otherwise its ``view`` is the last judged frame
    (held between judge ticks). A measurement that failed makes the next ``submit`` raise
    it, so a failure on any tick stops the loop within a tick. ``log``: a callable the
    worker hands each `Truth` to with the submitted ``sample`` (the recording's tick,
    completed on this thread). Close it (or use it as a context manager) to release the
    judge and join the thread; it does not close the world."""

    def __init__(self, world: GroundTruthWorld, judge_width: int = JUDGE_WIDTH, log=None):
        self.world, self.log = world, log
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="truth")
        self._view = UNSEEN
        self._error: BaseException | None = None
        self._closing = False
        self._pending: collections.deque[Future] = collections.deque()
        self.render_ms: list[float] = []  # each judged frame's render time on this thread (ms, wall)
        try:
            self.judge = self._pool.submit(CameraJudge, world, judge_width).result()
        except BaseException:
            self._pool.shutdown(wait=True)
            raise

    def _measure(self, q, drone, judge: bool, sample) -> Truth:
        try:
            self.world.set_state(q, drone)
            if judge:
                t0 = time.perf_counter()
                self._view = self.judge.judge()
                self.render_ms.append((time.perf_counter() - t0) * 1e3)
            truth = read_truth(self.world, drone, self._view)
            if self.log is not None and not self._closing:
                self.log(truth, sample)
            return truth
        except BaseException as e:
            self._error = self._error or e
            raise

    def submit(self, q, drone, judge: bool, sample=None) -> Future:
        if self._error is not None:
            raise RuntimeError(f"ground truth failed: {self._error!r}") from self._error
        q, drone = np.array(q, float), np.array(drone, float)  # copies: the loop goes on with its own
        while self._pending and self._pending[0].done():
            self._pending.popleft()
        future = self._pool.submit(self._measure, q, drone, judge, sample)
        self._pending.append(future)
        return future

    def close(self) -> None:
        """Drop the states not yet being measured (a run that raised), release the judge on its
        thread and join it."""
        self._closing = True
        for future in self._pending:
            future.cancel()
        try:
            self._pool.submit(self.judge.close).result()
        finally:
            self._pool.shutdown(wait=True)

    def __enter__(self) -> GroundTruthWorker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
