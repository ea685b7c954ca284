"""Shared fixtures. float64 is enabled so tests can compare float32 with float64;
the library itself creates float32 arrays unless asked otherwise
(tests/test_float32.py runs with x64 off, as production does)."""

import os
import shutil
import tempfile

# Process-wide, before MuJoCo or JAX start: CPU offscreen rendering and fast MJX kinematics.
os.environ.setdefault("MUJOCO_GL", "osmesa")
# numpy's OpenBLAS on one thread in the test processes (read when numpy loads; the xdist workers
# and every child inherit it): its idle threads spin on the other core, the other worker's, after each
# call (test_geometry alone: 101 s of CPU in 77 s, 78 s in 73 s with one thread). The library's own
# processes are left alone (`jaxview sim` ran no faster with it).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# One persistent compile cache for the session and every child it starts (CLI runs, notebook
# kernels, the regular install's venv), new each session, so a kernel is compiled once and
# loaded wherever it recurs; compiling is most of the suite's time, and CI starts cold.
_OWN_CACHE = None if "JAX_COMPILATION_CACHE_DIR" in os.environ else tempfile.mkdtemp(prefix="jaxview-tests-jax-")
if _OWN_CACHE is not None:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _OWN_CACHE
    # Cache every kernel, not only those that took over a second to compile (JAX's default): the
    # suite's processes (workers, CLI runs, notebook kernels, killed runs) compile the same small
    # kernels. Not in a cache the caller chose: it would fill with the tests' kernels.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

from jaxview import xla_flags  # noqa: E402

xla_flags.configure()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" in os.environ:  # in case a plugin imported JAX first
    _MIN_COMPILE_S = float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", _MIN_COMPILE_S)

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# Property tests draw the same examples on every run ("gate", the default), so that a CI verdict
# does not depend on the draw; `--hypothesis-profile=explore` draws new ones on each run, to look
# for what the fixed draw misses (a random draw found the near-parallel segments of
# test_geometry's pinned example).
settings.register_profile("gate", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile("gate")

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


# The modules (or groups of them) that take longest, heaviest first (>= 30 s each on 2 cores), start
# first: a worker takes the next group when it is nearly done with its last, in this order (addopts:
# --no-loadscope-reorder), so the groups left for last are short and the workers finish together.
HEAVY_FIRST = (
    *("test_failsafe", "test_hw", "test_hw_run", "test_outputs", "test_install", "test_planner", "test_viz"),
    *("test_cli", "test_geometry", "test_batched", "test_notebooks", "test_objectives", "test_bench"),
    *("test_float32", "test_pilot", "test_ik_sequences", "test_arm_ik", "test_sharding"),
)


@pytest.hookimpl(tryfirst=True)  # before xdist reads the groups (pytest-xdist#1253)
def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``--dist loadgroup``, the default here), a module's tests run on one
    worker, so its module-scoped fixtures (compiled planners, simulated runs) are built once;
    a module that names an ``xdist_group`` shares its worker with the group's other modules
    (the Tello flights, whose djitellopy client binds fixed UDP ports). `HEAVY_FIRST` go first."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.path.stem))
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.stem, len(rank)))  # stable: the rest keep their order
