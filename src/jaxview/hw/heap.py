"""Keeping Python's cycle collector from pausing a flight.

A process that has traced and compiled the planner's kernels holds over a million
long-lived Python objects (jaxprs, avals, tracing caches). A full (generation-2)
collection walks them all with the GIL held, so every thread of the run stops: in a
test process of 1.2 M objects, measured pauses of 0.45-0.68 s. The control thread's
heartbeat limit (`SafetyLimits.heartbeat_s`, 0.25 s) is shorter, so one such pause
landed a flight ("control thread stalled").

`freeze_heap` moves every object alive at the take-off into the collector's permanent
generation (`gc.freeze`) for the flight, so a collection during it walks only what the
flight itself allocates, and hands them back (`unfreeze_heap`, `gc.unfreeze`) after the landing. Garbage
cycles alive at the freeze are collected after the flight instead of during it;
reference counting frees everything else as usual.
"""

from __future__ import annotations

import gc


def freeze_heap(run) -> None:
    """Freeze the objects alive now (`gc.freeze`), noting on ``run`` (``run.froze_heap``)
    whether `unfreeze_heap` must hand them back: not when a freeze was made before (by the
    caller, say before a fork), which is left in place. The note comes first, so a stop
    signal between the two leaves at worst a note with nothing frozen (harmless)."""
    run.froze_heap = gc.get_freeze_count() == 0
    gc.freeze()


def unfreeze_heap(run) -> None:
    """Hand back what `freeze_heap` froze on ``run`` (nothing when it froze nothing)."""
    if run.froze_heap:
        run.froze_heap = False
        gc.unfreeze()
