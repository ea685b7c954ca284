"""rerun logging: the scene, the arm, the drone, alternates, cost terms, cost maps.

A thin shell: it only reads arrays. Use `recording(path)` for a `.rrd` file or
`recording(spawn=True)` for a live viewer.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from jaxview.camera import camera_direction
from jaxview.config import CostParams
from jaxview.scene import Scene

PLANE_COLOR = (150, 160, 175, 140)
ARM_COLOR = (230, 140, 40)
DRONE_COLOR = (40, 120, 230)
ALT_COLOR = (220, 40, 40)


def recording(path: str | Path | None = None, spawn: bool = False, app: str = "jaxview") -> rr.RecordingStream:
    """A recording stream that writes to ``path`` (.rrd) and/or spawns a viewer."""
    rec = rr.RecordingStream(app)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(path))
    if spawn:
        rec.spawn()
    return rec


def log_scene(rec: rr.RecordingStream, scene: Scene) -> None:
    """Planes as one static translucent mesh with outlines; targets as labelled points."""
    corners = [p.corners() for p in scene.planes]
    if corners:
        verts = np.concatenate(corners)
        tris = np.array(
            [[4 * i, 4 * i + 1, 4 * i + 2] for i in range(len(corners))]
            + [[4 * i, 4 * i + 2, 4 * i + 3] for i in range(len(corners))]
        )
        rec.log(
            "world/planes",
            rr.Mesh3D(
                vertex_positions=verts, triangle_indices=tris, vertex_colors=np.tile(PLANE_COLOR, (len(verts), 1))
            ),
            static=True,
        )
        rec.log(
            "world/plane_edges",
            rr.LineStrips3D(
                [np.vstack([c, c[:1]]) for c in corners], labels=[p.name for p in scene.planes], colors=[90, 90, 110]
            ),
            static=True,
        )
    if scene.targets:
        rec.log(
            "world/targets",
            rr.Points3D(
                [t.position for t in scene.targets],
                labels=[t.name for t in scene.targets],
                radii=0.015,
                colors=[30, 170, 60],
            ),
            static=True,
        )


def log_tick(
    rec: rr.RecordingStream,
    t: float,
    drone: np.ndarray,
    command: np.ndarray,
    arm_points: np.ndarray,
    drone_half_size=CostParams.drone_half_size,
    terms: dict[str, float] | None = None,
    alternates: np.ndarray | None = None,
    highlighted: int | None = None,
) -> None:
    """One control tick at time ``t`` (s)."""
    rec.set_time("sim_time", duration=float(t))
    rec.log("world/arm", rr.LineStrips3D([arm_points], colors=ARM_COLOR, radii=0.02))
    rec.log("world/ee", rr.Points3D([arm_points[-1]], colors=ARM_COLOR, radii=0.025))
    rec.log("world/drone", rr.Boxes3D(centers=[drone[:3]], half_sizes=[drone_half_size], colors=DRONE_COLOR))
    view = camera_direction(float(drone[3])) * 0.25
    rec.log("world/drone_view", rr.Arrows3D(origins=[drone[:3]], vectors=[view], colors=DRONE_COLOR))
    rec.log("world/command", rr.Points3D([command[:3]], colors=[120, 200, 255], radii=0.012))
    if alternates is not None and len(alternates):
        colors = np.tile(ALT_COLOR, (len(alternates), 1))
        if highlighted is not None:
            colors[highlighted] = (255, 210, 0)
        rec.log(
            "world/alternates",
            rr.Points3D(
                alternates[:, :3], colors=colors, radii=0.03, labels=[f"#{i + 1}" for i in range(len(alternates))]
            ),
        )
    if terms:
        for name, value in terms.items():
            rec.log(f"cost/{name}", rr.Scalars(float(value)))


def log_cost_map(rec: rr.RecordingStream, grid: np.ndarray, name: str = "cost_map") -> None:
    """A cost map as a log-scaled colour image (lighter = cheaper, as in the paper's figure)."""
    from matplotlib import colormaps

    g = np.log10(np.maximum(np.asarray(grid, float), 1e-6))
    g = (g - g.min()) / max(g.max() - g.min(), 1e-9)
    rgb = (colormaps["magma_r"](g[::-1])[..., :3] * 255).astype(np.uint8)  # rows: +y up
    rec.log(name, rr.Image(rgb))


def log_planes_cloud(rec: rr.RecordingStream, points: np.ndarray, planes, tolerance: float = 0.02) -> None:
    """A mapped cloud coloured by the plane each point belongs to, with the fitted rectangles."""
    colors = np.full((len(points), 3), 120, np.uint8)
    rng = np.random.default_rng(0)
    palette = rng.integers(60, 255, (max(len(planes), 1), 3)).astype(np.uint8)
    for k, p in enumerate(planes):
        colors[p.contains(points, tolerance)] = palette[k]
    rec.log("map/cloud", rr.Points3D(points, colors=colors, radii=0.004), static=True)
    corners = [p.corners() for p in planes]
    rec.log(
        "map/rectangles",
        rr.LineStrips3D(
            [np.vstack([c, c[:1]]) for c in corners], labels=[p.name for p in planes], colors=palette[: len(planes)]
        ),
        static=True,
    )
