"""Scenes: planes, targets, workspace, arm and drone start; YAML load/save.

A `Scene` is plain Python (what a person edits). `Planes` is its JAX form:
fixed-capacity padded arrays plus a validity mask, so adding or removing
planes at run time changes values, not shapes, and does not recompile.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from jaxview import bundled
from jaxview.config import SearchParams
from jaxview.errors import SceneError
from jaxview.types import Planes
from jaxview.validate import MAX_COORD, numbers, read_yaml

__all__ = ["Plane", "Planes", "Scene", "SceneError", "Target", "load_scene", "scene_from_dict", "read_yaml"]

DEFAULT_THICKNESS = 0.02  # m, plane slab thickness when a scene gives none
_ORTHO_TOL = 1e-3
_UNIT_TOL = 1e-3


@dataclasses.dataclass(frozen=True)
class Plane:
    """A rectangle: centre (m), unit normal towards free space, in-plane axis ``u``,
    full ``size`` = [along u, along normal x u] (m), slab ``thickness`` (m)."""

    name: str
    center: tuple[float, float, float]
    normal: tuple[float, float, float]
    u: tuple[float, float, float]
    size: tuple[float, float]
    thickness: float = DEFAULT_THICKNESS

    def __post_init__(self):
        check_plane(self)

    @property
    def v(self) -> tuple[float, float, float]:
        return tuple(float(c) for c in np.cross(self.normal, self.u))

    @property
    def area(self) -> float:
        return float(self.size[0] * self.size[1])

    def plane_coordinates(self, points) -> np.ndarray:
        """(..., 3) coordinates (along u, along v, height along the normal) of points (m)."""
        rel = np.asarray(points, float) - np.asarray(self.center)
        return np.stack([rel @ np.asarray(self.u), rel @ np.asarray(self.v), rel @ np.asarray(self.normal)], -1)

    def closest_point(self, point) -> np.ndarray:
        """(3,) closest point of the rectangle (its mid-surface) to ``point`` (m)."""
        a, b, _ = self.plane_coordinates(point)
        a = np.clip(a, -self.size[0] / 2, self.size[0] / 2)
        b = np.clip(b, -self.size[1] / 2, self.size[1] / 2)
        return np.asarray(self.center) + a * np.asarray(self.u) + b * np.asarray(self.v)

    def contains(self, points, tolerance: float = 0.0) -> np.ndarray:
        """(...,) bool: the points lie less than ``tolerance`` (m) off the plane and over the rectangle."""
        c = self.plane_coordinates(points)
        return (
            (np.abs(c[..., 2]) < tolerance)
            & (np.abs(c[..., 0]) <= self.size[0] / 2)
            & (np.abs(c[..., 1]) <= self.size[1] / 2)
        )

    def corners(self) -> np.ndarray:
        """(4, 3) rectangle corners (m), counter-clockwise about the normal."""
        c, u, v = np.array(self.center), np.array(self.u), np.array(self.v)
        a, b = self.size[0] / 2, self.size[1] / 2
        return np.array([c - a * u - b * v, c + a * u - b * v, c + a * u + b * v, c - a * u + b * v])


@dataclasses.dataclass(frozen=True)
class Target:
    name: str
    position: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything the planner needs to know about the room (world = arm base frame)."""

    name: str
    planes: tuple[Plane, ...]
    targets: tuple[Target, ...] = ()
    workspace_min: tuple[float, float, float] = SearchParams.workspace_min
    workspace_max: tuple[float, float, float] = SearchParams.workspace_max
    arm_model: str = "panda"
    q0: tuple[float, ...] = (0.0, -0.34, 0.0, -1.66, 0.0, 1.32, 0.8)
    drone_start: tuple[float, float, float, float] = (1.0, 0.0, 0.5, math.pi)
    source: str = "<memory>"

    def target(self, name: str) -> Target:
        for t in self.targets:
            if t.name == name:
                return t
        raise SceneError(f"{self.source}: no target named {name!r} (have {[t.name for t in self.targets]})")

    def plane(self, name: str) -> Plane:
        for p in self.planes:
            if p.name == name:
                return p
        raise SceneError(f"{self.source}: no plane named {name!r}")

    def with_planes(self, planes: tuple[Plane, ...] | list[Plane]) -> Scene:
        return dataclasses.replace(self, planes=tuple(planes))

    def to_planes(self, capacity: int | None = None, dtype: Any = None) -> Planes:
        return Planes.from_list(self.planes, capacity=capacity, dtype=dtype)

    def to_dict(self) -> dict[str, Any]:
        planes = []
        for p in self.planes:
            d = {
                "name": p.name,
                "center": _floats(p.center),
                "normal": _floats(p.normal),
                "u": _floats(p.u),
                "size": _floats(p.size),
            }
            if p.thickness != DEFAULT_THICKNESS:
                d["thickness"] = p.thickness
            planes.append(d)
        return {
            "name": self.name,
            "workspace": {"min": list(self.workspace_min), "max": list(self.workspace_max)},
            "arm": {"model": self.arm_model, "q0": list(self.q0)},
            "drone": {"start": list(self.drone_start)},
            "planes": planes,
            "targets": [{"name": t.name, "position": list(t.position)} for t in self.targets],
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(_flow_lists(self.to_dict()), sort_keys=False, width=120))


# a start this far (m) from the arm's base axis clears a Panda anywhere in its reach: 0.94 m with the
# hand (sampled over its joint ranges), plus the drone's half size (0.09), Delta-p (0.05) and 0.1 m
ARM_REACH_M = 1.2


def plane_clearance(scene: Scene, points) -> np.ndarray:
    """(N,) distance (m) from each point (N, 3) to the nearest plane rectangle (inf without planes)."""
    pts = np.atleast_2d(np.asarray(points, float))
    out = np.full(len(pts), np.inf)
    for plane in scene.planes:
        c = plane.plane_coordinates(pts)
        a = np.clip(c[:, 0], -plane.size[0] / 2, plane.size[0] / 2)
        b = np.clip(c[:, 1], -plane.size[1] / 2, plane.size[1] / 2)
        out = np.minimum(out, np.sqrt((c[:, 0] - a) ** 2 + (c[:, 1] - b) ** 2 + c[:, 2] ** 2))
    return out


def open_start(
    scene: Scene, spacing: float = 0.1, heights: tuple[float, float] = (0.5, 1.5), clearance: float = 0.5
) -> tuple:
    """A drone start [x, y, z, yaw] (m, rad) for a scene that has none (one made from a scan):
    the point of a ``spacing`` grid over the workspace, at ``heights`` (m, clipped to it) and
    outside the arm's reach from its base axis (`ARM_REACH_M`): the one nearest the arm among
    those ``clearance`` (m) or more from every plane (else the one farthest from the planes),
    facing the arm's base. A workspace inside the reach gives its point farthest from the base axis."""
    lo, hi = np.asarray(scene.workspace_min, float), np.asarray(scene.workspace_max, float)
    z_lo, z_hi = max(lo[2], heights[0]), min(hi[2], heights[1])
    axes = [np.arange(lo[0], hi[0] + 1e-9, spacing), np.arange(lo[1], hi[1] + 1e-9, spacing)]
    axes.append(np.arange(z_lo, z_hi + 1e-9, spacing) if z_hi >= z_lo else np.array([(lo[2] + hi[2]) / 2]))
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    radius = np.hypot(grid[:, 0], grid[:, 1])
    if not (radius >= ARM_REACH_M).any():
        p = grid[int(np.argmax(radius))]
    else:
        grid = grid[radius >= ARM_REACH_M]
        d = plane_clearance(scene, grid)
        clear = d >= clearance
        if clear.any():
            near = np.linalg.norm(grid[clear] - [0.0, 0.0, heights[0]], axis=1)
            p = grid[clear][int(np.argmin(near))]
        else:
            p = grid[int(np.argmax(d))]
    return (float(p[0]), float(p[1]), float(p[2]), float(math.atan2(-p[1], -p[0])))


def _floats(v) -> list[float]:
    return [float(x) for x in v]


# --------------------------------------------------------------------------- YAML
def _section(data: dict, key: str, source: str, kind: type):
    """The scene's ``key`` section: a mapping (``kind`` dict) or a list; absent or null is
    empty. Any other value is refused (``planes: 0`` or ``arm: false`` had silently meant
    "none" or "the defaults", while ``arm: 3`` was refused: a fault hunt)."""
    value = data.get(key)
    if value is None:
        return kind()
    if not isinstance(value, kind):
        raise SceneError(f"{source}: {key} must be a {'mapping' if kind is dict else 'list'}, got {value!r:.60}")
    return value


def _name(value, where: str, field: str) -> str:
    """A name (or model path) given as a string, or a whole number (written unquoted in YAML)."""
    if isinstance(value, str) and value:
        return value
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    raise SceneError(f"{where}: field {field!r} must be a non-empty string, got {value!r:.60}")


_TOP_KEYS = {"name", "workspace", "arm", "drone", "planes", "targets"}
_PLANE_KEYS = {"name", "center", "normal", "u", "size", "thickness"}
_TARGET_KEYS = {"name", "position"}


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene YAML file (format: README, "File formats").

    ``path`` is a file, or the name of a bundled scene (``"panel_workspace"``)."""
    path = bundled.resolve(path, "scenes")
    scene = scene_from_dict(read_yaml(path, "scene", SceneError), source=str(path))
    if scene.arm_model != "panda" and not Path(scene.arm_model).is_absolute():
        candidate = path.parent / scene.arm_model
        if candidate.exists():
            scene = dataclasses.replace(scene, arm_model=str(candidate))
    return scene


def scene_from_dict(data: Any, source: str = "<dict>") -> Scene:
    """Validate a scene mapping; errors name the source, the item and the field."""
    if not isinstance(data, dict):
        raise SceneError(f"{source}: a scene must be a mapping, got {type(data).__name__}")
    _no_unknown(data, _TOP_KEYS, source)
    name = _name(data.get("name", Path(source).stem), source, "name")
    ws = _section(data, "workspace", source, dict)
    _no_unknown(ws, {"min", "max"}, f"{source}: workspace")
    ws_min = _vec(ws.get("min", list(Scene.workspace_min)), 3, f"{source}: workspace", "min")
    ws_max = _vec(ws.get("max", list(Scene.workspace_max)), 3, f"{source}: workspace", "max")
    if any(a >= b for a, b in zip(ws_min, ws_max, strict=False)):
        raise SceneError(f"{source}: workspace: min {ws_min} must be below max {ws_max}")
    arm = _section(data, "arm", source, dict)
    _no_unknown(arm, {"model", "q0"}, f"{source}: arm")
    model = _name(arm.get("model", "panda"), f"{source}: arm", "model")
    q0 = _vec(arm.get("q0", Scene.q0), None, f"{source}: arm", "q0", limit=4 * math.pi)
    if not 1 <= len(q0) <= 64:
        raise SceneError(f"{source}: arm: field 'q0' must have 1 to 64 joint angles, got {len(q0)}")
    drone = _section(data, "drone", source, dict)
    _no_unknown(drone, {"start"}, f"{source}: drone")
    start = _vec(drone.get("start", Scene.drone_start), 4, f"{source}: drone", "start")
    if any(not lo <= v <= hi for v, lo, hi in zip(start[:3], ws_min, ws_max, strict=True)):
        raise SceneError(
            f"{source}: drone: field 'start' {list(start[:3])} must lie in the workspace {list(ws_min)}..{list(ws_max)}"
        )
    raw_planes = _section(data, "planes", source, list)
    planes = tuple(_plane(p, i, source) for i, p in enumerate(raw_planes))
    _unique([p.name for p in planes], f"{source}: planes")
    raw_targets = _section(data, "targets", source, list)
    targets = []
    for i, t in enumerate(raw_targets):
        where = f"{source}: target #{i}"
        if not isinstance(t, dict):
            raise SceneError(f"{where}: must be a mapping")
        _no_unknown(t, _TARGET_KEYS, where)
        tname = _name(_required(t, "name", where), where, "name")
        position = _vec(_required(t, "position", where), 3, f"{source}: target {tname!r}", "position")
        targets.append(Target(tname, position))
    _unique([t.name for t in targets], f"{source}: targets")
    return Scene(name, planes, tuple(targets), ws_min, ws_max, model, q0, start, source)


def _plane(p: Any, index: int, source: str) -> Plane:
    if not isinstance(p, dict):
        raise SceneError(f"{source}: plane #{index}: must be a mapping")
    pname = _name(p.get("name", f"plane-{index}"), f"{source}: plane #{index}", "name")
    where = f"{source}: plane {pname!r}"
    _no_unknown(p, _PLANE_KEYS, where)
    center = _vec(_required(p, "center", where), 3, where, "center")
    normal = _vec(_required(p, "normal", where), 3, where, "normal", limit=2.0)
    u = _vec(_required(p, "u", where), 3, where, "u", limit=2.0)
    size = _vec(_required(p, "size", where), 2, where, "size")
    thickness = _vec([p.get("thickness", DEFAULT_THICKNESS)], 1, where, "thickness")[0]
    try:  # unit and orthogonal axes, positive sizes: `check_plane`, named with the file
        plane = Plane(pname, center, normal, u, (size[0], size[1]), thickness)
    except SceneError as exc:
        raise SceneError(f"{source}: {exc}") from None
    # Renormalise within tolerance so the JAX side sees exact unit vectors.
    return dataclasses.replace(plane, normal=_unit(normal), u=_unit(u))


def _unit(v: tuple[float, ...]) -> tuple[float, ...]:
    norm = math.sqrt(sum(c * c for c in v))
    return tuple(c / norm for c in v)


def check_plane(plane: Plane) -> None:
    """Refuse a plane the kernels would turn into NaN costs or silently ignore, however it was
    made (a scene YAML, a fitted cloud, ``dataclasses.replace`` in user code): finite numbers
    within `MAX_COORD`, unit ``normal`` and ``u`` (within 1e-3) that are orthogonal, a positive
    ``size`` and ``thickness``. A SceneError names the plane and the field."""
    where = f"plane {plane.name!r}"
    fields = {"center": (plane.center, 3), "normal": (plane.normal, 3), "u": (plane.u, 3), "size": (plane.size, 2)}
    vecs = {}
    for field, (value, n) in {**fields, "thickness": ((plane.thickness,), 1)}.items():
        try:
            arr = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise SceneError(f"{where}: field {field!r} must be {n} numbers, got {value!r}") from None
        if arr.shape != (n,):
            raise SceneError(f"{where}: field {field!r} must be {n} numbers, got {value!r}")
        if not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > MAX_COORD):
            raise SceneError(
                f"{where}: field {field!r} must be finite numbers within +-{MAX_COORD:g}, got {arr.tolist()}"
            )
        vecs[field] = arr
    for field in ("normal", "u"):
        norm = float(np.linalg.norm(vecs[field]))
        if abs(norm - 1.0) > _UNIT_TOL:
            raise SceneError(f"{where}: field {field!r} must be a unit vector (norm {norm:.4g})")
    if abs(float(vecs["normal"] @ vecs["u"])) > _ORTHO_TOL:
        raise SceneError(f"{where}: field 'u' must be orthogonal to 'normal'")
    if np.any(vecs["size"] <= 0):
        raise SceneError(f"{where}: field 'size' must be positive, got {vecs['size'].tolist()}")
    if vecs["thickness"][0] <= 0:
        raise SceneError(f"{where}: field 'thickness' must be positive, got {plane.thickness!r}")


def _vec(value: Any, n: int | None, where: str, field: str, limit: float = MAX_COORD) -> tuple[float, ...]:
    """``n`` finite numbers within +-``limit`` (any count for n=None), or a SceneError naming the field."""
    return numbers(value, n, where, field, SceneError, lo=-limit, hi=limit)


def _required(d: dict, key: str, where: str) -> Any:
    if key not in d:
        raise SceneError(f"{where}: missing field {key!r}")
    return d[key]


def _no_unknown(d: Any, allowed: set[str], where: str) -> None:
    if not isinstance(d, dict):
        raise SceneError(f"{where}: must be a mapping")
    unknown = sorted(map(str, set(d) - allowed))
    if unknown:
        raise SceneError(f"{where}: unknown field(s) {unknown} (allowed: {sorted(allowed)})")


def _unique(names: list[str], where: str) -> None:
    seen = set()
    for n in names:
        if n in seen:
            raise SceneError(f"{where}: duplicate name {n!r}")
        seen.add(n)


class _Flow(list):
    pass


yaml.SafeDumper.add_representer(_Flow, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))


def _flow_lists(obj: Any) -> Any:
    """Numeric lists in flow style, like the hand-written scene files."""
    if isinstance(obj, dict):
        return {k: _flow_lists(v) for k, v in obj.items()}
    if isinstance(obj, list):
        if all(isinstance(v, (int, float)) for v in obj):
            return _Flow(obj)
        return [_flow_lists(v) for v in obj]
    return obj
