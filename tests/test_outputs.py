"""Results are complete or absent and never clobbered: existing results survive
every writing command, and a run killed midway leaves no result behind."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from jaxview.cli import main
from jaxview.outputs import OutputError, atomic_dir, atomic_file

# one worker runs both modules' `jaxview sim` subprocesses (the same kernels): compiled once
pytestmark = pytest.mark.xdist_group("sim-subprocess")


def _cli(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code
    return rc, capsys.readouterr().err


def _cloud(tmp_path):
    path = tmp_path / "cloud.npy"
    rng = np.random.default_rng(0)
    np.save(path, np.c_[rng.uniform(-1, 1, (4000, 2)), np.zeros(4000)])  # one floor
    return path


def _log(tmp_path):
    from jaxview.sim.characterize import hover_log

    path = tmp_path / "log.npz"
    np.savez(path, **hover_log(seconds=4))
    return path


# (command, the output it would write, extra arguments): each must refuse an existing result
WRITERS = [
    ("sim", "out/sim", lambda t: ["sim", "--out", "out/sim", "--max-seconds", "1", "--quiet"]),
    ("evaluate", "out/eval", lambda t: ["evaluate", "--out", "out/eval", "--seeds", "1", "--quiet"]),
    ("costmap", "map.png", lambda t: ["costmap", "--out", "map.png", "--resolution", "8"]),
    ("planes", "scene.yaml", lambda t: ["planes", str(_cloud(t)), "-o", "scene.yaml"]),
    ("planes-rrd", "cloud.rrd", lambda t: ["planes", str(_cloud(t)), "-o", "new.yaml", "--rrd", "cloud.rrd"]),
    ("planes-default", "cloud.scene.yaml", lambda t: ["planes", str(_cloud(t))]),
    ("characterize", "dp.yaml", lambda t: ["characterize", str(_log(t)), "-o", "dp.yaml"]),
    ("bench", "bench.json", lambda t: ["bench", "--out", "bench.json", "--quick"]),
]


@pytest.mark.parametrize("target,make_argv", [w[1:] for w in WRITERS], ids=[w[0] for w in WRITERS])
def test_existing_results_survive(tmp_path, monkeypatch, capsys, target, make_argv):
    monkeypatch.chdir(tmp_path)
    existing = tmp_path / target
    if "." in existing.name:
        existing.write_text("yesterday's result")
        sentinel = existing
    else:
        existing.mkdir(parents=True)
        sentinel = existing / "metrics.json"
        sentinel.write_text("yesterday's result")
    rc, err = _cli(make_argv(tmp_path), capsys)
    assert rc == 2 and "--force" in err and "Traceback" not in err
    assert sentinel.read_text() == "yesterday's result"
    assert not [p for p in sentinel.parent.iterdir() if p.name.startswith(".")]  # no temporary left


def test_planes_writes_beside_the_cloud_by_default_and_replaces_with_force(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    cloud = _cloud(tmp_path)
    assert _cli(["planes", str(cloud)], capsys)[0] == 0
    written = tmp_path / "cloud.scene.yaml"
    assert written.exists() and not (tmp_path / "scene.yaml").exists()
    written.write_text("old")
    assert _cli(["planes", str(cloud), "--force"], capsys)[0] == 0
    assert written.read_text().startswith("name:")


def test_atomic_file_is_all_or_nothing(tmp_path):
    target = tmp_path / "a.json"
    with atomic_file(target) as tmp:
        tmp.write_text("{}")
        assert not target.exists()  # not visible until the block succeeds
    assert target.read_text() == "{}"
    with pytest.raises(RuntimeError), atomic_file(target, force=True) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash midway")
    assert target.read_text() == "{}" and list(tmp_path.iterdir()) == [target]
    with pytest.raises(OutputError, match="--force"), atomic_file(target):
        pass


def test_atomic_dir_replaces_only_on_success(tmp_path):
    target = tmp_path / "run"
    with atomic_dir(target) as tmp:
        (tmp / "metrics.json").write_text("1")
    assert (target / "metrics.json").read_text() == "1"
    with pytest.raises(RuntimeError), atomic_dir(target, force=True) as tmp:
        (tmp / "run.rrd").write_text("partial")
        raise RuntimeError("crash midway")
    assert sorted(p.name for p in target.iterdir()) == ["metrics.json"]  # the old results, untouched
    with atomic_dir(target, force=True) as tmp:
        (tmp / "metrics.json").write_text("2")
    assert (target / "metrics.json").read_text() == "2" and sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def _kill_when(proc, ready, timeout=120.0):
    deadline = time.monotonic() + timeout
    while not ready() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    assert proc.poll() is None, "the command ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def _partial_dirs(parent, name):
    return list(parent.glob(f".{name}.partial-*"))


@pytest.mark.slow
@pytest.mark.parametrize(("command", "force"), [("sim", False), ("evaluate", True)])
def test_killed_midway_leaves_no_result(tmp_path, command, force):
    """SIGKILL while the run is writing: the target is absent (a fresh run) or holds the
    previous complete results (a --force run); the hidden partial directory is swept by the next run.
    Each command is killed once, one in each mode (a run costs its start-up and compile; both
    commands write through the same `atomic_dir`, whose modes the in-process tests above cover)."""
    extra = ["--max-seconds", "60"] if command == "sim" else ["--seeds", "1"]
    env = {**os.environ, "RERUN_ANALYTICS": "false"}
    out = tmp_path / "out"
    if force:
        out.mkdir()
        (out / "metrics.json").write_text(json.dumps({"complete": True}))
    argv = [
        sys.executable,
        "-m",
        "jaxview.cli",
        command,
        "--out",
        str(out),
        "--restarts",
        "16",
        "--quiet",
        *extra,
        *(["--force"] if force else []),
    ]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    # wait until the run has started writing into its partial directory (evaluate's config.yaml,
    # written before its first run, does not count: the kill is meant for the runs' own writing)
    def writing():
        return any(p.name != "config.yaml" for d in _partial_dirs(tmp_path, "out") for p in d.iterdir())

    _kill_when(proc, writing)
    if force:
        assert json.loads((out / "metrics.json").read_text()) == {"complete": True}
        assert sorted(p.name for p in out.iterdir()) == ["metrics.json"]
    else:
        assert not out.exists()
    assert _partial_dirs(tmp_path, "out")  # what the kill left is hidden, beside the target
    # the next successful run sweeps it: every command writes through `atomic_dir`, which sweeps on
    # entry (called here in-process rather than paying a third run's start-up and compile)
    with atomic_dir(out, force=True) as tmp:
        (tmp / "metrics.json").write_text(json.dumps({"complete": True, "next": True}))
    assert not _partial_dirs(tmp_path, "out") and json.loads((out / "metrics.json").read_text())["next"]
