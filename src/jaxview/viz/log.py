"""One function per thing the operator sees: each takes a recording and arrays and logs them at
their entity path (`jaxview.viz.paths`). No planning and no timing here (`RunLogger` keeps time).

The per-tick functions log only what moves; `log_styles` logs the constant parts (sizes,
colours) once, statically: call it first (`RunLogger` and `log_tick` do)."""

from __future__ import annotations

import io
import math

import numpy as np
import rerun as rr

from jaxview.camera import Camera, camera_direction, camera_position
from jaxview.config import CostParams
from jaxview.scene import Scene
from jaxview.viz import paths as P
from jaxview.viz import shapes

PLANE_COLOR = (150, 160, 175, 140)
ARM_COLOR = (230, 140, 40, 110)
OCCLUSION_COLOR = (170, 60, 200)
DRONE_COLOR = (40, 120, 230)
COMMAND_COLOR = (120, 200, 255)
HULL_COLOR = (60, 200, 120, 60)
ALT_COLOR = (220, 40, 40)
SELECTED_COLOR = (255, 210, 0)
EE_COLOR = (30, 170, 60)
TERM_COLORS = {  # one colour per cost term (matplotlib's tab10)
    "c1": (31, 119, 180),
    "c2": (255, 127, 14),
    "c3": (44, 160, 44),
    "c4": (214, 39, 40),
    "c5": (148, 103, 189),
    "c6": (140, 86, 75),
    "c7": (227, 119, 194),
    "c8": (127, 127, 127),
    "c9": (188, 189, 34),
    "fov": (23, 190, 207),
}
TERM_NAMES = {
    "c1": "c1 environment collision",
    "c2": "c2 manipulator collision",
    "c3": "c3 visual target",
    "c4": "c4 distance",
    "c5": "c5 perspective",
    "c6": "c6 environment occlusion",
    "c7": "c7 manipulator occlusion",
    "c8": "c8 motion",
    "c9": "c9 alternate",
    "fov": "fov field of view",
}


def _yaw(angle: float) -> rr.RotationAxisAngle:
    return rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=float(angle))


# --------------------------------------------------------------------------- static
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
            P.PLANES,
            rr.Mesh3D(
                vertex_positions=verts, triangle_indices=tris, vertex_colors=np.tile(PLANE_COLOR, (len(verts), 1))
            ),
            static=True,
        )
        rec.log(
            P.PLANE_EDGES,
            rr.LineStrips3D(
                [np.vstack([c, c[:1]]) for c in corners], labels=[p.name for p in scene.planes], colors=[90, 90, 110]
            ),
            static=True,
        )
    if scene.targets:
        rec.log(
            P.TARGETS,
            rr.Points3D(
                [t.position for t in scene.targets],
                labels=[t.name for t in scene.targets],
                radii=0.015,
                colors=[30, 170, 60],
            ),
            static=True,
        )
    rec.log(P.EE_MARKER, rr.Points3D([[0.0, 0.0, 0.0]], radii=0.02, colors=EE_COLOR, labels=["EE"]), static=True)


def log_pinhole(
    rec: rr.RecordingStream,
    camera: Camera,
    entity: str = P.DRONE_CAMERA,
    resolution: tuple[int, int] | None = None,
    static: bool = True,
    image_plane_distance: float = 0.3,
) -> None:
    """The drone camera as a pinhole under ``entity``'s parent (the drone body): the `Camera`
    (design intrinsics) mounted ``camera.offset`` m ahead, looking along the body x axis.
    ``resolution`` (width, height) px: the images' size; the intrinsics are scaled to its width
    (the same field of view); default the camera's own."""
    cam = camera if resolution is None else camera.scaled(int(resolution[0]))
    width, height = (cam.width, cam.height) if resolution is None else resolution
    rec.log(
        entity,
        rr.Transform3D(translation=[float(camera.offset), 0.0, 0.0], mat3x3=shapes.BODY_FROM_RDF),
        rr.Pinhole(
            image_from_camera=shapes.intrinsics(float(cam.fx), float(cam.fy), width, height),
            resolution=[width, height],
            image_plane_distance=image_plane_distance,
            color=DRONE_COLOR,
        ),
        static=static,
    )


def log_series_styles(rec: rr.RecordingStream, metrics=()) -> None:
    """Names and colours of the time series (static): one per cost term, and ``metrics``."""
    for name, color in TERM_COLORS.items():
        rec.log(P.term(name), rr.SeriesLines(colors=[color], names=[TERM_NAMES[name]], widths=[1.5]), static=True)
    for name in metrics:
        rec.log(P.metric(name), rr.SeriesLines(names=[name.replace("_", " ")]), static=True)


# --------------------------------------------------------------------------- per tick
def log_styles(rec: rr.RecordingStream, cost: CostParams | None = None) -> None:
    """The per-tick entities' constant parts, once (static): sizes, radii, colours, fill modes.
    The per-tick functions below then log only what moves (a quarter of the cost per call)."""
    c = cost or CostParams()
    half = np.asarray(c.drone_half_size, float)
    rec.log(P.DRONE_BOX, rr.Boxes3D.from_fields(half_sizes=[half], colors=DRONE_COLOR), static=True)
    rec.log(
        P.COMMAND_BOX,
        rr.Boxes3D.from_fields(
            half_sizes=[half + np.asarray(c.dp, float)], colors=COMMAND_COLOR, fill_mode="MajorWireframe"
        ),
        static=True,
    )
    rec.log(P.ARM_COLLISION, rr.Capsules3D.from_fields(radii=c.robot_width, colors=ARM_COLOR), static=True)
    rec.log(
        P.ARM_OCCLUSION,
        rr.Capsules3D.from_fields(radii=c.robot_width, colors=OCCLUSION_COLOR, fill_mode="MajorWireframe"),
        static=True,
    )
    rec.log(P.ARM_AXIS, rr.LineStrips3D.from_fields(colors=ARM_COLOR[:3], radii=0.008), static=True)
    rec.log(P.VIEWING_HULL, rr.Mesh3D.from_fields(albedo_factor=HULL_COLOR), static=True)
    rec.log(P.TRANSITION, rr.LineStrips3D.from_fields(colors=SELECTED_COLOR, radii=0.006), static=True)
    rec.log(P.TRANSITION_TARGET, rr.Points3D.from_fields(colors=SELECTED_COLOR, radii=0.025), static=True)


def yaw_quaternion(yaw: float) -> list[float]:
    """x, y, z, w of a rotation by ``yaw`` (rad) about z."""
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


def log_drone(rec: rr.RecordingStream, pose) -> None:
    """The drone body frame (it carries the camera) and its true box, yawed, at ``pose`` [x, y, z, yaw]."""
    pose = np.asarray(pose, float)
    quat = yaw_quaternion(float(pose[3]))
    rec.log(P.DRONE, rr.Transform3D(translation=pose[:3], quaternion=quat))
    rec.log(P.DRONE_BOX, rr.Boxes3D.from_fields(centers=[pose[:3]], quaternions=[quat]))


def log_command(rec: rr.RecordingStream, command) -> None:
    """The commanded pose as the planner sees it: its collision cuboid (box + Delta-p, axis-aligned)."""
    rec.log(P.COMMAND_BOX, rr.Boxes3D.from_fields(centers=[np.asarray(command, float)[:3]]))


def log_arm(rec: rr.RecordingStream, keypoints, occlusion_reach: float = 0.5) -> None:
    """The arm as the planner's hulls: the collision capsules (keypoint polyline, radius = robot
    width), the occlusion capsules (wireframe, to ``occlusion_reach`` of the way from joint 7 to
    the EE), the keypoints, and the end-effector frame."""
    pts = np.asarray(keypoints, float)
    for path, axis in ((P.ARM_COLLISION, pts), (P.ARM_OCCLUSION, shapes.occlusion_axis(pts, occlusion_reach))):
        lengths, origins, quats = shapes.polyline_capsules(axis)
        rec.log(path, rr.Capsules3D.from_fields(lengths=lengths, translations=origins, quaternions=quats))
    rec.log(P.ARM_AXIS, rr.LineStrips3D.from_fields(strips=[pts]))
    rec.log(P.EE, rr.Transform3D(translation=pts[-1]))


def log_viewing_hull(rec: rr.RecordingStream, drone, ee, dp, camera_offset: float = 0.05) -> None:
    """The viewing hull of the drone at ``drone``: the Delta-p cuboid at the camera and the EE."""
    cam = camera_position(np.asarray(drone, float), camera_offset)
    verts, tris = shapes.cuboid_apex_hull(cam, dp, ee)
    rec.log(P.VIEWING_HULL, rr.Mesh3D.from_fields(vertex_positions=verts, triangle_indices=tris))


def send_poses(rec: rr.RecordingStream, timeline: str, times, drones, commands, keypoints, cost: CostParams) -> None:
    """`log_drone`, `log_command`, `log_arm` and `log_viewing_hull` for many ticks at once, as columns
    (a few calls for all of them: a fraction of the per-tick calls' cost). ``drones``, ``commands``
    (N, 4), ``keypoints`` (N, K, 3) at ``times`` (N,) s."""
    drones, commands, pts = (np.asarray(a, float) for a in (drones, commands, keypoints))
    n, k = len(times), pts.shape[1]
    index = [rr.TimeColumn(timeline, duration=np.asarray(times, float))]
    yaw = drones[:, 3]
    quats = np.stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    rec.send_columns(P.DRONE, index, rr.Transform3D.columns(translation=drones[:, :3], quaternion=quats))
    rec.send_columns(P.DRONE_BOX, index, rr.Boxes3D.columns(centers=drones[:, :3], quaternions=quats))
    rec.send_columns(P.COMMAND_BOX, index, rr.Boxes3D.columns(centers=commands[:, :3]))
    for path, axis in ((P.ARM_COLLISION, pts), (P.ARM_OCCLUSION, shapes.occlusion_axis(pts, cost.occlusion_reach))):
        seg = axis[:, 1:] - axis[:, :-1]
        cols = rr.Capsules3D.columns(
            lengths=np.linalg.norm(seg, axis=-1).reshape(-1),
            translations=axis[:, :-1].reshape(-1, 3),
            quaternions=shapes.quat_z_to(seg).reshape(-1, 4),
        )
        rec.send_columns(path, index, cols.partition([k - 1] * n))
    rec.send_columns(P.ARM_AXIS, index, rr.LineStrips3D.columns(strips=list(pts)))
    rec.send_columns(P.EE, index, rr.Transform3D.columns(translation=pts[:, -1]))
    cams = drones[:, :3] + float(cost.camera.offset) * np.stack([np.cos(yaw), np.sin(yaw), np.zeros(n)], axis=1)
    hulls = [shapes.cuboid_apex_hull(c, cost.dp, p[-1]) for c, p in zip(cams, pts, strict=True)]
    verts = rr.Mesh3D.columns(vertex_positions=np.concatenate([h[0] for h in hulls])).partition([9] * n)
    tris = np.concatenate([h[1] for h in hulls])
    faces = rr.Mesh3D.columns(triangle_indices=tris).partition([len(h[1]) for h in hulls])
    rec.send_columns(P.VIEWING_HULL, index, [*verts, *faces])


def log_alternates(rec: rr.RecordingStream, poses, costs, selected: int | None = None) -> None:
    """The ranked alternates (best first), labelled "#rank cost"; the highlighted one larger and yellow."""
    poses = np.asarray(poses, float).reshape(-1, 4)
    if not len(poses):
        rec.log(P.ALTERNATES, rr.Clear(recursive=True))
        return
    costs = np.asarray(costs, float).reshape(-1)
    colors = np.tile(ALT_COLOR, (len(poses), 1))
    radii = np.full(len(poses), 0.03)
    labels = [f"#{k + 1} {c:.3g}" for k, c in enumerate(costs)]
    if selected is not None and 0 <= selected < len(poses):
        colors[selected], radii[selected] = SELECTED_COLOR, 0.05
        labels[selected] = f"> {labels[selected]}"
    rec.log(P.ALTERNATES, rr.Points3D(poses[:, :3], colors=colors, radii=radii, labels=labels))
    views = np.stack([camera_direction(y) for y in poses[:, 3]]) * 0.2
    rec.log(P.ALTERNATE_VIEWS, rr.Arrows3D(origins=poses[:, :3], vectors=views, colors=colors, radii=0.006))


def log_transition(rec: rr.RecordingStream, waypoints=None, index: int = 0) -> None:
    """The path of a move to an alternate and its current waypoint; cleared without one."""
    if waypoints is None or not len(waypoints):
        rec.log(P.TRANSITION, rr.Clear(recursive=True))
        return
    w = np.asarray(waypoints, float)
    rec.log(P.TRANSITION, rr.LineStrips3D.from_fields(strips=[w[:, :3]]))
    rec.log(P.TRANSITION_TARGET, rr.Points3D.from_fields(positions=[w[min(index, len(w) - 1), :3]]))


def log_image(rec: rr.RecordingStream, entity: str, rgb: np.ndarray, jpeg_quality: int | None = 75) -> None:
    """An RGB image (H, W, 3) uint8, JPEG-compressed (`EncodedImage`, as the hardware's video sink), or raw."""
    if jpeg_quality is None:
        rec.log(entity, rr.Image(rgb, color_model="RGB"))
        return
    from PIL import Image  # rerun-sdk depends on pillow

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="JPEG", quality=int(jpeg_quality))
    rec.log(entity, rr.EncodedImage(contents=buf.getvalue(), media_type="image/jpeg"))


def log_arm_camera(rec: rr.RecordingStream, position, rotation, camera: Camera, rgb: np.ndarray, jpeg_quality=75):
    """An arm-mounted camera (MuJoCo's axes: x right, y up, looking along -z) with its image."""
    rec.log(
        P.EE_CAMERA,
        rr.Transform3D(translation=position, mat3x3=rotation),
        rr.Pinhole(
            image_from_camera=shapes.intrinsics(camera.fx, camera.fy, camera.width, camera.height),
            resolution=[camera.width, camera.height],
            camera_xyz=rr.ViewCoordinates.RUB,
            image_plane_distance=0.15,
            color=EE_COLOR,
        ),
    )
    log_image(rec, P.EE_IMAGE, rgb, jpeg_quality)


def log_cost_map(rec: rr.RecordingStream, grid: np.ndarray, name: str = P.COST_MAP_IMAGE) -> np.ndarray:
    """A cost map (rows y, columns x) as a log-scaled colour image, north up, lighter = cheaper
    (the paper's figure). Returns the image."""
    rgb = shapes.cost_map_rgb(grid)
    rec.log(name, rr.Image(rgb, color_model="RGB"))
    return rgb


def log_cost_plane(rec: rr.RecordingStream, rgb: np.ndarray, lo, hi, z: float) -> None:
    """A cost-map image as a textured horizontal plane over x, y in [lo, hi] at height ``z`` (m)."""
    verts, tris, uv = shapes.map_quad(lo, hi, z)
    rec.log(
        P.COST_PLANE,
        rr.Mesh3D(
            vertex_positions=verts,
            triangle_indices=tris,
            vertex_texcoords=uv,
            albedo_texture=rgb,
            face_rendering="DoubleSided",
        ),
    )


def log_cost_map_marks(
    rec: rr.RecordingStream,
    shape,
    lo,
    hi,
    *,
    drone=None,
    command=None,
    ee=None,
    cheapest=None,
    alternates=None,
    selected: int | None = None,
) -> None:
    """Markers on the cost-map image (pixels): the drone (blue), the command = the local step's
    minimum (light blue), the EE (green), the cheapest cell (white) and the alternates (red, the
    highlighted one yellow)."""
    pts, colors, labels, radii = [], [], [], []

    def add(xy, color, label, radius=2.5):
        pts.append(shapes.map_pixels(xy, lo, hi, shape)[0])
        colors.append(color)
        labels.append(label)
        radii.append(radius)

    if alternates is not None:
        for k, a in enumerate(np.asarray(alternates, float).reshape(-1, 4)):
            add(a[:2], SELECTED_COLOR if k == selected else ALT_COLOR, f"#{k + 1}")
    if cheapest is not None:
        add(cheapest, (255, 255, 255), "cheapest")
    if ee is not None:
        add(ee, EE_COLOR, "EE", 3.0)
    if command is not None:
        add(command, COMMAND_COLOR, "local min")
    if drone is not None:
        add(drone, DRONE_COLOR, "drone", 3.0)
    if pts:
        rec.log(P.COST_MAP_MARKS, rr.Points2D(pts, colors=colors, labels=labels, radii=radii, draw_order=10.0))


def send_scalars(rec: rr.RecordingStream, timeline: str, times, series: dict[str, np.ndarray]) -> None:
    """Time series as columns (one call per entity): ``series`` maps entity paths to values at ``times`` (s)."""
    index = [rr.TimeColumn(timeline, duration=np.asarray(times, float))]
    for path, values in series.items():
        rec.send_columns(path, indexes=index, columns=rr.Scalars.columns(scalars=np.asarray(values, float)))


# --------------------------------------------------------------------------- the first release's calls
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
    *,
    costs: np.ndarray | None = None,
    cost: CostParams | None = None,
    timeline: str = "sim_time",
) -> None:
    """One tick at time ``t`` (s), logged now: drone, command, arm hulls, viewing hull, alternates
    and the weighted ``terms`` (`RunLogger` does the same at reduced rates, off the loop's thread)."""
    cost = cost or CostParams(drone_half_size=tuple(drone_half_size))
    log_styles(rec, cost)
    rec.set_time(timeline, duration=float(t))
    log_drone(rec, drone)
    log_command(rec, command)
    log_arm(rec, arm_points, cost.occlusion_reach)
    log_viewing_hull(rec, drone, np.asarray(arm_points)[-1], cost.dp, float(cost.camera.offset))
    if alternates is not None:
        n = len(alternates)
        log_alternates(rec, alternates, np.full(n, np.nan) if costs is None else costs, highlighted)
    for name, value in (terms or {}).items():
        rec.log(P.term(name), rr.Scalars(float(value)))


def log_planes_cloud(rec: rr.RecordingStream, points: np.ndarray, planes, tolerance: float = 0.02) -> None:
    """A mapped cloud coloured by the plane each point belongs to, with the fitted rectangles."""
    colors = np.full((len(points), 3), 120, np.uint8)
    rng = np.random.default_rng(0)
    palette = rng.integers(60, 255, (max(len(planes), 1), 3)).astype(np.uint8)
    for k, p in enumerate(planes):
        colors[p.contains(points, tolerance)] = palette[k]
    rec.log(P.MAP_CLOUD, rr.Points3D(points, colors=colors, radii=0.004), static=True)
    corners = [p.corners() for p in planes]
    rec.log(
        P.MAP_RECTANGLES,
        rr.LineStrips3D(
            [np.vstack([c, c[:1]]) for c in corners], labels=[p.name for p in planes], colors=palette[: len(planes)]
        ),
        static=True,
    )
