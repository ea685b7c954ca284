"""matplotlib figures for notebooks and docs: the paper's cost-map figure (log scale, drone pose,
local minimum, alternates), per-term maps, the arm along a task, and the operator's layout drawn
from a run's recording (where the rerun viewer cannot run: a headless machine).

Maps are (res_y, res_x) over the workspace's x, y at a height (default: the EE's), rows y, columns
x, the camera yawed towards the EE, as `ViewpointPlanner.cost_map`. Needs matplotlib.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxview import objectives as ob
from jaxview.viz import paths as P
from jaxview.viz import shapes

FLOOR = 1e-3  # cost floor of the log colour scale


# --------------------------------------------------------------------------- numbers
def workspace(planner) -> tuple[np.ndarray, np.ndarray]:
    """(lo (3,), hi (3,)) of the planner's workspace (m)."""
    s = planner.config.search
    return np.asarray(s.workspace_min, float), np.asarray(s.workspace_max, float)


def map_points(planner, ee, resolution: int, z: float | None = None) -> np.ndarray:
    """(res, res, 4) drone states over the workspace's x, y at height ``z`` (default the EE's), yaw facing the EE."""
    lo, hi = workspace(planner)
    X, Y = np.meshgrid(np.linspace(lo[0], hi[0], resolution), np.linspace(lo[1], hi[1], resolution))
    Z = np.full_like(X, ee[2] if z is None else z)
    return np.stack([X, Y, Z, np.arctan2(ee[1] - Y, ee[0] - X)], axis=-1)


def _raw_terms(states, keypoints, planes, cost, terms):
    ctx = ob.Context(planes, keypoints, jnp.zeros(4, states.dtype))
    return jax.lax.map(lambda x: ob.cost_terms(x, ctx, cost, terms), states, batch_size=4096)


_raw_terms_jit = jax.jit(_raw_terms, static_argnames=("terms",))


def term_maps(planner, q, resolution: int = 100, z=None, cost=None, terms=ob.VIEW_COLLISION_TERMS, weighted=True):
    """Per-term maps {term: (res, res)} (`map_points`), weighted by ``cost``'s weights or raw
    (``weighted=False``: recombine with other weights without recomputing). ``cost``: other
    `CostParams` (another Delta-p, say) without recompiling; default the planner's."""
    cost = cost or planner.config.cost
    dt = np.dtype(planner.dtype)
    pts = planner.keypoints(q)
    states = map_points(planner, pts[-1], resolution, z)
    dev = jax.tree.map(lambda v: jnp.asarray(v, dt), cost)
    flat = jnp.asarray(states.reshape(-1, 4), dt)
    raw = _raw_terms_jit(flat, jnp.asarray(pts, dt), planner.planes, dev, tuple(terms))
    w = cost.weights() if weighted else dict.fromkeys(terms, 1.0)
    return {k: float(w[k]) * np.asarray(v, float).reshape(resolution, resolution) for k, v in raw.items()}


def local_minimum(planner, drone, q, steps: int = 400, tol: float = 1e-4) -> np.ndarray:
    """The pose (4,) the local step settles in from ``drone``, the drone following each command."""
    cmd = np.asarray(drone, float)
    for _ in range(steps):
        new = planner.step(cmd, cmd, q)
        if np.linalg.norm(new - cmd) < tol:
            return new
        cmd = new
    return cmd


def cell_xy(planner, grid, index) -> np.ndarray:
    """(x, y) (m) of a map cell (row, column)."""
    lo, hi = workspace(planner)
    res_y, res_x = np.shape(grid)
    return np.array([np.linspace(lo[0], hi[0], res_x)[index[1]], np.linspace(lo[1], hi[1], res_y)[index[0]]])


def arm_timeline(task, arm=None, rate_hz: float = 10.0, every_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """The arm along a task's EE goals, as the simulator's IK follows them (at ``rate_hz``):
    (times (N,) s every ``every_s``, joint angles (N, n))."""
    from jaxview.arm import Arm
    from jaxview.ik import IK
    from jaxview.sim.tasks import plan_goals

    arm = arm or Arm(task.scene.arm_model)
    ik = IK(arm, rate_hz=rate_hz)
    q = np.asarray(task.scene.q0, float)
    p0, R0 = (np.asarray(a, float) for a in arm.ee_pose(np.asarray(q, np.float32)))
    goals_p, goals_R, _ = plan_goals(task, p0, R0, rate_hz)
    every = max(1, int(round(every_s * rate_hz)))
    times, qs = [], []
    for i, (p, R) in enumerate(zip(goals_p, goals_R, strict=True)):
        q = ik.solve(q, p, R)
        if i % every == 0:
            times.append(i / rate_hz)
            qs.append(np.array(q, float))
    return np.array(times), np.array(qs)


def image_stats(rgb) -> dict:
    """How much an image shows: pixel ``std`` (0-255), distinct ``colors`` (5-bit), ``nonwhite`` fraction."""
    a = np.asarray(rgb)[..., :3].astype(float)
    q = (a.astype(np.uint8) >> 3).reshape(-1, 3)
    return {
        "std": float(a.std()),
        "colors": int(len(np.unique(q, axis=0))),
        "nonwhite": float(np.mean(a.min(axis=-1) < 250)),
    }


def figure_stats(fig) -> dict:
    """`image_stats` of a drawn matplotlib figure."""
    fig.canvas.draw()
    return image_stats(np.asarray(fig.canvas.buffer_rgba()))


# --------------------------------------------------------------------------- drawing
def draw_map(ax, planner, grid, vmin=None, vmax=None, cmap="magma_r"):
    """A map on a log colour scale (lighter = cheaper), x, y in metres; returns the image."""
    from matplotlib.colors import LogNorm

    lo, hi = workspace(planner)
    g = np.maximum(np.asarray(grid, float), FLOOR)
    norm = LogNorm(vmin=vmin or max(float(g.min()), FLOOR), vmax=vmax or max(float(g.max()), 10 * FLOOR))
    im = ax.imshow(g, origin="lower", extent=[lo[0], hi[0], lo[1], hi[1]], norm=norm, cmap=cmap)
    ax.set(xlabel="x (m)", ylabel="y (m)")
    return im


def draw_scene_top(ax, scene, keypoints=None) -> None:
    """Planes (outlines seen from above) and the arm's keypoint polyline projected on x, y."""
    for p in scene.planes:
        c = p.corners()
        ax.plot(*np.vstack([c, c[:1]])[:, :2].T, color="k", lw=1.0)
    if keypoints is not None:
        k = np.asarray(keypoints)
        ax.plot(k[:, 0], k[:, 1], "-", color="0.35", lw=3, solid_capstyle="round", label="arm")


def draw_pose(ax, pose, color, label, marker="^", length=0.25) -> None:
    """A drone pose seen from above: a marker and its viewing direction."""
    pose = np.asarray(pose, float)
    ax.plot(pose[0], pose[1], marker, color=color, ms=9, mec="k", label=label)
    ax.annotate(
        "",
        xy=(pose[0] + length * np.cos(pose[3]), pose[1] + length * np.sin(pose[3])),
        xytext=(pose[0], pose[1]),
        arrowprops={"arrowstyle": "->", "color": color, "lw": 1.5},
    )


def cost_map_figure(
    planner,
    q,
    *,
    drone=None,
    local_min=None,
    alternates=None,
    grid=None,
    resolution: int = 200,
    ax=None,
    title: str = "view + collision cost at EE height (log scale)",
):
    """The paper's cost-map figure: the view + collision cost (c1..c7, fov) at EE height on a log
    scale, the planes and arm from above, the EE, the drone pose, the local minimum it settles in,
    and the ranked alternates (`Alternates` or (K, 4) poses). Returns (fig, ax, grid)."""
    import matplotlib.pyplot as plt

    grid = planner.cost_map(q, resolution=resolution) if grid is None else grid
    fig, ax = plt.subplots(figsize=(6.4, 5.2)) if ax is None else (ax.figure, ax)
    im = draw_map(ax, planner, grid)
    pts = planner.keypoints(q)
    draw_scene_top(ax, planner.scene, pts)
    ax.plot(*pts[-1, :2], "*", color="limegreen", ms=15, mec="k", label="end effector")
    if drone is not None:
        draw_pose(ax, drone, "tab:blue", "drone")
    if local_min is not None:
        draw_pose(ax, local_min, "cyan", "local minimum", marker="o")
    if alternates is not None:
        poses = np.asarray(getattr(alternates, "poses", alternates), float).reshape(-1, 4)
        costs = np.asarray(getattr(alternates, "costs", np.zeros(len(poses))), float)
        poses = poses[np.isfinite(costs)]
        ax.scatter(poses[:, 0], poses[:, 1], s=70, c="red", edgecolors="k", zorder=5, label="alternates")
        for k, a in enumerate(poses):  # alternates often stack at one x, y: alternate the label's side
            ax.annotate(
                f"#{k + 1} (z {a[2]:.2f})",
                a[:2],
                xytext=(6, 6 if k % 2 == 0 else -12),
                textcoords="offset points",
                color="red",
                weight="bold",
                fontsize=8,
            )
    lo, hi = workspace(planner)
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), title=title)
    ax.legend(loc="lower left", fontsize=8, framealpha=0.8)
    fig.colorbar(im, ax=ax, label="cost (log)")
    return fig, ax, grid


def term_maps_figure(planner, maps: dict, ncols: int = 4, title: str | None = None):
    """Small multiples of `term_maps`, each on its own log scale, with the planes and the EE."""
    import matplotlib.pyplot as plt

    n = len(maps)
    nrows = -(-n // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.2 * ncols, 2.9 * nrows), squeeze=False)
    ee = planner.keypoints(np.asarray(planner.scene.q0))[-1]
    for ax, (name, grid) in zip(axes.flat, maps.items(), strict=False):
        im = draw_map(ax, planner, grid)
        draw_scene_top(ax, planner.scene)
        ax.plot(*ee[:2], "*", color="limegreen", ms=10, mec="k")
        ax.set_title(name)
        ax.set(xlabel="", ylabel="")
        fig.colorbar(im, ax=ax, shrink=0.8)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- a run, as the operator saw it
def _box_edges(center, half, yaw: float = 0.0) -> list[np.ndarray]:
    c = shapes.cuboid_corners(np.zeros(3), half)
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    c = c @ R.T + np.asarray(center, float)
    pairs = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
    return [c[[i, j]] for i, j in pairs]


def _draw_3d(ax, scene, cost, drone, command, keypoints, alternates=None, selected=None) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    ax.add_collection3d(
        Poly3DCollection([p.corners() for p in scene.planes], facecolor=(0.6, 0.65, 0.7, 0.35), edgecolor="0.4")
    )
    k = np.asarray(keypoints, float)
    ax.plot(*k.T, "-", color="tab:orange", lw=6, alpha=0.6, solid_capstyle="round", label="arm (collision hull)")
    occ = shapes.occlusion_axis(k, cost.occlusion_reach)
    ax.plot(*occ.T, "--", color="purple", lw=1.2, label="occlusion hull axis")
    ax.scatter(*k[-1], marker="*", s=120, color="limegreen", edgecolor="k", label="EE")
    for e in _box_edges(drone[:3], cost.drone_half_size, drone[3]):
        ax.plot(*e.T, color="tab:blue", lw=1.5)
    for e in _box_edges(command[:3], np.add(cost.drone_half_size, cost.dp)):
        ax.plot(*e.T, color="lightskyblue", lw=0.8)
    from jaxview.camera import camera_position

    verts, tris = shapes.cuboid_apex_hull(camera_position(np.asarray(drone, float), cost.camera.offset), cost.dp, k[-1])
    ax.add_collection3d(Poly3DCollection(verts[tris], facecolor=(0.2, 0.8, 0.4, 0.25), edgecolor="none"))
    ax.plot(*np.stack([drone[:3], k[-1]]).T, ":", color="tab:green", lw=1)
    if alternates is not None and len(alternates):
        a = np.asarray(alternates, float).reshape(-1, 3)
        colors = ["gold" if i == selected else "red" for i in range(len(a))]
        ax.scatter(*a.T, s=40, c=colors, edgecolor="k", label="alternates")
        for i, p in enumerate(a):
            ax.text(*p, f" #{i + 1}", color="red", fontsize=8)


def operator_figure(run_dir: str | Path, scene, cost=None, t: float | None = None):
    """The operator's layout (`operator_blueprint`) drawn with matplotlib from a `jaxview sim` run
    directory (run.rrd, trajectory.npz) at time ``t`` (s, default the middle): the drone camera,
    the end-effector view, the 3-D overview, the cost terms, the visibility flags, the cost map."""
    import io

    import matplotlib.pyplot as plt
    from PIL import Image

    from jaxview.config import CostParams
    from jaxview.viz import replay

    cost = cost or CostParams()
    run_dir = Path(run_dir)
    rrd, traj = run_dir / "run.rrd", np.load(run_dir / "trajectory.npz")
    t = float(traj["t"][len(traj["t"]) // 2]) if t is None else float(t)
    i = int(np.argmin(np.abs(traj["t"] - t)))
    drone, command, pts = traj["drone"][i], traj["command"][i], traj["arm_points"][i]

    def nearest(entity, component):
        times, values = replay.rows(rrd, entity, component)
        if not len(times):
            return None
        earlier = np.flatnonzero(times <= t + 1e-9)
        return values[earlier[-1] if len(earlier) else 0]

    fig = plt.figure(figsize=(16, 10.5), layout="constrained")
    gs = fig.add_gridspec(5, 10, height_ratios=[1.6, 1.6, 1.0, 1.0, 0.9])
    ax = fig.add_subplot(gs[0:2, :6])
    blob = nearest(P.DRONE_IMAGE, "EncodedImage:blob")
    if blob is not None:
        ax.imshow(Image.open(io.BytesIO(bytes(blob[0]))))
    ax.set_title(f"drone camera ({P.DRONE_IMAGE})")
    ax.axis("off")

    ax = fig.add_subplot(gs[0:2, 6:], projection="3d")
    _draw_3d(ax, scene, cost, drone, command, pts)
    near = np.stack([pts[-1], drone[:3]])  # the EE and the drone, from behind the drone (matplotlib does not clip)
    lo, hi = near.min(axis=0) - 0.25, near.max(axis=0) + 0.25
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]))
    ax.set_box_aspect(hi - lo)
    ax.set_title("end effector (a 3-D view whose eye follows it)")
    ax.view_init(elev=15, azim=np.degrees(drone[3]) + 180)

    ax = fig.add_subplot(gs[2:, :4], projection="3d")
    alts = nearest(P.ALTERNATES, "Points3D:positions")
    _draw_3d(ax, scene, cost, drone, command, pts, alts)
    lo, hi = np.array([-0.8, -1.2, 0.0]), np.array([1.4, 1.2, 1.4])
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]), title="overview")
    ax.set_box_aspect(hi - lo)
    ax.view_init(elev=30, azim=-120)
    ax.legend(loc="upper left", fontsize=7)

    panels = (
        (gs[2:4, 4:8], [P.term(k) for k in ob.TERMS], "cost terms (weighted, log)"),
        (gs[4, 4:8], [P.metric(k) for k in ("visible", "occluded", "gripper_fraction", "moving")], "visibility"),
    )
    for where, names, title in panels:
        ax = fig.add_subplot(where)
        for name in names:
            tt, vv = replay.scalars(rrd, name)
            if len(tt):
                ax.plot(tt, np.maximum(vv, 1e-3) if "cost" in title else vv, lw=0.8, label=name.split("/")[-1])
        ax.axvline(t, color="k", lw=0.8)
        if "cost" in title:
            ax.set_yscale("log")
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=6, ncol=5, loc="upper left")
    ax.set_xlabel("sim_time (s)")
    ax = fig.add_subplot(gs[2:, 8:])
    img, fmt = nearest(P.COST_MAP_IMAGE, "Image:buffer"), nearest(P.COST_MAP_IMAGE, "Image:format")
    if img is not None:
        w, h = fmt[0]["width"], fmt[0]["height"]
        ax.imshow(np.asarray(img[0], np.uint8).reshape(h, w, 3), interpolation="nearest")
        marks = nearest(P.COST_MAP_MARKS, "Points2D:positions")
        labels = nearest(P.COST_MAP_MARKS, "Points2D:labels") or []
        if marks is not None:
            for (u, v), label in zip(np.asarray(marks, float) - 0.5, labels, strict=False):
                ax.plot(u, v, "o", ms=4, color="cyan", mec="k")
                ax.annotate(label, (u, v), xytext=(3, 3), textcoords="offset points", fontsize=6, color="w")
    ax.set_title("cost map at EE height (log)")
    ax.axis("off")
    return fig
