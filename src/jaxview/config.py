"""`Config`: every constant of the method, split by who reads it.

| section | type | read by |
|---|---|---|
| ``cost`` | `CostParams` | the objectives c1..c9 and fov (inside every kernel) |
| ``search`` | `SearchParams` | the local step and the global search (box, workspace, budgets) |
| ``pd`` | `PDGains` | the Tello PD velocity controller (simulator and hardware) |
| ``bank`` | `BankParams` | the alternate-viewpoint bank |
| ``rates`` | `Rates` | the run loops (local step, global search, PD control) |

Each section is a frozen dataclass and a JAX PyTree: float fields are
leaves (a new weight does not recompile), fields marked static (iteration
budgets, counts, image sizes) are metadata, because they set array shapes or
loop lengths. Kernels receive only the sections they read.

Units: metres, radians, seconds, Hz, pixels. Every default has one place: the
field below.

YAML: nested sections (``cost: {w1: 50}``, ``search: {global_restarts: 256}``).
Flat files of the first release (``w1: 50`` at the top level) still load,
with a `DeprecationWarning` naming the new section.

theta_ref: the paper's table prints 4*pi/3, which an unsigned angle in [0, pi]
cannot reach. The reference implementation aims for 2*pi/3 between EE->closest
plane point and EE->drone (drone projected to EE height); we default to 2*pi/3
and keep it configurable.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from jaxview.camera import Camera
from jaxview.types import pytree, static
from jaxview.validate import MAX_COORD, MAX_MAP_RESOLUTION, MAX_RESTARTS, number, numbers, read_yaml

Vec3 = tuple[float, float, float]


@pytree
@dataclasses.dataclass(frozen=True)
class CostParams:
    """What the objectives read (paper Table I, plus our field-of-view term).

    Geometry (m): ``dp`` drone pose uncertainty Delta-p per axis (inflates the
    collision cuboid; half-size of the viewing-hull base cuboid),
    ``drone_half_size`` collision cuboid before inflation, ``robot_width``
    radius around the arm polyline; ``camera`` the drone camera.

    Weights: ``w1..w9`` of c1 (env collision), c2 (arm collision), c3 (visual
    target), c4 (distance), c5 (perspective), c6 (env occlusion), c7 (arm
    occlusion), c8 (motion), c9 (alternates: 1/(eps + d)); ``w_fov`` weighs our
    field-of-view term (the paper's c3 penalises the angle to the EE but not its
    leaving the level camera's +-19.8 deg vertical field; 0 turns it off), with
    ``fov_margin`` the fraction of the half field of view the EE may use.

    Arm occlusion (``occlusion_model: rays``), two departures from the paper, measured with the simulator's
    camera-true judge (task 1: the gripper under half visible in 49 % of tracking frames
    with the paper's formulation, 4.4 % with ours; README, "Evaluation"): ``w7`` is 2000, not 100,
    because c7 can never exceed w7 * robot_width^2, so at 100 a fully occluded view cost
    at most 1, less than the c4/c5 trade-offs it competes with; and the occlusion hull
    reaches ``occlusion_reach`` (0.5) of the way from joint 7 to the EE, because the
    wrist link and flange hide the hand too (0 and w7 = 100 reproduce the paper).

    ``objectives`` picks the formulation of c1, c2 and c6 (`jaxview.objectives`):
    ``"jaxview"`` (default: exact distances with a penetration penalty inside, c6
    measured by drone displacement) or ``"paper"``, the paper's as its reference
    implementation computes them (exact distances clamped at contact, c6's depth may
    end at the EE, the occlusion hull ends at joint 7); `CostParams.paper` also sets
    the paper's ``w7`` and ``occlusion_reach``.

    ``occlusion_model`` picks c7: ``"rays"`` (default), the paper's ray-sampled hull
    on the polyline to ``occlusion_reach``; or ``"cone"``, `objectives.c7_cone`, a
    monotone depth of the arm's own capsules in a cone camera -> EE: ``link_radii`` (m)
    per polyline segment base..joint 7 and joint 7 .. flange (the bundled Panda MJCF's
    collision radii), and the hand, a capsule of ``hand_radius`` across
    ``2 hand_half_width`` centred ``hand_reach`` of the way from joint 7 to the EE
    (across the fingers when the arm is given as joint angles, else its core on the
    gripper axis), counted from ``occlusion_margin`` (m) before contact; it wants w7
    about 50. The cone is not the default because the camera-true judge measured it
    worse on task 1 (README, "Evaluation").

    ``exact_planes`` and ``exact_segments`` (static): how many plane slabs and arm
    segments, nearest by their SAT lower bound, get the exact distance in c1 and c2
    (`geometry.refine_nearest`; the others keep the bound, which g only sees when that
    many pairs lie within its reach of 3 sigma). A large value makes every pair exact.
    ``exact_pick`` (static): how those are picked, ``"one_hot"`` (default: fewer kernels,
    faster for the solves) or ``"gather"`` (faster in vmapped batches of many thousands);
    the same values either way. The cost maps keep the same refinement rule in the
    pose-innermost layout of `jaxview.batched`, with exact distances only where they can
    change the cost (`batched.refine_needed`).

    View constants: ``f_fov`` (-), ``d_min`` (m), ``sigma`` (m) and ``P`` (-)
    of g(x) = exp(-(x^2/(2 sigma^2))^P), ``theta_ref`` (rad), ``eps`` (m).
    """

    dp: Vec3 = (0.05, 0.05, 0.02)
    drone_half_size: Vec3 = (0.09, 0.09, 0.02)
    robot_width: float = 0.10
    w1: float = 50.0
    w2: float = 50.0
    w3: float = 10.0
    w4: float = 10.0
    w5: float = 5.0
    w6: float = 5000.0
    w7: float = 2000.0  # the paper's 100; see below
    w8: float = 1000.0
    w9: float = 1.0
    w_fov: float = 1000.0
    fov_margin: float = 0.8
    occlusion_reach: float = 0.5
    link_radii: tuple[float, ...] = (0.07, 0.06, 0.06, 0.06, 0.05, 0.045)
    hand_reach: float = 0.7
    hand_half_width: float = 0.07
    hand_radius: float = 0.03
    occlusion_margin: float = 0.02
    objectives: str = static("jaxview")
    occlusion_model: str = static("rays")
    exact_planes: int = static(4)
    exact_segments: int = static(3)
    exact_pick: str = static("one_hot")
    f_fov: float = 2.0
    d_min: float = 0.3
    sigma: float = 0.1
    theta_ref: float = 2.0 * math.pi / 3.0
    eps: float = 0.1
    P: int = static(3)
    camera: Camera = Camera()

    @classmethod
    def paper(cls, **changes: Any) -> CostParams:
        """The paper's formulation of c1, c2, c6, c7 and its Table I weights (w7 = 100,
        occlusion hull ending at joint 7); ``changes`` override fields. Our ``fov`` term stays
        on (the ablation's arms differ in those four terms only): ``paper(w_fov=0)`` is the
        paper's objectives whole."""
        return dataclasses.replace(cls(), **{**PAPER_OVERRIDES, **changes})

    def weights(self) -> dict[str, float]:
        """The weights keyed by term name ``c1``..``c9`` and ``fov``."""
        return {**{f"c{i}": getattr(self, f"w{i}") for i in range(1, 10)}, "fov": self.w_fov}


@pytree
@dataclasses.dataclass(frozen=True)
class SearchParams:
    """What the local step and the global search read.

    Local step: box +-``local_box_xyz`` (m) and +-``local_box_yaw`` (rad) around
    the last command, clamped to ``workspace_min``/``workspace_max`` (m), with
    ``local_iters`` solver iterations. Global search: ``global_restarts``
    random starts over the workspace, the best 1/``global_screen`` of them, at most
    ``global_optimised``, optimised for ``global_iters`` iterations.
    """

    local_box_xyz: float = 0.01
    local_box_yaw: float = 0.1
    workspace_min: Vec3 = (-2.0, -2.0, 0.2)
    workspace_max: Vec3 = (2.0, 2.0, 2.0)
    # 5: on task runs the step lands within 0.06 mm of a 40-iteration solve at the median tick (jaxview bench's
    # local_budget measures the objective's excess); the move's tracking solve (`track`) uses it too
    local_iters: int = static(5)
    # jaxview bench: 0.06 % from a dense grid's optimum in ~60 ms, as fast as 256 once the screen keeps 64
    global_restarts: int = static(1024)
    global_iters: int = static(30)
    global_screen: int = static(4)
    # the cap makes the search's cost nearly flat in its restarts (screening is a forward pass,
    # ~1/5 of an iteration): on the bundled scene 4096 starts screened to 64 reach within 0.03 %
    # of the dense-grid optimum, as 4096 screened to 1024 did, in a tenth of the time (jaxview bench)
    global_optimised: int = static(64)


# the search of a simulated run: 128 random starts per 5 Hz call (as the hardware script) of which the
# cheapest 24 are optimised (`SearchParams.global_optimised`, 64 elsewhere) for 20 iterations
# (`global_iters`, 30 elsewhere). The search is the loop's critical path, since each search must end
# before the tick its alternates are merged at: 32 starts of 30 iterations ran task 1 at 4.6x real time,
# 24 of 20 at 5.6x with the same occluded share over 20 seeds (+0.05 +- 0.05 points; README, Performance)
SIM_RESTARTS = 128
SIM_OPTIMISED = 24
SIM_ITERS = 20


@pytree
@dataclasses.dataclass(frozen=True)
class PDGains:
    """The paper's PD velocity controller: gains (1/s, -), the speed limits, and the
    rc calibration (Tello ``rc`` integers per m/s or rad/s).

    The calibration defaults to the authors' reference driver, rc = 100 v (m/s), so
    the 0.2 m/s horizontal limit is rc 20; the yaw scale (50 per rad/s) is this
    project's first mapping and unmeasured. ``jaxview characterize --rc`` estimates
    the scales from a mocap log of step commands. The simulated drone inverts the
    same scales, so a wrong calibration shows in the simulator as it would in flight.
    """

    k_h: float = 0.8
    d_h: float = 5.0
    k_v: float = 3.0
    d_v: float = 2.0
    k_yaw: float = 3.0
    max_v_h: float = 0.2  # m/s, horizontal speed at full stick
    max_v_v: float = 0.3  # m/s, vertical
    max_yaw_rate: float = 2.0  # rad/s
    move_k_h: float = 2.0  # 1/s, horizontal gain while moving to an alternate (tracking's 0.8 creeps in)
    move_v_h: float = 0.4  # m/s, horizontal limit while moving to an alternate (the reference's)
    move_v_v: float = 0.4  # m/s, vertical limit while moving
    rc_per_mps_h: float = 100.0  # rc integers per m/s, forward and left
    rc_per_mps_v: float = 100.0  # rc integers per m/s, up
    rc_per_radps: float = 50.0  # rc integers per rad/s, yaw

    @staticmethod
    def from_config(cfg: Config) -> PDGains:
        """The config's PD section (the first release's constructor)."""
        return cfg.pd

    @property
    def limits(self) -> np.ndarray:
        """[max_v_h, max_v_h, max_v_v, max_yaw_rate] as a numpy array."""
        return np.array([self.max_v_h, self.max_v_h, self.max_v_v, self.max_yaw_rate])

    @property
    def rc_scale(self) -> np.ndarray:
        """rc integers per unit velocity, [forward, left, up, yaw] (per m/s, m/s, m/s, rad/s)."""
        return np.array([self.rc_per_mps_h, self.rc_per_mps_h, self.rc_per_mps_v, self.rc_per_radps])


@dataclasses.dataclass(frozen=True)
class BankParams:
    """The alternate-viewpoint bank: merge candidates closer than ``merge_radius``
    (m), keep the ``keep`` best, expire entries older than ``expire_s`` (s); a move
    to one climbs at least to ``climb_height`` (m) when it climbs (`jaxview.transition`).
    Each global search re-optimises the ``warm_starts`` best stored alternates against the
    current arm (warm starts in its optimised batch; 0, the default: the paper's bank, which only
    re-scores them; 5 shortened task 1's moves but left more of the gripper hidden: README, Performance)."""

    merge_radius: float = 0.2
    keep: int = 5
    expire_s: float = 5.0
    climb_height: float = 1.0
    warm_starts: int = 0


@dataclasses.dataclass(frozen=True)
class Rates:
    """Loop rates (Hz): local step (the paper's 100), global search (5), PD control (120)."""

    local_hz: float = 100.0
    global_hz: float = 5.0
    control_hz: float = 120.0


SECTIONS: dict[str, type] = {
    "cost": CostParams,
    "search": SearchParams,
    "pd": PDGains,
    "bank": BankParams,
    "rates": Rates,
}


@dataclasses.dataclass(frozen=True, init=False)
class Config:
    """All of jaxview's constants, by section (see the module docstring).

    >>> cfg = Config()                                  # the defaults (the paper's, except as documented)
    >>> cfg = Config(search=SearchParams(global_restarts=256))
    >>> cfg = Config(global_restarts=256, w7=200)       # a section's field names route to it
    >>> cfg = Config.for_scene(scene)                   # the scene's workspace
    >>> cfg = cfg.replace(dp=(0, 0, 0))                 # a changed copy, same routing

    Reading a section's field from the top (``cfg.w1``) still works, with a
    `DeprecationWarning`: write ``cfg.cost.w1``.
    """

    cost: CostParams
    search: SearchParams
    pd: PDGains
    bank: BankParams
    rates: Rates
    cost_map_resolution: int  # cells per side of `ViewpointPlanner.cost_map` (default 500)

    def __init__(
        self,
        cost: CostParams | None = None,
        search: SearchParams | None = None,
        pd: PDGains | None = None,
        bank: BankParams | None = None,
        rates: Rates | None = None,
        cost_map_resolution: int = 500,
        **fields: Any,
    ) -> None:
        for name, given in (("cost", cost), ("search", search), ("pd", pd), ("bank", bank), ("rates", rates)):
            if given is not None and not isinstance(given, SECTIONS[name]):
                raise ValueError(
                    f"config: {name} must be a {SECTIONS[name].__name__}, got {type(given).__name__} "
                    f"(a section's fields may also be given by name: Config(w1=60))"
                )
        if "camera" in fields and not isinstance(fields["camera"], Camera):
            raise ValueError(f"config: camera must be a jaxview.camera.Camera, got {type(fields['camera']).__name__}")
        sections = {
            "cost": cost or CostParams(),
            "search": search or SearchParams(),
            "pd": pd or PDGains(),
            "bank": bank or BankParams(),
            "rates": rates or Rates(),
        }
        by_section: dict[str, dict[str, Any]] = {}
        camera: dict[str, Any] = {}
        for key, value in fields.items():
            if key not in FIELD_SECTION:
                if key not in FLAT_ALIASES and key not in _CAMERA_FLAT:
                    raise ValueError(f"config: unknown field {key!r}")
                new = _renamed(key)
                warnings.warn(f"Config({key}=...) is deprecated: use {new}", DeprecationWarning, stacklevel=2)
                if key in _CAMERA_FLAT:
                    camera[_CAMERA_FLAT[key]] = value
                    continue
                key = FLAT_ALIASES[key][1]
            if isinstance(value, list):  # a list where a tuple field is meant (link_radii=[...]): frozen, hashable
                value = tuple(value)
            by_section.setdefault(FIELD_SECTION[key], {})[key] = value
        if camera:
            cost_fields = by_section.setdefault("cost", {})
            cost_fields["camera"] = dataclasses.replace(cost_fields.get("camera", sections["cost"].camera), **camera)
        for section, changes in by_section.items():
            sections[section] = dataclasses.replace(sections[section], **changes)
        for name, value in sections.items():
            object.__setattr__(self, name, value)
        object.__setattr__(self, "cost_map_resolution", cost_map_resolution)
        _validate(self)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or (name not in FIELD_SECTION and name not in FLAT_ALIASES | _CAMERA_FLAT):
            raise AttributeError(f"{type(self).__name__!s} has no attribute {name!r}")
        new = _renamed(name)
        warnings.warn(f"Config.{name} is deprecated: read Config.{new}", DeprecationWarning, stacklevel=2)
        value: Any = self
        for part in new.split("."):
            value = object.__getattribute__(value, part)
        return value

    @classmethod
    def for_scene(cls, scene, base: Config | None = None) -> Config:
        """``base`` (default `Config()`) with the scene's workspace bounds."""
        base = base or cls()
        return base.replace(workspace_min=tuple(scene.workspace_min), workspace_max=tuple(scene.workspace_max))

    @classmethod
    def resolve_for_scene(cls, scene, config: Config | None) -> Config:
        """The config a planner for ``scene`` runs with: `for_scene` when ``config`` is None
        or keeps the default workspace (so ``Config(global_restarts=256)`` searches the scene's
        workspace, which is also the hardware geofence); a workspace set on purpose is kept,
        with a warning when it reaches outside the scene's."""
        if config is None:
            return cls.for_scene(scene)
        search = config.search
        default = (search.workspace_min, search.workspace_max) == (
            SearchParams.workspace_min,
            SearchParams.workspace_max,
        )
        if default:
            return cls.for_scene(scene, config)
        outside = any(c < w for c, w in zip(search.workspace_min, scene.workspace_min, strict=True)) or any(
            c > w for c, w in zip(search.workspace_max, scene.workspace_max, strict=True)
        )
        if outside:
            warnings.warn(
                f"the config's workspace {list(search.workspace_min)}..{list(search.workspace_max)} reaches "
                f"outside the scene's {list(scene.workspace_min)}..{list(scene.workspace_max)} (the hardware "
                "geofence): the search may offer views the geofence lands",
                stacklevel=3,
            )
        return config

    def replace(self, **changes: Any) -> Config:
        """A copy with some fields changed (validated). Keys are section names
        (``cost=CostParams(...)``), top-level fields, or any section's field name
        (``w1=60``, ``global_restarts=256``), which goes to its section."""
        current = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return Config(**{**current, **changes})

    # ---------------------------------------------------------------- YAML
    def to_dict(self) -> dict[str, Any]:
        """Nested plain data (YAML-ready)."""
        return _plain(dataclasses.asdict(self))

    def dump_yaml(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> Config:
        """A config from nested sections; flat first-release keys load with a warning."""
        if not isinstance(data, dict):
            raise ValueError(f"{source}: a config must be a mapping")
        changes: dict[str, Any] = {}
        camera: dict[str, Any] = {}
        flat = []
        for key, value in data.items():
            if key in SECTIONS:
                value = {} if value is None else value  # an empty section in YAML
                if not isinstance(value, dict):
                    raise ValueError(f"{source}: config section {key!r} must be a mapping")
                for name, v in value.items():
                    if FIELD_SECTION.get(name) != key:
                        raise ValueError(f"{source}: unknown config key {key}.{name}")
                    if name in changes:
                        raise ValueError(f"{source}: {key}.{name} is given twice (flat and in {key!r})")
                    changes[name] = _coerce(key, name, v, source)
            elif key == "cost_map_resolution":
                changes[key] = _coerce(None, key, value, source)
            elif key in _CAMERA_FLAT:
                flat.append(f"{key} -> cost.camera.{_CAMERA_FLAT[key]}")
                camera[_CAMERA_FLAT[key]] = value
            elif key in FLAT_ALIASES:
                section, name = FLAT_ALIASES[key]
                if name is None:
                    flat.append(f"{key} (no longer used, ignored)")
                    continue
                flat.append(f"{key} -> {section}.{name}")
                if name in changes:  # also given in its section (or the other way round, below)
                    raise ValueError(f"{source}: {section}.{name} is given twice (as {key!r} and in {section!r})")
                changes[name] = _coerce(section, name, value, source)
            else:
                raise ValueError(f"{source}: unknown config key(s) [{key!r}]")
        if camera:  # flat camera keys refine a nested camera, if any, in the fields it does not give
            cost = data.get("cost")
            nested = cost.get("camera") if isinstance(cost, dict) else None
            twice = sorted(k for k in camera if isinstance(nested, dict) and k in nested)
            if twice:  # as for every other field (a fault hunt: the flat one had silently won)
                raise ValueError(f"{source}: cost.camera.{twice[0]} is given twice (flat and in 'cost')")
            flat_camera = _coerce("cost", "camera", camera, source)
            base = changes.get("camera", Camera())
            changes["camera"] = dataclasses.replace(base, **{k: getattr(flat_camera, k) for k in camera})
        if flat:
            warnings.warn(
                f"{source}: flat config keys are deprecated; use nested sections: " + ", ".join(flat),
                DeprecationWarning,
                stacklevel=2,
            )
        try:
            return cls(**changes)
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from exc

    @classmethod
    def load_yaml(cls, path: str | Path) -> Config:
        """A config file (bounded YAML, see `jaxview.validate`); errors name the file and the field."""
        data = read_yaml(Path(path), "config", ValueError)
        return cls.from_dict({} if data is None else data, source=str(path))  # an empty file: the defaults


def _section_fields(section_cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(section_cls)]


# field name -> its section (field names are unique across sections)
FIELD_SECTION: dict[str, str] = {name: sec for sec, cls in SECTIONS.items() for name in _section_fields(cls)}

# first-release flat keys -> (section, field); None: dropped
FLAT_ALIASES: dict[str, tuple[str, str | None]] = {
    **{name: (sec, name) for name, sec in FIELD_SECTION.items() if name != "camera"},
    "merge_radius": ("bank", "merge_radius"),
    "alternates_keep": ("bank", "keep"),
    "alternates_expire_s": ("bank", "expire_s"),
    "local_rate_hz": ("rates", "local_hz"),
    "global_rate_hz": ("rates", "global_hz"),
    "control_rate_hz": ("rates", "control_hz"),
    "plane_thickness": ("cost", None),  # planes carry their own thickness (scene YAML)
}
_CAMERA_FLAT = {"camera_offset": "offset", "image_width": "width", "image_height": "height", "fx": "fx", "fy": "fy"}


def _renamed(name: str) -> str:
    """The dotted place (``cost.camera.fx``) of a first-release flat field name."""
    if name in _CAMERA_FLAT:
        return f"cost.camera.{_CAMERA_FLAT[name]}"
    section, field = FLAT_ALIASES[name]
    if field is None:
        raise ValueError(f"config: {name!r} is no longer used (planes carry their own thickness)")
    return f"{section}.{field}"


def _coerce(section: str | None, name: str, value: Any, source: str) -> Any:
    """A YAML value as the field's type and within its `BOUNDS`; errors name the file and
    the dotted field (``cost.camera.fx``)."""
    path = name if section is None else f"{section}.{name}"
    default = getattr(Config() if section is None else SECTIONS[section](), name)
    if isinstance(default, Camera):
        if not isinstance(value, dict):
            raise ValueError(f"{source}: config key {path!r} must be a mapping")
        unknown = set(value) - set(_CAMERA_FLAT.values())
        if unknown:
            raise ValueError(f"{source}: unknown camera key(s) {sorted(map(str, unknown))}")
        return Camera(**{k: number(v, source, f"{path}.{k}", **BOUNDS[f"{path}.{k}"]) for k, v in value.items()})
    if path in CHOICES:
        if value not in CHOICES[path]:
            raise ValueError(f"{source}: config key {path!r} must be one of {list(CHOICES[path])}, got {value!r}")
        return value
    if path == "cost.link_radii":
        if not isinstance(value, list | tuple) or not value:
            raise ValueError(f"{source}: config key {path!r} must be a non-empty list of radii (m)")
        return numbers(value, len(value), source, path, **BOUNDS[path])
    if isinstance(default, tuple):
        return numbers(value, len(default), source, path, **BOUNDS[path])
    return number(value, source, path, **BOUNDS[path])


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


_WEIGHT = {"lo": 0.0, "hi": 1e9}
_GAIN = {"lo": 0.0, "hi": 100.0}
_RATE = {"lo": 0.0, "lo_open": True, "hi": 1000.0}


def _positive(hi: float) -> dict[str, Any]:
    return {"lo": 0.0, "lo_open": True, "hi": hi}


def _count(lo: int, hi: int) -> dict[str, Any]:
    return {"lo": lo, "hi": hi, "integer": True}


# What `CostParams.paper` (and ``jaxview sim --objectives paper``) changes.
PAPER_OVERRIDES: dict[str, Any] = {"objectives": "paper", "w7": 100.0, "occlusion_reach": 0.0}

# The allowed values of the fields that are names, not numbers.
CHOICES: dict[str, tuple[str, ...]] = {
    "cost.objectives": ("jaxview", "paper"),
    "cost.occlusion_model": ("rays", "cone"),
    "cost.exact_pick": ("one_hot", "gather"),
}

# The allowed range of every field (dotted path -> bounds of `validate.number`; tuples element-wise).
BOUNDS: dict[str, dict[str, Any]] = {
    "cost.dp": {"lo": 0.0, "hi": 1.0},
    "cost.drone_half_size": {"lo": 0.0, "hi": 1.0},
    "cost.robot_width": _positive(1.0),
    **{f"cost.w{i}": _WEIGHT for i in range(1, 10)},
    "cost.w_fov": _WEIGHT,
    "cost.fov_margin": _positive(1.0),
    "cost.occlusion_reach": {"lo": 0.0, "hi": 0.9},
    "cost.link_radii": {"lo": 0.0, "hi": 1.0},
    "cost.hand_reach": {"lo": 0.0, "hi": 0.95},
    "cost.hand_half_width": {"lo": 0.0, "hi": 1.0},
    "cost.hand_radius": {"lo": 0.0, "hi": 1.0},
    "cost.occlusion_margin": {"lo": 0.0, "hi": 1.0},
    "cost.f_fov": {"lo": 0.0, "hi": 100.0},
    "cost.d_min": {"lo": 0.0, "hi": 10.0},
    "cost.sigma": _positive(10.0),
    "cost.theta_ref": {"lo": 0.0, "hi": math.pi},
    "cost.eps": _positive(10.0),
    "cost.P": _count(1, 10),
    "cost.exact_planes": _count(0, 1024),
    "cost.exact_segments": _count(0, 1024),
    "cost.camera.width": _count(16, 8192),
    "cost.camera.height": _count(16, 8192),
    "cost.camera.fx": _positive(1e5),
    "cost.camera.fy": _positive(1e5),
    "cost.camera.offset": {"lo": 0.0, "hi": 1.0},
    "search.local_box_xyz": _positive(1.0),
    "search.local_box_yaw": _positive(math.pi),
    "search.workspace_min": {"lo": -MAX_COORD, "hi": MAX_COORD},
    "search.workspace_max": {"lo": -MAX_COORD, "hi": MAX_COORD},
    "search.local_iters": _count(1, 1000),
    "search.global_restarts": _count(1, MAX_RESTARTS),
    "search.global_iters": _count(1, 1000),
    "search.global_screen": _count(1, 1024),
    "search.global_optimised": _count(1, MAX_RESTARTS),
    **{f"pd.{k}": _GAIN for k in ("k_h", "d_h", "k_v", "d_v", "k_yaw")},
    "pd.max_v_h": _positive(5.0),
    "pd.max_v_v": _positive(5.0),
    "pd.max_yaw_rate": _positive(10.0),
    **{f"pd.{k}": _positive(1000.0) for k in ("rc_per_mps_h", "rc_per_mps_v", "rc_per_radps")},
    "pd.move_v_h": _positive(5.0),
    "pd.move_k_h": {"lo": 0.0, "hi": 100.0},
    "pd.move_v_v": _positive(5.0),
    "bank.merge_radius": {"lo": 0.0, "hi": 10.0},
    "bank.keep": _count(1, 100),
    "bank.expire_s": _positive(3600.0),
    "bank.climb_height": {"lo": 0.0, "hi": MAX_COORD},
    "bank.warm_starts": _count(0, 100),
    "rates.local_hz": _RATE,
    "rates.global_hz": _RATE,
    "rates.control_hz": _RATE,
    "cost_map_resolution": _count(1, MAX_MAP_RESOLUTION),
}


def _fields(obj: Any, prefix: str = ""):
    """(dotted path, value) of every leaf field of a config (sections and the camera recursed)."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            yield from _fields(value, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}", value


def _check_length(path: str, value: tuple) -> None:
    """A vector field has its default's length (``link_radii``: any, at least one)."""
    section, name = path.split(".", 1)
    default = getattr(SECTIONS[section](), name)
    if path == "cost.link_radii":
        if not value:
            raise ValueError(f"config: {path} must hold at least one radius (m)")
    elif len(value) != len(default):
        raise ValueError(f"config: {path} must have {len(default)} numbers, got {len(value)}: {value!r}")


def _validate(cfg: Config) -> None:
    """Reject configurations that would silently produce garbage: every field finite,
    of its kind and within `BOUNDS`; the workspace non-empty; the screening within the restarts."""
    for path, value in _fields(cfg):
        if path in CHOICES:
            if value not in CHOICES[path]:
                raise ValueError(f"config: {path} must be one of {list(CHOICES[path])}, got {value!r}")
            continue
        if isinstance(value, tuple):
            _check_length(path, value)
        for v in value if isinstance(value, tuple) else (value,):
            number(v, "config", path, **BOUNDS[path])
    lo, hi = cfg.search.workspace_min, cfg.search.workspace_max
    if any(a >= b for a, b in zip(lo, hi, strict=True)):
        raise ValueError(f"config: search.workspace_min {lo} must be below search.workspace_max {hi}")
    r = cfg.rates
    if r.global_hz > r.local_hz:
        raise ValueError(
            f"config: rates.global_hz ({r.global_hz}) must not exceed rates.local_hz ({r.local_hz}): "
            f"the search runs every few local steps"
        )
    if cfg.bank.warm_starts > cfg.bank.keep:
        raise ValueError(
            f"config: bank.warm_starts ({cfg.bank.warm_starts}) must not exceed bank.keep ({cfg.bank.keep}): "
            f"the warm starts are the bank's alternates"
        )
    if cfg.search.global_screen > cfg.search.global_restarts:
        raise ValueError(
            f"config: search.global_screen ({cfg.search.global_screen}) must not exceed "
            f"search.global_restarts ({cfg.search.global_restarts})"
        )
