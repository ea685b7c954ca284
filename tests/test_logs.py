"""Logging that cannot stall a flight (`jaxview.hw.logs`): a blocked stream costs records, never a wait."""

import contextlib
import io
import logging
import os
import subprocess
import sys
import threading
import time
import warnings

import pytest

from helpers import ROOT, BlockingStream
from jaxview.hw.logs import STOP_TIMEOUT_S, nonblocking_logging, write_all

log = logging.getLogger("jaxview.test_logs")


def wait_for(cond, timeout=5.0) -> bool:
    """Whether ``cond()`` became true within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.01)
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
    assert wait_for(lambda: len(stream.lines) >= 7)  # the writer may outlast the block's join on a busy machine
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


# The children load jaxview.hw.logs on its own (stdlib and djitellopy only), not the jaxview
# package, whose import (JAX, MuJoCo) would cost seconds.
LOAD_LOGS = f"""
import importlib.util, logging, sys, threading, time
spec = importlib.util.spec_from_file_location("logs", {str(ROOT / "src" / "jaxview" / "hw" / "logs.py")!r})
logs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(logs)
"""

FULL_PIPE_CHILD = (
    LOAD_LOGS
    + """
import fcntl, os
flags = fcntl.fcntl(2, fcntl.F_GETFL)
fcntl.fcntl(2, fcntl.F_SETFL, flags | os.O_NONBLOCK)
try:
    while True:
        os.write(2, b"x" * 4096)  # fill the pipe nobody reads
except BlockingIOError:
    pass
fcntl.fcntl(2, fcntl.F_SETFL, flags)
with logs.nonblocking_logging(sys.stderr, restore=False):  # as the run script does
    logging.getLogger("child").warning("stuck behind a full pipe")
    time.sleep(0.3)  # the writer is now blocked in its write
print("done", flush=True)
"""
)


def run_child(code: str, stderr) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # a buffered stderr, as usual
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=stderr, env=env)
    try:
        out, err = child.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        child.kill()
        child.communicate()
        raise AssertionError("the child hung") from None
    return subprocess.CompletedProcess(child.args, child.returncode, out, err)


def test_a_process_whose_stderr_is_full_still_exits():
    """The writer writes through its own descriptor: a write blocked on the full pipe holds no lock
    of ``sys.stderr``, so the exit's flush of it does not wait (it did, writing through sys.stderr)."""
    r, w = os.pipe()
    try:
        done = run_child(FULL_PIPE_CHILD, w)
        assert done.returncode == 0 and done.stdout.strip() == b"done"
    finally:
        os.close(r)
        os.close(w)


LATE_RECORD_CHILD = (
    LOAD_LOGS
    + """
with logs.nonblocking_logging(sys.stderr, restore=False):
    pass
late = threading.Thread(target=lambda: logging.getLogger("daemon").warning("late record"), daemon=True)
late.start()
late.join()
time.sleep(0.2)
"""
)


def test_without_restore_a_late_record_still_goes_through_the_queue():
    """``restore=False``: a record after the block is written by the queue's writer (formatted by it),
    not by `logging.lastResort` on the calling thread."""
    done = run_child(LATE_RECORD_CHILD, subprocess.PIPE)
    assert done.returncode == 0
    line = done.stderr.decode().strip().splitlines()[-1]
    assert line.endswith("daemon WARNING late record"), line  # lastResort would print "late record" alone


def test_write_all_waits_on_a_non_blocking_descriptor_instead_of_spinning():
    """A parent may leave O_NONBLOCK on a shared stderr: a full pipe then answers EAGAIN."""
    r, w = os.pipe()
    os.set_blocking(w, False)
    f = io.FileIO(w, "w", closefd=False)
    with contextlib.suppress(BlockingIOError):
        while True:
            os.write(w, b"x" * 4096)
    box = {}

    def write():
        t0 = time.thread_time()
        write_all(f, b"record\n")
        box["cpu_s"] = time.thread_time() - t0

    writer = threading.Thread(target=write, daemon=True)
    writer.start()
    writer.join(1.0)  # a second with the pipe full: the write waits
    assert writer.is_alive()
    drained = b""
    while not drained.endswith(b"record\n"):
        drained += os.read(r, 1 << 16)
        writer.join(0.2)
    writer.join(5.0)
    assert not writer.is_alive() and drained.endswith(b"x" + b"record\n")
    assert box["cpu_s"] < 0.2  # waited in select: a spinning loop uses about 1 s of CPU in that second
    f.close()
    os.close(r)
    os.close(w)
