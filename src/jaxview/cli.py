"""Command line: `jaxview demo | cost | costmap | bench`."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

BUNDLED_SCENE = Path(__file__).resolve().parents[2] / "examples" / "scenes" / "panel_workspace.yaml"


def _enable_cache() -> None:
    """JAX's persistent compilation cache, so a second start is quick."""
    import jax

    cache = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path.home() / ".cache" / "jaxview" / "jax"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _scene(path: str | None):
    import jaxview as jv

    return jv.load_scene(path or BUNDLED_SCENE)


def cmd_demo(args) -> int:
    from rich.console import Console
    from rich.table import Table

    from jaxview.demo import run_demo

    metrics = run_demo(_scene(args.scene), Path(args.out), seconds=args.seconds, seed=args.seed,
                       restarts=args.restarts, progress=not args.quiet)
    table = Table(title=f"jaxview demo -> {args.out} (run.rrd, trajectory.npz, metrics.json)")
    table.add_column("metric")
    table.add_column("value")
    for k, v in metrics.items():
        table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    Console().print(table)
    return 0


def cmd_cost(args) -> int:
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from jaxview.planner import ViewpointPlanner

    scene = _scene(args.scene)
    planner = ViewpointPlanner(scene)
    drone = np.asarray(args.drone if args.drone else scene.drone_start, float)
    total, terms = planner.cost(drone, np.asarray(scene.q0), current=drone)
    table = Table(title=f"cost of drone {drone.tolist()} in {scene.name}")
    table.add_column("term")
    table.add_column("weighted", justify="right")
    for k, v in terms.items():
        table.add_row(k, f"{v:.6g}")
    table.add_row("total", f"{total:.6g}")
    Console().print(table)
    return 0


def cmd_costmap(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import LogNorm

    from jaxview.planner import ViewpointPlanner

    scene = _scene(args.scene)
    planner = ViewpointPlanner(scene)
    q = np.asarray(scene.q0)
    grid = planner.cost_map(q, resolution=args.resolution)
    cfg = planner.config
    ext = [cfg.workspace_min[0], cfg.workspace_max[0], cfg.workspace_min[1], cfg.workspace_max[1]]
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
    fig.savefig(args.out, dpi=120, bbox_inches="tight")
    print(f"wrote {args.out}")
    return 0


def cmd_bench(args) -> int:
    from jaxview.bench import run_bench, write

    print(write(run_bench(_scene(args.scene), quick=args.quick), args.out))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="jaxview", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="planner tracking a moving arm (kinematic drone); writes run.rrd + metrics")
    p.add_argument("--scene")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--restarts", type=int, default=256)
    p.add_argument("--out", default="out/demo")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(fn=cmd_demo)
    p = sub.add_parser("cost", help="cost breakdown of a drone pose")
    p.add_argument("--scene")
    p.add_argument("--drone", type=float, nargs=4)
    p.set_defaults(fn=cmd_cost)
    p = sub.add_parser("costmap", help="plot the cost map at EE height to a PNG")
    p.add_argument("--scene")
    p.add_argument("--resolution", type=int, default=500)
    p.add_argument("--out", default="costmap.png")
    p.set_defaults(fn=cmd_costmap)
    p = sub.add_parser("bench", help="benchmark kernels against scipy (JSON)")
    p.add_argument("--scene")
    p.add_argument("--out")
    p.add_argument("--quick", action="store_true")
    p.set_defaults(fn=cmd_bench)
    args = parser.parse_args(argv)
    from jaxview import xla_flags

    xla_flags.configure()
    _enable_cache()
    try:
        return args.fn(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"jaxview: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
