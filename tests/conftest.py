"""Shared fixtures. float64 is enabled so tests can compare float32 with float64;
the library itself creates float32 arrays unless asked otherwise
(tests/test_float32.py runs with x64 off, as production does)."""

import os
import shutil
import tempfile

# Process-wide, before MuJoCo or JAX start: CPU offscreen rendering and fast MJX kinematics.
os.environ.setdefault("MUJOCO_GL", "osmesa")
# One persistent compile cache for the session and every child it starts (CLI runs, notebook
# kernels, the regular install's venv), new each session, so a kernel is compiled once and
# loaded wherever it recurs; compiling is most of the suite's time, and CI starts cold.
_OWN_CACHE = None if "JAX_COMPILATION_CACHE_DIR" in os.environ else tempfile.mkdtemp(prefix="jaxview-tests-jax-")
if _OWN_CACHE is not None:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _OWN_CACHE

from jaxview import xla_flags  # noqa: E402

xla_flags.configure()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jaxview as jv  # noqa: E402
from helpers import PANEL_SCENE  # noqa: E402


@pytest.fixture(scope="session")
def panel_scene() -> jv.Scene:
    return jv.load_scene(PANEL_SCENE)


@pytest.fixture(scope="session")
def flight_pilot(panel_scene) -> jv.Pilot:
    """One compiled pilot (32 restarts) for every hardware-loop flight (compiling takes ~20 s);
    callers reset its state with `reset_pilot`."""
    cfg = jv.Config.for_scene(panel_scene).replace(global_restarts=32)
    p = jv.Pilot(panel_scene, cfg)
    p.warm_up(np.asarray(panel_scene.drone_start, float), np.asarray(panel_scene.q0, float))
    return p


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)
