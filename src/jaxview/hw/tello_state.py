"""djitellopy's state receiver, hardened: one bad datagram no longer ends it.

djitellopy runs one process-wide thread (``Tello.udp_state_receiver``) that reads every
drone's state datagrams on UDP port 8890 and replaces that drone's state dict with each.
Any exception ends the thread for good: a single datagram from the drone's address that is
not ASCII (a corrupted packet, a stray sender on the drone's network) did, and from then on
every drone's state aged. `TelloDriver.state_age` noticed and the run landed, which is
fail-safe, but the flight was lost and a later ``connect`` in the same process failed.

`robust_state_receiver` is the same loop (same port, same ``drones`` table, the same
``Tello.parse_state``) except that a datagram which does not decode, or holds none of the
fields djitellopy knows (`parse_state_line`), is dropped and counted (`dropped`), and a
socket error is logged and retried after `RETRY_S`.
`ensure_state_receiver` puts it in place: before djitellopy starts its threads (the first
``Tello(...)`` of the process) it replaces ``Tello.udp_state_receiver``; if djitellopy's own
receiver already ran and has ended, it starts this one on the freed port; if djitellopy's
own is still running (a ``Tello`` was made before any `TelloDriver`), it can only warn.
Relies on djitellopy 2.5's module globals ``threads_initialized`` and ``drones``; with a
djitellopy that lacks them it warns and changes nothing.
"""

from __future__ import annotations

import collections
import logging
import socket
import threading
import time

log = logging.getLogger("jaxview.hw.tello")

THREAD_NAME = "jaxview-tello-state"
RETRY_S = 0.1  # s: the wait after a socket error before reading again
POLL_S = 0.5  # s: the longest wait in one read (a closed socket ends the receiver within it)
dropped: collections.Counter[str] = collections.Counter()  # host -> state datagrams dropped as malformed
_lock = threading.Lock()


def _sdk():
    from djitellopy import tello as sdk

    return sdk


def robust_state_receiver(sock: socket.socket | None = None) -> None:
    """Read state datagrams forever (a daemon thread's target): each from a known drone's
    address replaces its ``drones[host]["state"]``; one that is not ASCII, or that
    `parse_state_line` refuses, is dropped and counted in `dropped`. ``sock``: bound to the
    state port already (None: bind it here, as djitellopy's own receiver does); closing it
    ends the receiver."""
    sdk = _sdk()
    if sock is None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("", sdk.Tello.STATE_UDP_PORT))
    sock.settimeout(POLL_S)  # so that a close is noticed: a blocked recvfrom does not see it
    while True:
        try:
            data, address = sock.recvfrom(1024)
        except OSError as exc:
            if sock.fileno() == -1:  # closed: the receiver's end
                return
            if isinstance(exc, TimeoutError):
                continue
            log.error("Tello state socket: %r; reading again in %.1f s", exc, RETRY_S)
            time.sleep(RETRY_S)
            continue
        host = address[0]
        entry = sdk.drones.get(host)
        if entry is None:
            continue
        try:
            state = parse_state_line(sdk.Tello, data.decode("ascii"))
        except Exception as exc:  # noqa: BLE001 (a bad datagram, never the end of the receiver)
            dropped[host] += 1
            if dropped[host] == 1 or dropped[host] % 100 == 0:
                log.error("Tello %s: malformed state datagram dropped (%d so far): %r", host, dropped[host], exc)
            continue
        entry["state"] = state


def parse_state_line(tello_cls, line: str) -> dict:
    """djitellopy's ``parse_state`` of one state line, which never raises on text: a line
    in which it finds none of the fields it knows (``state_field_converters``) raises
    ValueError here, so ASCII junk is not taken for a fresh state packet. Its "ok" (the
    empty state) is kept, as djitellopy keeps it."""
    state = tello_cls.parse_state(line)
    if not state and line.strip() == "ok":
        return state
    known = getattr(tello_cls, "state_field_converters", None)
    if not state or (known is not None and not any(key in known for key in state)):
        raise ValueError(f"no state field in {line[:60]!r}")
    return state


def _running_receivers() -> dict[str, bool]:
    """Which state receivers are alive: {"ours": ..., "djitellopy": ...} (by thread name;
    Python names a thread after its target, "Thread-N (udp_state_receiver)")."""
    names = [t.name for t in threading.enumerate() if t.is_alive()]
    return {
        "ours": any(n == THREAD_NAME or n.endswith("(robust_state_receiver)") for n in names),
        "djitellopy": any(n.endswith("(udp_state_receiver)") for n in names),
    }


def ensure_state_receiver() -> str:
    """Make the process's Tello state receiver `robust_state_receiver`, where possible.
    Returns what it found or did: "installed" (djitellopy will start ours), "running" (ours
    is), "restarted" (djitellopy's had ended: ours now reads the port), "djitellopy" (its own
    is running and cannot be replaced: warned) or "unsupported" (an unknown djitellopy)."""
    sdk = _sdk()
    with _lock:
        if not hasattr(sdk, "threads_initialized") or not hasattr(sdk, "drones"):
            log.warning("djitellopy %s: its state receiver is not hardened", getattr(sdk, "__version__", "?"))
            return "unsupported"
        if not sdk.threads_initialized:
            sdk.Tello.udp_state_receiver = staticmethod(robust_state_receiver)
            return "installed"
        running = _running_receivers()
        if running["ours"]:
            return "running"
        if running["djitellopy"]:
            log.warning(
                "djitellopy's own Tello state receiver is running (a Tello was made before the driver): "
                "one malformed state datagram ends it, and the run then lands on the stale state"
            )
            return "djitellopy"
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(("", sdk.Tello.STATE_UDP_PORT))  # freed by the receiver that ended, normally
        except OSError as exc:
            sock.close()
            raise OSError(
                f"the Tello state receiver had ended and its port {sdk.Tello.STATE_UDP_PORT} is still held "
                f"({exc}): no drone state can be read in this process"
            ) from exc
        threading.Thread(target=robust_state_receiver, args=(sock,), name=THREAD_NAME, daemon=True).start()
        log.warning("the Tello state receiver had ended: restarted")
        return "restarted"
