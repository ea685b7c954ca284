"""What `jaxview.xla_flags` sets up for every entry point (the tests' conftest calls it)."""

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
