"""Keeping Python's cycle collector from pausing a flight.

A process that has traced and compiled the planner's kernels holds over a million
long-lived Python objects (jaxprs, avals, tracing caches). A full (generation-2)
collection walks them all with the GIL held, so every thread of the run stops: in a
test process of 1.2 M objects, measured pauses of 0.45-0.68 s. The control thread's
heartbeat limit (`SafetyLimits.heartbeat_s`, 0.25 s) is shorter, so one such pause
landed a flight ("control thread stalled").

`frozen_heap` moves every object alive at the take-off into the collector's permanent
generation (`gc.freeze`) for the flight, so a collection during it walks only what the
flight itself allocates, and hands them back (`gc.unfreeze`) after the landing. Garbage
cycles alive at the freeze are collected after the flight instead of during it;
reference counting frees everything else as usual.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def frozen_heap() -> Iterator[int]:
    """Freeze the objects alive now for the block; yields how many were frozen in all.

    A freeze made before (by the caller, say before a fork) is left in place: the block
    then adds to it and does not unfreeze on exit."""
    was_frozen = gc.get_freeze_count() > 0
    gc.freeze()
    try:
        yield gc.get_freeze_count()
    finally:
        if not was_frozen:
            gc.unfreeze()
