"""Logging that cannot stall a flight (`jaxview.hw.logs`): a blocked stream costs records, never a wait."""

import contextlib
import logging
import threading
import warnings

import pytest

from helpers import BlockingStream
from jaxview.hw.logs import STOP_TIMEOUT_S, nonblocking_logging

log = logging.getLogger("jaxview.test_logs")


def wait_for(cond, timeout=5.0):
    done = threading.Event()
    deadline = threading.Timer(timeout, done.set)
    deadline.start()
    while not cond() and not done.is_set():
        done.wait(0.01)
    deadline.cancel()
    return cond()


def in_thread(fn, timeout=5.0) -> bool:
    """Whether ``fn()`` returned within ``timeout`` s (a liveness check: a blocked call never does)."""
    t = threading.Thread(target=fn, daemon=True)
    t.start()
    t.join(timeout)
    return not t.is_alive()


def test_records_reach_the_stream_in_order_with_tracebacks():
    stream = BlockingStream()
    with nonblocking_logging(stream, logging.INFO) as handler:
        handler.addFilter(lambda r: r.name in (log.name, "py.warnings"))  # not another test's leftover thread
        log.debug("below the level")
        for i in range(5):
            log.info("record %d", i)
        try:
            1 / 0  # noqa: B018
        except ZeroDivisionError:
            log.exception("it failed")
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.warn("a warning goes through the queue too", stacklevel=1)
    text = "".join(stream.lines)
    assert [f"record {i}" in line for i, line in enumerate(stream.lines[:5])] == [True] * 5
    assert "below the level" not in text and "ZeroDivisionError" in text and "a warning goes through" in text
    assert " jaxview.test_logs INFO record 0" in stream.lines[0] and handler.dropped == 0


def test_a_blocked_stream_drops_records_instead_of_blocking_the_loggers():
    stream = BlockingStream()
    with nonblocking_logging(stream, max_queued=100) as handler:
        handler.addFilter(lambda r: r.name == log.name)
        stream.block()
        log.info("the writer takes this one and waits in its write")
        assert wait_for(lambda: stream.waiting == 1)
        assert in_thread(lambda: [log.warning("flight record %d", i) for i in range(500)])  # not one waits
        assert handler.dropped == 400  # 100 queued behind the blocked write
    stream.release()
    assert wait_for(lambda: len(stream.lines) == 101)
    assert "flight record 0" in stream.lines[1] and "flight record 99" in stream.lines[-1]


def test_leaving_the_block_does_not_wait_for_a_blocked_writer():
    stream = BlockingStream()
    box = {}

    def run():
        with nonblocking_logging(stream):
            stream.block()
            log.warning("stuck")
            wait_for(lambda: stream.waiting == 1)
        box["left"] = True

    assert in_thread(run, timeout=STOP_TIMEOUT_S + 4.0) and box["left"]
    stream.release()


def test_djitellopy_handler_is_detached_inside_and_restored_after():
    pytest.importorskip("djitellopy")
    tello = logging.getLogger("djitellopy")
    before = list(tello.handlers)
    assert any(isinstance(h, logging.StreamHandler) for h in before)
    root_level = logging.getLogger().level
    with nonblocking_logging(BlockingStream()):
        assert not [h for h in tello.handlers if isinstance(h, logging.StreamHandler)]
    assert tello.handlers == before and logging.getLogger().level == root_level


CHILD = """
import logging, sys, time
from jaxview.hw.logs import nonblocking_logging
with nonblocking_logging(sys.stderr):
    logging.getLogger("child").warning("stuck behind a full pipe")
    time.sleep(0.3)  # the writer is now blocked in its write
print("done", flush=True)
"""


def test_a_process_whose_stderr_is_full_still_exits():
    """The writer writes through its own descriptor: a write blocked on the full pipe holds no lock
    of ``sys.stderr``, so the exit's flush of it does not wait (it did, writing through sys.stderr)."""
    import fcntl
    import os
    import subprocess
    import sys

    r, w = os.pipe()
    try:
        fcntl.fcntl(w, fcntl.F_SETFL, fcntl.fcntl(w, fcntl.F_GETFL) | os.O_NONBLOCK)
        with contextlib.suppress(BlockingIOError):
            while True:
                os.write(w, b"x" * 4096)  # fill the pipe: nobody reads it
        fcntl.fcntl(w, fcntl.F_SETFL, fcntl.fcntl(w, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # a buffered stderr, as usual
        child = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, stderr=w, env=env)
        try:
            out, _ = child.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            child.kill()
            child.communicate()
            raise AssertionError("the child hung at exit behind its full stderr") from None
        assert child.returncode == 0 and out.strip() == b"done"
    finally:
        os.close(r)
        os.close(w)
