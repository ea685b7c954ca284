"""The Ryze Tello through djitellopy, behind a fail-safe wrapper.

`TelloDriver.send(rc)` sends ``rc forward left up yaw`` (djitellopy's
left_right, forward_backward, up_down, yaw order) and never raises: a failure
marks the drone as not answering, which the supervisor turns into a landing.
`hover` sends zeros; `land` tries the SDK's land command and never raises.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger("jaxview.hw.tello")


class TelloDriver:
    def __init__(self, host: str = "192.168.10.1", response_timeout_s: float = 2.0, tello=None):
        if tello is None:
            from djitellopy import Tello

            Tello.RESPONSE_TIMEOUT = response_timeout_s
            tello = Tello(host=host, retry_count=1)
        self.tello = tello
        self.timeout = response_timeout_s
        self.ok = True
        self.flying = False

    def connect(self) -> None:
        """Enter SDK mode (raises if the drone does not answer: nothing is flying yet)."""
        self.tello.connect()

    def battery(self) -> int | None:
        try:
            return int(self.tello.get_battery())
        except Exception:  # a state read must not stop the loop
            return None

    def takeoff(self) -> None:
        self.tello.takeoff()  # djitellopy waits up to its 20 s takeoff timeout
        self.flying = True

    def send(self, rc: np.ndarray) -> bool:
        """Send body-frame rc integers [forward, left, up, yaw]; False if it failed."""
        fwd, left, up, yaw = (int(v) for v in np.clip(np.round(rc), -100, 100))
        try:
            # djitellopy: left_right (right positive), forward_backward, up_down, yaw (clockwise positive)
            self.tello.send_rc_control(-left, fwd, up, -yaw)
        except Exception as exc:  # socket errors, SDK errors: fail safe, do not crash mid-flight
            log.error("rc command failed: %s", exc)
            self.ok = False
        return self.ok

    def hover(self) -> bool:
        return self.send(np.zeros(4))

    def land(self) -> bool:
        """Land; True if the drone acknowledged. Never raises."""
        if not self.flying:
            return True
        try:
            self.tello.send_rc_control(0, 0, 0, 0)
            # djitellopy's land() waits its 7 s default; a fail-safe should not
            self.tello.send_control_command("land", timeout=max(1, int(round(self.timeout))))
            self.tello.is_flying = False
            self.flying = False
            return True
        except Exception as exc:
            log.error("land failed: %s; sending 'land' once more without waiting", exc)
            try:
                self.tello.send_command_without_return("land")
            except Exception:
                pass
            return False

    def close(self) -> None:
        try:
            self.tello.end()
        except Exception:
            pass
