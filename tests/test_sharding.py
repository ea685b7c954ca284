"""The global search sharded over several XLA devices gives the unsharded answer."""

import json
import os
import subprocess
import sys

import pytest

from jaxview import bundled
from jaxview.bench import SHARDING_SCRIPT


@pytest.mark.slow
def test_search_sharded_over_two_host_devices_equals_one_device():
    scene = bundled.data_dir("scenes") / "panel_workspace.yaml"
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    res = subprocess.run(
        [sys.executable, "-c", SHARDING_SCRIPT, str(scene), "100"],  # 100 restarts, 25 screened: uneven shards
        env={**os.environ, "XLA_FLAGS": flags.strip()},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    if out.get("skipped"):  # a platform where the host-device flag does not apply (e.g. a GPU)
        pytest.skip(out["skipped"])
    assert out["devices"] == 2
    assert set(out["ms"]) == {"100"} and set(out["ms"]["100"]) == {"1", "2"}
    assert out["best_cost_diff"] < 1e-3  # relative: the same starts give the same best view, to rounding
