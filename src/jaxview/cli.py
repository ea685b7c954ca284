"""Command line: `jaxview sim | evaluate | characterize | planes | cost | costmap | bench | replay`.

Every argument is range-checked by argparse before any work starts (exit 2 with a
message); every result is written atomically and never over existing results
without ``--force`` (`jaxview.outputs`); bad input files exit 2 with a message
naming the file and the field, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import os
import sys
from pathlib import Path

DEFAULT_SCENE = "panel_workspace"  # bundled (jaxview.bundled); any scene YAML path works too
DEFAULT_TASK = "task1"
# commands that fly a loop beside its search and renders: their thread pools are sized for it
# (`jaxview.xla_flags.flight_threads`)
FLIGHT_COMMANDS = ("sim", "evaluate")


def _enable_cache() -> None:
    """JAX's persistent compilation cache, so a second start is quick."""
    import jax

    cache = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path.home() / ".cache" / "jaxview" / "jax"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _scene(path: str | None):
    import jaxview as jv

    return jv.load_scene(DEFAULT_SCENE if path is None else path)  # "" is a path (refused), not the default


def _metrics_table(title: str, metrics: dict):
    from rich.table import Table

    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value")

    def brief(v) -> str:  # a value of a nested dict
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} {brief(x)}" for k, x in v.items()) + "}"
        return str(v) if isinstance(v, int) else f"{v:.3g}"

    for k, v in metrics.items():
        if isinstance(v, dict):
            v = ", ".join(f"{kk} {brief(vv)}" for kk, vv in v.items())
        table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    return table


def _config(args):
    """The `Config` of ``--config`` (None: the defaults), for the scene's workspace."""
    from jaxview.config import Config

    return None if args.config is None else Config.load_yaml(args.config)


def _sim_config(args):
    """The `Config` of ``--config`` (default: the defaults), with ``--objectives`` applied."""
    import dataclasses

    from jaxview.config import PAPER_OVERRIDES, Config

    cfg = _config(args) or Config()
    if args.objectives == "paper":  # the paper's formulation and Table I w7 over the file's other values
        cfg = cfg.replace(cost=dataclasses.replace(cfg.cost, **PAPER_OVERRIDES))
    elif args.objectives:
        cfg = cfg.replace(objectives=args.objectives)
    return cfg


def cmd_sim(args) -> int:
    from rich.console import Console

    from jaxview.outputs import atomic_dir, check_new
    from jaxview.sim.loop import run_sim
    from jaxview.sim.tasks import load_task

    check_new(args.out, args.force)
    if args.save:
        check_new(args.save, args.force)
    scene = None if args.scene is None else _scene(args.scene)
    task = load_task(DEFAULT_TASK if args.task is None else args.task, scene=scene)
    with atomic_dir(args.out, args.force) as tmp, _saved(args.save, args.force) as save:
        metrics = run_sim(
            task,
            tmp,
            seed=args.seed,
            uncertainty=not args.no_uncertainty,
            restarts=args.restarts,
            optimised=args.optimised,
            iters=args.iters,
            progress=not args.quiet,
            max_seconds=args.max_seconds,
            sinks=_sinks(args, save),
            config=_sim_config(args),
        )
    Console().print(
        _metrics_table(f"jaxview sim {task.name} -> {args.out} (run.rrd, trajectory.npz, metrics.json)", metrics)
    )
    return 0


def cmd_characterize(args) -> int:
    from jaxview.outputs import atomic_file
    from jaxview.sim.characterize import characterize_log, characterize_rc

    if args.rc:
        fit = characterize_rc(args.log)
        print(
            f"rc per m/s: horizontal {fit['rc_per_mps_h']:.1f}, vertical {fit['rc_per_mps_v']:.1f}; "
            f"rc per rad/s (yaw) {fit['rc_per_radps']:.1f}; lag {fit['lag_s']:.2f} s; "
            f"R^2 h {fit['r2_h']:.2f} v {fit['r2_v']:.2f} yaw {fit['r2_yaw']:.2f}"
        )
        section = {"per_mps_h": "rc_per_mps_h", "per_mps_v": "rc_per_mps_v", "per_radps": "rc_per_radps"}
        print("hardware YAML: rc: {" + ", ".join(f"{k}: {fit[v]:.1f}" for k, v in section.items()) + "}")
        if args.out:
            from jaxview.config import Config

            cfg = Config().replace(**{v: round(fit[v], 1) for v in section.values()})
            with atomic_file(args.out, args.force) as tmp:
                cfg.dump_yaml(tmp)
            print(f"wrote the rc calibration into {args.out}")
        return 0
    if args.out:
        with atomic_file(args.out, args.force) as tmp:
            dev = characterize_log(args.log, tmp, settle_s=args.settle)
    else:
        dev = characterize_log(args.log, None, settle_s=args.settle)
    print("max deviation per axis: " + ", ".join(f"{k} {v:.4f}" for k, v in dev.items()))
    if args.out:
        print(f"wrote Delta-p = ({dev['x']:.4f}, {dev['y']:.4f}, {dev['z']:.4f}) m into {args.out}")
    return 0


def cmd_evaluate(args) -> int:
    from rich.console import Console

    from jaxview import bundled
    from jaxview.outputs import atomic_dir, check_new
    from jaxview.sim.evaluate import evaluate, markdown_table

    check_new(args.out, args.force)
    tasks = bundled.data_dir("tasks") if args.tasks is None else Path(args.tasks)  # "": refused, not the default
    with atomic_dir(args.out, args.force) as tmp:
        summary = evaluate(
            tasks,
            tmp,
            seeds=args.seeds,
            restarts=args.restarts,
            optimised=args.optimised,
            iters=args.iters,
            progress=not args.quiet,
            ablation_seeds=args.ablation_seeds,
            config=_config(args),
        )
    Console().print(markdown_table(summary))
    print(f"wrote {args.out}/results.md, results.json, results.png, config.yaml")
    return 0


def cmd_cost(args) -> int:
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from jaxview.planner import ViewpointPlanner

    scene = _scene(args.scene)
    planner = ViewpointPlanner(scene, _config(args))
    drone = np.asarray(args.drone if args.drone else scene.drone_start, float)
    q = _arm_q(args, scene, planner)
    # c8 and c9 measure a pose against the drone's current one: only with --current (against
    # itself c9 would add 1/(eps + 0) = 10 to every pose)
    current = None if args.current is None else np.asarray(args.current, float)
    total, terms = planner.cost(drone, q, current=current)
    table = Table(title=f"cost of drone {drone.tolist()} in {scene.name}")
    table.add_column("term")
    table.add_column("weighted", justify="right")
    for k, v in terms.items():
        table.add_row(k, f"{v:.6g}")
    table.add_row("total", f"{total:.6g}")
    Console().print(table)
    return 0


def _arm_q(args, scene, planner):
    """The arm's joints (rad): ``--q``, checked against the arm's joint count and limits as
    a scene's q0 is, or the scene's q0."""
    import numpy as np

    if not args.q:
        return np.asarray(scene.q0, float)
    planner.arm.check_joints(args.q, "--q", "q")
    return np.asarray(args.q, float)


def cmd_costmap(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import LogNorm

    from jaxview.outputs import atomic_file, check_new
    from jaxview.planner import ViewpointPlanner

    check_new(args.out, args.force)
    fmt = Path(args.out).suffix[1:].lower()
    formats = plt.figure().canvas.get_supported_filetypes()
    plt.close("all")
    if fmt not in formats:  # checked before the map is computed (the temporary file's name has no say)
        raise ValueError(f"--out {args.out}: the image format comes from its suffix, one of {sorted(formats)}")
    scene = _scene(args.scene)
    planner = ViewpointPlanner(scene, _config(args))
    q = _arm_q(args, scene, planner)
    grid = planner.cost_map(q, resolution=args.resolution)
    lo, hi = planner.config.search.workspace_min, planner.config.search.workspace_max
    ext = [lo[0], hi[0], lo[1], hi[1]]
    fig, ax = plt.subplots(figsize=(6, 5))
    im = ax.imshow(np.maximum(grid, 1e-4), origin="lower", extent=ext, norm=LogNorm(), cmap="magma_r")
    for p in scene.planes:
        c = p.corners()
        ax.plot(*np.vstack([c, c[:1]])[:, :2].T, color="k", lw=0.8)
    ee = planner.keypoints(q)[-1]
    ax.plot(ee[0], ee[1], "g*", ms=12, label="end effector")
    ax.set(xlabel="x (m)", ylabel="y (m)", title="view + collision cost at EE height (log)")
    ax.legend(loc="lower left")
    fig.colorbar(im, ax=ax)
    with atomic_file(args.out, args.force) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format=fmt)
    print(f"wrote {args.out}")
    return 0


def cmd_planes(args) -> int:
    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from jaxview.mapping import MappingParams, load_cloud, scene_from_cloud
    from jaxview.outputs import atomic_file, check_new

    out = Path(args.out) if args.out else Path(args.cloud).with_suffix(".scene.yaml")
    check_new(out, args.force)
    if args.rrd:
        check_new(args.rrd, args.force)
    viewer = bool(args.rrd or args.spawn or args.connect)
    params = MappingParams.for_voxel(args.voxel, distance_threshold=args.threshold)
    points = load_cloud(args.cloud)
    with Progress(transient=True) as bar:
        job = bar.add_task("extracting planes", total=1.0)
        scene, counts = scene_from_cloud(
            points,
            name=Path(args.cloud).stem,
            params=params,
            sensor=args.sensor,
            progress=lambda f: bar.update(job, completed=f),
        )
    scene = _with_drone_start(scene, args.drone_start)
    with atomic_file(out, args.force) as tmp:
        scene.save(tmp)
    table = Table(title=f"{len(scene.planes)} planes from {len(points)} points -> {out}")
    for col in ("plane", "centre (m)", "normal", "size (m)", "inliers"):
        table.add_column(col)
    for p, n in zip(scene.planes, counts, strict=False):
        table.add_row(
            p.name,
            "{:.3f} {:.3f} {:.3f}".format(*p.center),
            "{:.2f} {:.2f} {:.2f}".format(*p.normal),
            "{:.3f} x {:.3f}".format(*p.size),
            str(n),
        )
    Console().print(table)
    if viewer:
        from jaxview import viz

        with _saved(args.rrd, args.force) as tmp:
            rec = viz.recording(**_sinks(args, tmp), blueprint=viz.mapping_blueprint())
            viz.log_planes_cloud(rec, points, scene.planes)
            viz.close(rec)
        if args.rrd:
            print(f"wrote {args.rrd}")
    return 0


def _with_drone_start(scene, given):
    """The scene with ``--drone-start`` (m, rad), or, since a scan says nothing of it, the open
    point `jaxview.scene.open_start` picks (the default start may lie behind a scanned wall)."""
    import dataclasses

    import numpy as np

    from jaxview.scene import ARM_REACH_M, open_start, plane_clearance, scene_from_dict

    start = tuple(float(v) for v in given) if given else open_start(scene)
    # the scene to write passes load_scene's own checks first (a start outside the workspace was
    # written, then refused on loading: a fault hunt)
    scene_from_dict(dataclasses.replace(scene, drone_start=start).to_dict(), source="--drone-start")
    clear = float(plane_clearance(scene, [start[:3]])[0])
    reach = float(np.hypot(start[0], start[1]))
    how = "given" if given else "picked: 0.5 m or more from every plane, outside the arm's reach"
    print(
        f"drone start {[round(v, 2) for v in start]} ({how}; {clear:.2f} m from the nearest plane, "
        f"{reach:.2f} m from the arm's base axis)"
    )
    if clear < 0.3 or reach < ARM_REACH_M:
        print(f"warning: the drone start is within 0.3 m of a plane or {ARM_REACH_M} m of the arm's base axis")
    return dataclasses.replace(scene, drone_start=start)


def cmd_replay(args) -> int:
    from jaxview.viz import replay

    path = Path(args.file)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such recording")
    if not args.summary:
        return replay.open_viewer(path, web=args.web)
    info = replay.summary(path, args.timeline)
    unit = {"sequence": " steps", "duration": " s", "timestamp": " s"}.get(info["timeline_kind"], "")  # "" if mixed
    span = "" if info["t0"] is None else f", {args.timeline} {info['t0']:.2f}..{info['t1']:.2f}{unit}"
    print(f"{path}: {len(info['entities'])} entities{span}")
    width = max(len(name) for name in info["entities"])
    print(f"{'entity':<{width}}  {'rows':>6}  {'static':>6}  archetypes")
    for name, e in info["entities"].items():
        print(f"{name:<{width}}  {e['rows']:>6}  {e['static_rows']:>6}  {', '.join(e['archetypes'])}")
    print("blueprint views: " + (", ".join(f"{kind} '{name}'" for kind, name in info["views"]) or "none"))
    return 0


@contextlib.contextmanager
def _saved(path: str | None, force: bool):
    """A temporary path for ``path`` (renamed into place when the block succeeds), or None."""
    if path is None:
        yield None
        return
    from jaxview.outputs import atomic_file

    with atomic_file(path, force) as tmp:
        yield tmp


def _sinks(args, save) -> dict:
    """`jaxview.viz.recording`'s live and saved sinks from --spawn, --connect and a --save path."""
    return {"save": () if save is None else (save,), "spawn": args.spawn, "connect": args.connect}


def cmd_bench(args) -> int:
    from rich.console import Console

    from jaxview.bench import run_bench, summary, write
    from jaxview.outputs import atomic_file, check_new

    if args.out:
        check_new(args.out, args.force)
    results = run_bench(_scene(args.scene), quick=args.quick)
    if not args.out:
        print(write(results, None))
    else:
        with atomic_file(args.out, args.force) as tmp:
            print(write(results, tmp))
    Console(stderr=True).print(_metrics_table("jaxview bench", summary(results)))  # stdout stays JSON
    return 0


# --------------------------------------------------------------------------- argument ranges
def _bounded(kind: type, lo: float | None = None, hi: float | None = None, lo_open: bool = False):
    """An argparse type: a ``kind`` number in [lo, hi] (``lo_open``: lo excluded), finite."""
    from jaxview.validate import number

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
        try:
            return number(value, "argument", text, lo=lo, hi=hi, lo_open=lo_open, integer=kind is int)
        except ValueError as exc:
            raise argparse.ArgumentTypeError("must be " + str(exc).split("must be ", 1)[-1]) from None

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


MAX_SIM_S = 24 * 3600.0


def _force(p) -> None:
    p.add_argument("--force", action="store_true", help="replace existing results")


def _address(text: str) -> str:
    """An argparse type: a rerun viewer's address (PORT, HOST:PORT or a rerun+http:// URL)."""
    from jaxview.viz.stream import grpc_url

    try:
        return grpc_url(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[-1]) from None


def _viewer_flags(p, save_help: str, rrd: bool = False) -> None:
    """--spawn, --connect ADDR and --save FILE.rrd (and --rrd, its first name, on ``planes``)."""
    names = ("--save", "--rrd") if rrd else ("--save",)
    p.add_argument(*names, dest="rrd" if rrd else "save", metavar="FILE.rrd", help=save_help)
    p.add_argument("--spawn", action="store_true", help="stream live to a new rerun viewer")
    p.add_argument(
        "--connect",
        type=_address,
        metavar="ADDR",
        help="stream live to a running viewer (PORT, HOST:PORT or a rerun+http:// URL)",
    )


class DEFAULTS(argparse.HelpFormatter):
    """--help shows each option's default, unless its help says it or there is none (None, False)."""

    def _get_help_string(self, action):
        text = action.help or ""
        quiet = action.default is None or action.default is False or action.default == argparse.SUPPRESS
        if "default" in text or quiet or not action.option_strings:
            return text
        return text + " (default: %(default)s)"


def _scene_option(p) -> None:
    p.add_argument("--scene", help=f"scene YAML or a bundled scene name (default: {DEFAULT_SCENE})")


def _arm_options(p) -> None:
    p.add_argument(
        "--q",
        type=_bounded(float, -10.0, 10.0),
        nargs="+",
        metavar="Q",
        help="arm joint angles, rad (default: the scene's q0)",
    )
    _config_option(p)


def _config_option(p) -> None:
    p.add_argument("--config", help="config YAML (nested sections; default: the built-in constants)")


def main(argv: list[str] | None = None) -> int:
    from jaxview.config import SIM_ITERS, SIM_OPTIMISED, SIM_RESTARTS
    from jaxview.validate import MAX_MAP_RESOLUTION, MAX_RESTARTS

    parser = argparse.ArgumentParser(prog="jaxview", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    restarts = _bounded(int, 1, MAX_RESTARTS)
    iterations = _bounded(int, 1, 1000)  # config: search.global_iters
    p = sub.add_parser(
        "sim",
        help="simulate a task (default: Task 1); writes run.rrd, trajectory.npz, metrics.json",
        formatter_class=DEFAULTS,
    )
    p.add_argument("--scene", help="scene YAML or a bundled scene name (default: the task's scene)")
    p.add_argument("--task", help=f"task YAML or bundled task name (default {DEFAULT_TASK})")
    p.add_argument(
        "--seed", type=_bounded(int, 0, 2**31 - 1), default=0, help="seed of the drone's wobble and the search's starts"
    )
    p.add_argument("--out", default="out/sim", help="output directory")
    p.add_argument("--no-uncertainty", action="store_true", help="Delta-p = 0 in the optimizer (not the drone)")
    _config_option(p)
    p.add_argument(
        "--objectives",
        choices=("jaxview", "paper"),
        help="paper: the paper's c1, c2, c6, c7 and Table I w7 (the ablation); default: the config's",
    )
    p.add_argument("--restarts", type=restarts, default=SIM_RESTARTS, help="global-search restarts per 5 Hz call")
    p.add_argument(
        "--optimised",
        type=restarts,
        default=SIM_OPTIMISED,
        help="at most this many of them are optimised (capped at restarts / search.global_screen); "
        "like --restarts, it overrides the --config file's value",
    )
    p.add_argument(
        "--iters",
        type=iterations,
        default=SIM_ITERS,
        help="solver iterations of each optimised start; overrides the --config file's value",
    )
    p.add_argument(
        "--max-seconds", type=_bounded(float, 0.0, MAX_SIM_S, lo_open=True), help="stop after this much simulated time"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _viewer_flags(p, "also write the recording (besides OUT/run.rrd) to this .rrd file")
    _force(p)
    p.set_defaults(fn=cmd_sim)
    p = sub.add_parser(
        "characterize",
        help="Delta-p from a log of commanded vs actual poses; --rc: the rc calibration",
        formatter_class=DEFAULTS,
    )
    p.add_argument("log", help="npz with t, command, drone (a sim trajectory.npz or a flight log); --rc: t, rc, drone")
    p.add_argument("-o", "--out", help="config YAML to write with the measured dp (or rc calibration)")
    p.add_argument("--rc", action="store_true", help="estimate rc per m/s and per rad/s from rc steps and mocap")
    p.add_argument("--settle", type=_bounded(float, 0.0, MAX_SIM_S), default=2.0, help="s to skip at the start")
    _force(p)
    p.set_defaults(fn=cmd_characterize)
    p = sub.add_parser("evaluate", help="three tasks x seeds, with and without uncertainty", formatter_class=DEFAULTS)
    p.add_argument(
        "--tasks",
        help="a directory holding task1.yaml, task2.yaml and task3.yaml (default: the bundled tasks)",
    )
    p.add_argument("--seeds", type=_bounded(int, 1, 1000), default=10, help="seeds of our objectives with Delta-p")
    p.add_argument(
        "--ablation-seeds",
        type=_bounded(int, 0, 1000),
        default=None,
        help="seeds of the ablation arms: ours without Delta-p, the paper's with and without (default: --seeds)",
    )
    p.add_argument("--restarts", type=restarts, default=SIM_RESTARTS, help="see jaxview sim --restarts")
    p.add_argument("--optimised", type=restarts, default=SIM_OPTIMISED, help="see jaxview sim --optimised")
    p.add_argument("--iters", type=iterations, default=SIM_ITERS, help="see jaxview sim --iters")
    p.add_argument("--out", default="out/evaluate", help="output directory")
    p.add_argument(
        "--config",
        help="config YAML that every arm flies, its objectives set per arm (default: the built-in constants)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _force(p)
    p.set_defaults(fn=cmd_evaluate)
    pose = _bounded(float, -1000.0, 1000.0)
    p = sub.add_parser("cost", help="cost breakdown of a drone pose", formatter_class=DEFAULTS)
    _scene_option(p)
    p.add_argument(
        "--drone", type=pose, nargs=4, metavar=("X", "Y", "Z", "YAW"), help="m, m, m, rad (default: the scene's start)"
    )
    p.add_argument(
        "--current",
        type=pose,
        nargs=4,
        metavar=("X", "Y", "Z", "YAW"),
        help="the drone's current pose (m, rad): adds c8 and c9 measured from it",
    )
    _arm_options(p)
    p.set_defaults(fn=cmd_cost)
    p = sub.add_parser("costmap", help="plot the cost map at EE height to a PNG", formatter_class=DEFAULTS)
    _scene_option(p)
    p.add_argument(
        "--resolution", type=_bounded(int, 2, MAX_MAP_RESOLUTION), default=500, help="cells per side of the map"
    )
    p.add_argument("--out", default="costmap.png", help="PNG to write")
    _arm_options(p)
    _force(p)
    p.set_defaults(fn=cmd_costmap)
    p = sub.add_parser("planes", help="point cloud -> planes (scene YAML), open3d", formatter_class=DEFAULTS)
    p.add_argument("cloud", help=".ply .pcd .xyz .pts .npz .npy")
    p.add_argument("-o", "--out", help="scene YAML to write (default: CLOUD.scene.yaml beside the cloud)")
    p.add_argument(
        "--voxel",
        type=_bounded(float, 0.0, 10.0, lo_open=True),
        default=0.01,
        help="voxel size of the downsampling (m)",
    )
    p.add_argument(
        "--threshold", type=_bounded(float, 0.0, 10.0, lo_open=True), default=0.015, help="RANSAC inlier distance (m)"
    )
    p.add_argument(
        "--sensor", type=_bounded(float, -1000.0, 1000.0), nargs=3, default=(0.0, 0.0, 1.0), help="scan origin (m)"
    )
    p.add_argument(
        "--drone-start",
        type=_bounded(float, -1000.0, 1000.0),
        nargs=4,
        metavar=("X", "Y", "Z", "YAW"),
        help="the scene's drone start (m, rad); default: an open point near the arm (jaxview.scene.open_start)",
    )
    _viewer_flags(p, "write a rerun recording of the cloud coloured by plane (--rrd: the same)", rrd=True)
    _force(p)
    p.set_defaults(fn=cmd_planes)
    p = sub.add_parser("bench", help="benchmark kernels against scipy (JSON)", formatter_class=DEFAULTS)
    _scene_option(p)
    p.add_argument("--out", help="JSON file to write (default: stdout)")
    p.add_argument("--quick", action="store_true", help="fewer samples, a shorter run")
    _force(p)
    p.set_defaults(fn=cmd_bench)
    p = sub.add_parser("replay", help="open a recording in rerun's viewer, in the layout it was saved with")
    p.add_argument("file", help="a .rrd file, e.g. out/sim/run.rrd")
    p.add_argument("--summary", action="store_true", help="print what it holds (entities, archetypes, views) instead")
    p.add_argument("--web", action="store_true", help="open it in the web viewer (a browser) instead of the native one")
    p.add_argument(
        "--timeline",
        default="sim_time",
        help="the timeline whose span --summary prints (default sim_time; a hardware run's is 'time')",
    )
    p.set_defaults(fn=cmd_replay)
    args = parser.parse_args(argv)
    if not faulthandler.is_enabled():  # a crash in native code (XLA, MuJoCo, llvmpipe) prints every thread's stack
        faulthandler.enable()
    from jaxview import xla_flags

    xla_flags.configure(flight=args.command in FLIGHT_COMMANDS)
    _enable_cache()
    try:
        return args.fn(args)
    except (ValueError, OSError, MemoryError) as exc:  # SceneError, TaskError, CloudError, OutputError ...
        print(f"jaxview {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
