"""The package works as a regular (non-editable) install: bundled scenes, tasks,
the arm model and the hardware package all come from site-packages, and the
main job runs from an unrelated directory."""

import json
import os
import shutil
import subprocess
import sys

import pytest

from helpers import ROOT

# one worker runs both modules' `jaxview sim` subprocesses (the same kernels): compiled once
pytestmark = pytest.mark.xdist_group("sim-subprocess")

IGNORE = shutil.ignore_patterns(
    ".git",
    "out",
    "build",
    "*.egg-info",
    "__pycache__",
    ".pytest_cache",
    "*.rrd",
    ".hypothesis",
    ".jax_cache",
    ".ruff_cache",
)


@pytest.mark.slow
def test_regular_install_runs_the_main_job_from_anywhere(tmp_path):
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=IGNORE, symlinks=True)
    venv = tmp_path / "venv"
    # the venv sees the machine's dependencies (jax, mujoco, open3d...) but gets its own jaxview
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    py, exe = venv / "bin" / "python", venv / "bin" / "jaxview"
    subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "--no-deps", str(source)], check=True, capture_output=True, timeout=600
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "RERUN_ANALYTICS": "false"}
    env.pop("PYTHONPATH", None)
    where = subprocess.run(
        [str(py), "-c", "import jaxview, jaxview.hw.run, jaxview.hw.tello; print(jaxview.__file__)"],
        cwd=elsewhere,
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    assert where.stdout.strip().startswith(str(venv)), where.stdout  # not the source tree
    run = subprocess.run(
        [str(exe), "sim", "--max-seconds", "3", "--restarts", "16", "--quiet", "--out", "out"],
        cwd=elsewhere,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    metrics = json.loads((elsewhere / "out" / "metrics.json").read_text())
    assert metrics["duration_s"] == pytest.approx(3.0) and metrics["task"] == "task1"
    assert (elsewhere / "out" / "run.rrd").stat().st_size > 0
    helped = subprocess.run(
        [str(py), "-m", "jaxview.hw.run", "--help"], cwd=elsewhere, env=env, capture_output=True, text=True, timeout=300
    )
    assert helped.returncode == 0 and "--tello" in helped.stdout
