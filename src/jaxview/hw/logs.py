"""Logging that cannot stall a flight: records go to a bounded queue, one thread writes them.

A process's stderr can block: a pipe that nobody reads (a supervisor, ``ssh`` with a
stalled link, ``| less`` paused) fills after 64 KiB, and every ``write`` then waits.
Python's logging writes on the calling thread, so a blocked stderr used to stall the
control thread, the plan thread and the landing itself (``shutdown`` logs before it sends
``land``; djitellopy logs a failed command through its own stderr handler from inside
the land's retries).

`nonblocking_logging` routes every record through a `DroppingQueueHandler`: ``emit``
never waits (a full queue drops the record and counts it in ``dropped``), and a daemon
thread formats and writes to the stream. djitellopy's own stderr handler is detached for
the duration (its records reach the root logger, and so the queue, by propagation), and
`warnings` are captured into logging, since they too write to stderr.
"""

from __future__ import annotations

import contextlib
import copy
import io
import logging
import os
import queue
import select
import threading
import time
import warnings
from collections.abc import Iterator
from typing import TextIO

FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"
MAX_QUEUED = 10_000  # records waiting for the writer (~2 MB) before new ones are dropped
STOP_TIMEOUT_S = 1.0  # s: at the end, how long the writer gets to flush what is queued


class DroppingQueueHandler(logging.Handler):
    """Puts each record on a bounded queue without waiting; a full queue drops it (``dropped``)."""

    def __init__(self, q: queue.Queue, level: int = logging.NOTSET):
        super().__init__(level)
        self.queue, self.dropped = q, 0
        self._count_lock = threading.Lock()  # only ever held for the increment

    def emit(self, record: logging.LogRecord) -> None:
        try:
            queued = copy.copy(record)  # the other handlers see the record unchanged
            queued.msg, queued.args = record.getMessage(), None  # format now: args may change later
            queued.exc_info, queued.exc_text = None, self.format_exception(record)
            self.queue.put_nowait(queued)
        except Exception:  # queue.Full, or a record that cannot be formatted: never raise into a flight thread
            with self._count_lock:
                self.dropped += 1

    def format_exception(self, record: logging.LogRecord) -> str | None:
        if record.exc_info:
            return logging.Formatter().formatException(record.exc_info)
        return record.exc_text

    def handle(self, record: logging.LogRecord) -> bool:
        # logging.Handler.handle takes the handler's lock around emit; put_nowait needs none, and
        # a lock shared with nothing that blocks is one less way for a flight thread to wait
        rv = self.filter(record)
        if isinstance(rv, logging.LogRecord):  # Python 3.12: a filter may return a replacement
            record = rv
        if rv:
            self.emit(record)
        return bool(rv)


def own_descriptor(stream: TextIO) -> io.FileIO | None:
    """An unbuffered binary file of its own on ``stream``'s file descriptor, or None (no fileno).

    Writing through it shares no lock with ``stream``: a write blocked on a full pipe would
    otherwise hold ``sys.stderr``'s buffer lock, and every later flush of it (a ``print``,
    another handler, `logging.shutdown` at exit) would wait on that lock for good.
    """
    try:
        return io.FileIO(os.dup(stream.fileno()), "w")
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation (a capture, a StringIO), EBADF
        return None


def write_all(f: io.FileIO, data: bytes) -> None:
    """Write all of ``data`` to ``f``; on a non-blocking descriptor (a parent may have set
    O_NONBLOCK on a shared stderr) wait until it is writable instead of spinning."""
    view = memoryview(data)
    while view:
        n = f.write(view)
        if n is None:  # EAGAIN: the pipe is full
            select.select([], [f], [], 0.1)
            continue
        view = view[n:]


def _write_records(q: queue.Queue, stream: TextIO, formatter: logging.Formatter, stop: threading.Event) -> None:
    """Write queued records to ``stream`` until ``stop`` is set and the queue is empty."""
    own = own_descriptor(stream)
    encoding = getattr(stream, "encoding", None) or "utf-8"
    try:
        while True:
            try:
                record = q.get(timeout=0.05)
            except queue.Empty:
                if stop.is_set():
                    return
                continue
            try:
                text = formatter.format(record) + "\n"
                if own is None:
                    stream.write(text)
                    stream.flush()
                else:
                    write_all(own, text.encode(encoding, "backslashreplace"))
            except Exception:  # a closed or broken stream: keep draining, write nothing
                pass
    finally:
        if own is not None:
            own.close()


@contextlib.contextmanager
def nonblocking_logging(
    stream: TextIO, level: int = logging.INFO, fmt: str = FORMAT, max_queued: int = MAX_QUEUED, restore: bool = True
) -> Iterator[DroppingQueueHandler]:
    """Inside the block, records at ``level`` and above reach ``stream`` through a writer thread.

    Yields the handler (``dropped``: records lost to a full queue). On exit the writer gets
    `STOP_TIMEOUT_S` to write what is queued; a writer blocked on its stream is left behind
    (a daemon thread that writes the rest and ends if the stream unblocks), never waited
    for. The root logger's level, djitellopy's handler and the warnings capture are restored.
    ``restore=False`` (a process that ends after the block) leaves the queue in place instead,
    with its writer draining it until the exit: otherwise a late record from a daemon thread,
    with no handler left on the root logger, would go to `logging.lastResort`, which writes
    to stderr on the calling thread.
    """
    with contextlib.suppress(ImportError):
        import djitellopy  # noqa: F401  (its import adds the stderr handler detached here)
    q: queue.Queue = queue.Queue(max_queued)
    handler, stop = DroppingQueueHandler(q, level), threading.Event()
    writer = threading.Thread(
        target=_write_records, args=(q, stream, logging.Formatter(fmt), stop), name="jaxview-log-writer", daemon=True
    )
    writer.start()
    root, tello = logging.getLogger(), logging.getLogger("djitellopy")
    old_level = root.level
    detached = [h for h in tello.handlers if type(h) is logging.StreamHandler]  # its own, not a user's file
    for h in detached:
        tello.removeHandler(h)
    root.addHandler(handler)
    if root.level > level:  # NOTSET (0) already passes everything
        root.setLevel(level)
    warnings_captured = warnings.showwarning is getattr(logging, "_showwarning", None)
    logging.captureWarnings(True)
    try:
        yield handler
    finally:
        if restore:
            _restore(root, handler, old_level, tello, detached, warnings_captured)
            stop.set()
            writer.join(STOP_TIMEOUT_S)
        else:  # the writer keeps running: give it the same time to write what is queued
            deadline = time.monotonic() + STOP_TIMEOUT_S
            while not q.empty() and writer.is_alive() and time.monotonic() < deadline:
                time.sleep(0.01)


def _restore(root, handler, old_level, tello, detached, warnings_captured) -> None:
    logging.captureWarnings(warnings_captured)
    root.removeHandler(handler)
    root.setLevel(old_level)
    for h in detached:
        tello.addHandler(h)
