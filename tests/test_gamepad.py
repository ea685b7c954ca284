"""The gamepad driver: the mapping layer on synthetic pygame events and axis values,
SDL's dummy driver without a joystick (in a subprocess, bounded time), a virtual SDL
joystick plugged in and out (SDL's own virtual-joystick driver, through ctypes), and
the scripted gamepad's timeline."""

import ctypes
import glob
import json
import math
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from jaxview.hw.gamepad import (
    ACTIONS,
    AxisBinding,
    Gamepad,
    GamepadMapping,
    GamepadMappingError,
    InputEvent,
    InputMapper,
    NoGamepadError,
    OperatorInput,
    ScriptedGamepad,
    Status,
    Trigger,
    apply_deadzone,
    clean_axis,
)

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
pygame = pytest.importorskip("pygame")

REST = [0.0, 0.0, -1.0, 0.0, 0.0, -1.0]  # Xbox: sticks centred, triggers (2, 5) released


def axes(**values) -> list[float]:
    """Xbox axes at rest with some set: lx=0, ly=1, lt=2, rx=3, ry=4, rt=5."""
    out = list(REST)
    for name, v in values.items():
        out[("lx", "ly", "lt", "rx", "ry", "rt").index(name)] = v
    return out


def down(button: int, instance_id: int = 0):
    return pygame.event.Event(pygame.JOYBUTTONDOWN, button=button, instance_id=instance_id, joy=instance_id)


def up(button: int, instance_id: int = 0):
    return pygame.event.Event(pygame.JOYBUTTONUP, button=button, instance_id=instance_id, joy=instance_id)


def hat(x: int, y: int, instance_id: int = 0):
    return pygame.event.Event(pygame.JOYHATMOTION, hat=0, value=(x, y), instance_id=instance_id, joy=instance_id)


def mapper(**changes) -> InputMapper:
    m = InputMapper(GamepadMapping.from_dict(changes) if changes else GamepadMapping())
    m.update(REST)  # sticks seen at rest: armed
    return m


# ------------------------------------------------------------------ mapping layer


def test_deadzone_scale_invert():
    assert apply_deadzone(0.05, 0.1) == 0.0 and apply_deadzone(1.0, 0.1) == 1.0
    assert apply_deadzone(-0.55, 0.1) == pytest.approx(-0.5)
    m = mapper()
    assert np.array_equal(m.update(axes(lx=0.08, ly=-0.1, rx=0.11)).twist, np.zeros(6))  # inside 0.12
    out = m.update(axes(ly=-1.0, lx=1.0))  # left stick full up-right
    assert out.twist == pytest.approx([0.10, -0.10, 0, 0, 0, 0])  # +vx forward (inverted y), -vy (right)
    out = m.update(axes(ly=-0.56))
    assert out.twist[0] == pytest.approx(0.10 * (0.56 - 0.12) / 0.88)
    out = m.update(axes(rt=1.0))  # RT full: up at 0.10 m/s; LT full: down
    assert out.twist == pytest.approx([0, 0, 0.10, 0, 0, 0])
    assert m.update(axes(lt=1.0)).twist[2] == pytest.approx(-0.10)
    assert m.update(axes(lt=1.0, rt=1.0)).twist[2] == 0.0
    assert m.update(axes(rx=-1.0, ry=-1.0)).twist == pytest.approx([0, 0, 0, 0, 0.5, 0.5])
    # a custom scale, no invert, a wider deadzone
    m = mapper(twist={"vx": {"scale": 0.3, "invert": False, "deadzone": 0.5}})
    assert m.update(axes(ly=0.4)).twist[0] == 0.0
    assert m.update(axes(ly=-1.0)).twist[0] == pytest.approx(-0.3)


def test_buttons_drive_roll_and_deadman_gates_twist():
    m = mapper()
    assert m.update(REST, [down(5)]).twist[3] == pytest.approx(0.5)  # RB held: +wx
    assert m.update(REST).twist[3] == pytest.approx(0.5)  # still held
    assert m.update(REST, [down(4)]).twist[3] == 0.0  # both: cancel
    assert m.update(REST, [up(5), up(4)]).twist[3] == 0.0
    m = mapper(deadman=1)  # B must be held
    out = m.update(axes(ly=-1.0))
    assert not out.enabled and np.array_equal(out.twist, np.zeros(6))
    out = m.update(axes(ly=-1.0), [down(1)])
    assert out.enabled and out.twist[0] == pytest.approx(0.10) and out.actions == ()
    assert not m.update(axes(ly=-1.0), [up(1)]).enabled


def test_actions_are_edge_triggered():
    m = mapper()
    assert m.update(REST, [down(7)]).actions == ("takeoff",)
    assert m.update(REST).actions == ()  # held: fires once
    assert m.update(REST, [down(7)]).actions == ()  # a repeated down while held fires nothing
    assert m.update(REST, [up(7)]).actions == ()
    assert m.update(REST, [down(7), up(7), down(6)]).actions == ("takeoff", "land")  # a tap inside one poll
    assert m.update(REST, [up(6), down(0), down(2)]).actions == ("select", "gripper")
    # the d-pad: right / left toggle, fired on entering the direction
    assert m.update(REST, [hat(1, 0)]).actions == ("toggle_next",)
    assert m.update(REST, [hat(1, 1)]).actions == ()  # still right (diagonal): nothing new
    assert m.update(REST, [hat(0, 0), hat(-1, 0)]).actions == ("toggle_prev",)
    # other joysticks' events are ignored by the Gamepad's decoder; unbound buttons fire nothing
    assert m.update(REST, [down(9)]).actions == ()


def test_frame_cycle():
    m = mapper()
    assert m.update(REST).frame == "drone"
    frames = [m.update(REST, [down(3), up(3)]).frame for _ in range(3)]
    assert frames == ["ee", "base", "drone"]  # not "viewer": a flight has no viewer rotation (a fault hunt)
    with pytest.raises(GamepadMappingError, match="frames"):
        mapper(frames=["base", "viewer"])
    m = mapper(frames=["base", "ee"], frame="ee")
    assert m.update(REST).frame == "ee" and m.update(REST, [down(3)]).frame == "base"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "x", None, 1e300])
def test_non_finite_axes_never_pass(bad):
    assert clean_axis(bad) in (0.0, 1.0)
    m = mapper()
    out = m.update([bad] * 6)
    assert np.all(np.isfinite(out.twist)) and np.all(np.abs(out.twist) <= [0.1, 0.1, 0.1, 0.5, 0.5, 0.5])
    assert np.array_equal(m.update([math.nan, math.nan]).twist, np.zeros(6))  # fewer axes than bound: 0
    out = m.update(axes(ly=-7.5, lx=1.0000305))  # out of range: clipped to full deflection
    assert out.twist[:2] == pytest.approx([0.10, -0.10])


def test_unplug_zeroes_twist_and_resets():
    m = mapper()
    assert m.update(axes(ly=-1.0), [down(5)]).twist[0] == pytest.approx(0.10)
    out = m.update(axes(ly=-1.0), [pygame.event.Event(pygame.JOYDEVICEREMOVED, instance_id=0)])
    assert not out.connected and not out.enabled and np.array_equal(out.twist, np.zeros(6))
    assert m.update(axes(ly=-1.0), [down(7)]).actions == ()  # nothing while disconnected
    # re-plugged with the stick still pushed: it moves nothing until seen at rest
    out = m.update(axes(ly=-1.0), [pygame.event.Event(pygame.JOYDEVICEADDED, device_index=0)])
    assert out.connected and np.array_equal(out.twist, np.zeros(6))
    assert m.update(axes(ly=-1.0)).twist[0] == 0.0
    assert m.update(REST).twist[0] == 0.0
    assert m.update(axes(ly=-1.0)).twist[0] == pytest.approx(0.10)
    assert m.update(REST).twist[3] == 0.0  # RB was released by the unplug


def test_trigger_reading_zero_before_first_report_moves_nothing():
    m = InputMapper()
    assert m.update([0.0] * 6).twist[2] == 0.0  # both triggers "half pressed" at 0: not armed
    assert m.update(axes(lt=0.0, rt=-1.0)).twist[2] == 0.0
    assert m.update(REST).twist[2] == 0.0
    assert m.update(axes(rt=1.0)).twist[2] == pytest.approx(0.10)


def test_mapping_validation_and_round_trip(tmp_path):
    m = GamepadMapping.xbox()
    assert GamepadMapping.from_dict(m.to_dict()) == m
    assert set(m.actions) == set(ACTIONS)
    bad = [
        ({"twist": {"vx": {"scale": 5.0}}}, "scale"),  # 5 m/s: above the 2 m/s bound
        ({"twist": {"vx": {"scale": math.nan}}}, "non-finite"),
        ({"twist": {"vx": {"axis": -1}}}, "axis"),
        ({"twist": {"vx": {"axis": 1.5}}}, "integer"),
        ({"twist": {"vx": {"invert": "yes"}}}, "invert"),
        ({"twist": {"vx": {"deadzone": 1.0}}}, "deadzone"),
        ({"twist": {"vq": {}}}, "unknown"),
        ({"twist": {"vx": {"axes": 1}}}, "unknown"),
        ({"actions": {"fly": 1}}, r"unknown key\(s\) \['fly'\]"),
        ({"actions": {"land": 7}}, "both"),  # Start is takeoff already
        ({"actions": {"land": "hat0:sideways"}}, "trigger"),
        ({"actions": {"land": True}}, "trigger"),
        ({"deadman": 5}, "both"),  # RB drives +wx
        ({"frame": "camera"}, "frame"),
        ({"frames": []}, "frames"),
        ({"speed": 1}, "unknown"),
        ([1, 2], "mapping"),
    ]
    for data, words in bad:
        with pytest.raises(GamepadMappingError, match=words):
            GamepadMapping.from_dict(data, source="test.yaml:gamepad")
    with pytest.raises(GamepadMappingError, match="test.yaml:gamepad.twist.vx"):
        GamepadMapping.from_dict({"twist": {"vx": {"axis": "one"}}}, source="test.yaml:gamepad")
    path = tmp_path / "pad.yaml"
    path.write_text("gamepad:\n  deadzone: 0.2\n  deadman: 1\n  twist: {wx: null}\n  actions: {land: [6, hat0:down]}\n")
    m = GamepadMapping.load_yaml(path)
    assert m.deadman == Trigger(button=1) and m.twist["wx"] == AxisBinding()
    assert m.twist["vx"].deadzone == 0.2 and m.actions["land"] == (Trigger(button=6), Trigger(hat=0, direction="down"))
    mp = InputMapper(m)
    assert mp.update(REST, [hat(0, -1)]).actions == ("land",)


def test_operator_input_messages():
    out = OperatorInput([0.1, 0, 0, 0, 0, 0.5], "ee", ("toggle_prev", "gripper", "frame_next", "takeoff"))
    assert out.to_teleop_messages() == [
        {"twist": [0.1, 0, 0, 0, 0, 0.5], "frame": "ee"},
        {"toggle": -1},
        {"gripper": "toggle"},
        {"takeoff": True},
    ]
    with pytest.raises(ValueError):
        OperatorInput([0, 0, math.nan, 0, 0, 0])
    with pytest.raises(ValueError):
        out.twist[0] = 1.0  # read-only


def test_udp_twists_beyond_the_gamepads_bounds_are_refused():
    """Fault: a UDP twist had no magnitude limit: {"twist": [1e6, 0, 0, 0, 0, 0]} moved the
    arm's goal 10 km in one 0.01 s tick (1e300: 1e298 m, for good). Now refused (counted) beyond
    the gamepad's own full-deflection bounds, which every gamepad twist stays within."""
    import socket

    from jaxview.hw.gamepad import MAX_SCALE
    from jaxview.hw.teleop_udp import MAX_ANGULAR_RADPS, MAX_LINEAR_MPS, UdpOperator, parse_message

    assert (MAX_LINEAR_MPS, MAX_ANGULAR_RADPS) == (MAX_SCALE["v"], MAX_SCALE["w"])
    v, w = MAX_LINEAR_MPS, MAX_ANGULAR_RADPS
    for twist in ([1e6, 0, 0, 0, 0, 0], [1e300, 0, 0, 0, 0, 0], [0, -v * 1.01, 0, 0, 0, 0], [0, 0, 0, 0, 0, w + 0.1]):
        assert parse_message(json.dumps({"twist": twist, "select": True}).encode()) is None, twist
    # a land bundled with a refused twist (or frame) still lands: found by a review of the bound
    assert parse_message(b'{"twist": [2.5, 0, 0, 0, 0, 0], "land": true, "select": true}') == (None, None, ["land"])
    assert parse_message(b'{"twist": [0, 0, 0, 0, 0, 0], "frame": "moon", "land": true}') == (None, None, ["land"])
    full = OperatorInput([v, -v, v, w, -w, w], "drone")  # a mapping at its largest scales, sticks full
    parsed = parse_message(json.dumps(full.to_teleop_messages()[0]).encode())
    assert parsed is not None and parsed[0].tolist() == [v, -v, v, w, -w, w]
    op = UdpOperator(0)  # loopback, an ephemeral port
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto(b'{"twist": [1e6, 0, 0, 0, 0, 0]}', ("127.0.0.1", op.port))
        tx.sendto(b'{"twist": [0.1, 0, 0, 0, 0, 0.2]}', ("127.0.0.1", op.port))
        deadline = time.monotonic() + 2.0
        while op.twist[0] == 0 and time.monotonic() < deadline:
            op.poll()
            time.sleep(0.005)
        assert op.twist.tolist() == [0.1, 0, 0, 0, 0, 0.2] and op.rejected == 1
    finally:
        op.close()
        tx.close()


def test_input_events_without_pygame():
    m = InputMapper()
    m.update(REST)
    assert m.update(REST, [InputEvent("button", 0, True)]).actions == ("select",)
    assert m.update(REST, [InputEvent("hat", 0, (1, 0))]).actions == ("toggle_next",)
    assert not m.update(REST, [InputEvent("removed")]).connected


# ------------------------------------------------------------------ SDL


NO_PAD_SCRIPT = textwrap.dedent(
    """
    import json, os, time
    t0 = time.monotonic()
    from jaxview.hw.gamepad import Gamepad, NoGamepadError
    out = {}
    try:
        Gamepad()
        out["raised"] = None
    except NoGamepadError as exc:
        out["raised"] = str(exc)
    try:
        Gamepad(device="no such pad 7f3a")
    except NoGamepadError as exc:
        out["unmatched"] = str(exc)
    pad = Gamepad(require=False, clock=lambda: 12.5)
    inp = pad.poll()
    out.update(status=str(pad.status), connected=pad.connected, twist=inp.twist.tolist(), t=inp.t,
               last_poll=pad.last_poll_t, env=[os.environ["SDL_VIDEODRIVER"], os.environ["SDL_AUDIODRIVER"]])
    pad.close()
    out["closed"] = str(pad.status)
    import pygame
    out["count"] = (pygame.joystick.init(), pygame.joystick.get_count())[1]
    out["elapsed"] = time.monotonic() - t0
    print(json.dumps(out))
    """
)


def test_no_gamepad_starts_cleanly_in_bounded_time():
    env = {k: v for k, v in os.environ.items() if not k.startswith("SDL_")}
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", NO_PAD_SCRIPT], capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert time.monotonic() - t0 < 30 and out["elapsed"] < 10
    assert out["env"] == ["dummy", "dummy"]
    assert "no gamepad matching 'no such pad 7f3a'" in out["unmatched"]
    if out["count"]:
        pytest.skip(f"a joystick is attached ({out['count']}): the no-joystick half is not checked")
    assert out["raised"] == "no gamepad: SDL sees 0 joystick(s)"
    assert out["status"] == "no gamepad" and out["connected"] is False and out["twist"] == [0.0] * 6
    assert out["t"] == 12.5 and out["last_poll"] == 12.5 and out["closed"] == "closed"


class VirtualPad:
    """An Xbox-shaped joystick (6 axes, 11 buttons, 1 hat) from SDL's virtual driver."""

    def __init__(self):
        libs = glob.glob(os.path.join(os.path.dirname(pygame.__file__), "..", "pygame.libs", "libSDL2-*.so*"))
        if not libs:
            pytest.skip("no bundled libSDL2 to attach a virtual joystick to")
        sdl = self.sdl = ctypes.CDLL(libs[0])
        sdl.SDL_JoystickAttachVirtual.argtypes = [ctypes.c_int] * 4
        sdl.SDL_JoystickOpen.restype = ctypes.c_void_p
        sdl.SDL_JoystickSetVirtualAxis.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int16]
        sdl.SDL_JoystickSetVirtualButton.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint8]
        sdl.SDL_JoystickSetVirtualHat.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint8]
        sdl.SDL_JoystickClose.argtypes = [ctypes.c_void_p]
        self.index, self.handle = None, None

    def attach(self):
        self.index = self.sdl.SDL_JoystickAttachVirtual(1, 6, 11, 1)  # SDL_JOYSTICK_TYPE_GAMECONTROLLER
        assert self.index >= 0
        self.handle = self.sdl.SDL_JoystickOpen(self.index)
        for axis, value in enumerate(REST):  # SDL's virtual controller rests axes 4, 5 at -1: Xbox rest instead
            self.axis(axis, value)

    def axis(self, axis: int, value: float):
        self.sdl.SDL_JoystickSetVirtualAxis(self.handle, axis, max(-32768, min(32767, round(value * 32768))))

    def button(self, button: int, pressed: bool):
        self.sdl.SDL_JoystickSetVirtualButton(self.handle, button, int(pressed))

    def detach(self):
        self.sdl.SDL_JoystickClose(self.handle)
        self.sdl.SDL_JoystickDetachVirtual(self.index)


def test_virtual_joystick_plug_unplug_replug():
    now = [100.0]
    pad = Gamepad(device="virtual", require=False, clock=lambda: now[0])  # only SDL's virtual pads match
    try:
        assert pad.status is Status.NO_GAMEPAD and not pad.poll().connected
        vp = VirtualPad()
        vp.attach()
        now[0] = 101.0
        assert pad.poll().connected and pad.status is Status.CONNECTED and "Virtual" in pad.name
        vp.axis(1, -1.0)
        vp.button(7, True)
        out = pad.poll()
        assert out.twist == pytest.approx([0.10, 0, 0, 0, 0, 0]) and out.actions == ("takeoff",)
        assert pad.last_event_t == 101.0
        assert pad.poll().actions == ()  # Start still held
        now[0] = 102.0
        vp.detach()
        out = pad.poll()
        assert not out.connected and pad.status is Status.DISCONNECTED and out.twist.tolist() == [0.0] * 6
        assert pad.last_event_t == 102.0 and pad.last_poll_t == 102.0
        vp.attach()  # plugged back in with the right stick pushed up: it moves nothing until released
        vp.axis(4, -1.0)
        out = pad.poll()
        assert out.connected and out.twist.tolist() == [0.0] * 6
        vp.axis(4, 0.0)
        assert pad.poll().twist.tolist() == [0.0] * 6
        vp.axis(4, -1.0)
        assert pad.poll().twist == pytest.approx([0, 0, 0, 0, 0.5, 0])
        vp.detach()
    finally:
        pad.close()
    assert pad.status is Status.CLOSED and not pad.poll().connected


def test_gamepad_require_raises_for_missing_device():
    with pytest.raises(NoGamepadError, match="no gamepad matching"):
        Gamepad(device="no such pad 7f3a")


# ------------------------------------------------------------------ scripted


def test_scripted_gamepad_timeline():
    now = [50.0]
    pad = ScriptedGamepad(
        [
            (0.0, [0, 0, 0, 0, 0, 0], ["takeoff"]),
            (1.0, [0.1, 0, 0, 0, 0, 0]),
            {"t": 2.0, "twist": [0, 0, 0.05, 0, 0, 0], "actions": ["gripper", "toggle_next"]},
            {"t": 2.5, "actions": ["frame_next"]},
            {"t": 3.0, "connected": False},
            {"t": 4.0, "twist": [0, 0, 0, 0, 0, 0.2], "frame": "base", "actions": "land"},
        ],
        clock=lambda: now[0],
    )
    seen = []
    for t in (0.0, 0.5, 1.0, 1.5, 2.7, 3.5, 4.0, 9.0):
        now[0] = 50.0 + t
        out = pad.poll()
        seen.append((t, out.twist.tolist(), out.actions, out.frame, out.connected))
    assert seen == [
        (0.0, [0.0] * 6, ("takeoff",), "drone", True),
        (0.5, [0.0] * 6, (), "drone", True),
        (1.0, [0.1, 0, 0, 0, 0, 0], (), "drone", True),
        (1.5, [0.1, 0, 0, 0, 0, 0], (), "drone", True),
        (2.7, [0, 0, 0.05, 0, 0, 0], ("gripper", "toggle_next", "frame_next"), "ee", True),  # both steps fire
        (3.5, [0.0] * 6, (), "ee", False),
        (4.0, [0, 0, 0, 0, 0, 0.2], ("land",), "base", True),
        (9.0, [0, 0, 0, 0, 0, 0.2], (), "base", True),  # the last twist holds
    ]
    assert pad.done and pad.last_event_t == 54.0 and pad.last_poll_t == 59.0
    pad.restart()
    assert not pad.done and pad.poll().actions == ("takeoff",)
    pad.close()
    assert pad.status is Status.CLOSED and not pad.poll().connected
    for bad, words in [
        ([(1.0, [0] * 6), (0.5, [0] * 6)], "non-decreasing"),
        ([(0.0, [0] * 5)], "6 numbers"),
        ([(0.0, [math.nan] * 6)], "non-finite"),
        ([(0.0, [0] * 6, ["jump"])], "unknown action"),
        ([{"t": 0, "frame": "camera"}], "frame"),
        ([{"t": -1}], "'t'"),
    ]:
        with pytest.raises(ValueError, match=words):
            ScriptedGamepad(bad)
