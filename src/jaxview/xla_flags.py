"""XLA CPU flags that jaxview's entry points set before JAX starts.

MJX forward kinematics of a 7-joint arm takes ~15 ms per call under XLA's
CPU fusion emitters and ~0.1 ms without them (measured with jaxlib 0.10.2);
the local step and the search are no faster with them. XLA aborts on unknown flags,
so the flag is only added for jaxlib versions known to accept it. `configure` also
makes CPU computations run on the thread that calls them (`run_inline`).

The cost maps' kernel is the exception (`map_compiler_options`): its vectorised forward
pass over many thousands of poses runs 1.5x faster under the fusion emitters (cost map
500^2: 0.63 -> 0.43 s), and it holds one forward kinematics per call, so its kernel alone
is compiled with them.

Flight processes (`jaxview sim` and `jaxview evaluate`) also pass ``flight=True``
(`flight_threads`): one XLA CPU worker thread and llvmpipe rendering on the calling
thread, which leave the loop's core to the loop (see `FLIGHT_THREADS`).
"""

from __future__ import annotations

import os
from importlib import metadata

FLAG = "--xla_cpu_use_fusion_emitters=false"
KNOWN_GOOD = ("0.10.",)
# A flight process's thread pools (environment variables, read when each pool starts):
# - PJRT_NPROC: the size of XLA's CPU worker pool (default: one thread per core). With two,
#   the simulator's 5 Hz search used 47-64 ms of CPU for 27-37 ms of wall time alone (the pool's
#   threads spin while they wait for work), and took the same 30-33 ms on one core; in the
#   simulator that CPU came out of the loop's and the judge's core.
# - LP_NUM_THREADS: Mesa llvmpipe's rasterizer threads (OSMesa). 0 draws on the calling thread:
#   the camera judge's frame 4.5-4.9 ms of wall and CPU against 6.1 ms wall, 6.9 ms CPU.
# A value already in the environment wins. The figures: jaxlib 0.10.2, 2 cores (README, Performance).
FLIGHT_THREADS = {"PJRT_NPROC": "1", "LP_NUM_THREADS": "0"}


def configure(flight: bool = False) -> bool:
    """Add the flag to XLA_FLAGS and run CPU computations on the calling thread
    (`run_inline`); with ``flight``, also size the thread pools for a flight loop
    (`flight_threads`). Call before the first JAX computation (and, for ``flight``,
    before the first MuJoCo renderer). Returns True if the flag is set. Opt out of all of
    it with JAXVIEW_KEEP_XLA_FLAGS=1."""
    if os.environ.get("JAXVIEW_KEEP_XLA_FLAGS"):
        return False
    if flight:
        flight_threads()
    run_inline()
    flags = os.environ.get("XLA_FLAGS", "")
    if FLAG in flags:
        return True
    if not _known_good():
        return False
    os.environ["XLA_FLAGS"] = (flags + " " + FLAG).strip()
    return True


def flight_threads() -> dict[str, str]:
    """Set `FLIGHT_THREADS` in the environment where not already set, for a process that
    flies a loop beside its search and its renders: XLA's CPU pool of one thread (so the
    search's kernels run one at a time on one core instead of spinning on both) and llvmpipe
    drawing on the calling thread. Results are the same (the same kernels, run in a
    different order); cost maps run single-threaded (500^2: 0.25 -> 0.38 s), so an
    interactive process should not call it. Must precede JAX's CPU client and the first GL
    context: once JAX has started it sets nothing (so that a process which runs
    ``jaxview.cli.main(["sim", ...])`` after other JAX work, as the tests do, keeps its
    environment and its children's). XLA keeps at least one worker per host device, so a
    process with ``--xla_force_host_platform_device_count=2`` keeps two. Returns the
    variables it set, as they now are ({} when too late)."""
    if _jax_started():
        return {}  # too late for XLA's pool, and the variables would only reach this process's children
    for name, value in FLIGHT_THREADS.items():
        os.environ.setdefault(name, value)
    return {name: os.environ[name] for name in FLIGHT_THREADS}


def run_inline() -> bool:
    """Turn off JAX's asynchronous dispatch on the CPU (``jax_cpu_enable_async_dispatch``),
    so that a computation runs on the thread that calls it instead of being handed to a
    worker thread and waited for. The local step is a chain of microsecond kernels whose
    result the caller needs at once: the hand-off cost it 0.09-0.15 ms of 0.59-0.61
    (p50 0.45-0.50 ms inline, CPU 0.48-0.54 against 0.67-0.70 ms a step), and 0.3 ms a
    tick in the simulator, where the search thread keeps the cores busy (step p50 in flight
    0.98-1.01 -> 0.65-0.67 ms; jaxlib 0.10.2). The GIL is released while a computation
    runs, so other threads go on. Read when JAX creates its CPU client: call before the
    first computation. Returns False when this JAX has no such option, or (with a
    RuntimeWarning) when its CPU client already runs asynchronously."""
    import warnings

    import jax

    try:
        was_async = jax.config.read("jax_cpu_enable_async_dispatch")
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    except (AttributeError, KeyError, ValueError):
        return False
    started = was_async and _jax_started()
    if started:  # the CPU client exists and was made asynchronous
        warnings.warn(
            "jaxview.xla_flags.configure() called after JAX started its CPU client: computations "
            "keep JAX's asynchronous dispatch (call it before the first JAX computation)",
            RuntimeWarning,
            stacklevel=3,
        )
    return not started


def _jax_started() -> bool:
    """Whether JAX has made its backends (its CPU client) in this process."""
    from jax._src import xla_bridge

    return getattr(xla_bridge, "backends_are_initialized", lambda: False)()


def _known_good() -> bool:
    try:
        return metadata.version("jaxlib").startswith(KNOWN_GOOD)
    except metadata.PackageNotFoundError:
        return False


def map_compiler_options() -> dict:
    """Compiler options for the cost maps' kernel (`jax.jit(..., compiler_options=...)`):
    XLA's CPU fusion emitters on, for the jaxlib versions known to accept the option (and
    unless JAXVIEW_KEEP_XLA_FLAGS is set); else none."""
    if os.environ.get("JAXVIEW_KEEP_XLA_FLAGS") or not _known_good():
        return {}
    return {"xla_cpu_use_fusion_emitters": True}
