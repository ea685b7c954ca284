"""`jaxview bench`: speed of the kernels as ratios to a scipy baseline, same run.

Baseline: the same cost driven by scipy.optimize.minimize
(L-BFGS-B, bounds = workspace), one restart at a time, with our jitted
value-and-gradient. Compile times are reported apart from steady state; the
best cost found for equal restart counts is reported beside the speed, so a
speed-up never hides worse answers.
"""

from __future__ import annotations

import collections
import json
import os
import platform
import re
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

from jaxview import objectives as ob
from jaxview.config import Config
from jaxview.planner import ViewpointPlanner, arm_context, optimised_count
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


def _global_objective_lbfgsb(planner: ViewpointPlanner, drone, q):
    """The global search's objective (c1..c7, fov, c9) as scipy's L-BFGS-B wants it, on the
    context the planner's kernels build (keypoints and the hand's axis): (fun returning
    value and float64 gradient, the workspace bounds with yaw in [-pi, pi], the context)."""
    cost, search = planner.config.cost, planner.config.search
    ctx = arm_context(planner.arm, planner.arm_state(q), planner.planes, jnp.asarray(drone, planner.dtype))
    vg = jax.jit(jax.value_and_grad(lambda x: ob.total_cost(x, ctx, cost, ob.GLOBAL_TERMS)))

    def f(x):
        v, g = vg(jnp.asarray(x, jnp.float32))
        return float(v), np.asarray(g, np.float64)

    bounds = list(zip(search.workspace_min, search.workspace_max, strict=True)) + [(-np.pi, np.pi)]
    return f, bounds, ctx


def scipy_restarts(planner: ViewpointPlanner, drone, q, starts: np.ndarray, maxiter: int) -> tuple[float, float]:
    """Run L-BFGS-B from each start; returns (seconds, best view+collision cost)."""
    f, bounds, ctx = _global_objective_lbfgsb(planner, drone, q)
    view = jax.jit(lambda x: ob.total_cost(x, ctx, planner.config.cost, ob.VIEW_COLLISION_TERMS))
    f(np.zeros(4))  # compile before the clock starts
    view(jnp.zeros(4, jnp.float32))
    best = np.inf
    t = time.perf_counter()
    for x0 in starts:
        res = minimize(f, x0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": maxiter})
        best = min(best, float(view(jnp.asarray(res.x, jnp.float32))))
    return time.perf_counter() - t, best


def alternate_objective(planner: ViewpointPlanner, drone, poses: np.ndarray, view_cost: np.ndarray) -> np.ndarray:
    """The global search's own objective at ``poses`` (N, 4): view + collision cost plus
    w9 c9 = w9 / (eps + distance from the current ``drone`` position)."""
    cost = planner.config.cost
    d = np.linalg.norm(np.asarray(poses)[..., :3] - np.asarray(drone)[:3], axis=-1)
    return np.asarray(view_cost) + cost.w9 / (cost.eps + d)


def dense_reference(planner: ViewpointPlanner, drone, q, resolution: int, refine: int = 16) -> dict:
    """The optimum of the global search's objective (c1..c7, fov, c9) that a search is
    measured against: the least value over a ``resolution``^3 grid of the workspace (yaw
    facing the EE), and the ``refine`` best grid points polished by scipy's L-BFGS-B (yaw
    free). Returns the grid and polished minima (the polished one is the reference), the
    grid's median (a typical pose) and its spacing (m)."""
    vol = planner.cost_volume(q, resolution=resolution)
    axes = [planner._axis(i, resolution) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    objective = alternate_objective(planner, drone, grid, vol)
    flat = np.argsort(objective, axis=None)[:refine]
    ee = planner.keypoints(q)[-1]
    f, bounds, _ = _global_objective_lbfgsb(planner, drone, q)
    best = float(objective.min())
    for i, j, k in zip(*np.unravel_index(flat, vol.shape), strict=True):
        p = grid[i, j, k]
        x0 = np.r_[p, np.arctan2(ee[1] - p[1], ee[0] - p[0])]
        res = minimize(f, x0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": 200})
        best = min(best, float(res.fun))
    return {
        "grid_min": float(objective.min()),
        "reference": best,
        "grid_median": float(np.median(objective)),
        "grid_points": int(vol.size),
        "spacing_m": [float(a[1] - a[0]) for a in axes],
    }


# XLA:CPU runs a computation's kernels in sequence on the calling thread when none of its
# buffers is larger than this (bytes; its thunk executor's threshold, jaxlib 0.10.2), and hands
# each kernel to its thread pool otherwise, which costs a single pose's solve about 1.6x
SEQUENTIAL_BUFFER_BYTES = 512
_DTYPE_BYTES = {"pred": 1, "s8": 1, "u8": 1, "f16": 2, "bf16": 2, "s16": 2, "u16": 2, "f64": 8, "s64": 8, "u64": 8}


def hlo_computations(hlo_text: str) -> list[str]:
    """Compiled HLO text split into its computations (each block starts with its header line)."""
    return re.split(r"\n(?=\S.*\{\n)", hlo_text)


def large_buffers(hlo_text: str, limit: int = SEQUENTIAL_BUFFER_BYTES) -> list[tuple[int, str]]:
    """(bytes, instruction) of every array result larger than ``limit`` bytes in compiled HLO
    text, largest first: the top-level instructions of its computations (not the insides of
    fusions, which stay in registers; tuples are not counted)."""
    out = []
    for block in hlo_computations(hlo_text):
        if block.lstrip().startswith("%fused_computation"):
            continue
        for m in re.finditer(r"^\s*(?:ROOT )?%(\S+) = (\w+)\[([\d,]*)\]\S* [\w-]+\(", block, flags=re.M):
            name, dtype, dims = m.groups()
            size = int(np.prod([int(d) for d in dims.split(",") if d])) * _DTYPE_BYTES.get(dtype, 4)
            if size > limit:
                out.append((size, name))
    return sorted(out, reverse=True)


def step_op_counts(planner: ViewpointPlanner, drone, q) -> dict:
    """A static profile of the compiled local step: how many top-level HLO instructions (and
    of them fusions, each one kernel XLA:CPU dispatches) its solver loop body and its entry
    computation hold, and how many of their buffers are larger than
    `SEQUENTIAL_BUFFER_BYTES` (any one makes XLA:CPU dispatch the step's kernels to its thread
    pool). A single state's evaluation is overhead-bound, so the body's instruction count
    sets an iteration's cost."""
    drone = np.asarray(drone, float)
    args = (planner._pose(drone, "drone"), drone.astype(np.float32), planner.arm_state(q), planner.planes)
    text = planner._step.lower(*args, *planner._params()).compile().as_text()
    blocks = hlo_computations(text)

    def ops(block: str) -> collections.Counter:
        return collections.Counter(re.findall(r"^\s*(?:ROOT )?%\S+ = \S+ ([\w-]+)\(", block, flags=re.M))

    bodies = set(re.findall(r"while\(.*?body=%([\w.-]+)", text))
    loops = [ops(b) for b in blocks if b.strip().startswith("%") and b.strip().split()[0].lstrip("%") in bodies]
    body = max(loops, key=lambda c: sum(c.values()), default=collections.Counter())
    entry = next((ops(b) for b in blocks if b.strip().startswith("ENTRY")), collections.Counter())
    return {
        "loop_body_ops": sum(body.values()),
        "loop_body_fusions": body["fusion"],
        "entry_ops": sum(entry.values()),
        "entry_fusions": entry["fusion"],
        "large_buffers": len(large_buffers(text)),
    }


def term_costs(planner: ViewpointPlanner, drone, q, batch: int = 4096, repeats: int = 5, terms=ob.TERMS) -> dict:
    """Where an evaluation's time goes, per objective term (``terms``, default c1..c9 and fov):
    microseconds per state of its value and of its value-and-gradient, vmapped over ``batch``
    random workspace states (the search's and the cost map's regime; each term compiled alone,
    best of ``repeats``), and ``all`` for the weighted sum of the global search's terms. The
    scene and the arm are closed over, so XLA folds their plane-only work into constants, which
    the search's kernel (scene and arm as arguments) cannot: shares to compare, a little low."""
    cost, search = planner.config.cost, planner.config.search
    ctx = arm_context(planner.arm, planner.arm_state(q), planner.planes, jnp.asarray(drone, planner.dtype))
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(search.workspace_min), np.asarray(search.workspace_max)
    states = jnp.asarray(np.c_[rng.uniform(lo, hi, (batch, 3)), rng.uniform(-np.pi, np.pi, batch)], planner.dtype)
    funs = {name: (lambda x, f=ob.TERM_FUNCTIONS[name]: f(x, ctx, cost)) for name in terms}
    funs["all"] = lambda x: ob.total_cost(x, ctx, cost, ob.GLOBAL_TERMS)
    out = {}
    for name, f in funs.items():
        value, both = jax.jit(jax.vmap(f)), jax.jit(jax.vmap(jax.value_and_grad(f)))
        jax.block_until_ready((value(states), both(states)))
        out[name] = {
            "value_us": 1e6 * min(_timed(lambda v=value: v(states), repeats)) / batch,
            "value_and_grad_us": 1e6 * min(_timed(lambda b=both: b(states), repeats)) / batch,
        }
    return out


CONTAINERS = ("while", "conditional", "call")  # control thunks around other kernels


def trace_kernels(fn, calls: int = 50, top: int = 12) -> dict:
    """Profile ``fn()`` (a compiled call) with `jax.profiler`: XLA:CPU's kernels (thunks) per
    call and the ``top`` kernels by traced time, microseconds per call. Tracing inflates each
    kernel by its own bookkeeping, so the durations are shares to compare, not latencies."""
    import gzip
    import tempfile

    jax.block_until_ready(fn())
    with tempfile.TemporaryDirectory() as tmp:
        jax.profiler.start_trace(tmp)
        for _ in range(calls):
            jax.block_until_ready(fn())
        jax.profiler.stop_trace()
        traces = sorted(Path(tmp).rglob("*.trace.json.gz"))
        if not traces:
            return {"error": "jax.profiler wrote no trace"}
        events = json.loads(gzip.open(traces[-1]).read())["traceEvents"]
    # a kernel's event names its HLO instruction (args.hlo_op); the runtime's own events and the
    # kernels' "end: " markers do not
    kernels = [
        e
        for e in events
        if e.get("ph") == "X" and "hlo_op" in e.get("args", {}) and not e["name"].startswith(CONTAINERS)
    ]
    per_name: collections.Counter = collections.Counter()
    for e in kernels:
        per_name[e["name"]] += e.get("dur", 0.0) / calls
    return {
        "kernels_per_call": len(kernels) / calls,
        "traced_us_per_call": float(sum(per_name.values())),
        "top": [{"kernel": k, "us_per_call": float(v)} for k, v in per_name.most_common(top)],
    }


def local_budget(scene: Scene, budgets=(3, 5, 10), ticks: int = 200, reference_iters: int = 40) -> dict:
    """The local step's iteration budget against its tracking quality. Per budget: the step's
    time (ms), how much higher its objective (the local step's own cost, c1..c8 + fov) ends
    than a ``reference_iters`` solve of the same tick (``excess``, absolute, with the reference
    cost's median for scale), and how far its command lands from the reference's (mm, max over
    x, y, z; large where the basin is flat and the optimum ill-determined). The run: the command
    first settles at the arm's start (300 ticks of the reference), then follows 100 Hz ticks
    where the joints swing +-0.1 rad with a 4 s period, each step warm-started on its own last
    output as in the loop. The steps are timed in a loop of their own; the reference solves of
    the same inputs come after."""
    q0 = np.asarray(scene.q0, float)
    t = np.arange(ticks)[:, None] / 100.0
    qs = q0 + 0.1 * np.sin(2.0 * np.pi * t / 4.0) * np.where(np.arange(len(q0)) % 2, 1.0, -1.0)
    base = Config.for_scene(scene)
    ref = ViewpointPlanner(scene, base.replace(local_iters=reference_iters))
    settled = np.asarray(scene.drone_start, float)
    for _ in range(300):
        settled = ref.step(settled, settled, q0)
    out = {}
    for iters in budgets:
        planner = ViewpointPlanner(scene, base.replace(local_iters=iters))
        planner.step(settled, settled, q0)  # compile
        cmd, runs, times = settled, [], []
        for q in qs:
            t0 = time.perf_counter()
            res = planner.step_result(cmd, cmd, q)
            times.append(time.perf_counter() - t0)
            runs.append((cmd, res, q))
            cmd = res.command
        gaps, excess, ref_cost = [], [], []
        for c, res, q in runs:
            r = ref.step_result(c, c, q)
            gaps.append(float(np.abs(res.command - r.command)[:3].max()) * 1e3)
            excess.append(float(res.info.cost) - float(r.info.cost))
            ref_cost.append(float(r.info.cost))
        out[str(iters)] = {
            **_pcts(times),
            "excess_p50": float(np.median(excess)),
            "excess_p99": float(np.percentile(excess, 99)),
            "reference_cost_p50": float(np.median(ref_cost)),
            "gap_mm_p50": float(np.median(gaps)),
            "gap_mm_p99": float(np.percentile(gaps, 99)),
        }
    return out


def search_quality(planner: ViewpointPlanner, drone, arms: dict, quick: bool = False) -> dict:
    """The global search's best value of its own objective (view + collision + w9 c9)
    against `dense_reference`, per restart count and per time budget. For each arm pose:
    at each restart count, the median over 3 PRNG keys of the best candidate's value and
    its gap to the reference (% of the reference), with the median time; then at each budget
    (10, 30, 100 ms) the smallest gap among the counts that fit in it (None: none fits)."""
    counts = (64, 256, 1024) if quick else (32, 64, 128, 256, 512, 1024, 2048, 4096)
    budgets_ms = (10.0, 30.0, 100.0)
    out: dict = {"restarts": list(counts), "budgets_ms": list(budgets_ms), "arms": {}}
    for name, q in arms.items():
        ref = dense_reference(planner, drone, q, resolution=40 if quick else 64)
        rows = []
        for n in counts:
            planner.search_candidates(jax.random.PRNGKey(0), drone, q, n=n)[1].block_until_ready()  # compile
            times, bests = [], []
            for seed in (1, 2, 3):
                t = time.perf_counter()
                poses, costs = planner.search_candidates(jax.random.PRNGKey(seed), drone, q, n=n)
                costs = np.asarray(costs)
                times.append(time.perf_counter() - t)
                bests.append(float(np.nanmin(alternate_objective(planner, drone, np.asarray(poses), costs))))
            best = float(np.median(bests))
            gap = 100.0 * (best - ref["reference"]) / abs(ref["reference"])
            rows.append({"restarts": n, "ms": 1e3 * float(np.median(times)), "best": best, "gap_pct": gap})
        at_budget = {f"{b:g}": min((r["gap_pct"] for r in rows if r["ms"] <= b), default=None) for b in budgets_ms}
        out["arms"][name] = {**ref, "by_restarts": rows, "gap_pct_at_budget_ms": at_budget}
    return out


SHARDING_SCRIPT = """
import json, sys, time
import jax, numpy as np
from jaxview.bench import sharded_search_times
print(json.dumps(sharded_search_times(sys.argv[1], [int(n) for n in sys.argv[2:]])))
"""


def sharded_search_times(scene_path: str, counts: list[int]) -> dict:
    """In this process: the global search's median time (ms) at each restart count, on one
    device and sharded over all of this process's XLA devices, and the largest difference
    of their best costs relative to the one-device cost (the same starts, so the same answer
    up to rounding)."""
    from jaxview.scene import load_scene

    scene = load_scene(scene_path)
    cfg = Config.for_scene(scene)
    q, drone = np.asarray(scene.q0), np.asarray(scene.drone_start, float)
    out: dict = {"devices": jax.device_count(), "ms": {}, "best_cost_diff": 0.0}
    if jax.device_count() < 2:
        return {**out, "skipped": "one XLA device: nothing to shard over"}
    sharded = ViewpointPlanner(scene, cfg, search_devices=jax.devices())
    planners = {1: ViewpointPlanner(scene, cfg), jax.device_count(): sharded}
    for n in counts:
        best = {}
        for d, planner in planners.items():
            run = lambda planner=planner, n=n: planner.search_candidates(jax.random.PRNGKey(5), drone, q, n=n)[1]  # noqa: E731
            run().block_until_ready()
            out["ms"].setdefault(str(n), {})[str(d)] = 1e3 * float(np.median(_timed(run, 5)))
            best[d] = float(np.nanmin(np.asarray(run())))
        diff = abs(best[1] - best[max(best)]) / max(abs(best[1]), 1e-9)
        out["best_cost_diff"] = max(out["best_cost_diff"], diff)
    return out


def fresh_process_json(script: str, args: list[str], env: dict | None = None, timeout_s: float = 900.0) -> dict:
    """Run ``script`` (Python source) in a fresh interpreter and parse the JSON object on its
    last stdout line. A failure is reported as {"error": ...}, not raised: a bench figure that
    needs its own process stands apart from the others."""
    import subprocess
    import sys

    try:
        res = subprocess.run(
            [sys.executable, "-c", script, *args], env=env, capture_output=True, text=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout_s:g} s"}
    if res.returncode != 0:
        return {"error": res.stderr.strip().splitlines()[-1] if res.stderr.strip() else f"exit {res.returncode}"}
    try:
        return json.loads(res.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        return {"error": f"no result on stdout: {res.stdout[-200:]!r}"}


def sharding_scaling(scene: Scene, counts=(1024, 4096), devices: int = 2) -> dict:
    """`sharded_search_times` in a fresh process with ``devices`` host XLA devices (the
    device count is fixed when XLA starts): the search's speed-up from sharding its restarts."""
    if not Path(scene.source).is_file():
        return {"skipped": f"the scene ({scene.source}) is not a file a fresh process can load"}
    env = {
        **os.environ,
        "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}").strip(),
    }
    out = fresh_process_json(SHARDING_SCRIPT, [str(scene.source), *map(str, counts)], env)
    if "skipped" not in out and "error" not in out:
        out["speedup"] = {n: t["1"] / t[str(out["devices"])] for n, t in out["ms"].items()}
    return out


FLIGHT_SIM_SCRIPT = """
import json, os, sys, tempfile, time
from pathlib import Path
from jaxview import xla_flags
xla_flags.configure(flight=True)
from jaxview.sim.loop import run_sim
from jaxview.sim.tasks import load_task
task, seconds = load_task(sys.argv[1]), float(sys.argv[2]) if sys.argv[2] != "all" else None
with tempfile.TemporaryDirectory() as tmp:
    c0, w0 = os.times(), time.perf_counter()
    m = run_sim(task, Path(tmp), progress=False, record=False, max_seconds=seconds)
    c1, w1 = os.times(), time.perf_counter()
keys = (
    "realtime_factor", "duration_s", "global_restarts", "global_optimised", "global_iters", "global_search_hz",
    "compile_s",
)
out = {k: m[k] for k in keys}
out["process_cpu_s"] = (c1.user + c1.system) - (c0.user + c0.system)
out["threads"] = {k: os.environ.get(k) for k in xla_flags.FLIGHT_THREADS}
print(json.dumps(out))
"""


def flight_simulator(task: str = "task1", seconds: float | None = None) -> dict:
    """A simulated run as `jaxview sim` flies it, in a fresh process (`xla_flags.flight_threads`
    act only before XLA and the renderer start): its real-time factor, with its search
    settings and the process's CPU seconds (compiles included). Not recording; ``seconds``
    of simulated time (None: the whole task)."""
    out = fresh_process_json(FLIGHT_SIM_SCRIPT, [task, "all" if seconds is None else str(seconds)])
    return out if "error" in out else {"task": task, **out}


def logger_cpu(run_dir: Path, scene: Scene, ticks: int | None = None) -> dict:
    """The logging alone, replayed from a run's trajectory.npz into a `jaxview.viz.RunLogger` on this
    thread (renders, cost maps, columns, all of it, at the default `LogRates`): process CPU ms per
    tick, every thread counted (the renderer's and XLA's too), and wall ms per tick."""
    import tempfile

    from jaxview import viz
    from jaxview.sim.world import GroundTruthWorld

    with np.load(run_dir / "trajectory.npz") as npz:
        a = {k: npz[k] for k in npz.files}  # an open npz decompresses an array at every access
    n = len(a["t"]) if ticks is None else min(ticks, len(a["t"]))
    planner = ViewpointPlanner(scene, Config.for_scene(scene))
    world = GroundTruthWorld(scene, config=planner.config)
    qposes = []
    for i in range(n):
        world.set_state(a["q"][i], a["drone"][i])
        qposes.append(world.data.qpos.copy())
    flags = ("view_cost", "visible", "collision", "gripper_fraction")
    samples = [
        viz.TickSample(
            float(a["t"][i]),
            a["drone"][i],
            a["command"][i],
            a["arm_points"][i],
            qpos=qposes[i],
            metrics={k: float(a[k][i]) for k in flags},
        )
        for i in range(n)
    ]
    with tempfile.TemporaryDirectory() as tmp:
        rec = viz.recording(Path(tmp) / "replayed.rrd", blueprint=viz.operator_blueprint())
        logger = viz.RunLogger(rec, planner, renderer=viz.CameraRenderer(world.model), threaded=False)
        cpu, wall = time.process_time(), time.perf_counter()
        for sample in samples:
            logger.tick(sample)
        logger.close()
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    return {"ticks": n, "cpu_ms_per_tick": 1e3 * cpu / n, "wall_ms_per_tick": 1e3 * wall / n}


def logging_overhead(task: str = "task1", seconds: float = 4.0, restarts: int = 128, repeats: int = 1) -> dict:
    """Simulated ticks with and without the rerun recording (`jaxview.viz.RunLogger` at its default
    `LogRates`), ``repeats`` pairs of ``seconds``-long runs in the order off, on, on, off, ...: the
    loop's wall ms per tick (the recording's final drain included) and the slowdown in % of a tick
    (on a shared machine this moves with the other load); the logger's own cost on the loop's
    thread and in its thread; and `logger_cpu`, the logging alone: its CPU in % of a tick."""
    import dataclasses
    import tempfile

    from jaxview.sim.loop import run_sim
    from jaxview.sim.tasks import load_task
    from jaxview.viz import LogRates

    job = load_task(task)
    runs: dict[bool, list] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        order = [False, True, True, False] * repeats
        for k, record in enumerate(order[: 2 * repeats]):
            m = run_sim(job, Path(tmp) / str(k), restarts=restarts, progress=False, max_seconds=seconds, record=record)
            n = m["duration_s"] * 100.0  # ticks (100 Hz)
            wall = m["duration_s"] / m["realtime_factor"] + (m["logging"]["close_s"] if record else 0.0)
            runs[record].append((1e3 * wall / n, m.get("logging")))
        alone = logger_cpu(Path(tmp) / "1", job.scene)
    without = float(np.median([r[0] for r in runs[False]]))
    with_ = float(np.median([r[0] for r in runs[True]]))
    stats = [r[1] for r in runs[True]]
    return {
        "task": task,
        "seconds": seconds,
        "restarts": restarts,
        "runs": 2 * repeats,
        "tick_ms_without": without,
        "tick_ms_with": with_,
        "overhead_pct": 100.0 * (with_ - without) / without,
        # the logger's tick() runs on the simulator's truth worker; the loop's thread builds the samples
        "main_thread_ms_per_tick": float(np.median([s["loop_sample_ms_per_tick"] for s in stats])),
        "main_thread_pct": 100.0 * float(np.median([s["loop_sample_ms_per_tick"] for s in stats])) / without,
        "tick_call_ms_per_tick": float(np.median([s["main_ms_per_tick"] for s in stats])),
        "worker_cpu_ms_per_tick": float(np.median([s["worker_cpu_ms_per_tick"] for s in stats])),
        "worker_cpu_ms_per_tick_by_stream": stats[-1]["cpu_ms_per_tick"],
        "logging_alone": {**alone, "cpu_pct_of_tick": 100.0 * alone["cpu_ms_per_tick"] / without},
        "frames": {k: stats[0][k] for k in ("ticks", "poses", "images", "maps", "dropped")},
        "rates": dataclasses.asdict(LogRates()),
    }


def ik_figures(ik, q, quick: bool = False) -> dict:
    """The IK's costs: ``ik_step``, one `IK.solve` tick following a goal that moves at up to
    0.1 m/s from q (host call included, no reach check among the samples); ``ik_recovery``,
    the batched reach check a stalled tick adds (`jaxview.ik_recovery.recover`: every start
    solved, vmapped) and the offline `IK.reach`; their ratios to the issue's budgets
    (1 ms per tick, 20 ms per recovery). Compile times apart."""
    from jaxview import ik_recovery as rec

    p0, R0 = (np.asarray(a, np.float64) for a in ik.arm.ee_pose(jnp.asarray(q, jnp.float32)))
    t = time.perf_counter()
    qi = ik.solve(np.asarray(q, float), p0, R0)
    compile_tick = time.perf_counter() - t
    samples = []
    for i in range(100 if quick else 1000):
        goal = p0 + np.array([0.0, 0.1 * np.sin(i / 100), 0.0])
        t = time.perf_counter()
        qi = ik.solve(qi, goal, R0)
        samples.append(time.perf_counter() - t)
    state = rec.pack(rec.initial_state(jnp.asarray(qi, ik.dtype)))
    goal = [jnp.asarray(a, ik.dtype) for a in (p0 + np.array([0.3, 0.2, 0.1]), R0)]
    t = time.perf_counter()
    ik._recover(state, *goal, ik.params).block_until_ready()
    compile_recover = time.perf_counter() - t
    recover = _timed(lambda: ik._recover(state, *goal, ik.params), 10 if quick else 50)
    ik.reach(p0, R0)
    reach = []
    for _ in range(10 if quick else 50):
        t = time.perf_counter()
        ik.reach(p0, R0)
        reach.append(time.perf_counter() - t)
    step, recovery = _pcts(samples), _pcts(recover)
    return {
        "ik_step": {**step, "iterations": ik.iters, "compile_s": compile_tick},
        "ik_recovery": {
            **recovery,
            "starts": 2 + ik.recovery.n_seeds,
            "iterations": ik.recovery.iters,
            "compile_s": compile_recover,
            "reach_check": _pcts(reach),
        },
        "ik_ratios": {"step_p50_vs_1ms": step["p50_ms"] / 1.0, "recovery_p50_vs_20ms": recovery["p50_ms"] / 20.0},
    }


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

    results["local_step"]["hlo"] = step_op_counts(planner, drone, q)
    results["local_step"]["trace"] = trace_kernels(lambda: planner.step(drone, drone, q), calls=50 if quick else 200)
    results["terms"] = term_costs(planner, drone, q, batch=1024 if quick else 4096)

    # the iteration budget: step time against the gap to a long solve, tracking a moving arm
    results["local_budget"] = local_budget(scene, ticks=60 if quick else 200)

    # global search
    results["global_search"] = {}
    for n in (256, 1024, 4096):
        key = jax.random.PRNGKey(n)
        t = time.perf_counter()
        planner.search_candidates(key, drone, q, n=n)[1].block_until_ready()
        compile_s = time.perf_counter() - t
        reps = 3 if n >= 4096 else 5
        times = _timed(lambda n=n: planner.search_candidates(jax.random.PRNGKey(7), drone, q, n=n)[1], reps)
        _, costs = planner.search_candidates(jax.random.PRNGKey(7), drone, q, n=n)
        m = optimised_count(n, cfg.search)
        results["global_search"][str(n)] = {
            **_pcts(times),
            "compile_s": compile_s,
            "optimised": m,
            "restarts_per_s": n / float(np.median(times)),
            "optimised_per_s": m / float(np.median(times)),
            "best_cost": float(np.nanmin(np.asarray(costs))),
        }

    results["global_search_trace"] = trace_kernels(
        lambda: planner.search_candidates(jax.random.PRNGKey(7), drone, q, n=4096)[1], calls=3 if quick else 10
    )

    # search quality: the best cost found against a dense grid's optimum, per restart count and budget
    q_arms = {"q0": q, "reached": q + np.array([0.4, 0.3, -0.2, -0.3, 0.2, 0.3, 0.0])}
    results["search_quality"] = search_quality(planner, drone, q_arms, quick)

    # sharding the restarts over 2 host devices (a fresh process: the device count is set at start)
    results["sharding"] = sharding_scaling(scene, (1024,) if quick else (1024, 4096))

    # arm: forward kinematics (both backends) and the IK step
    from jaxview.arm import Arm
    from jaxview.ik import IK

    results["fk"] = {}
    for backend in ("analytic", "mjx"):
        fk = jax.jit(Arm(backend=backend).keypoints)
        qq = jnp.asarray(q, jnp.float32)
        fk(qq).block_until_ready()
        results["fk"][backend] = _pcts(_timed(lambda fk=fk, qq=qq: fk(qq), 200 if not quick else 50))
    results.update(ik_figures(IK(posture=q), q, quick))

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

    # the simulator as `jaxview sim` runs it (its own process, flight thread pools)
    results["simulator"] = flight_simulator(seconds=10.0 if quick else None)

    # rerun logging: simulated ticks with and without the recording
    results["logging"] = logging_overhead(seconds=2.0 if quick else 5.0, repeats=1 if quick else 2)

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
        # each scipy restart is a full solve (up to 3 global_iters iterations); ours screens n starts to
        # `optimised_count` solves of global_iters iterations each
        "solves_per_s_vs_scipy_at_1024": results["global_search"]["1024"]["optimised_per_s"] / sp_rate,
        "local_step_vs_100hz_budget": results["local_step"]["p50_ms"] / 10.0,
    }
    return results


def summary(results: dict) -> dict:
    """The headline figures of a `run_bench` result, each beside its target (issue 15) or
    the baseline measured in the same run, as {figure: text} for a table."""
    step, search, ratios = results["local_step"], results["global_search"], results["ratios"]
    rows = {
        "local step p50 / p99": f"{step['p50_ms']:.2f} / {step['p99_ms']:.2f} ms (target 0.5 / 1.5)",
        "global search 256 / 1024 / 4096": " / ".join(f"{search[n]['p50_ms']:.0f}" for n in ("256", "1024", "4096"))
        + " ms (target 4096 in 100)",
        "restarts/s vs scipy at 1024": f"{ratios['restarts_per_s_vs_scipy_at_1024']:.0f}x "
        f"(solves/s {ratios['solves_per_s_vs_scipy_at_1024']:.0f}x)",
        "cost map 500^2": f"{results['cost_map_500']['p50_ms'] / 1e3:.2f} s (target 0.25)",
    }
    sim = results.get("simulator", {})
    if "realtime_factor" in sim:
        rows[f"simulator, {sim['task']} ({sim['duration_s']:.0f} s, as jaxview sim)"] = (
            f"{sim['realtime_factor']:.1f}x real time (target 5)"
        )
    if "logging" in results:  # a 10 ms tick: real time over the loop's ms per tick
        log = results["logging"]
        rows[f"simulator in the bench's process, {log['task']} {log['seconds']:.0f} s"] = (
            f"{10.0 / log['tick_ms_without']:.1f}x real time ({10.0 / log['tick_ms_with']:.1f}x recording)"
        )
    for arm, row in results.get("search_quality", {}).get("arms", {}).items():
        gaps = row["gap_pct_at_budget_ms"]
        rows[f"search gap at {arm}, 30 / 100 ms"] = " / ".join(
            "-" if gaps[b] is None else f"{gaps[b]:.2f} %" for b in ("30", "100")
        )
    return rows


def write(results: dict, out: str | Path | None) -> str:
    text = json.dumps(results, indent=2)
    if out:
        Path(out).write_text(text)
    return text
