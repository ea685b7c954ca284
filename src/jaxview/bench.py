"""`jaxview bench`: speed of the kernels as ratios to a scipy baseline, same run.

Baseline: the same cost driven by scipy.optimize.minimize
(L-BFGS-B, bounds = workspace), one restart at a time, with our jitted
value-and-gradient. Compile times are reported apart from steady state; the
best cost found for equal restart counts is reported beside the speed, so a
speed-up never hides worse answers.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

from jaxview import objectives as ob
from jaxview.config import Config
from jaxview.planner import ViewpointPlanner
from jaxview.scene import Scene


def _timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        out.append(time.perf_counter() - t)
    return out


def _pcts(samples_s: list[float]) -> dict:
    ms = np.asarray(samples_s) * 1e3
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(ms.mean()),
        "n": len(ms),
    }


def scipy_restarts(planner: ViewpointPlanner, drone, q, starts: np.ndarray, maxiter: int) -> tuple[float, float]:
    """Run L-BFGS-B from each start; returns (seconds, best view+collision cost)."""
    cost, search = planner.config.cost, planner.config.search
    ctx = ob.Context(planner.planes, planner.keypoints(q).astype(np.float32), jnp.asarray(drone, jnp.float32))
    vg = jax.jit(jax.value_and_grad(lambda x: ob.total_cost(x, ctx, cost, ob.GLOBAL_TERMS)))
    view = jax.jit(lambda x: ob.total_cost(x, ctx, cost, ob.VIEW_COLLISION_TERMS))
    vg(jnp.zeros(4, jnp.float32))
    view(jnp.zeros(4, jnp.float32))
    bounds = list(zip(search.workspace_min, search.workspace_max, strict=True)) + [(-np.pi, np.pi)]

    def f(x):
        v, g = vg(jnp.asarray(x, jnp.float32))
        return float(v), np.asarray(g, np.float64)

    best = np.inf
    t = time.perf_counter()
    for x0 in starts:
        res = minimize(f, x0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": maxiter})
        best = min(best, float(view(jnp.asarray(res.x, jnp.float32))))
    return time.perf_counter() - t, best


def run_bench(scene: Scene, quick: bool = False) -> dict:
    cache = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    results: dict = {
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "jax": jax.__version__,
            "persistent_cache": cache,
        }
    }
    cfg = Config.for_scene(scene)
    q = np.asarray(scene.q0)
    drone = np.asarray(scene.drone_start)
    t = time.perf_counter()
    planner = ViewpointPlanner(scene, cfg)
    planner.step(drone, drone, q)
    results["compile_s"] = {"local_step": time.perf_counter() - t}
    results["planes"] = planner.planes.count

    # local step: steady state, warm-started from its own output
    n_local = 300 if quick else 2000
    cmd = drone.copy()
    samples = []
    for _ in range(n_local):
        t = time.perf_counter()
        cmd = planner.step(cmd, cmd, q)
        samples.append(time.perf_counter() - t)
    results["local_step"] = {
        **_pcts(samples),
        "iterations": cfg.search.local_iters,
        "projected_gradient": float(planner.last_info.projected_gradient),
    }

    # global search
    results["global_search"] = {}
    for n in (256, 1024) if quick else (256, 1024, 4096):
        key = jax.random.PRNGKey(n)
        t = time.perf_counter()
        planner.search_candidates(key, drone, q, n=n)[1].block_until_ready()
        compile_s = time.perf_counter() - t
        reps = 3 if n >= 4096 else 5
        times = _timed(lambda n=n: planner.search_candidates(jax.random.PRNGKey(7), drone, q, n=n)[1], reps)
        _, costs = planner.search_candidates(jax.random.PRNGKey(7), drone, q, n=n)
        results["global_search"][str(n)] = {
            **_pcts(times),
            "compile_s": compile_s,
            "restarts_per_s": n / float(np.median(times)),
            "best_cost": float(np.nanmin(np.asarray(costs))),
        }

    # arm: forward kinematics (both backends) and the IK step
    from jaxview.arm import Arm
    from jaxview.ik import IK

    results["fk"] = {}
    for backend in ("analytic", "mjx"):
        fk = jax.jit(Arm(backend=backend).keypoints)
        qq = jnp.asarray(q, jnp.float32)
        fk(qq).block_until_ready()
        results["fk"][backend] = _pcts(_timed(lambda fk=fk, qq=qq: fk(qq), 200 if not quick else 50))
    ik = IK()
    p0, R0 = (np.asarray(a, np.float64) for a in ik.arm.ee_pose(jnp.asarray(q, jnp.float32)))
    qi = q.copy()
    ik.solve(qi, p0, R0)
    samples = []
    for i in range(100 if quick else 1000):
        goal = p0 + np.array([0.0, 0.1 * np.sin(i / 100), 0.0])
        t = time.perf_counter()
        qi = ik.solve(qi, goal, R0)
        samples.append(time.perf_counter() - t)
    results["ik_step"] = _pcts(samples)

    # mapping: a 200k-point synthetic scan of the scene
    from jaxview.mapping import extract_planes
    from jaxview.scan import synthetic_scan

    area = sum(pl.area for pl in scene.planes)
    pts, _ = synthetic_scan(
        list(scene.planes),
        [[-0.3, 0, 1.2], [0.2, 0.3, 1.0], [0.2, -0.3, 1.0]],
        density=200_000 / max(area, 1e-9) * 1.15,
        seed=0,
    )
    pts = pts[:200_000]
    t = time.perf_counter()
    found, _ = extract_planes(pts)
    results["mapping_200k"] = {"points": len(pts), "seconds": time.perf_counter() - t, "planes": len(found)}

    # cost map
    planner.cost_map(q, resolution=500)
    results["cost_map_500"] = _pcts(_timed(lambda: planner.cost_map(q, resolution=500), 3))

    # scipy baseline at equal restart counts
    n_cmp = 32 if quick else 64
    ws_lo, ws_hi = list(cfg.search.workspace_min), list(cfg.search.workspace_max)
    starts = np.random.default_rng(0).uniform(ws_lo + [-np.pi], ws_hi + [np.pi], (n_cmp, 4))
    sp_time, sp_best = scipy_restarts(planner, drone, q, starts, maxiter=cfg.search.global_iters * 3)
    planner.search_candidates(jax.random.PRNGKey(11), drone, q, n=n_cmp)[1].block_until_ready()  # compile
    ours = _timed(lambda: planner.search_candidates(jax.random.PRNGKey(11), drone, q, n=n_cmp)[1], 3)
    our_best = float(np.nanmin(np.asarray(planner.search_candidates(jax.random.PRNGKey(11), drone, q, n=n_cmp)[1])))
    sp_rate = n_cmp / sp_time
    results["scipy_baseline"] = {
        "restarts": n_cmp,
        "seconds": sp_time,
        "restarts_per_s": sp_rate,
        "best_cost": sp_best,
        "ours_seconds": float(np.median(ours)),
        "ours_best_cost": our_best,
    }
    results["ratios"] = {
        "restarts_per_s_vs_scipy_at_1024": results["global_search"]["1024"]["restarts_per_s"] / sp_rate,
        "restarts_per_s_vs_scipy_equal_n": (n_cmp / float(np.median(ours))) / sp_rate,
        "local_step_vs_100hz_budget": results["local_step"]["p50_ms"] / 10.0,
    }
    return results


def write(results: dict, out: str | Path | None) -> str:
    text = json.dumps(results, indent=2)
    if out:
        Path(out).write_text(text)
    return text
