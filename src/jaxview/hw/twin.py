"""Simulated twins of every hardware driver, for ``python -m jaxview.hw.run --sim``.

The run goes through the same code path as a flight: djitellopy talks the SDK's
UDP protocol to a `StandInTello` on this host that flies a
`jaxview.sim.drone.SimulatedTello` (the simulator's drone model, through the
same rc calibration) and streams its pose as mocap datagrams into the same
`UdpPoseReceiver`; the arm is a dry-run backend on the MuJoCo model; the
operator is a scripted gamepad. Only the addresses differ: the stand-in listens
on 127.0.0.1 at a free port, and the djitellopy client is pointed at it.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class Twins:
    """The simulated drivers, and the stand-in drone (its log is the flight record)."""

    tello: object
    mocap: object
    franka: object | None
    operator: object | None
    stand_in: object
    video: object | None = None

    def close(self) -> None:
        for part in (self.mocap, self.franka):
            close = getattr(part, "close", None)
            if close is not None:
                close()
        self.stand_in.stop()


def simulated_twins(scene, cfg, hw, seed: int = 0, stand_in_options: dict | None = None) -> Twins:
    """Start the stand-in drone and build the drivers the run script would build.
    ``stand_in_options`` go to `StandInTello` (faults to inject: ``silent_after``, ...)."""
    from jaxview.hw.closing import closed_on_error
    from jaxview.hw.fake_tello import StandInTello
    from jaxview.hw.gating import scene_gate
    from jaxview.hw.mocap import UdpPoseReceiver
    from jaxview.hw.tello import TelloDriver
    from jaxview.sim.drone import SimulatedTello, TelloParams

    drone = SimulatedTello(np.asarray(scene.drone_start, float), TelloParams.from_config(cfg), seed=seed)
    options = {
        "video": _pattern_video(hw) if hw.tello.video else None,
        "flying": not hw.takeoff,  # --no-takeoff: the drone is already in the air
        **(stand_in_options or {}),
    }
    silent_mocap = "mocap_to" in options and options.pop("mocap_to") is None
    with closed_on_error() as keep:  # a part that fails to start: the ones before it are closed
        stand_in = keep(StandInTello("127.0.0.1", 0, dynamics=drone, **options))
        # only the stand-in's own datagrams are poses: the receiver's configured peer
        mocap = keep(UdpPoseReceiver(0, "127.0.0.1", peer=stand_in.out_address, gate=scene_gate(scene)))
        stand_in.mocap_to = None if silent_mocap else ("127.0.0.1", mocap.port)
        stand_in.start()
        tello = keep(TelloDriver("127.0.0.1", hw.tello.response_timeout_s, port=stand_in.port))
        franka = keep(_dry_run_arm(scene, hw))
        return Twins(tello, mocap, franka, _scripted_operator(hw), stand_in)


def _pattern_video(hw):
    """The stand-in's camera: a small H.264 test pattern to the client's video port."""
    from jaxview.hw.pattern_stream import PatternStreamer

    return lambda host, port: PatternStreamer(host, port, width=320, height=240, fps=30)


def _dry_run_arm(scene, hw):
    """The arm on its MuJoCo model, behind the same target gate as the real one."""
    from jaxview.arm import Arm
    from jaxview.hw.franka import DryRunArm, JointTargetGate

    arm = Arm(scene.arm_model)
    return DryRunArm(scene.q0, arm, JointTargetGate.for_arm(arm))


# The scripted operator of a simulated run: nudge the gripper, look at the alternates, pick one.
SCRIPT = (
    (0.5, [0.03, 0.0, 0.0, 0.0, 0.0, 0.0]),
    (2.0, [0.0, 0.03, 0.0, 0.0, 0.0, 0.0], ["toggle_next"]),
    (3.5, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], ["select"]),
)


def _scripted_operator(hw, script=SCRIPT):
    from jaxview.hw.gamepad import ScriptedGamepad

    return ScriptedGamepad(script, frame="base")
