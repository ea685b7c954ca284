"""The operator's gamepad, read through pygame's joystick API (SDL2).

Three layers:

* `GamepadMapping`: which axis drives each twist component (scale in m/s or
  rad/s at full deflection, deadzone, invert), which buttons or d-pad (hat)
  directions fire the actions, and an optional deadman button. Loads from a
  dict or a YAML section (``gamepad:``); every field is checked and errors name
  the field (`GamepadMappingError`).
* The mapping layer (`map_inputs`, pure; `InputMapper`, its stateful wrapper):
  the axis values and button/hat events of one poll -> an `OperatorInput`
  (twist (6,) finite, frame, the actions fired this poll). Actions are
  edge-triggered: a held button fires once. Non-finite axis values read 0,
  out-of-range ones are clipped to [-1, 1].
* Sources with one interface (``poll() -> OperatorInput``, ``connected``,
  ``status``, ``last_event_t``, ``last_poll_t``, ``close()``): `Gamepad` (a
  real joystick) and `ScriptedGamepad` (a timeline, for simulated runs).

Failsafe: an unplugged gamepad (SDL's JOYDEVICEREMOVED) makes `Gamepad` report
``connected = False`` / status ``"disconnected"`` and return a zero twist until
the pad is plugged back in; the run script should treat that as operator-input
loss (hover). After a (re)connect each stick must be seen at rest once before
it moves anything (a stick held during re-plug, or a trigger that reads 0
rather than -1 before its first report, moves nothing).

No gamepad: ``Gamepad(require=True)`` (the default) raises `NoGamepadError`;
``Gamepad(require=False)`` starts with status ``"no gamepad"``, returns zero
twists and opens a pad when one is plugged in. SDL starts with
``SDL_VIDEODRIVER=dummy`` and ``SDL_AUDIODRIVER=dummy`` unless they are set.

Default mapping (`GamepadMapping.xbox`): an Xbox 360 / One / Series pad as SDL2's
joystick API numbers it on Linux (xpad driver; pygame's documented "Xbox 360
Controller" layout). Axes: 0 left stick x (right +), 1 left stick y (down +),
2 LT, 3 right stick x (right +), 4 right stick y (down +), 5 RT; triggers rest
at -1 and read +1 fully pressed. Buttons: 0 A, 1 B, 2 X, 3 Y, 4 LB, 5 RB,
6 Back/View, 7 Start/Menu, 8 left stick click, 9 right stick click, 10 Guide.
Hat 0 is the d-pad ((x, y), y = +1 up). Twist (frame axes: x forward, y left,
z up): left stick up/left -> +vx/+vy (0.10 m/s), RT up / LT down -> vz
(0.10 m/s), RB/LB -> +/-wx (0.5 rad/s), right stick up -> +wy, right stick
left -> +wz (0.5 rad/s). Actions: Start takeoff, Back land, A select, X
gripper, Y frame_next, d-pad right/left toggle_next/toggle_prev; B is free;
no deadman. Other pads, Windows (XInput numbers the axes differently) or
Bluetooth may differ: ``python -m jaxview.hw.gamepad --raw`` prints the
numbers your pad sends.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np

from jaxview.teleop import FLIGHT_FRAMES as FRAMES
from jaxview.validate import number, read_yaml

TWIST_NAMES = ("vx", "vy", "vz", "wx", "wy", "wz")
ACTIONS = ("takeoff", "land", "toggle_next", "toggle_prev", "select", "gripper", "frame_next")
HAT_DIRECTIONS = {"right": (0, 1), "left": (0, -1), "up": (1, 1), "down": (1, -1)}  # (x or y, sign)
MAX_AXIS, MAX_BUTTON, MAX_HAT = 63, 255, 15
MAX_SCALE = {"v": 2.0, "w": 6.0}  # m/s, rad/s at full deflection: beyond is a typo (Franka: 1.7 m/s, 2.5 rad/s)
MAX_DEADZONE = 0.9


class GamepadMappingError(ValueError):
    """A gamepad mapping (dict, YAML section or dataclass) is malformed."""


class GamepadError(RuntimeError):
    """pygame or SDL could not start the gamepad driver."""


class NoGamepadError(GamepadError):
    """No joystick (or none matching ``device``) is attached."""


class Status(enum.StrEnum):
    """Where a source stands: a pad never seen, in use, unplugged, or closed."""

    NO_GAMEPAD = "no gamepad"
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"
    CLOSED = "closed"


# ------------------------------------------------------------------ mapping


@dataclasses.dataclass(frozen=True)
class Trigger:
    """A digital input: a button (``7``) or a d-pad direction (``"hat0:right"``)."""

    button: int | None = None
    hat: int | None = None
    direction: str | None = None  # up, down, left, right

    def __post_init__(self):
        if (self.button is None) == (self.hat is None):
            raise GamepadMappingError(f"a trigger is a button or a hat direction, got {self!r}")
        if self.button is not None:
            object.__setattr__(self, "button", _index(self.button, "trigger", "button", MAX_BUTTON))
        else:
            object.__setattr__(self, "hat", _index(self.hat, "trigger", "hat", MAX_HAT))
            if self.direction not in HAT_DIRECTIONS:
                raise GamepadMappingError(
                    f"hat direction must be one of {tuple(HAT_DIRECTIONS)}, got {self.direction!r}"
                )

    def __str__(self) -> str:
        return f"button {self.button}" if self.button is not None else f"hat{self.hat}:{self.direction}"

    @classmethod
    def parse(cls, value: Any, where: str) -> Trigger:
        """``7`` (a button) or ``"hatN:up|down|left|right"``."""
        if isinstance(value, Trigger):
            return value
        if isinstance(value, str) and value.startswith("hat") and ":" in value:
            index, direction = value[3:].split(":", 1)
            if index.isdigit() and direction in HAT_DIRECTIONS:
                return cls(hat=_index(int(index), where, "hat", MAX_HAT), direction=direction)
        if isinstance(value, str) or isinstance(value, bool) or not isinstance(value, int | float):
            raise GamepadMappingError(
                f"{where}: a trigger is a button number or 'hatN:up|down|left|right', got {value!r}"[:300]
            )
        return cls(button=_index(value, where, "button", MAX_BUTTON))

    def held(self, buttons: Iterable[int], hats: Mapping[int, tuple[int, int]]) -> bool:
        if self.button is not None:
            return self.button in buttons
        return hat_active(hats.get(self.hat, (0, 0)), self.direction)


@dataclasses.dataclass(frozen=True)
class AxisBinding:
    """One twist component: ``scale`` (m/s or rad/s) times a value in [-1, 1].

    The value is the stick ``axis`` (minus ``neg_axis``, if set), through the
    ``deadzone`` (fraction of full deflection, the rest rescaled to reach 1),
    sign-flipped by ``invert``; plus +1 while ``pos_button`` is held and -1
    while ``neg_button`` is held (not inverted); clipped to [-1, 1].
    ``trigger``: the axes rest at -1 (Xbox LT/RT) and read (v + 1) / 2 in [0, 1].
    """

    axis: int | None = None
    scale: float = 0.0
    invert: bool = False
    deadzone: float = 0.1
    trigger: bool = False
    neg_axis: int | None = None
    pos_button: int | None = None
    neg_button: int | None = None

    def __post_init__(self):
        where = "axis binding"
        for field in ("axis", "neg_axis", "pos_button", "neg_button"):
            value = getattr(self, field)
            if value is not None:
                hi = MAX_AXIS if field.endswith("axis") else MAX_BUTTON
                object.__setattr__(self, field, _index(value, where, field, hi))
        object.__setattr__(self, "scale", _number(self.scale, where, "scale", max(MAX_SCALE.values())))
        object.__setattr__(self, "deadzone", _number(self.deadzone, where, "deadzone", MAX_DEADZONE))
        for field in ("invert", "trigger"):
            if not isinstance(getattr(self, field), bool):
                raise GamepadMappingError(
                    f"{where}: field {field!r} must be true or false, got {getattr(self, field)!r}"
                )
        if self.neg_axis is not None and self.axis is None:
            raise GamepadMappingError(f"{where}: neg_axis needs an axis")
        if self.axis is not None and self.axis == self.neg_axis:
            raise GamepadMappingError(f"{where}: axis and neg_axis are both {self.axis}")


def _default_twist() -> dict[str, AxisBinding]:
    return {
        "vx": AxisBinding(axis=1, scale=0.10, invert=True, deadzone=0.12),
        "vy": AxisBinding(axis=0, scale=0.10, invert=True, deadzone=0.12),
        "vz": AxisBinding(axis=5, neg_axis=2, trigger=True, scale=0.10, deadzone=0.08),
        "wx": AxisBinding(pos_button=5, neg_button=4, scale=0.5),
        "wy": AxisBinding(axis=4, scale=0.5, invert=True, deadzone=0.12),
        "wz": AxisBinding(axis=3, scale=0.5, invert=True, deadzone=0.12),
    }


def _default_actions() -> dict[str, tuple[Trigger, ...]]:
    return {
        "takeoff": (Trigger(button=7),),
        "land": (Trigger(button=6),),
        "toggle_next": (Trigger(hat=0, direction="right"),),
        "toggle_prev": (Trigger(hat=0, direction="left"),),
        "select": (Trigger(button=0),),
        "gripper": (Trigger(button=2),),
        "frame_next": (Trigger(button=3),),
    }


@dataclasses.dataclass(frozen=True)
class GamepadMapping:
    """Gamepad -> operator input. The defaults are the Xbox layout of the module docstring.

    ``twist``: one `AxisBinding` per component ``vx vy vz wx wy wz``.
    ``actions``: action name -> the triggers firing it (empty: unbound).
    ``deadman``: a trigger that must be held for any twist (None: none).
    ``frame``: the teleoperation frame at start; ``frames``: the order
    ``frame_next`` cycles through. Each button or hat direction has one role.
    """

    twist: Mapping[str, AxisBinding] = dataclasses.field(default_factory=_default_twist)
    actions: Mapping[str, tuple[Trigger, ...]] = dataclasses.field(default_factory=_default_actions)
    deadman: Trigger | None = None
    frame: str = "drone"
    frames: tuple[str, ...] = FRAMES

    def __post_init__(self):
        _check_mapping(self, "gamepad mapping")

    @classmethod
    def xbox(cls) -> GamepadMapping:
        return cls()

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, source: str = "gamepad", base: GamepadMapping | None = None):
        """``base`` (default: Xbox) with the keys of ``data`` changed.

        ``twist: {vx: {axis: 1, scale: 0.2}}`` changes only the fields given (a
        component set to null is unbound); ``actions: {land: [6, "hat0:down"]}``
        replaces that action's triggers (null or [] unbinds it); ``deadzone: x``
        sets every analog component's deadzone before the per-component keys.
        """
        base = base or cls()
        data = {} if data is None else data
        if not isinstance(data, Mapping):
            raise GamepadMappingError(f"{source}: a gamepad mapping must be a mapping, got {type(data).__name__}")
        _no_unknown(data, ("twist", "actions", "deadman", "frame", "frames", "deadzone"), source)
        twist = dict(base.twist)
        if "deadzone" in data:
            dz = _number(data["deadzone"], source, "deadzone", hi=MAX_DEADZONE)
            twist = {k: dataclasses.replace(b, deadzone=dz) for k, b in twist.items()}
        twist_data = _section(data, "twist", source)
        _no_unknown(twist_data, TWIST_NAMES, f"{source}.twist")
        for name, spec in twist_data.items():
            twist[name] = _binding(spec, twist[name], f"{source}.twist.{name}")
        actions = dict(base.actions)
        actions_data = _section(data, "actions", source)
        _no_unknown(actions_data, ACTIONS, f"{source}.actions")
        for name, spec in actions_data.items():
            specs = [] if spec is None else spec if isinstance(spec, list | tuple) else [spec]
            actions[name] = tuple(Trigger.parse(s, f"{source}.actions.{name}") for s in specs)
        deadman = base.deadman
        if "deadman" in data:
            deadman = None if data["deadman"] is None else Trigger.parse(data["deadman"], f"{source}.deadman")
        frames = base.frames
        if "frames" in data:
            if not isinstance(data["frames"], list | tuple):
                raise GamepadMappingError(f"{source}: field 'frames' must be a list of {FRAMES}")
            frames = tuple(data["frames"])
        frame = data.get("frame", base.frame if base.frame in frames else frames[0] if frames else base.frame)
        try:
            return cls(twist=twist, actions=actions, deadman=deadman, frame=frame, frames=frames)
        except GamepadMappingError as exc:
            raise GamepadMappingError(f"{source}: {exc}") from exc

    @classmethod
    def load_yaml(cls, path: str | Path, section: str = "gamepad") -> GamepadMapping:
        """A mapping from a YAML file: its ``section`` if the file has one, else the whole document."""
        data = read_yaml(Path(path), "gamepad mapping", GamepadMappingError)
        if isinstance(data, Mapping) and section in data:
            data = data[section]
        return cls.from_dict(data, source=f"{path}:{section}")

    def to_dict(self) -> dict[str, Any]:
        """Plain data that `from_dict` reads back (YAML-ready)."""
        return {
            "twist": {k: dataclasses.asdict(b) for k, b in self.twist.items()},
            "actions": {k: [_plain_trigger(t) for t in ts] for k, ts in self.actions.items()},
            "deadman": None if self.deadman is None else _plain_trigger(self.deadman),
            "frame": self.frame,
            "frames": list(self.frames),
        }

    def actions_for(self, trigger: Trigger) -> tuple[str, ...]:
        return tuple(name for name, ts in self.actions.items() if trigger in ts)


def _plain_trigger(t: Trigger) -> int | str:
    return t.button if t.button is not None else str(t)


def _index(value: Any, where: str, field: str, hi: int) -> int:
    return int(number(value, where, field, GamepadMappingError, lo=0, hi=hi, integer=True))


def _number(value: Any, where: str, field: str, hi: float) -> float:
    return number(value, where, field, GamepadMappingError, lo=0.0, hi=hi)


def _no_unknown(data: Mapping[str, Any], known: Sequence[str], where: str) -> None:
    unknown = [k for k in data if k not in known]
    if unknown:
        raise GamepadMappingError(f"{where}: unknown key(s) {unknown}; known: {list(known)}")


def _section(data: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    value = data.get(key) or {}
    if not isinstance(value, Mapping):
        raise GamepadMappingError(f"{where}: field {key!r} must be a mapping, got {value!r}"[:300])
    return value


def _binding(spec: Any, base: AxisBinding, where: str) -> AxisBinding:
    if spec is None:
        return AxisBinding()
    if not isinstance(spec, Mapping):
        raise GamepadMappingError(f"{where}: must be a mapping of {[f.name for f in dataclasses.fields(base)]}")
    _no_unknown(spec, [f.name for f in dataclasses.fields(base)], where)
    try:
        return dataclasses.replace(base, **spec)
    except GamepadMappingError as exc:
        raise GamepadMappingError(f"{where}: {exc}") from exc


def _check_mapping(m: GamepadMapping, where: str) -> None:
    if not isinstance(m.twist, Mapping) or sorted(m.twist) != sorted(TWIST_NAMES):
        raise GamepadMappingError(f"{where}: twist needs exactly the components {TWIST_NAMES}")
    for name, b in m.twist.items():
        if not isinstance(b, AxisBinding):
            raise GamepadMappingError(f"{where}: twist.{name} must be an AxisBinding, got {b!r}"[:300])
        _number(b.scale, f"{where}: twist.{name}", "scale", MAX_SCALE[name[0]])
    if not isinstance(m.actions, Mapping):
        raise GamepadMappingError(f"{where}: actions must be a mapping of {ACTIONS}")
    unknown = [a for a in m.actions if a not in ACTIONS]
    if unknown:
        raise GamepadMappingError(f"{where}: unknown action(s) {unknown}; known: {list(ACTIONS)}")
    frames = m.frames
    if not frames or any(f not in FRAMES for f in frames) or len(set(frames)) != len(frames):
        raise GamepadMappingError(f"{where}: frames must be distinct names among {FRAMES}, got {frames!r}")
    if m.frame not in frames:
        raise GamepadMappingError(f"{where}: frame {m.frame!r} is not among frames {frames}")
    roles: dict[Trigger, str] = {}

    def claim(trigger: Trigger, role: str) -> None:
        if not isinstance(trigger, Trigger):
            raise GamepadMappingError(f"{where}: {role} must be a Trigger, got {trigger!r}"[:300])
        if trigger in roles:
            raise GamepadMappingError(f"{where}: {trigger} is bound to both {roles[trigger]} and {role}")
        roles[trigger] = role

    for name, triggers in m.actions.items():
        for t in triggers:
            claim(t, f"action {name}")
    if m.deadman is not None:
        claim(m.deadman, "deadman")
    for name, b in m.twist.items():
        for button in (b.pos_button, b.neg_button):
            if button is not None:
                claim(Trigger(button=button), f"twist.{name}")


# ------------------------------------------------------------ mapping layer


class InputEvent(NamedTuple):
    """One joystick event, without pygame: ``kind`` ``"button"`` (value: down, bool),
    ``"hat"`` (value: (x, y)), ``"added"`` / ``"removed"`` (our device came / went)."""

    kind: str
    index: int = 0
    value: Any = None


@dataclasses.dataclass(frozen=True)
class OperatorInput:
    """One poll of the operator's input.

    ``twist`` [vx, vy, vz, wx, wy, wz] (m/s, rad/s) in ``frame``, finite, zero
    when disconnected or the deadman is released; ``actions`` fired this poll
    (names from `ACTIONS`, in event order); ``connected``; ``enabled`` (the
    deadman is held, or there is none); ``t`` the poll time (s, source clock).
    """

    twist: np.ndarray
    frame: str = "drone"
    actions: tuple[str, ...] = ()
    connected: bool = True
    enabled: bool = True
    t: float = 0.0

    def __post_init__(self):
        twist = np.array(self.twist, dtype=float)
        if twist.shape != (6,) or not np.all(np.isfinite(twist)):
            raise ValueError(f"a twist is 6 finite numbers, got {self.twist!r}")
        twist.flags.writeable = False
        object.__setattr__(self, "twist", twist)
        object.__setattr__(self, "actions", tuple(self.actions))

    def to_teleop_messages(self) -> list[dict[str, Any]]:
        """The input as the run script's teleop datagrams (`jaxview.hw.run`): a twist message,
        then one per action (``frame_next`` is carried by the twist's frame; takeoff is
        ``{"takeoff": true}``)."""
        out: list[dict[str, Any]] = [{"twist": self.twist.tolist(), "frame": self.frame}]
        for a in self.actions:
            message = _ACTION_MESSAGES.get(a)
            if message is not None:
                out.append(dict(message))
        return out


_ACTION_MESSAGES = {
    "takeoff": {"takeoff": True},
    "land": {"land": True},
    "toggle_next": {"toggle": 1},
    "toggle_prev": {"toggle": -1},
    "select": {"select": True},
    "gripper": {"gripper": "toggle"},
}


def zero_input(frame: str, t: float, connected: bool, actions: Sequence[str] = ()) -> OperatorInput:
    return OperatorInput(np.zeros(6), frame, tuple(actions), connected, False, t)


@dataclasses.dataclass(frozen=True)
class MapperState:
    """What the mapping layer remembers between polls: buttons held, hat positions,
    the frame, whether our device is connected, and the twist components whose
    axes have been seen at rest since it connected."""

    frame: str = "drone"
    connected: bool = True
    buttons: frozenset[int] = frozenset()
    hats: Mapping[int, tuple[int, int]] = dataclasses.field(default_factory=dict)
    armed: frozenset[str] = frozenset()


def clean_axis(value: Any) -> float:
    """An SDL axis reading as a float in [-1, 1]; non-finite or non-numeric reads 0."""
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        return 0.0
    return min(1.0, max(-1.0, v)) if math.isfinite(v) else 0.0


def apply_deadzone(value: float, deadzone: float) -> float:
    """0 within ``deadzone`` of rest; beyond it rescaled so full deflection still reads +-1."""
    a = abs(value)
    if a <= deadzone:
        return 0.0
    return math.copysign(min(1.0, (a - deadzone) / (1.0 - deadzone)), value)


def hat_active(value: tuple[int, int], direction: str) -> bool:
    """Whether a hat position (x, y), y = +1 up, points ``direction`` (diagonals count for both)."""
    component, sign = HAT_DIRECTIONS[direction]
    try:
        return int(value[component]) == sign
    except (TypeError, ValueError, IndexError):
        return False


def read_axis(axes: Sequence[float], index: int | None, trigger: bool = False) -> float:
    """Axis ``index`` of ``axes`` (0 if absent), cleaned; a trigger's [-1, 1] as [0, 1]."""
    if index is None or index >= len(axes):
        return 0.0
    v = clean_axis(axes[index])
    return (v + 1.0) / 2.0 if trigger else v


def analog_value(b: AxisBinding, axes: Sequence[float]) -> float:
    """The stick part of a binding in [-1, 1], after the deadzone and before ``invert``."""
    if b.axis is None:
        return 0.0
    v = read_axis(axes, b.axis, b.trigger) - read_axis(axes, b.neg_axis, b.trigger)
    return apply_deadzone(min(1.0, max(-1.0, v)), b.deadzone)


def at_rest(b: AxisBinding, axes: Sequence[float]) -> bool:
    """Whether each axis of a binding reads inside its deadzone (a trigger: released)."""
    return all(
        apply_deadzone(read_axis(axes, i, b.trigger), b.deadzone) == 0.0 for i in (b.axis, b.neg_axis) if i is not None
    )


def component_value(b: AxisBinding, axes: Sequence[float], buttons: Iterable[int], armed: bool = True) -> float:
    """One twist component (m/s or rad/s): ``scale`` times the clipped stick (if armed) and button value."""
    v = analog_value(b, axes) if armed else 0.0
    if b.invert:
        v = -v
    held = set(buttons)
    v += float(b.pos_button in held) - float(b.neg_button in held)
    return b.scale * min(1.0, max(-1.0, v))


def next_frame(frames: Sequence[str], frame: str) -> str:
    return frames[(frames.index(frame) + 1) % len(frames)] if frame in frames else frames[0]


def map_inputs(
    mapping: GamepadMapping, state: MapperState, axes: Sequence[float], events: Iterable[InputEvent], t: float = 0.0
) -> tuple[OperatorInput, MapperState]:
    """One poll: the current ``axes`` and this poll's ``events`` -> (input, next state). Pure."""
    frame, connected = state.frame, state.connected
    buttons, hats, armed = set(state.buttons), dict(state.hats), set(state.armed)
    actions: list[str] = []
    for ev in events:
        if ev.kind in ("removed", "added"):  # either way start afresh: nothing held, sticks unarmed
            connected = ev.kind == "added"
            buttons.clear()
            hats.clear()
            armed.clear()
        elif ev.kind == "button" and connected:
            if not ev.value:
                buttons.discard(ev.index)
            elif ev.index not in buttons:  # a down for a button already down fires nothing
                buttons.add(ev.index)
                actions += mapping.actions_for(Trigger(button=ev.index))
        elif ev.kind == "hat" and connected:
            old, new = hats.get(ev.index, (0, 0)), tuple(ev.value)
            hats[ev.index] = new
            for direction in HAT_DIRECTIONS:
                if hat_active(new, direction) and not hat_active(old, direction):
                    actions += mapping.actions_for(Trigger(hat=ev.index, direction=direction))
    for a in actions:
        if a == "frame_next":
            frame = next_frame(mapping.frames, frame)
    if connected:  # a component moves only once its stick has been seen at rest since the connect
        armed |= {name for name, b in mapping.twist.items() if at_rest(b, axes)}
    enabled = connected and (mapping.deadman is None or mapping.deadman.held(buttons, hats))
    twist = np.zeros(6)
    if enabled:
        twist = np.array([component_value(mapping.twist[n], axes, buttons, n in armed) for n in TWIST_NAMES])
        twist = np.where(np.isfinite(twist), twist, 0.0)
    new_state = MapperState(frame, connected, frozenset(buttons), hats, frozenset(armed))
    return OperatorInput(twist, frame, tuple(actions), connected, enabled, t), new_state


def decode_event(event: Any, pygame: Any, instance_id: int | None = None) -> InputEvent | None:
    """A pygame joystick event as an `InputEvent` (None: not a button/hat/removal event of
    ``instance_id``, or of any joystick if None). Device additions are left to the caller."""
    etype = getattr(event, "type", None)
    if etype not in (pygame.JOYBUTTONDOWN, pygame.JOYBUTTONUP, pygame.JOYHATMOTION, pygame.JOYDEVICEREMOVED):
        return None
    iid = getattr(event, "instance_id", getattr(event, "joy", None))
    if instance_id is not None and iid != instance_id:
        return None
    try:
        if etype == pygame.JOYDEVICEREMOVED:
            return InputEvent("removed", int(iid) if iid is not None else -1)
        if etype == pygame.JOYHATMOTION:
            x, y = event.value
            return InputEvent("hat", int(event.hat), (int(x), int(y)))
        return InputEvent("button", int(event.button), etype == pygame.JOYBUTTONDOWN)
    except (AttributeError, TypeError, ValueError):  # a malformed (posted) event: ignored
        return None


class InputMapper:
    """`map_inputs` with its state kept: ``update(axes, events)`` per poll. ``events``
    are `InputEvent`s or pygame events (JOYDEVICEADDED counts as our device connecting)."""

    def __init__(self, mapping: GamepadMapping | None = None, connected: bool = True):
        self.mapping = mapping or GamepadMapping()
        self.state = MapperState(frame=self.mapping.frame, connected=connected)

    def update(self, axes: Sequence[float], events: Iterable[Any] = (), t: float = 0.0) -> OperatorInput:
        decoded = []
        for e in events:
            if isinstance(e, InputEvent):
                decoded.append(e)
                continue
            pygame = _pygame()
            if getattr(e, "type", None) == pygame.JOYDEVICEADDED:
                decoded.append(InputEvent("added", int(getattr(e, "device_index", 0))))
            elif (ev := decode_event(e, pygame)) is not None:
                decoded.append(ev)
        out, self.state = map_inputs(self.mapping, self.state, axes, decoded, t)
        return out


# ------------------------------------------------------------------ sources


class OperatorInputSource(Protocol):
    """What the run script reads: `Gamepad` and `ScriptedGamepad`."""

    connected: bool
    status: Status
    last_event_t: float | None
    last_poll_t: float | None

    def poll(self) -> OperatorInput: ...

    def close(self) -> None: ...


def _pygame():
    """pygame, imported with SDL's dummy video/audio drivers unless the environment chose others."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")  # events even if a window is unfocused
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
    except ImportError as exc:
        raise GamepadError(f"the gamepad driver needs pygame (pip install 'pygame>=2.6'): {exc}") from exc
    return pygame


def _matches(joystick: Any, device: int | str | None, index: int) -> bool:
    if device is None:
        return True
    if isinstance(device, int):
        return index == device
    guid = getattr(joystick, "get_guid", lambda: "")()
    return device.lower() in joystick.get_name().lower() or device.lower() == guid.lower()


class Gamepad:
    """A joystick through pygame: ``poll()`` -> `OperatorInput`.

    ``device``: None (the first joystick), a device index, or a name substring /
    GUID. ``require``: raise `NoGamepadError` when none matches (else start with
    status ``"no gamepad"`` and open one when plugged in). ``clock``: the time
    source for ``t``, ``last_event_t`` (the last event of our pad) and
    ``last_poll_t`` (s). Call ``poll()`` from the thread that made the Gamepad,
    often (it pumps SDL's event queue; every pygame event is consumed).
    """

    def __init__(
        self,
        mapping: GamepadMapping | None = None,
        device: int | str | None = None,
        *,
        require: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.mapping = mapping or GamepadMapping()
        self.device, self.clock = device, clock
        self.mapper = InputMapper(self.mapping, connected=False)
        self.status = Status.NO_GAMEPAD
        self.name: str | None = None
        self.last_event_t: float | None = None
        self.last_poll_t: float | None = None
        self._joystick: Any = None
        self._instance: int | None = None
        self._pg = pg = _pygame()
        self._own_display = not pg.display.get_init()
        try:
            if self._own_display:
                pg.display.init()  # the event queue needs SDL's video subsystem (dummy: no window)
            pg.joystick.init()
        except pg.error as exc:
            raise GamepadError(
                f"SDL could not start ({exc}); SDL_VIDEODRIVER={os.environ.get('SDL_VIDEODRIVER')!r}"
            ) from exc
        for index in range(pg.joystick.get_count()):
            if self._open(index):
                break
        if require and not self.connected:
            count = pg.joystick.get_count()
            self.close()
            which = "" if device is None else f" matching {device!r}"
            raise NoGamepadError(f"no gamepad{which}: SDL sees {count} joystick(s)")

    @property
    def connected(self) -> bool:
        return self.status is Status.CONNECTED

    def _open(self, index: int) -> bool:
        try:
            joystick = self._pg.joystick.Joystick(index)
            if not _matches(joystick, self.device, index):
                return False
            joystick.init()
            self._joystick, self._instance = joystick, joystick.get_instance_id()
        except self._pg.error:
            return False
        self.name = joystick.get_name()
        self.status = Status.CONNECTED
        self.mapper.update(self._axes(), [InputEvent("added", index)], self.clock())
        return True

    def _axes(self) -> list[float]:
        if self._joystick is None:
            return []
        try:
            return [self._joystick.get_axis(i) for i in range(self._joystick.get_numaxes())]
        except self._pg.error:
            return []

    def poll(self) -> OperatorInput:
        """Pump SDL's events and map them: the operator input now (a zero twist when disconnected)."""
        now = self.last_poll_t = self.clock()
        if self.status is Status.CLOSED:
            return zero_input(self.mapper.state.frame, now, False)
        pg, events = self._pg, []
        try:
            raw = pg.event.get()
        except pg.error:  # SDL's video subsystem was shut down under us: input lost
            raw = [pg.event.Event(pg.JOYDEVICEREMOVED, instance_id=self._instance)] if self.connected else []
        for e in raw:
            if e.type == pg.JOYDEVICEADDED and not self.connected:
                if self._open(int(getattr(e, "device_index", -1))):
                    self.last_event_t = now
            elif self._instance is not None and (ev := decode_event(e, pg, self._instance)) is not None:
                events.append(ev)
                self.last_event_t = now
                if ev.kind == "removed":
                    self._joystick, self._instance = None, None
                    self.status = Status.DISCONNECTED
            elif e.type == pg.JOYAXISMOTION and getattr(e, "instance_id", None) == self._instance:
                self.last_event_t = now
        return self.mapper.update(self._axes(), events, now)

    def close(self) -> None:
        """Release the joystick and the SDL subsystems this Gamepad started."""
        if self.status is Status.CLOSED:
            return
        self.status = Status.CLOSED
        self._joystick = self._instance = None
        self._pg.joystick.quit()
        if self._own_display:
            self._pg.display.quit()

    def __enter__(self) -> Gamepad:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclasses.dataclass(frozen=True)
class ScriptStep:
    """From ``t`` (s after the start) on: ``twist`` (m/s, rad/s; held until a step
    with another; None: unchanged), ``actions`` fired once, ``frame`` (None:
    unchanged), ``connected``."""

    t: float
    twist: tuple[float, ...] | None = None
    actions: tuple[str, ...] = ()
    frame: str | None = None
    connected: bool = True

    @classmethod
    def parse(cls, item: Any, where: str) -> ScriptStep:
        """A step from ``(t, twist[, actions])`` or ``{t, twist, actions, frame, connected}``."""
        if isinstance(item, ScriptStep):
            fields = dataclasses.asdict(item)
        elif isinstance(item, Mapping):
            _no_unknown(item, [f.name for f in dataclasses.fields(cls)], where)
            fields = dict(item)
        elif isinstance(item, list | tuple) and 1 <= len(item) <= 3:
            fields = dict(zip(("t", "twist", "actions"), item, strict=False))
        else:
            raise ValueError(f"{where}: a step is (t, twist, actions) or a mapping, got {item!r}"[:300])
        t = number(fields.get("t"), where, "t", lo=0.0)
        twist = fields.get("twist")
        if twist is not None:
            if not isinstance(twist, Sequence | np.ndarray) or len(twist) != 6:
                raise ValueError(f"{where}: field 'twist' must be 6 numbers, got {twist!r}"[:300])
            twist = tuple(number(v, where, "twist", lo=-10.0, hi=10.0) for v in twist)
        actions = fields.get("actions") or ()
        actions = (actions,) if isinstance(actions, str) else tuple(actions)
        bad = [a for a in actions if a not in ACTIONS]
        if bad:
            raise ValueError(f"{where}: unknown action(s) {bad}; known: {list(ACTIONS)}")
        frame = fields.get("frame")
        if frame is not None and frame not in FRAMES:
            raise ValueError(f"{where}: frame {frame!r} is not one of {FRAMES}")
        connected = fields.get("connected", True)
        if not isinstance(connected, bool):
            raise ValueError(f"{where}: field 'connected' must be true or false, got {connected!r}")
        return cls(t, twist, actions, frame, connected)


class ScriptedGamepad:
    """A gamepad that replays a timeline, for simulated runs; the `Gamepad` interface.

    ``timeline``: `ScriptStep`s, ``(t_s, twist[, actions])`` tuples or mappings,
    in non-decreasing t (s, from the start: construction or ``restart()``).
    ``poll()`` returns the twist of the last step at or before now (zero before the
    first) and fires the actions of every step passed since the previous poll, so
    none is lost to a slow poll. ``frame_next`` cycles ``frames``; a step with
    ``connected: false`` makes it report disconnected (zero twist) until a step
    with ``connected: true``. ``clock``: injectable time source (s).
    """

    def __init__(
        self,
        timeline: Iterable[Any],
        *,
        frame: str = "drone",
        frames: Sequence[str] = FRAMES,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.steps = tuple(ScriptStep.parse(s, f"timeline[{i}]") for i, s in enumerate(timeline))
        if any(b.t < a.t for a, b in zip(self.steps, self.steps[1:], strict=False)):
            raise ValueError("timeline: steps must be in non-decreasing t")
        if frame not in FRAMES or any(f not in FRAMES for f in frames) or frame not in frames:
            raise ValueError(f"frame {frame!r} and frames {tuple(frames)} must be among {FRAMES}")
        self.frames, self.clock, self.initial_frame = tuple(frames), clock, frame
        self.restart()

    def restart(self) -> None:
        """Start the timeline over from now."""
        self.t0 = self.clock()
        self._next = 0  # index of the first step not yet reached
        self.frame = self.initial_frame
        self.twist = np.zeros(6)
        self.status = Status.CONNECTED
        self.last_event_t: float | None = None
        self.last_poll_t: float | None = None

    @property
    def connected(self) -> bool:
        return self.status is Status.CONNECTED

    @property
    def done(self) -> bool:
        """Every step has been reached."""
        return self._next >= len(self.steps)

    def poll(self) -> OperatorInput:
        now = self.last_poll_t = self.clock()
        if self.status is Status.CLOSED:
            return zero_input(self.frame, now, False)
        actions: list[str] = []
        while self._next < len(self.steps) and self.steps[self._next].t <= now - self.t0:
            step = self.steps[self._next]
            self._next += 1
            self.last_event_t = now
            if step.twist is not None:
                self.twist = np.array(step.twist, float)
            self.status = Status.CONNECTED if step.connected else Status.DISCONNECTED
            if step.frame is not None:
                self.frame = step.frame
            if step.connected:
                actions += step.actions
                for a in step.actions:
                    if a == "frame_next":
                        self.frame = next_frame(self.frames, self.frame)
        if not self.connected:
            return zero_input(self.frame, now, False)
        return OperatorInput(self.twist, self.frame, tuple(actions), True, True, now)

    def close(self) -> None:
        self.status = Status.CLOSED

    def __enter__(self) -> ScriptedGamepad:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------- CLI


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m jaxview.hw.gamepad``: print the operator input (or, ``--raw``, SDL's events)."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m jaxview.hw.gamepad", description=main.__doc__)
    ap.add_argument("--mapping", help="YAML file with a gamepad mapping (its 'gamepad' section if any)")
    ap.add_argument("--device", help="device index, name substring or GUID (default: the first)")
    ap.add_argument("--raw", action="store_true", help="print raw joystick events to find axis/button numbers")
    ap.add_argument("--hz", type=float, default=20.0)
    ap.add_argument("--duration", type=float, default=60.0, help="s")
    args = ap.parse_args(argv)
    mapping = GamepadMapping.load_yaml(args.mapping) if args.mapping else GamepadMapping()
    device = int(args.device) if args.device and args.device.isdigit() else args.device
    try:
        pad = Gamepad(mapping, device)
    except GamepadError as exc:
        print(exc)
        return 1
    print(f"{pad.name}: {pad._joystick.get_numaxes()} axes, {pad._joystick.get_numbuttons()} buttons")
    t_end = time.monotonic() + args.duration
    with pad:
        while time.monotonic() < t_end:
            if args.raw:
                for e in pad._pg.event.get():
                    if e.type in (pad._pg.JOYAXISMOTION, pad._pg.JOYBUTTONDOWN, pad._pg.JOYHATMOTION):
                        print(pad._pg.event.event_name(e.type), e.dict)
            else:
                inp = pad.poll()
                print(f"{pad.status:12s} {inp.frame:6s} {np.round(inp.twist, 3)} {list(inp.actions)}")
            time.sleep(1.0 / args.hz)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
