"""`Config`: every constant of the method, one frozen dataclass, a JAX PyTree.

Float fields are PyTree leaves, so changing a weight under `jit` does not
recompile; integer fields (iteration budgets, counts, resolutions) are static
metadata, because they set array shapes or loop lengths.

Units: metres, radians, seconds, Hz, pixels.

theta_ref: the paper's table prints 4*pi/3, which an unsigned angle in [0, pi]
cannot reach. The reference implementation aims for 2*pi/3 between EE->closest
plane point and EE->drone (drone projected to EE height); we default to 2*pi/3
and keep it configurable.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import jax
import yaml

Vec3 = tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Config:
    """Constants of the drone-viewpoint method (DESIGN.md, paper Table I).

    Geometry (m): ``dp`` drone pose uncertainty Delta-p per axis (inflates the
    collision cuboid; half-size of the viewing-hull base cuboid),
    ``drone_half_size`` collision cuboid before inflation, ``camera_offset``
    camera ahead of the drone centre along the body x axis, ``robot_width``
    radius around the arm polyline, ``plane_thickness`` default plane slab.

    Weights: ``w1..w9`` of c1 (env collision), c2 (arm collision), c3 (visual
    target), c4 (distance), c5 (perspective), c6 (env occlusion), c7 (arm
    occlusion), c8 (motion), c9 (alternates: 1/(eps + d)); ``w_fov`` weighs our
    field-of-view term (the paper's c3 penalises the angle to the EE but not its
    leaving the level camera's +-19.8 deg vertical field; 0 turns it off).

    View constants: ``f_fov`` (-), ``d_min`` (m), ``sigma`` (m) and ``P`` (-)
    of g(x) = exp(-(x^2/(2 sigma^2))^P), ``theta_ref`` (rad), ``eps`` (m).

    Local step: box +-``local_box_xyz`` (m) and +-``local_box_yaw`` (rad)
    around the last command, clamped to ``workspace_min``/``workspace_max``.
    """

    # geometry
    dp: Vec3 = (0.05, 0.05, 0.02)
    drone_half_size: Vec3 = (0.09, 0.09, 0.02)
    camera_offset: float = 0.05
    robot_width: float = 0.10
    plane_thickness: float = 0.02
    # weights
    w1: float = 50.0
    w2: float = 50.0
    w3: float = 10.0
    w4: float = 10.0
    w5: float = 5.0
    w6: float = 5000.0
    w7: float = 100.0
    w8: float = 1000.0
    w9: float = 1.0
    # our extension (0 reproduces the paper): keep the EE inside the camera's field of view
    w_fov: float = 1000.0
    fov_margin: float = 0.8  # fraction of the half field of view the EE may use
    # view constants
    f_fov: float = 2.0
    d_min: float = 0.3
    sigma: float = 0.1
    theta_ref: float = 2.0 * math.pi / 3.0
    eps: float = 0.1
    P: int = 3
    # search space
    local_box_xyz: float = 0.01
    local_box_yaw: float = 0.1
    workspace_min: Vec3 = (-2.0, -2.0, 0.2)
    workspace_max: Vec3 = (2.0, 2.0, 2.0)
    # rates (Hz); the paper's, ours run faster
    local_rate_hz: float = 100.0
    global_rate_hz: float = 5.0
    # alternate-viewpoint bank
    merge_radius: float = 0.2
    alternates_keep: int = 5
    alternates_expire_s: float = 5.0
    # cost map
    cost_map_resolution: int = 500
    # drone PD velocity controller (120 Hz)
    k_h: float = 0.8
    d_h: float = 5.0
    k_v: float = 3.0
    d_v: float = 2.0
    k_yaw: float = 3.0
    max_v_h: float = 0.2
    max_v_v: float = 0.3
    max_yaw_rate: float = 2.0
    control_rate_hz: float = 120.0
    # camera
    image_width: int = 1280
    image_height: int = 720
    fx: float = 1000.0
    fy: float = 1000.0
    # solver budgets
    local_iters: int = 10
    global_restarts: int = 1024
    global_iters: int = 30
    global_screen: int = 4  # optimise the best 1/global_screen of the random starts

    def weights(self) -> dict[str, float]:
        """The weights keyed by term name ``c1``..``c9`` and ``fov``."""
        return {**{f"c{i}": getattr(self, f"w{i}") for i in range(1, 10)}, "fov": self.w_fov}

    def replace(self, **changes: Any) -> Config:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    def __post_init__(self) -> None:
        _validate(self)

    # ---------------------------------------------------------------- YAML
    def to_dict(self) -> dict[str, Any]:
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def dump_yaml(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> Config:
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ValueError(f"{source}: unknown config key(s) {unknown}")
        kwargs = {}
        for key, value in data.items():
            default = getattr(cls, key) if hasattr(cls, key) else None
            if isinstance(default, tuple):
                if not isinstance(value, (list, tuple)) or len(value) != len(default):
                    raise ValueError(f"{source}: config key {key!r} needs {len(default)} numbers")
                kwargs[key] = tuple(float(v) for v in value)
            elif isinstance(default, int) and not isinstance(default, bool):
                kwargs[key] = int(value)
            else:
                kwargs[key] = float(value)
        return cls(**kwargs)

    @classmethod
    def load_yaml(cls, path: str | Path) -> Config:
        data = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a config file must be a mapping")
        return cls.from_dict(data, source=str(path))


# Integer fields set shapes and loop lengths: static metadata, not leaves.
STATIC_FIELDS = tuple(f.name for f in dataclasses.fields(Config) if f.type == "int")
DATA_FIELDS = tuple(f.name for f in dataclasses.fields(Config) if f.name not in STATIC_FIELDS)

jax.tree_util.register_dataclass(Config, data_fields=list(DATA_FIELDS), meta_fields=list(STATIC_FIELDS))


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _validate(cfg: Config) -> None:
    """Reject configurations that would silently produce garbage."""
    # Under jax transformations the leaves can be tracers: only check concrete values.
    def concrete(v: Any) -> bool:
        return isinstance(v, (int, float))

    for name in ("sigma", "eps", "robot_width", "local_rate_hz", "global_rate_hz", "fx", "fy"):
        v = getattr(cfg, name)
        if concrete(v) and not (math.isfinite(v) and v > 0):
            raise ValueError(f"config: {name} must be a positive finite number, got {v}")
    for name in ("dp", "drone_half_size"):
        vals = getattr(cfg, name)
        if isinstance(vals, tuple) and all(concrete(v) for v in vals):
            if any(not math.isfinite(v) or v < 0 for v in vals):
                raise ValueError(f"config: {name} must be non-negative, got {vals}")
    lo, hi = cfg.workspace_min, cfg.workspace_max
    if isinstance(lo, tuple) and isinstance(hi, tuple) and all(concrete(v) for v in lo + hi):
        if any(a >= b for a, b in zip(lo, hi)):
            raise ValueError(f"config: workspace_min {lo} must be below workspace_max {hi}")
    for name in ("P", "local_iters", "global_restarts", "global_iters", "alternates_keep"):
        v = getattr(cfg, name)
        if isinstance(v, int) and v < 1:
            raise ValueError(f"config: {name} must be >= 1, got {v}")
