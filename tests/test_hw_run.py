"""The hardware run script end to end against its simulated twins, the hardware YAML,
and the rc calibration (``jaxview characterize --rc``)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from helpers import ROOT
from jaxview.config import PDGains
from jaxview.hw.config import HardwareConfig, HardwareConfigError, load_hardware_config
from jaxview.sim.characterize import MAX_RC_LOG_ROWS, fit_rc_scale, rc_step_log

# one worker flies every Tello test: djitellopy binds the fixed UDP ports 8890 and 11111
pytestmark = pytest.mark.xdist_group("tello")


def test_sim_run_flies_every_twin_and_exits_0_after_landing(tmp_path, capsys, caplog):
    """``python -m jaxview.hw.run --sim`` (in-process: djitellopy's UDP ports are process-wide)."""
    import logging

    from jaxview.hw.run import main

    caplog.set_level(logging.INFO, logger="jaxview.hw")

    log, rrd = tmp_path / "flight.npz", tmp_path / "camera.rrd"
    code = main(
        ["--sim", "--duration", "5", "--restarts", "32", "--video", "--save", str(rrd), "--flight-log", str(log)]
    )
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and result["landed"] and result["reason"] == "duration reached" and not result["faults"]
    assert result["plan"] > 300 and result["search"] >= 10 and result["rc_rejected"] == 0
    assert result["moving"] > 0  # the scripted operator selected an alternate and the drone flew there
    # the log says where it flew (the highlighted alternate, or the next one when that is the drone's view)
    assert [r.message for r in caplog.records if r.message.startswith("select:") and "flying to" in r.message]
    assert result["arm_refusals"] == {}  # the IK's targets all passed the dry-run arm's gate
    assert result["log_records_dropped"] == 0  # every record went through the non-blocking queue
    with np.load(log) as npz:
        t, rc, drone, command, mode = (npz[k] for k in ("t", "rc", "drone", "command", "mode"))
    assert len(t) > 400 and rc.shape == drone.shape == command.shape == (len(t), 4) and np.all(np.diff(t) > 0)
    assert np.abs(rc).max() <= 100 and np.abs(rc).sum() > 0
    # the move to the alternate is marked (characterize leaves it out of Delta-p), the tracking too
    assert mode.shape == t.shape and set(np.unique(mode)) >= {0, 1} and set(np.unique(mode)) <= {0, 1, 2}
    # the recording holds the decoded camera frames of the stand-in's H.264 test pattern
    printed = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "print", "--verbose", str(rrd)], capture_output=True, text=True
    )
    assert printed.returncode == 0 and "drone/camera/image" in printed.stdout


def test_bad_hardware_yaml_is_refused_with_the_field(tmp_path):
    cases = {
        "tello: {port: 70000}": "port",
        "tello: {hots: 1.2.3.4}": "unknown field",
        "safety: {command_hover_s: .nan}": "command_hover_s",
        "safety: {command_hover_s: 2.0}": "below its land",
        "mocap: {kind: vicon}": "kind",
        "takeoff: yes please": "takeoff",
        "rc: {per_mps_h: -3}": "per_mps_h",
        "- a list": "mapping",
        "restarts: 1e9": "restarts",
        "operator: {heartbeat_s: 0}": "heartbeat_s",
        "operator: {heartbeat_s: 60}": "heartbeat_s",
    }
    for text, field in cases.items():
        path = tmp_path / "hw.yaml"
        path.write_text(text)
        with pytest.raises(HardwareConfigError, match=field):
            load_hardware_config(path)
    with pytest.raises(HardwareConfigError, match="not found"):
        load_hardware_config(tmp_path / "missing.yaml")
    (tmp_path / "hb.yaml").write_text("operator: {kind: udp, heartbeat_s: 0.5}\n")
    assert load_hardware_config(tmp_path / "hb.yaml").operator.heartbeat_s == 0.5
    # a file named after a section is read as a whole config, not as that section
    (tmp_path / "franka").write_text("restarts: 64\n")
    assert load_hardware_config(tmp_path / "franka").restarts == 64


def test_a_run_an_error_stopped_prints_its_summary_and_exits_5(monkeypatch, capsys):
    """A driver error after take-off (here the take-off never acknowledged) lands, and the
    script still prints the summary, with the error, and exits 5; it had let the exception
    out after the landing, with Python's exit status 1, "landing not acknowledged" (a fault hunt)."""
    from jaxview.hw import fake_tello, tello
    from jaxview.hw.run import main

    answer = fake_tello.StandInTello.answer
    monkeypatch.setattr(
        fake_tello.StandInTello, "answer", lambda self, cmd: None if cmd == "takeoff" else answer(self, cmd)
    )
    monkeypatch.setattr(tello, "TAKEOFF_TIMEOUT_S", 0.5)
    code = main(["--sim", "--duration", "3", "--restarts", "32"])
    out, err = capsys.readouterr()
    result = json.loads(out.strip().splitlines()[-1])
    assert code == 5 and result["landed"] and "TakeoffFailed" in result["error"] and "no acknowledgement" in err


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["--duration", "nan"], "duration_s"),
        (["--duration", "inf"], "duration_s"),
        (["--duration", "-5"], "duration_s"),
        (["--restarts", "0"], "restarts"),
        (["--mocap-port", "70000"], "port"),
        (["--franka", "10.0.0.2:0"], "port"),
    ],
)
def test_command_line_overrides_are_checked_like_the_yaml(argv, field):
    """The script's flags override the YAML through the same checks: a NaN duration would
    never end the flight, 0 restarts or port 70000 would fail mid-start-up with a traceback."""
    from jaxview.hw.run import config_from_args, main, parse_args

    with pytest.raises(HardwareConfigError, match=field):
        config_from_args(parse_args(argv))
    assert main(["--sim", *argv]) == 2  # refused before any driver starts


def test_bundled_lab_yaml_loads_with_its_calibration():
    from jaxview.hw.gamepad import GamepadMapping
    from jaxview.hw.natnet import load_calibration

    hw = load_hardware_config(ROOT / "examples" / "hw" / "lab.yaml")
    assert hw.mocap.kind == "natnet" and hw.franka.kind == "libfranka" and hw.operator.kind == "gamepad"
    assert hw.safety.drone_silent_s == 0.5 and hw.rc.per_mps_h == 100.0
    cal = load_calibration(hw.mocap.calibration)  # relative to the YAML, and Motive's Y-up turned Z-up
    np.testing.assert_allclose(cal.pose([0, 1.0, 0], [0, 0, 0, 1])[:3], [0, 0, 1.0], atol=1e-12)
    assert GamepadMapping.from_dict(hw.operator.mapping).twist["vx"].deadzone == 0.15
    assert HardwareConfig() == HardwareConfig.from_dict({})


@pytest.mark.parametrize("scales", [(100.0, 100.0, 50.0), (80.0, 130.0, 35.0)])
def test_rc_calibration_is_recovered_from_a_step_log(scales):
    """The reference driver's mapping and a miscalibrated drone, each flown as rc steps with the
    simulated Tello's wobble on top: the fit recovers the scale the drone really has."""
    gains = PDGains(rc_per_mps_h=scales[0], rc_per_mps_v=scales[1], rc_per_radps=scales[2])
    log = rc_step_log(40.0, gains, seed=3)
    fit = fit_rc_scale(log["t"], log["rc"], log["drone"])
    np.testing.assert_allclose([fit["rc_per_mps_h"], fit["rc_per_mps_v"], fit["rc_per_radps"]], scales, rtol=0.05)
    assert abs(fit["lag_s"] - 0.25) <= 0.05  # the simulated drone's response lag


def test_rc_calibration_refuses_a_log_that_shows_nothing():
    t = np.arange(500) / 120.0
    with pytest.raises(ValueError, match="moving"):
        fit_rc_scale(t, np.tile([20.0, 0, 10, 5], (500, 1)), np.tile([0, 0, 1.0, 0], (500, 1)))
    with pytest.raises(ValueError, match="finite"):
        fit_rc_scale(t, np.full((500, 4), np.nan), np.zeros((500, 4)))
    # found by a fault hunt: time stamps in nanoseconds fitted 1e11 rc per m/s, which the hardware YAML took
    log = rc_step_log(10.0, PDGains(), seed=0)
    with pytest.raises(ValueError, match="in seconds"):
        fit_rc_scale(log["t"] * 1e9, log["rc"], log["drone"])
    rows = MAX_RC_LOG_ROWS + 1  # refused at once (was a Python loop over every row for each of 39 lags)
    with pytest.raises(ValueError, match="more than the 360000"):
        fit_rc_scale(np.arange(rows) / 120.0, np.zeros((rows, 4)), np.zeros((rows, 4)))
    from jaxview.hw.config import HardwareConfig, HardwareConfigError

    with pytest.raises(HardwareConfigError, match="per_mps_h"):
        HardwareConfig.from_dict({"rc": {"per_mps_h": 1.0e11}}, "lab.yaml")
    assert HardwareConfig.from_dict({"rc": {"per_mps_h": 90.0}}, "lab.yaml").rc.per_mps_h == 90.0


def test_characterize_rc_cli(tmp_path):
    from jaxview.cli import main

    log = rc_step_log(30.0, PDGains(rc_per_mps_h=90.0), seed=1)
    path = tmp_path / "steps.npz"
    np.savez(path, **log)
    out = tmp_path / "rc.yaml"
    assert main(["characterize", str(path), "--rc", "-o", str(out)]) == 0
    import jaxview as jv

    cfg = jv.Config.load_yaml(out)
    assert abs(cfg.pd.rc_per_mps_h - 90.0) < 4.5
    assert main(["characterize", str(tmp_path / "nothing.npz"), "--rc"]) == 2


def test_a_flight_log_that_cannot_be_written_keeps_the_landings_outcome(capsys):
    """Found by a review: the save ran in a `finally` after the landing, so a full disk
    replaced the exit status (and the summary) with a traceback. Now it is an error line and
    exit status 4 ("landed, log lost")."""
    from jaxview.hw.run import save_flight_log

    class FullDisk:
        def save_flight_log(self, path, force):
            raise OSError(28, "No space left on device")

    assert save_flight_log(FullDisk(), "/media/full/flight.npz", False) is False
    assert "flight log was not written to /media/full/flight.npz" in capsys.readouterr().err


def test_a_start_up_that_fails_half_way_closes_the_drivers_built_before(monkeypatch, panel_scene):
    """The arm bridge's port is taken: the Tello driver and the mocap receiver built before it
    are closed (their sockets freed) before the error reaches the run script (exit 2)."""
    import socket

    from jaxview.hw import tello
    from jaxview.hw.run import build_drivers

    closed = []

    class RecordingTello:  # no djitellopy client: its process-wide threads bind the SDK's fixed ports
        def __init__(self, *args, **kwargs):
            pass

        def close(self):
            closed.append("tello")

    monkeypatch.setattr(tello, "TelloDriver", RecordingTello)
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as m,
    ):
        taken.bind(("127.0.0.1", 0))
        m.bind(("127.0.0.1", 0))
        mocap_port = m.getsockname()[1]
        m.close()  # free: the receiver binds it
        hw = HardwareConfig.from_dict(
            {
                "mocap": {"kind": "udp", "host": "127.0.0.1", "port": mocap_port},
                "franka": {"kind": "bridge", "host": "127.0.0.1", "listen_port": taken.getsockname()[1]},
                "operator": {"kind": "none"},
            }
        )
        with pytest.raises(OSError):
            build_drivers(hw, panel_scene)
    assert closed == ["tello"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
        again.bind(("127.0.0.1", mocap_port))  # the mocap receiver's socket was closed
