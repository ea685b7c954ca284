"""The hardware YAML: addresses, ports, transforms, rc calibration and failsafe limits.

One file replaces the run script's long command line (``python -m jaxview.hw.run
--config lab.yaml``); ``jaxview/data/hw/lab.yaml`` (``examples/hw/lab.yaml``) is an
annotated example (a relative ``mocap.calibration`` is read beside it) and
``--sim`` runs the same file's settings against simulated twins. Every section
and field is optional (the defaults are below); an unknown key, a wrong type, a
non-finite or out-of-range number is refused with the file and the field named
(``duration_s`` at most 1 h, ``tello.response_timeout_s`` at most 10 s), and so is a
``franka`` of kind bridge or libfranka without its ``host``.

.. code-block:: yaml

    scene: panel_workspace        # scene YAML or a bundled scene name
    duration_s: 600               # the run lands after this long (s)
    takeoff: true                 # false: the drone is already flying (it still lands at the end)
    restarts: 128                 # global-search restarts per 5 Hz call
    tello: {host: 192.168.10.1, port: 8889, response_timeout_s: 2.0, video: false}
    mocap: {kind: udp, host: 0.0.0.0, port: 5005, peer: 192.168.10.50}   # or kind: natnet
    franka: {kind: none}          # none | bridge | libfranka | dry_run (bridge, libfranka: host required)
    operator: {kind: udp, port: 5007}   # none | udp | gamepad (with an optional mapping)
    rc: {per_mps_h: 100, per_mps_v: 100, per_radps: 50}   # rc integers per m/s, rad/s
    safety: {command_hover_s: 0.1, command_land_s: 1.0, drone_silent_s: 0.5, min_battery_pct: 15}
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any

from jaxview import validate
from jaxview.hw.safety import SafetyLimits


class HardwareConfigError(ValueError):
    """A hardware YAML that cannot be used (named file and field)."""


@dataclasses.dataclass(frozen=True)
class TelloSection:
    host: str = "192.168.10.1"
    port: int = 8889  # the SDK's UDP port
    response_timeout_s: float = 2.0
    video: bool = False  # stream the Tello's camera to rerun (and record it)


@dataclasses.dataclass(frozen=True)
class MocapSection:
    kind: str = "udp"  # udp: JSON datagrams {"t", "pose"}; natnet: OptiTrack Motive
    host: str = "0.0.0.0"  # local address to listen on
    port: int = 5005
    peer: str | None = None  # the only sender accepted (udp); None: any (loopback only is safer)
    server: str | None = None  # the NatNet server's address
    rigid_body: int = 1  # the drone's rigid-body id in Motive
    calibration: str | None = None  # mocap-to-base transform YAML (None: identity)


@dataclasses.dataclass(frozen=True)
class FrankaSection:
    kind: str = "none"  # none: the arm held at the scene's q0 | bridge | libfranka | dry_run
    host: str | None = None  # the robot (libfranka) or its UDP bridge: required for those kinds
    port: int = 5006  # the bridge's port
    listen_port: int = 5006  # where the bridge's joint states arrive


@dataclasses.dataclass(frozen=True)
class OperatorSection:
    kind: str = "udp"  # none | udp: JSON datagrams on ``port`` | gamepad (pygame)
    port: int = 5007
    mapping: dict | None = None  # gamepad axis and button mapping (see jaxview.hw.gamepad)
    # udp: the sender counts as lost after this long without a datagram once heard (s; None: off, as the
    # protocol has no rate). Set it when the sender streams (a twist or {"heartbeat": true} every <= this).
    heartbeat_s: float | None = None


@dataclasses.dataclass(frozen=True)
class RcSection:
    """The rc calibration (rc integers per m/s, rad/s); measure it with ``jaxview characterize --rc``."""

    per_mps_h: float = 100.0
    per_mps_v: float = 100.0
    per_radps: float = 50.0


KINDS = {
    "mocap": ("udp", "natnet"),
    "franka": ("none", "bridge", "libfranka", "dry_run"),
    "operator": ("none", "udp", "gamepad"),
}
# fields a kind cannot run without: {section: {field: {kind: what the field is}}}
NEEDS = {
    "franka": {
        "host": {
            "bridge": "the bridge's address; only its joint states are accepted",
            "libfranka": "the robot's FCI address",
        }
    },
}


@dataclasses.dataclass(frozen=True)
class HardwareConfig:
    scene: str = "panel_workspace"
    duration_s: float = 600.0
    takeoff: bool = True
    restarts: int = 128
    tello: TelloSection = TelloSection()
    mocap: MocapSection = MocapSection()
    franka: FrankaSection = FrankaSection()
    operator: OperatorSection = OperatorSection()
    rc: RcSection = RcSection()
    safety: SafetyLimits = SafetyLimits()

    @staticmethod
    def from_dict(data: Any, source: str = "hardware config") -> HardwareConfig:
        return _build(HardwareConfig, data, source)

    def replace(self, **kw) -> HardwareConfig:
        return dataclasses.replace(self, **kw)

    def checked(self, source: str = "hardware config") -> HardwareConfig:
        """This config with every field checked as a YAML's would be (a `HardwareConfigError`
        names the field): for configs built in code or with ``replace``, such as the hardware
        script's command-line overrides."""
        return HardwareConfig.from_dict(dataclasses.asdict(self), source)


def load_hardware_config(path: str | Path) -> HardwareConfig:
    """Read a hardware YAML (clear `HardwareConfigError` on any problem)."""
    data = validate.read_yaml(Path(path), "hardware config", HardwareConfigError)
    hw = HardwareConfig.from_dict({} if data is None else data, str(path))
    calibration = hw.mocap.calibration
    if calibration and not Path(calibration).is_absolute():  # relative to the hardware YAML
        hw = hw.replace(mocap=dataclasses.replace(hw.mocap, calibration=str(Path(path).parent / calibration)))
    return hw


MAX_DURATION_S = 3600.0  # a Tello flies ~13 min on a battery: a longer run is a typo
MAX_RESPONSE_TIMEOUT_S = 10.0  # djitellopy waits this long on a silent drone for each command's answer
MAX_RIGID_BODY = 2**32 - 1  # NatNet rigid-body ids are u32

_RANGES = {
    "port": (1, 65535),
    "listen_port": (0, 65535),
    "restarts": (1, validate.MAX_RESTARTS),
    "heartbeat_s": (0, 5.0),
    "duration_s": (0, MAX_DURATION_S),
    "response_timeout_s": (0, MAX_RESPONSE_TIMEOUT_S),
    "rigid_body": (0, MAX_RIGID_BODY),
    # the rc calibration: the config's own pd bounds (rc integers per m/s or rad/s)
    **{k: (0, 1000.0) for k in ("per_mps_h", "per_mps_v", "per_radps")},
}


def _value(kind, value, where: str, name: str):
    """``value`` checked against the annotation ``kind`` (str, int, float, bool, dict, or X | None)."""
    options = typing.get_args(kind) if isinstance(kind, types.UnionType) else (kind,)
    if value is None and type(None) in options:
        return None
    kind = next(k for k in options if k is not type(None))
    if kind is bool:
        if not isinstance(value, bool):
            raise HardwareConfigError(f"{where}: field {name!r} must be true or false, got {value!r}"[:300])
        return value
    if kind is str:
        if not isinstance(value, str) or not value or len(value) > 4096:
            raise HardwareConfigError(f"{where}: field {name!r} must be a non-empty string, got {value!r}"[:300])
        return value
    if kind is dict:
        if not isinstance(value, dict):
            raise HardwareConfigError(f"{where}: field {name!r} must be a mapping, got {value!r}"[:300])
        return value
    lo, hi = _RANGES.get(name, (0, None))
    return validate.number(
        value, where, name, HardwareConfigError, lo=lo, hi=hi, lo_open=kind is float, integer=kind is int
    )


def _build(cls, data: Any, where: str, section: str | None = None):
    """``cls`` from the mapping ``data``, every field checked; ``section``: the field name it
    sits under in `HardwareConfig` (which `KINDS` it may take), None for the top level."""
    if not isinstance(data, dict):
        raise HardwareConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(map(str, data)) - set(fields))
    if unknown:
        raise HardwareConfigError(f"{where}: unknown field(s) {unknown}; known: {sorted(fields)}")
    kw = {}
    for name, value in data.items():
        kind = hints[name]
        if dataclasses.is_dataclass(kind):
            kw[name] = _build(kind, value, f"{where}: {name}", section=name)
        else:
            kw[name] = _value(kind, value, where, name)
    if name_kinds := KINDS.get(section):
        if kw.get("kind", cls().kind) not in name_kinds:
            raise HardwareConfigError(f"{where}: kind must be one of {name_kinds}, got {kw.get('kind')!r}")
    for field, kinds in NEEDS.get(section, {}).items():
        kind = kw.get("kind", cls().kind)
        if kind in kinds and kw.get(field, getattr(cls(), field)) is None:
            raise HardwareConfigError(f"{where}: field {section}.{field} is required for kind {kind} ({kinds[kind]})")
    try:
        return cls(**kw)
    except ValueError as exc:  # SafetyLimits' own checks
        raise HardwareConfigError(f"{where}: {exc}") from exc
