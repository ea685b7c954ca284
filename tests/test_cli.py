"""End to end: `jaxview sim` writes consistent outputs and a readable recording."""

import json
import os
import subprocess

import numpy as np
import pytest

import jaxview as jv
from helpers import ROOT
from jaxview.cli import main
from jaxview.config import SIM_ITERS

# one worker runs both modules' in-process `jaxview sim` (the same arguments): compiled once
pytestmark = pytest.mark.xdist_group("sim-in-process")


# test_viz runs the same search (16 restarts), so the two modules' runs share their kernels
SIM_ARGV = ["sim", "--max-seconds", "3", "--restarts", "16", "--quiet"]


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    assert main([*SIM_ARGV, "--out", str(out)]) == 0
    return out


def test_sim_outputs_exist_parse_and_agree(sim_run):
    # strict JSON: a NaN or Infinity (e.g. a rate of no samples) fails here
    metrics = json.loads((sim_run / "metrics.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert metrics["global_search_hz"] > 0
    # 16 starts screened to a quarter: 4 optimised, under the simulator's cap of 24
    assert metrics["global_restarts"] == 16 and metrics["global_optimised"] == 4
    assert metrics["warm_starts"] == jv.Config().bank.warm_starts == 0
    assert metrics["global_iters"] == SIM_ITERS
    a = np.load(sim_run / "trajectory.npz")
    n = len(a["t"])
    assert n == 300
    for key, shape in (
        ("drone", (n, 4)),
        ("command", (n, 4)),
        ("q", (n, 7)),
        ("ee", (n, 3)),
        ("arm_points", (n, 7, 3)),
        ("visible", (n,)),
        ("collision", (n,)),
        ("mode", (n,)),
    ):
        assert a[key].shape == shape, key
    assert a["visible"].dtype == bool and a["collision"].dtype == bool
    for key in ("gripper_fraction", "fingertip_fraction", "judged"):
        assert a[key].shape == (n,), key
    assert a["judged"].sum() == 30  # the camera judge renders at 10 Hz of simulated time
    assert np.all((a["gripper_fraction"] >= 0) & (a["gripper_fraction"] <= 1))
    assert metrics["judged_frames"] == 30 and metrics["render_ms"]["p50"] > 0
    for key in ("camera_occluded_pct", "camera_occluded_run_pct", "fingertips_seen_pct", "transition_pct"):
        assert 0 <= metrics[key] <= 100, key
    tracking = a["mode"] == 0
    assert metrics["occluded_s"] == pytest.approx(np.sum(~a["visible"] & tracking) * 0.01)
    assert metrics["collisions"] == 0 and not a["collision"].any()  # the drone never collided
    assert metrics["min_clearance_m"] == pytest.approx(a["clearance"].min()) and metrics["min_clearance_m"] > 0
    assert metrics["duration_s"] == pytest.approx(3.0)
    for key in (
        "occlusion_events",
        "mean_view_cost",
        "local_step_ms",
        "global_search_hz",
        "realtime_factor",
        "alternates_selected",
    ):
        assert key in metrics
    np.testing.assert_allclose(a["ee"], a["arm_points"][:, -1], atol=1e-5)  # MuJoCo EE == planner FK
    assert np.all(np.isfinite(a["command"]))


def test_a_seeded_run_is_reproducible_with_the_search_on_its_worker(sim_run, tmp_path):
    """The global search runs on a worker thread and is merged at a fixed tick, so the same seed
    gives the same run, tick for tick, whatever the threads' timing."""
    again = tmp_path / "again"
    assert main([*SIM_ARGV, "--out", str(again)]) == 0
    a, b = np.load(sim_run / "trajectory.npz"), np.load(again / "trajectory.npz")
    assert set(a.files) == set(b.files)
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_a_run_shorter_than_a_tick_still_gives_metrics(sim_run, tmp_path):
    """--max-seconds 0.005 gave 0 ticks, and the metrics a zero-size reduction (a fault hunt)."""
    out = tmp_path / "tiny"
    assert main([*SIM_ARGV[:1], "--max-seconds", "0.005", *SIM_ARGV[3:], "--out", str(out)]) == 0
    assert len(np.load(out / "trajectory.npz")["t"]) == 1
    assert json.loads((out / "metrics.json").read_text())["collisions"] == 0


def test_cost_excludes_c8_c9_unless_a_current_pose_is_given(capsys):
    """Against itself c9 = 1/(eps + 0) added 10 to every pose's total (a review)."""
    assert main(["cost"]) == 0
    alone = capsys.readouterr().out
    assert "c9" not in alone and "c8" not in alone
    assert main(["cost", "--current", "-0.4", "-0.9", "0.9", "0.84"]) == 0
    assert "c9" in capsys.readouterr().out


def test_recording_reads_back_with_rerun(sim_run):
    rrd = sim_run / "run.rrd"
    printed = subprocess.run(
        ["rerun", "rrd", "print", str(rrd)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "RERUN_ANALYTICS": "false"},
        check=False,
    )
    assert printed.returncode == 0, printed.stderr
    for entity in ("/world/planes", "/world/arm", "/world/drone", "/world/alternates", "/metrics/visible"):
        assert entity in printed.stdout


def test_cost_command_and_bad_inputs(tmp_path, capsys):
    assert main(["cost"]) == 0
    assert "c6" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("planes: [{name: w, center: [0, 0, 0], normal: [0, 0, 2], u: [1, 0, 0], size: [1, 1]}]\n")
    assert main(["cost", "--scene", str(bad)]) == 2
    assert "normal" in capsys.readouterr().err
    assert main(["sim", "--task", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "not found" in capsys.readouterr().err


def test_quickstart_example_runs(capsys):
    import runpy

    runpy.run_path(str(ROOT / "examples" / "quickstart.py"), run_name="__main__")
    out = capsys.readouterr().out
    assert "alternates" in out and "view + collision cost" in out
