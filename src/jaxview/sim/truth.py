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

import dataclasses
import time
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from jaxview.sim.judge import CameraJudge, ViewJudgement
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


def measure(world: GroundTruthWorld, q: np.ndarray, drone: np.ndarray) -> Truth:
    """The ground truth of one state; ``view`` is left as `UNSEEN` (see `GroundTruthWorker`)."""
    world.set_state(q, drone)
    return Truth(
        visible=world.visible(drone),
        collision=world.in_collision(),
        clearance=world.clearance(),
        keypoints=world.keypoints,
        ee=world.ee,
        qpos=world.data.qpos.copy(),
        view=UNSEEN,
    )


class GroundTruthWorker:
    """Measures states on one thread, in the order they are submitted.

    ``submit`` returns a future of the tick's `Truth`; with ``judge=True`` the camera
    judge renders it, otherwise its ``view`` is the last judged frame (held between judge
    ticks). ``log``: a callable the worker hands each `Truth` to with the submitted
    ``sample`` (the recording's tick, completed on this thread). Close it (or use it as a
    context manager) to join the thread; it does not close the world or the judge."""

    def __init__(self, world: GroundTruthWorld, judge: CameraJudge, log=None):
        self.world, self.judge, self.log = world, judge, log
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="truth")
        self._view = UNSEEN
        self.render_ms: list[float] = []  # each judged frame's render time (ms)

    def _measure(self, q, drone, judge: bool, sample) -> Truth:
        truth = measure(self.world, q, drone)
        if judge:
            t0 = time.perf_counter()
            self._view = self.judge.judge()
            self.render_ms.append((time.perf_counter() - t0) * 1e3)
        truth = dataclasses.replace(truth, view=self._view)
        if self.log is not None:
            self.log(truth, sample)
        return truth

    def submit(self, q, drone, judge: bool, sample=None) -> Future:
        q, drone = np.array(q, float), np.array(drone, float)  # copies: the loop goes on with its own
        return self._pool.submit(self._measure, q, drone, judge, sample)

    def close(self) -> None:
        """Join the thread; states not yet being measured are dropped (a run that raised)."""
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> GroundTruthWorker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
