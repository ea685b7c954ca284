"""The hardware run script: the planner flying a Tello around a Franka, failing safe.

    python -m jaxview.hw.run --config lab.yaml            # a flight (see jaxview.hw.config)
    python -m jaxview.hw.run --sim --duration 5           # every driver as its simulated twin
    python -m jaxview.hw.run --scene panel_workspace --tello 192.168.10.1 \\
        --mocap-port 5005 --franka 172.16.0.2:5006 --teleop-port 5007   # the first release's flags

The loop, its threads and the failsafes are `jaxview.hw.flight.HardwareRun`;
this module builds the drivers a hardware YAML names (`build_drivers`) or their
simulated twins (`jaxview.hw.twin`), runs, and prints the run's summary as JSON.
Any failure, Ctrl-C or the end of ``--duration``: hover, then land. Exit status:
0 after an acknowledged landing, 1 when the landing was not acknowledged, 2 for
a bad configuration, 3 when the preflight refused to take off, 4 after an
acknowledged landing whose ``--flight-log`` could not be written (a full disk:
the summary is still printed), 5 after an acknowledged landing that an error
stopped (a driver's, e.g. a take-off never acknowledged) and 130 after one that
Ctrl-C, SIGTERM or SIGHUP stopped; the summary (JSON, with ``error``) is printed
in both.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys

from jaxview.hw.closing import close_parts, closed_on_error
from jaxview.hw.flight import HardwareRun, PreflightError
from jaxview.hw.logs import nonblocking_logging

__all__ = ["HardwareRun", "build_drivers", "main"]
log = logging.getLogger("jaxview.hw")


@dataclasses.dataclass
class Drivers:
    tello: object
    mocap: object
    franka: object | None = None
    operator: object | None = None
    video: object | None = None
    stand_in: object | None = None  # --sim only
    parts: tuple = ()

    def close(self) -> None:
        close_parts((self.mocap, self.franka, self.operator, *self.parts, self.tello))  # the run closed the Tello
        if self.stand_in is not None:
            self.stand_in.stop()


def build_drivers(hw, scene) -> Drivers:
    """The real drivers the hardware config names; if one fails to start, those built before
    it are closed before the error goes on (`closed_on_error`)."""
    with closed_on_error() as keep:
        return _build_drivers(hw, scene, keep)


def _build_drivers(hw, scene, keep) -> Drivers:
    from jaxview.arm import Arm
    from jaxview.hw import franka as fr
    from jaxview.hw.gating import scene_gate
    from jaxview.hw.tello import TelloDriver

    port = None if hw.tello.port == 8889 else hw.tello.port
    tello = keep(TelloDriver(hw.tello.host, hw.tello.response_timeout_s, port=port))
    if hw.mocap.kind == "natnet":
        from jaxview.hw.natnet import NatNetPoseReceiver, load_calibration

        if not hw.mocap.server or not hw.mocap.calibration:
            raise ValueError(
                "mocap: kind natnet needs the server's address (mocap.server) and a calibration file "
                "(mocap.calibration: Motive streams Y-up by default, the planner needs the arm's base frame)"
            )
        calibration = load_calibration(hw.mocap.calibration)
        mocap = NatNetPoseReceiver(  # the receiver is kept below, with the UDP one
            hw.mocap.server,
            hw.mocap.rigid_body,
            calibration=calibration,
            local_ip=hw.mocap.host,
            gate=scene_gate(scene),
        )
    else:
        from jaxview.hw.mocap import UdpPoseReceiver

        mocap = UdpPoseReceiver(hw.mocap.port, hw.mocap.host, peer=hw.mocap.peer, gate=scene_gate(scene))
    keep(mocap)
    arm = Arm(scene.arm_model)
    gate = fr.JointTargetGate.for_arm(arm)
    franka = None
    if hw.franka.kind == "bridge":
        franka = fr.FrankaBridge(
            (hw.franka.host, hw.franka.port), hw.franka.listen_port, gate=gate, peer=hw.franka.host
        )
    elif hw.franka.kind == "libfranka":
        franka = fr.FrankyArm(hw.franka.host, gate)
    elif hw.franka.kind == "dry_run":
        franka = fr.DryRunArm(scene.q0, arm, gate)
    keep(franka)
    operator = None
    if hw.operator.kind == "udp":
        from jaxview.hw.teleop_udp import UdpOperator

        operator = UdpOperator(hw.operator.port, heartbeat_s=hw.operator.heartbeat_s)
    elif hw.operator.kind == "gamepad":
        from jaxview.hw.gamepad import Gamepad, GamepadMapping

        mapping = GamepadMapping.from_dict(hw.operator.mapping) if hw.operator.mapping else None
        operator = Gamepad(mapping, require=False)
    keep(operator)
    return Drivers(tello, mocap, franka, operator)


def simulated_drivers(hw, scene, cfg) -> Drivers:
    from jaxview.hw.twin import simulated_twins

    twins = simulated_twins(scene, cfg, hw)
    return Drivers(twins.tello, twins.mocap, twins.franka, twins.operator, stand_in=twins.stand_in)


def open_recording(args):
    """The rerun recording of a flight (``--save``, ``--spawn``, ``--connect``), with the
    operator's layout, or None when none was asked for."""
    if not (args.save or args.spawn or args.connect):
        return None
    from jaxview import viz

    return viz.recording(
        save=args.save, spawn=args.spawn, connect=args.connect, blueprint=viz.operator_blueprint(timeline="time")
    )


def attach_video(drivers: Drivers, rec) -> None:
    """The Tello's camera (to ``rec`` as ``drone/camera/image``, when there is one)."""
    from jaxview.hw.video import RerunSink, TelloVideo

    sinks = [] if rec is None else [RerunSink(rec, timeline="time")]
    drivers.video = TelloVideo(drivers.tello.tello, sinks=sinks)


def parse_args(argv):
    ap = argparse.ArgumentParser(
        prog="python -m jaxview.hw.run", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--config", help="hardware YAML (addresses, ports, transforms, rc calibration, failsafes)")
    ap.add_argument("--sim", action="store_true", help="every driver as its simulated twin, same code path")
    ap.add_argument("--scene", help="scene YAML or bundled scene name (overrides the config)")
    ap.add_argument("--duration", type=float, help="seconds before landing (overrides the config)")
    ap.add_argument("--restarts", type=int, help="global-search restarts per call")
    ap.add_argument("--no-takeoff", action="store_true", help="the drone is already flying (it still lands)")
    ap.add_argument("--video", action="store_true", help="stream the Tello's camera (to --save)")
    ap.add_argument("--save", help="rerun recording of the flight (.rrd): the operator's views and the camera")
    ap.add_argument("--spawn", action="store_true", help="stream the flight to a new rerun viewer")
    ap.add_argument("--connect", help="stream the flight to a running rerun viewer (PORT or HOST:PORT)")
    ap.add_argument("--flight-log", help="npz of every control tick (t, rc, drone, command) for jaxview characterize")
    ap.add_argument("--force", action="store_true", help="replace an existing --flight-log or --save file")
    legacy = ap.add_argument_group("the first release's flags (override the config)")
    legacy.add_argument("--tello", help="the Tello's address")
    legacy.add_argument("--mocap-port", type=int)
    legacy.add_argument("--franka", help="host:port of the Franka UDP bridge")
    legacy.add_argument("--franka-listen", type=int)
    legacy.add_argument("--teleop-port", type=int)
    return ap.parse_args(argv)


def config_from_args(args):
    """The hardware config: the YAML (or defaults) with the command line's overrides."""
    from jaxview.hw.config import HardwareConfig, load_hardware_config

    hw = HardwareConfig() if args.config is None else load_hardware_config(args.config)  # "": refused
    top = {k: v for k, v in (("scene", args.scene), ("duration_s", args.duration), ("restarts", args.restarts))}
    hw = hw.replace(**{k: v for k, v in top.items() if v is not None})
    if args.no_takeoff:
        hw = hw.replace(takeoff=False)
    if args.tello or args.video:
        hw = hw.replace(
            tello=dataclasses.replace(hw.tello, host=args.tello or hw.tello.host, video=hw.tello.video or args.video)
        )
    if args.mocap_port is not None:
        hw = hw.replace(mocap=dataclasses.replace(hw.mocap, kind="udp", port=args.mocap_port))
    if args.franka:
        host, port = args.franka.rsplit(":", 1)
        listen = args.franka_listen if args.franka_listen is not None else hw.franka.listen_port
        hw = hw.replace(
            franka=dataclasses.replace(hw.franka, kind="bridge", host=host, port=int(port), listen_port=listen)
        )
    if args.teleop_port is not None:
        hw = hw.replace(operator=dataclasses.replace(hw.operator, kind="udp", port=args.teleop_port))
    if args.sim:
        hw = hw.replace(franka=dataclasses.replace(hw.franka, kind="dry_run"))
    return hw.checked("the command line")  # the overrides pass the YAML's checks too


def main(argv=None, restore_logging: bool = True) -> int:
    """The script (``argv`` as on the command line). ``restore_logging=False`` (the script's own
    entry point, a process that ends after it) leaves its non-blocking log queue in place."""
    args = parse_args(argv)
    # a stderr nobody reads must not stall the flight's threads or its landing
    with nonblocking_logging(sys.stderr, logging.INFO, restore=restore_logging) as log_queue:
        logging.getLogger("djitellopy").setLevel(logging.WARNING)  # after its import: it logs every rc command
        return _main(args, log_queue)


def _main(args, log_queue) -> int:
    os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    from jaxview import xla_flags

    xla_flags.configure()
    import jaxview as jv

    try:
        if args.flight_log:
            from jaxview.outputs import check_new

            check_new(args.flight_log, args.force)
        hw = config_from_args(args)
        scene = jv.load_scene(hw.scene)
        cfg = jv.Config.for_scene(scene).replace(
            rc_per_mps_h=hw.rc.per_mps_h, rc_per_mps_v=hw.rc.per_mps_v, rc_per_radps=hw.rc.per_radps
        )
        drivers = simulated_drivers(hw, scene, cfg) if args.sim else build_drivers(hw, scene)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rec = logger = None
    try:
        rec = open_recording(args)
        if hw.tello.video:
            attach_video(drivers, rec)
        run = HardwareRun(
            scene,
            drivers.tello,
            drivers.mocap,
            drivers.franka,
            drivers.operator,
            cfg,
            hw.safety,
            takeoff=hw.takeoff,
            restarts=hw.restarts,
            video=drivers.video,
            flight_log=bool(args.flight_log),
        )
        if rec is not None:
            from jaxview import viz

            logger = viz.RunLogger(rec, run.pilot.planner, timeline="time", drop_when_full=True)
            run.logger = logger
        log_saved, stopped = True, 0
        try:
            result = run.run(hw.duration_s)
        except PreflightError as exc:
            print(f"preflight refused: {exc}", file=sys.stderr)
            return 3
        except KeyboardInterrupt:  # Ctrl-C, SIGTERM, SIGHUP: the run has landed; its summary still counts
            stopped, result = 130, {**run.summary(), "error": "stopped by a signal"}
        except Exception as exc:  # a driver error (e.g. a take-off never acknowledged), after the landing
            print(f"the flight stopped on an error: {type(exc).__name__}: {exc}", file=sys.stderr)
            stopped, result = 5, {**run.summary(), "error": f"{type(exc).__name__}: {exc}"}
        finally:
            if args.flight_log:
                log_saved = save_flight_log(run, args.flight_log, args.force)
    finally:
        drivers.close()
    result["log_records_dropped"] = log_queue.dropped  # lost to a stderr that was not read
    print(json.dumps(result))
    if not result["landed"]:
        return 1
    return stopped or (0 if log_saved else 4)


def save_flight_log(run, path, force: bool) -> bool:
    """Write the run's flight log after the landing; on failure (a full disk, an existing
    file) say so on stderr and return False instead of raising, so that neither the
    landing's outcome nor the summary is lost."""
    try:
        run.save_flight_log(path, force)
    except Exception as exc:  # OSError, OutputError: after the landing, nothing to fail safe
        print(f"error: the flight log was not written to {path}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return False
    return True


if __name__ == "__main__":
    import faulthandler

    faulthandler.enable()  # a crash in native code prints every thread's stack (the landing cannot run then)
    raise SystemExit(main(restore_logging=False))
