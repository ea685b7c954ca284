"""The interim main job: the planner tracking a moving Panda on a scene.

Until the MuJoCo simulator exists (its own issue), this runs the paper's
local-global loop against a *kinematic* drone (first-order tracking of the
command within the Tello's speed limits, plus a seeded disturbance bounded by
Delta-p) while the arm sweeps through joint-space waypoints. It reports what
the optimizer's own geometry says (occlusion = c6 or c7 > 0, clearance from
the SAT separations), not MuJoCo ground truth, and says so in its output.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np

from jaxview import objectives as ob
from jaxview import viz
from jaxview.alternates import AlternateBank
from jaxview.config import Config
from jaxview.planner import ViewpointPlanner, wrap_angle
from jaxview.scene import Scene


def arm_sweep(q0: np.ndarray, seconds: float, rate_hz: float) -> np.ndarray:
    """(N, 7) joint angles: from q0 out to the left, across to the right, back (smooth)."""
    offsets = np.array([[0.0] * 7, [0.6, 0.2, 0, 0.25, 0, -0.1, 0], [-0.6, 0.15, 0, 0.1, 0, 0.1, 0], [0.0] * 7])
    n = int(seconds * rate_hz)
    s = np.linspace(0, len(offsets) - 1, n)
    i = np.minimum(s.astype(int), len(offsets) - 2)
    w = 0.5 - 0.5 * np.cos(np.pi * (s - i))  # smooth in and out of each waypoint
    return q0 + offsets[i] + w[:, None] * (offsets[i + 1] - offsets[i])


def kinematic_drone_step(pose: np.ndarray, command: np.ndarray, dt: float, cfg: Config) -> np.ndarray:
    """Move towards the command at the Tello's speed limits (m/s, rad/s)."""
    err = command - pose
    err[3] = float(wrap_angle(err[3]))
    step = np.empty(4)
    h = np.linalg.norm(err[:2])
    step[:2] = err[:2] * min(1.0, cfg.max_v_h * dt / max(h, 1e-9))
    step[2] = np.clip(err[2], -cfg.max_v_v * dt, cfg.max_v_v * dt)
    step[3] = np.clip(err[3], -cfg.max_yaw_rate * dt, cfg.max_yaw_rate * dt)
    out = pose + step
    out[3] = float(wrap_angle(out[3]))
    return out


def run_demo(scene: Scene, out: Path, seconds: float = 20.0, seed: int = 0, restarts: int = 256,
             progress: bool = True) -> dict:
    cfg = Config(workspace_min=scene.workspace_min, workspace_max=scene.workspace_max, global_restarts=restarts)
    planner = ViewpointPlanner(scene, cfg)
    bank = AlternateBank(cfg, clock=lambda: t_now)
    rng = np.random.default_rng(seed)
    key = jax.random.PRNGKey(seed)
    dt = 1.0 / cfg.local_rate_hz
    search_every = int(round(cfg.local_rate_hz / cfg.global_rate_hz))
    qs = arm_sweep(np.asarray(scene.q0), seconds, cfg.local_rate_hz)
    out.mkdir(parents=True, exist_ok=True)
    rec = viz.recording(out / "run.rrd")
    viz.log_scene(rec, scene)

    t0 = time.perf_counter()
    planner.step(scene.drone_start, scene.drone_start, qs[0])  # compile outside the timed loop
    planner.search(key, scene.drone_start, qs[0])
    compile_s = time.perf_counter() - t0

    true_pose = np.asarray(scene.drone_start, float)
    command = true_pose.copy()
    log = {k: [] for k in ("t", "drone", "command", "q", "ee", "arm_points", "view_cost", "occluded", "clearance")}
    step_ms, search_s = [], []
    disturbance = np.asarray(cfg.dp)
    t_now = 0.0
    iterator = range(len(qs))
    if progress:
        from rich.progress import track
        iterator = track(iterator, description="demo", total=len(qs))
    wall0 = time.perf_counter()
    for i in iterator:
        t_now = i * dt
        q = qs[i]
        measured = true_pose  # mocap: exact here
        s0 = time.perf_counter()
        command = planner.step(measured, command, q)
        step_ms.append((time.perf_counter() - s0) * 1e3)
        if i % search_every == 0:
            key, sub = jax.random.split(key)
            s0 = time.perf_counter()
            alts = planner.search(sub, measured, q)
            bank.update(np.asarray(alts.poses), np.asarray(alts.costs))
            search_s.append(time.perf_counter() - s0)
        true_pose = kinematic_drone_step(true_pose, command, dt, cfg)
        true_pose[:3] += rng.uniform(-1, 1, 3) * disturbance * 0.2  # jitter, bounded by Delta-p over time
        true_pose[:3] = np.clip(true_pose[:3], np.asarray(cfg.workspace_min), np.asarray(cfg.workspace_max))
        pts = planner.keypoints(q)
        total, terms = planner.cost(true_pose, pts)
        log["t"].append(t_now)
        log["drone"].append(true_pose.copy())
        log["command"].append(command.copy())
        log["q"].append(q)
        log["ee"].append(pts[-1])
        log["arm_points"].append(pts)
        log["view_cost"].append(total)
        log["occluded"].append(terms["c6"] > 0 or terms["c7"] > 0)
        log["clearance"].append(_model_clearance(planner, true_pose, pts))
        if i % 5 == 0:
            viz.log_tick(rec, t_now, true_pose, command, pts, cfg.drone_half_size, terms, bank.poses,
                         bank.cursor if len(bank) else None)
    wall = time.perf_counter() - wall0
    arrays = {k: np.asarray(v) for k, v in log.items()}
    arrays["mode"] = np.zeros(len(qs), np.int8)
    np.savez_compressed(out / "trajectory.npz", **arrays)
    metrics = {
        "note": "kinematic drone; occlusion and clearance from the optimizer's own geometry, not MuJoCo",
        "duration_s": seconds,
        "model_occluded_s": float(arrays["occluded"].sum() * dt),
        "min_model_clearance_m": float(arrays["clearance"].min()),
        "mean_view_cost": float(arrays["view_cost"].mean()),
        "local_step_ms": {"p50": float(np.percentile(step_ms, 50)), "p99": float(np.percentile(step_ms, 99))},
        "global_search_ms": {"p50": float(np.percentile(search_s, 50) * 1e3)},
        "global_restarts": restarts,
        "alternates_in_bank": len(bank),
        "compile_s": compile_s,
        "realtime_factor": seconds / wall,
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics


@jax.jit
def _clearances(x, pts, planes, cfg: Config):
    ctx = ob.Context(planes, pts, x)
    d = jax.numpy.where(planes.mask, ob.d_dr_pl(x, ctx, cfg), jax.numpy.inf)
    return jax.numpy.minimum(d.min(), ob.d_dr_mc(x, ctx, cfg))


def _model_clearance(planner: ViewpointPlanner, pose: np.ndarray, pts: np.ndarray) -> float:
    """Smallest separation (m) of the true (uninflated) drone box from planes and arm, SAT geometry."""
    cfg = planner.config.replace(dp=(0.0, 0.0, 0.0))
    return float(_clearances(np.asarray(pose, np.float32), np.asarray(pts, np.float32), planner.planes, cfg))
