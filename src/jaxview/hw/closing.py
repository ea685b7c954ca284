"""Closing the hardware drivers: every one, whatever the others do.

A start-up that failed half way (two drivers given one port, say) used to leave the drivers
built before it open, their sockets bound and their threads running, until the process
ended; `closed_on_error` closes them. (djitellopy's process-wide SDK ports and receiver
threads are not freed by closing its client: djitellopy never frees them.)
"""

from __future__ import annotations

import contextlib
import logging

log = logging.getLogger("jaxview.hw")


def close_parts(parts) -> None:
    """Close each part that has a ``close`` (None and the rest skipped); a failure is logged,
    never raised: closing must not hide the run's outcome, nor keep the next part open."""
    for part in parts:
        close = getattr(part, "close", None)
        if close is not None:
            try:
                close()
            except Exception as exc:  # noqa: BLE001
                log.error("closing %s failed: %r", type(part).__name__, exc)


@contextlib.contextmanager
def closed_on_error():
    """Yields ``keep``: ``keep(part)`` returns the part and remembers it; if the block raises,
    the parts kept so far are closed, newest first, before the error goes on."""
    built = []

    def keep(part):
        built.append(part)
        return part

    try:
        yield keep
    except BaseException:
        close_parts(reversed(built))
        raise
