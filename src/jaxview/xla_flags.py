"""XLA CPU flags that jaxview's entry points set before JAX starts.

MJX forward kinematics of a 7-joint arm takes ~15 ms per call under XLA's
CPU fusion emitters and ~0.1 ms without them (measured with jaxlib 0.10.2);
the local step and the search are no faster with them. XLA aborts on unknown flags,
so the flag is only added for jaxlib versions known to accept it.

The cost maps' kernel is the exception (`map_compiler_options`): its vectorised forward
pass over many thousands of poses runs 1.5x faster under the fusion emitters (cost map
500^2: 0.63 -> 0.43 s), and it holds one forward kinematics per call, so its kernel alone
is compiled with them.
"""

from __future__ import annotations

import os
from importlib import metadata

FLAG = "--xla_cpu_use_fusion_emitters=false"
KNOWN_GOOD = ("0.10.",)


def configure() -> bool:
    """Add the flag to XLA_FLAGS (call before the first JAX computation). Returns
    True if it is set. Opt out with JAXVIEW_KEEP_XLA_FLAGS=1."""
    if os.environ.get("JAXVIEW_KEEP_XLA_FLAGS"):
        return False
    try:
        version = metadata.version("jaxlib")
    except metadata.PackageNotFoundError:
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    if FLAG in flags:
        return True
    if not version.startswith(KNOWN_GOOD):
        return False
    os.environ["XLA_FLAGS"] = (flags + " " + FLAG).strip()
    return True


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
