"""End to end: the demo main job writes a readable recording and consistent outputs."""

import json
import os
import subprocess

import numpy as np
import pytest

from jaxview.cli import main


def test_demo_writes_consistent_outputs(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--seconds", "1.0", "--out", str(out), "--restarts", "64", "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    traj = np.load(out / "trajectory.npz")
    n = len(traj["t"])
    assert n == 100
    assert traj["drone"].shape == (n, 4) and traj["command"].shape == (n, 4) and traj["q"].shape == (n, 7)
    assert traj["arm_points"].shape == (n, 7, 3)
    np.testing.assert_allclose(traj["ee"], traj["arm_points"][:, -1])
    assert metrics["model_occluded_s"] == pytest.approx(traj["occluded"].sum() * 0.01)
    assert metrics["min_model_clearance_m"] == pytest.approx(traj["clearance"].min(), rel=1e-6)
    assert np.all(np.isfinite(traj["command"]))
    # commands move at most one local box per tick
    steps = np.abs(np.diff(traj["command"][:, :3], axis=0))
    assert steps.max() <= 0.01 + 1e-6
    rrd = out / "run.rrd"
    assert rrd.stat().st_size > 1000
    # read the recording back with rerun's own tool
    printed = subprocess.run(["rerun", "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=120,
                             env={**os.environ, "RERUN_ANALYTICS": "false"})
    assert printed.returncode == 0, printed.stderr
    for entity in ("/world/planes", "/world/arm", "/world/drone", "/world/alternates", "/cost/c6"):
        assert entity in printed.stdout


def test_cost_command_and_bad_scene(tmp_path, capsys):
    assert main(["cost"]) == 0
    assert "c6" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("planes: [{name: w, center: [0, 0, 0], normal: [0, 0, 2], u: [1, 0, 0], size: [1, 1]}]\n")
    assert main(["cost", "--scene", str(bad)]) == 2
    assert "normal" in capsys.readouterr().err
