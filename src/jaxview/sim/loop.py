"""The simulation loop: the paper's system with a scripted operator.

Per 10 ms tick (100 Hz): the arm takes its next joint angles towards the
operator's EE goal, the planner's local step makes the drone command (or the
transition path does, while moving to an alternate with the arm frozen), the
simulated Tello runs its 120 Hz controller, and MuJoCo measures the true state
(`jaxview.sim.truth`: visibility, collision, clearance, and at ``judge_hz``
(10 Hz) the camera judge) on a worker thread. Every 200 ms (5 Hz) the global
search refreshes the alternate bank; as on hardware it runs on its own thread,
started with the tick's pose and arm and merged into the bank one search period
later. The scripted operator does what the paper's operator did: when the EE
has been occluded, or the view cost has stayed high, for a while, it selects
the best alternate. It sees each judged frame one judge period late (a video
link's latency; `OperatorPolicy.frames_late`), and the view cost at the judge's rate. Every hand-off between
threads happens at a fixed tick, so a run is seeded and reproducible.

The arm's IK runs ahead of the loop in one compiled scan (`IK.solve_goals`): the
simulated arm follows its commands exactly and pauses only while the drone
moves, so its joint angles along the goals do not depend on the drone.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import numbers
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import numpy as np

from jaxview import viz
from jaxview.config import SIM_ITERS, SIM_OPTIMISED, SIM_RESTARTS, Config
from jaxview.ik import IK
from jaxview.pilot import Pilot
from jaxview.planner import optimised_count, shared_arm
from jaxview.sim.drone import SimulatedTello, TelloParams
from jaxview.sim.judge import OCCLUDED_BELOW
from jaxview.sim.tasks import Task, TaskError, plan_goals
from jaxview.sim.truth import UNSEEN, GroundTruthWorker
from jaxview.sim.world import GroundTruthWorld
from jaxview.viz.logger import CLOSE_TIMEOUT_S

JUDGE_HZ = 10.0  # Hz of simulated time: the camera-true judge's render rate


@dataclasses.dataclass(frozen=True)
class OperatorPolicy:
    """When the scripted operator switches to an alternate."""

    occluded_s: float = 0.5  # EE occluded this long -> switch
    high_cost: float = 50.0  # or view cost above this ...
    high_cost_s: float = 2.0  # ... for this long
    cooldown_s: float = 5.0  # no new switch this soon after a transition
    improvement: float = 0.5  # the alternate must cost less than this fraction of the current view
    give_up_s: float = 2.0  # occluded this long: take the best alternate whatever the costs say
    # the operator sees each judged frame this many judge periods late (1: 0.1 s at 10 Hz, a video
    # link's latency, while the next frame renders beside the loop; 0: at once, the loop waits for the render)
    frames_late: int = 1

    def __post_init__(self):
        late = self.frames_late
        if isinstance(late, bool) or not isinstance(late, numbers.Integral) or late < 0:
            raise ValueError(f"frames_late must be a whole number of judge periods >= 0, got {late!r}")
        object.__setattr__(self, "frames_late", int(late))


def check_reachable(task: Task, ik: IK, q0: np.ndarray) -> None:
    """Every step's goal must be reachable from some start: the IK's own reach check (the
    batched multi-start its recovery runs when the arm is trapped), seeded with the
    previous step's solution. A goal no start reaches is a TaskError naming the step and
    how far the closest pose is."""
    q = np.asarray(q0, float)
    for k, step in enumerate(task.steps):
        reach = ik.reach(step.position, step.rotation, q=q)
        if not reach.reachable:
            raise TaskError(
                f"{task.source}: step #{k + 1} ({step.name}) is not reachable from any of {reach.starts} starts: "
                f"closest EE pose is {reach.position_error * 100:.1f} cm and "
                f"{np.degrees(reach.rotation_error):.1f} deg away"
            )
        q = reach.q


def switch_wanted(policy: OperatorPolicy, occluded_for: float, high_for: float) -> bool:
    """Whether the scripted operator, occluded or looking at a high view cost for these
    durations (s), would switch to an alternate that is good enough (`OperatorPolicy`)."""
    return occluded_for >= policy.occluded_s or occluded_for >= policy.give_up_s or high_for >= policy.high_cost_s


@contextlib.contextmanager
def closed_on_error(logger):
    """Close ``logger`` (a `RunLogger` or None; given `CLOSE_TIMEOUT_S`) if the block raises
    before closing it, so a failed or interrupted run releases its recording, its thread and
    its renderer; the error is re-raised."""
    try:
        yield
    except BaseException:
        if logger is not None and not logger.closed:
            with contextlib.suppress(Exception):
                logger.close(timeout_s=CLOSE_TIMEOUT_S)
        raise


def run_sim(
    task: Task,
    out: Path | None,
    seed: int = 0,
    uncertainty: bool = True,
    restarts: int = SIM_RESTARTS,
    progress: bool = True,
    config: Config | None = None,
    policy: OperatorPolicy | None = None,
    record: bool = True,
    max_seconds: float | None = None,
    judge_hz: float = JUDGE_HZ,
    log_rates: viz.LogRates | None = None,
    sinks: dict | None = None,
    optimised: int = SIM_OPTIMISED,
    iters: int = SIM_ITERS,
) -> dict:
    """Run a task; writes trajectory.npz, metrics.json and run.rrd to ``out``. Returns the metrics.

    Each 5 Hz global search screens ``restarts`` random starts and optimises the cheapest
    ``optimised`` of them (at most restarts / ``global_screen``) for ``iters`` iterations; all three
    override ``config``.

    ``uncertainty=False`` sets Delta-p = 0 in the optimizer only (the simulated
    drone still wobbles by Delta-p): the paper's ablation. ``judge_hz``: how often
    (Hz of simulated time) the camera-true judge renders the drone's view; the
    scripted operator reacts to what it shows. The recording (``record``) holds the operator's
    views at ``log_rates`` (`jaxview.viz.LogRates`), logged off the loop's thread; ``sinks``
    (`jaxview.viz.recording`'s ``save``, ``spawn``, ``connect``) also stream it elsewhere.
    Each global search runs on a worker thread while the loop ticks on; its alternates are
    merged one search period (200 ms) later."""
    scene = task.scene
    cfg = Config.for_scene(scene, base=config).replace(
        global_restarts=restarts, global_optimised=optimised, global_iters=iters
    )
    policy = policy or OperatorPolicy()
    arm = shared_arm(scene.arm_model)
    q = np.asarray(scene.q0, float)
    clock = SimClock()
    pilot = Pilot(
        scene,
        cfg,
        planner_config=cfg if uncertainty else cfg.replace(dp=(0.0, 0.0, 0.0)),
        arm=arm,
        seed=seed,
        clock=clock,
    )
    check_reachable(task, pilot.ik, q)
    world = GroundTruthWorld(scene, arm, cfg)
    logger = None  # opened before the compile (a run killed while compiling has begun its recording)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        if record:
            logger = viz.sim_logger(out / "run.rrd", pilot.planner, world, log_rates, sinks)
    # the search and truth workers are joined (and the judge's renderers released on their
    # thread) however the loop ends, and the recording closed if it fails
    with closed_on_error(logger), ThreadPoolExecutor(1, thread_name_prefix="search") as searcher:
        drone = SimulatedTello(scene.drone_start, TelloParams.from_config(cfg), seed=seed)

        p0, R0 = (np.asarray(a, float) for a in arm.ee_pose(np.asarray(q, np.float32)))
        goals_p, goals_R, _ = plan_goals(task, p0, R0, cfg.rates.local_hz)
        dt = 1.0 / cfg.rates.local_hz
        search_every = int(round(cfg.rates.local_hz / cfg.rates.global_hz))
        judge_every = max(1, int(round(cfg.rates.local_hz / judge_hz)))
        ctrl_per_tick = cfg.rates.control_hz / cfg.rates.local_hz
        # at least one tick: a --max-seconds shorter than a tick (0.005 s) still gives metrics
        n_ticks = (
            len(goals_p) if max_seconds is None else min(len(goals_p), max(1, int(max_seconds * cfg.rates.local_hz)))
        )
        # the arm's k-th IK tick goes to goal min(k, last); it pauses while the drone moves, so at most
        # n_ticks of them, computed ahead in one scan
        follow = np.minimum(np.arange(n_ticks), len(goals_p) - 1)
        t0 = time.perf_counter()
        pilot.ik.solve_goals(q, goals_p[:1], goals_R[:1])  # compiles the scan (every length shares it)
        pilot.ik.reset()
        pilot.warm_up(drone.pose, q, arm_ik=False)  # the arm follows arm_path: no per-tick IK to compile
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        arm_path = pilot.ik.solve_goals(q, goals_p[follow], goals_R[follow])
        arm_path_s = time.perf_counter() - t0  # counted in the run's wall time: a real arm pays it per tick

        def log_tick(truth, sample):  # on the truth worker: the recording's tick, with the truth filled in
            view = truth.view
            flags = dict(sample.metrics, visible=truth.visible, collision=truth.collision, clearance=truth.clearance)
            flags.update(occluded=view.occluded, gripper_fraction=view.gripper_fraction)
            flags.update(fingertip_fraction=view.fingertip_fraction)
            logger.tick(dataclasses.replace(sample, keypoints=truth.keypoints, qpos=truth.qpos, metrics=flags))

        log = {k: [] for k in ("t", "drone", "command", "q", "mode", "view_cost", "judged")}
        truths = []  # a future of each tick's `Truth`
        step_ms, search_s, view_cost, sample_s = [], [], None, 0.0
        followed = 0
        occluded_for = high_for = 0.0
        last_switch = -np.inf
        selected = 0
        seen, frames = UNSEEN, []  # the frame the operator sees; futures of the judged frames
        ticks = range(n_ticks)
        if progress:
            from rich.progress import track

            ticks = track(ticks, description=f"{task.name} seed {seed}", total=n_ticks)
        pending = None  # the search under way: a future of (alternates, seconds)

        def timed_search(pose, arm_q, seeds):
            s0 = time.perf_counter()
            alts = pilot.search_from(pose, arm_q, seeds)
            jax.block_until_ready(alts)
            return alts, time.perf_counter() - s0

        no_keypoints = np.zeros((0, 3))
        with GroundTruthWorker(world, log=None if logger is None else log_tick) as truth_worker:
            wall0 = time.perf_counter()
            ctrl_done = 0
            for i in ticks:
                clock.t = sim_t = i * dt
                measured = drone.pose  # motion capture
                moving = pilot.moving
                if not moving:
                    q = arm_path[followed]
                    followed += 1
                s0 = time.perf_counter()
                command = pilot.tick(measured, q).command
                if not moving:
                    step_ms.append((time.perf_counter() - s0) * 1e3)
                elif not pilot.moving:  # the transition ended this tick
                    last_switch = sim_t
                if i % search_every == 0:
                    if pending is not None:  # the search started one period ago: merge it now
                        alts, seconds = pending.result()
                        pilot.merge(alts, q)
                        search_s.append(seconds)
                    pending = searcher.submit(timed_search, measured.copy(), q.copy(), pilot.warm_starts())
                n_ctrl = int((i + 1) * ctrl_per_tick) - ctrl_done
                for _ in range(n_ctrl):
                    drone.tick(command, moving=pilot.moving)
                ctrl_done += n_ctrl
                true_pose = drone.pose
                judged = i % judge_every == 0
                if judged:  # the operator's view cost at the judge's rate, held in between
                    view_cost = pilot.planner.cost(measured, q)[0]
                sample = None
                if logger is not None:  # built here (the bank as of this tick), completed on the truth worker
                    s0 = time.perf_counter()
                    at = dict(measured=measured, metrics=dict(view_cost=view_cost, moving=moving))
                    sample = viz.pilot_sample(sim_t, pilot, true_pose, command, no_keypoints, **at)
                    sample_s += time.perf_counter() - s0
                truths.append(truth_worker.submit(q, true_pose, judged, sample))
                if judged:  # the operator now sees the judged frame of policy.frames_late periods ago
                    frames.append(truths[-1])
                    shown = operator_frame(frames, policy.frames_late)
                    if shown is not None:
                        seen = shown.result().view

                # the scripted operator, watching the drone's video
                occluded_for = occluded_for + dt if seen is not UNSEEN and seen.occluded else 0.0
                high_for = high_for + dt if view_cost > policy.high_cost else 0.0
                if switch_wanted(policy, occluded_for, high_for) and (
                    not pilot.moving and sim_t - last_switch > policy.cooldown_s
                ):  # only then does the operator look at the alternates' costs (per tick they cost 7 % of the loop)
                    best = pilot.best_alternate_cost(measured)
                    unhappy = (
                        occluded_for >= policy.occluded_s or high_for >= policy.high_cost_s
                    ) and best < policy.improvement * view_cost
                    if np.isfinite(best) and (unhappy or occluded_for >= policy.give_up_s):
                        if pilot.select(measured, index=0) is not None:  # None: no clear path, it was dropped
                            selected += 1
                            occluded_for = high_for = 0.0

                for k, v in (
                    ("t", sim_t),
                    ("drone", true_pose),
                    ("command", command.copy()),
                    ("q", q.copy()),
                    ("mode", 1 if moving else 0),
                    ("view_cost", view_cost),
                    ("judged", judged),
                ):
                    log[k].append(v)
            measured_truth = [f.result() for f in truths]  # waits for the worker to catch up
            wall = time.perf_counter() - wall0 + arm_path_s
        if pending is not None:  # the last search is timed (and its errors raised), not merged: the run is over
            search_s.append(pending.result()[1])
        logging = None
        if logger is not None:  # the recording is complete on disk before the run directory is published
            logging = logger.close()

        log.update(
            ee=[t.ee for t in measured_truth],
            arm_points=[t.keypoints for t in measured_truth],
            visible=[t.visible for t in measured_truth],
            collision=[t.collision for t in measured_truth],
            clearance=[t.clearance for t in measured_truth],
            gripper_fraction=[t.view.gripper_fraction for t in measured_truth],
            fingertip_fraction=[t.view.fingertip_fraction for t in measured_truth],
        )
        render_ms = truth_worker.render_ms
        arrays = {k: np.asarray(v) for k, v in log.items()}
        arrays["visible"] = arrays["visible"].astype(bool)
        arrays["collision"] = arrays["collision"].astype(bool)
        arrays["mode"] = arrays["mode"].astype(np.int8)
        arrays["judged"] = arrays["judged"].astype(bool)
        metrics = summarise(arrays, dt, step_ms, search_s, wall, selected)
        metrics["render_ms"] = {"p50": float(np.percentile(render_ms, 50)), "p99": float(np.percentile(render_ms, 99))}
        metrics.update(
            {
                "task": task.name,
                "seed": seed,
                "uncertainty": uncertainty,
                "objectives": cfg.cost.objectives,
                "global_restarts": restarts,
                "global_optimised": optimised_count(restarts, cfg.search),
                "global_iters": cfg.search.global_iters,
                "warm_starts": cfg.bank.warm_starts,
                "compile_s": compile_s,
            }
        )
        if logging is not None:
            # the logger's own main_ms_per_tick is timed where tick() runs, here the truth worker;
            # building each tick's sample (the bank's state) is the recording's cost on the loop's thread
            metrics["logging"] = {**logging, "loop_sample_ms_per_tick": 1e3 * sample_s / max(1, n_ticks)}
        if out is not None:
            np.savez_compressed(out / "trajectory.npz", **arrays)
            (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
        return metrics


def operator_frame(frames: list, frames_late: int):
    """Of the judged frames so far (oldest first), the one the operator sees: ``frames_late``
    judge periods before the latest, or None while there is none yet."""
    return frames[-1 - frames_late] if len(frames) > frames_late else None


class SimClock:
    """Simulated time (s) for the alternate bank's time stamps."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def rising_edges(flags: np.ndarray) -> int:
    f = np.asarray(flags, bool)
    return int(f[0]) + int(np.sum(f[1:] & ~f[:-1])) if len(f) else 0


def camera_metrics(a: dict) -> dict:
    """Camera-judged view metrics over the judged frames: occluded (under half the
    gripper visible) over tracking time and over the whole run, and the share of
    tracking frames that show at least half of the fingertips."""
    judged, tracking = a["judged"], a["mode"] == 0
    occluded = a["gripper_fraction"] < OCCLUDED_BELOW
    fingertips = a["fingertip_fraction"] >= OCCLUDED_BELOW
    jt = judged & tracking
    frame_s = float(np.median(np.diff(a["t"][judged]))) if judged.sum() > 1 else 0.0

    def pct(mask, over):
        return float(100 * mask[over].mean()) if over.any() else 0.0

    return {
        "camera_occluded_s": float((occluded & jt).sum() * frame_s),
        "camera_occluded_pct": pct(occluded, jt),
        "camera_occluded_run_pct": pct(occluded, judged),
        "camera_occlusion_events": rising_edges(occluded[jt]),
        "fingertips_seen_pct": pct(fingertips, jt),
        "judged_frames": int(judged.sum()),
    }


def move_durations(mode: np.ndarray, dt: float) -> list[float]:
    """Seconds of each run of ``mode == 1`` (each move to an alternate)."""
    moving = np.r_[False, np.asarray(mode) == 1, False].astype(np.int8)
    starts, ends = np.flatnonzero(np.diff(moving) == 1), np.flatnonzero(np.diff(moving) == -1)
    return [float((e - s) * dt) for s, e in zip(starts, ends, strict=True)]


def summarise(a: dict, dt: float, step_ms, search_s, wall: float, selected: int) -> dict:
    """The run's metrics (README, "File formats": metrics.json) from a trajectory."""
    tracking = a["mode"] == 0
    occluded = ~a["visible"] & tracking
    duration = len(a["t"]) * dt
    camera = camera_metrics(a)
    moves = move_durations(a["mode"], dt)
    return {
        **camera,
        "transition_s": float(sum(moves)),
        "transition_pct": float(100 * sum(moves) / duration) if duration else 0.0,
        "move_s_median": float(np.median(moves)) if moves else 0.0,
        "duration_s": duration,
        "occluded_s": float(occluded.sum() * dt),
        "occlusion_events": rising_edges(occluded),
        "collisions": rising_edges(a["collision"]),
        "min_clearance_m": float(a["clearance"].min()),
        "mean_view_cost": float(a["view_cost"][tracking].mean()) if tracking.any() else float("nan"),
        "local_step_ms": {"p50": float(np.percentile(step_ms, 50)), "p99": float(np.percentile(step_ms, 99))},
        "global_search_hz": float(1.0 / np.median(search_s)) if search_s else None,
        "realtime_factor": duration / wall,
        "alternates_selected": selected,
    }
