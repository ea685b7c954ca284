"""XLA CPU flags that jaxview's entry points set before JAX starts.

MJX forward kinematics of a 7-joint arm takes ~15 ms per call under XLA's
CPU fusion emitters and ~0.1 ms without them (measured with jaxlib 0.10.2);
jaxview's own batched kernels are unaffected. XLA aborts on unknown flags,
so the flag is only added for jaxlib versions known to accept it.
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
