"""`jaxview.hw.tello_state`: the Tello state receiver that a malformed datagram cannot end,
and how `ensure_state_receiver` puts it in place. Run against a stand-in of djitellopy's
module (its own port and drone table), so the process's real djitellopy threads, which the
Tello flights share, are untouched; a real UDP socket carries the datagrams."""

import socket
import threading
import time
import types

import pytest

from jaxview.hw import tello_state


def fake_sdk(port: int, initialized: bool):
    """The parts of djitellopy's ``tello`` module the receiver uses, its own parse_state included."""
    from djitellopy import Tello

    cls = type(
        "Tello",
        (),
        {
            "STATE_UDP_PORT": port,
            "parse_state": Tello.parse_state,
            "state_field_converters": Tello.state_field_converters,
            "udp_state_receiver": None,
        },
    )
    return types.SimpleNamespace(threads_initialized=initialized, drones={"127.0.0.1": {"state": {}}}, Tello=cls)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout_s=2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)
    return predicate()


def test_before_djitellopys_threads_start_its_receiver_is_replaced(monkeypatch):
    sdk = fake_sdk(free_port(), initialized=False)
    monkeypatch.setattr(tello_state, "_sdk", lambda: sdk)
    assert tello_state.ensure_state_receiver() == "installed"
    assert sdk.Tello.udp_state_receiver is tello_state.robust_state_receiver


def test_an_ended_receiver_is_restarted_and_reads_on_past_malformed_datagrams(monkeypatch):
    port = free_port()
    sdk = fake_sdk(port, initialized=True)  # djitellopy started its receiver, and it has ended
    monkeypatch.setattr(tello_state, "_sdk", lambda: sdk)
    monkeypatch.setattr(tello_state, "THREAD_NAME", f"test-tello-state-{port}")
    monkeypatch.setattr(tello_state, "dropped", tello_state.collections.Counter())
    monkeypatch.setattr(tello_state, "_running_receivers", lambda: {"ours": False, "djitellopy": False})
    assert tello_state.ensure_state_receiver() == "restarted"
    (thread,) = [t for t in threading.enumerate() if t.name == tello_state.THREAD_NAME]
    table = sdk.drones["127.0.0.1"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
        # two not ASCII, two ASCII lines with no state field in them, then a state
        for payload in (b"\xff\xfe bat:10;", b"bat:\xe9;", b"hello", b"pitch:;;:;bat:abc;", b"pitch:1;bat:42;"):
            out.sendto(payload, ("127.0.0.1", port))
        assert wait_for(lambda: table["state"].get("bat") == 42), table
        assert tello_state.dropped["127.0.0.1"] == 4
        first = table["state"]
        out.sendto(b"pitch:2;bat:41;", ("127.0.0.1", port))
        assert wait_for(lambda: table["state"] is not first and table["state"]["bat"] == 41)  # a new dict each
    # datagrams from an address that is not a known drone are not read
    sdk.drones.clear()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
        out.sendto(b"\xff", ("127.0.0.1", port))
    time.sleep(0.1)
    assert tello_state.dropped["127.0.0.1"] == 4
    # closing the socket ends it (the thread holds it: find it through the frame's locals)
    sock = next(s for s in _sockets_bound_to(port))
    sock.close()
    thread.join(timeout=2.0)
    assert not thread.is_alive()


def _sockets_bound_to(port: int):
    import gc

    for obj in gc.get_objects():
        if isinstance(obj, socket.socket) and obj.fileno() != -1:
            try:
                if obj.getsockname()[1] == port:
                    yield obj
            except OSError:
                continue


@pytest.mark.parametrize(
    "running, found",
    [({"ours": True, "djitellopy": False}, "running"), ({"ours": False, "djitellopy": True}, "djitellopy")],
)
def test_a_running_receiver_is_left_alone(monkeypatch, running, found):
    sdk = fake_sdk(free_port(), initialized=True)
    monkeypatch.setattr(tello_state, "_sdk", lambda: sdk)
    monkeypatch.setattr(tello_state, "_running_receivers", lambda: running)
    assert tello_state.ensure_state_receiver() == found
    assert sdk.Tello.udp_state_receiver is None


def test_an_unknown_djitellopy_is_left_as_it_is(monkeypatch):
    monkeypatch.setattr(tello_state, "_sdk", lambda: types.SimpleNamespace(Tello=None))
    assert tello_state.ensure_state_receiver() == "unsupported"


def test_receivers_are_told_apart_by_their_thread_names():
    release = threading.Event()

    def udp_state_receiver():  # djitellopy's target's name
        release.wait()

    t = threading.Thread(target=udp_state_receiver, daemon=True)
    t.start()
    try:
        assert tello_state._running_receivers()["djitellopy"]
    finally:
        release.set()
        t.join()


def test_a_state_line_needs_a_field_djitellopy_knows():
    from djitellopy import Tello

    assert tello_state.parse_state_line(Tello, "pitch:1;roll:0;bat:87;\r\n")["bat"] == 87
    assert tello_state.parse_state_line(Tello, "ok") == {}  # djitellopy's empty state, kept
    for junk in ("hello", "a:b;c:d;", "pitch:;;:;bat:abc;"):
        with pytest.raises(ValueError, match="no state field"):
            tello_state.parse_state_line(Tello, junk)
