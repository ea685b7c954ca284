"""A Tello stand-in that speaks the real SDK's UDP text protocol (for tests and dry runs).

Listens on UDP 8889 for commands, answers ``ok`` (``battery?`` -> ``87``), takes
``rc a b c d`` silently, sends state strings to the sender's port 8890 at
10 Hz, and logs every command as a JSON line. ``--silent-after S`` stops
answering and sending state after S seconds, like a drone that drops out.
Run it where the drone's address lives (a network namespace in the tests):

    python -m jaxview.hw.fake_tello --log tello.jsonl [--silent-after 5]
"""

from __future__ import annotations

import argparse
import json
import socket
import threading
import time

STATE = (
    "mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:0;roll:0;yaw:0;vgx:0;vgy:0;vgz:0;templ:60;temph:62;tof:10;h:0;"
    "bat:87;baro:0.00;time:0;agx:0.00;agy:0.00;agz:-1000.00;\r\n"
)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--log", required=True)
    ap.add_argument("--port", type=int, default=8889)
    ap.add_argument("--state-port", type=int, default=8890)
    ap.add_argument("--silent-after", type=float, default=None)
    ap.add_argument("--lifetime", type=float, default=120.0, help="exit after this many seconds")
    args = ap.parse_args(argv)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("0.0.0.0", args.port))
    sock.settimeout(0.05)
    state_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.monotonic()
    client = {"addr": None}
    stop = threading.Event()

    def silent() -> bool:
        return args.silent_after is not None and time.monotonic() - t0 > args.silent_after

    def send_state():
        while not stop.is_set():
            if client["addr"] and not silent():
                state_sock.sendto(STATE.encode(), (client["addr"][0], args.state_port))
            time.sleep(0.1)

    threading.Thread(target=send_state, daemon=True).start()
    with open(args.log, "a", buffering=1) as log:
        while time.monotonic() - t0 < args.lifetime:
            try:
                data, addr = sock.recvfrom(1024)
            except TimeoutError:
                continue
            cmd = data.decode(errors="replace").strip()
            client["addr"] = addr
            log.write(json.dumps({"t": time.monotonic() - t0, "cmd": cmd, "answered": not silent()}) + "\n")
            if silent() or cmd.startswith("rc "):
                continue
            sock.sendto(b"87" if cmd == "battery?" else b"ok", addr)
    stop.set()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
