"""What `jaxview.xla_flags` sets up for every entry point (the tests' conftest calls it)."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp

from jaxview import xla_flags
from jaxview.arm import Arm
from jaxview.planner import map_options, shared_arm


def test_cpu_computations_run_on_the_calling_thread():
    """Inline dispatch: the result is ready when the call returns (with JAX's asynchronous
    dispatch a computation of milliseconds is still running then)."""
    assert jax.config.read("jax_cpu_enable_async_dispatch") is False

    @jax.jit
    def slow(x):
        return jax.lax.fori_loop(0, 200, lambda i, a: jnp.tanh(a @ a), x)

    x = jnp.eye(128) * 0.5
    slow(x).block_until_ready()  # compiled
    assert all(slow(x + i).is_ready() for i in range(5))


def test_map_compiler_options_turn_the_fusion_emitters_on_unless_opted_out(monkeypatch):
    if xla_flags._known_good():
        assert xla_flags.map_compiler_options() == {"xla_cpu_use_fusion_emitters": True}
    monkeypatch.setenv("JAXVIEW_KEEP_XLA_FLAGS", "1")
    assert xla_flags.map_compiler_options() == {}


def test_only_the_analytic_panda_gets_the_maps_options():
    assert map_options(shared_arm(None)) == xla_flags.map_compiler_options()
    assert map_options(Arm(None, backend="mjx")) == {}


def test_configuring_after_jax_started_warns_and_says_so():
    code = (
        "import warnings, jax.numpy as jnp; jnp.ones(2).block_until_ready()\n"
        "from jaxview import xla_flags\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always'); ok = xla_flags.run_inline()\n"
        "print(ok, any('before the first JAX computation' in str(x.message) for x in w))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["False", "True"]


FLIGHT_POOL = """
import os, sys
from jaxview import xla_flags
print(xla_flags.configure(flight=sys.argv[1] != "plain"), os.environ.get("LP_NUM_THREADS"))
import jax, jax.numpy as jnp
x = jnp.ones((512, 512))
(x @ x).block_until_ready()  # a computation big enough for XLA's pool
names = [open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task")]
print(sum(n.startswith("tf_XLAEigen") for n in names))
print(xla_flags.flight_threads())  # JAX has started: too late, nothing set
"""


def _pool_env(**extra) -> dict:
    """The environment without anything that sizes XLA's pool or opts out of `configure`."""
    drop = ("PJRT_NPROC", "NPROC", "LP_NUM_THREADS", "JAX_NUM_CPU_DEVICES", "JAXVIEW_KEEP_XLA_FLAGS", "XLA_FLAGS")
    return {**{k: v for k, v in os.environ.items() if k not in drop}, **extra}


def test_a_flight_process_gets_one_xla_worker_thread_and_inline_llvmpipe():
    """`configure(flight=True)` sizes XLA's CPU pool at one thread (jaxlib reads PJRT_NPROC when
    it makes its CPU client; checked on the process's own thread list) and asks llvmpipe to draw on
    the calling thread; a variable already set wins, a plain `configure` leaves both alone, and once
    JAX has started `flight_threads` sets nothing."""

    def run(mode, **env):
        out = subprocess.run(
            [sys.executable, "-c", FLIGHT_POOL, mode], capture_output=True, text=True, timeout=120, env=_pool_env(**env)
        )
        assert out.returncode == 0, out.stderr
        first, pool, late = out.stdout.strip().splitlines()
        ok, lp = first.split()
        assert ok == str(xla_flags._known_good()) and late == "{}"  # the flag is set on known jaxlibs only
        return lp, int(pool)

    assert run("flight") == ("0", 1)
    assert run("flight", LP_NUM_THREADS="2")[0] == "2"
    lp, pool = run("plain")
    assert lp == "None" and pool == min(256, len(os.sched_getaffinity(0)))
