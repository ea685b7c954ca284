"""The Ryze Tello through djitellopy, made fail-safe.

`TelloDriver` wraps a ``djitellopy.Tello`` (or any object with its methods):

* ``send(rc)`` sends body-frame rc integers [forward, left, up, yaw] (this
  project's order) as djitellopy's (left_right, forward_backward, up_down, yaw);
  anything that is not four finite numbers is replaced by hover and counted in
  ``rejected_rc``: no non-finite or out-of-range rc ever leaves. It never raises.
* ``land()`` hovers, then sends ``land`` and re-sends it until the drone
  acknowledges (``attempts`` attempts of ``timeout_s`` each, spaced even when a
  send fails at once), whatever ``flying`` says (a
  take-off that was not acknowledged may still have flown). From its first call
  on, ``send`` sends nothing: no rc follows a land. It never raises.
* ``state_age()`` is the drone's liveness: the age (s) of its newest state
  packet (djitellopy replaces its state dict on each packet, about 10 Hz), or
  None before the first. rc commands expect no reply, so this is the only way
  to notice a drone that stopped answering, and streaming rc defeats the
  Tello's own 15 s no-command auto-land: the supervisor must watch it.
* ``battery()`` reads the newest state packet, never blocks.

All sends hold one lock, so a land from the watchdog thread is never
interleaved with an rc from the control thread.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time

from jaxview.control import safe_rc

log = logging.getLogger("jaxview.hw.tello")


def sdk_timeout(seconds: float) -> int:
    """djitellopy takes whole seconds (it type-checks an int): at least 1, rounded up."""
    return max(1, math.ceil(seconds))


class TelloDriver:
    def __init__(
        self,
        host: str = "192.168.10.1",
        response_timeout_s: float = 2.0,
        tello=None,
        port: int | None = None,
        clock=time.monotonic,
    ):
        """``port`` overrides the drone's SDK port (8889): the simulated Tello on this host."""
        if tello is None:
            from djitellopy import Tello

            # djitellopy logs every rc at INFO through its own handler, while our lock is held
            logging.getLogger("djitellopy").setLevel(logging.WARNING)
            tello = Tello(host=host, retry_count=1)
            if port is not None:
                tello.address = (host, int(port))
        self.tello = tello
        self.timeout = response_timeout_s
        self.clock = clock
        self.ok = True
        self.flying = False
        self.landing = False  # latched by the first land(): no rc after it
        self.landed = False  # the drone acknowledged a land
        self._takeoff_unanswered = False  # a take-off was sent and its reply never read (Ctrl-C, a timeout)
        self.rejected_rc = 0
        self.sent_rc = 0
        self.failed_rc = 0  # rc writes that raised (socket or SDK errors)
        self._first_rc_t: float | None = None  # when the first rc was tried
        self._last_rc_t: float | None = None  # when the newest rc left without an error
        self._lock = threading.RLock()
        self._state_obj = self._current_state()
        self._state_seen: float | None = None

    # ------------------------------------------------------------------ state
    def _current_state(self):
        try:
            return self.tello.get_current_state()
        except Exception:
            return None

    def state_age(self) -> float | None:
        """Age (s) of the newest state packet, or None before the first one."""
        state = self._current_state()
        now = self.clock()
        if state is not None and state is not self._state_obj and state:
            self._state_obj, self._state_seen = state, now
        return None if self._state_seen is None else now - self._state_seen

    def battery(self) -> float | None:
        """Battery (%) from the newest state packet, or None."""
        self.state_age()  # take the newest packet
        try:
            return float(self._state_obj["bat"]) if self._state_obj else None
        except (KeyError, TypeError, ValueError):
            return None

    # ------------------------------------------------------------------ commands
    def connect(self, state_wait_s: float = 1.0) -> None:
        """Enter SDK mode and wait for the first state packet (raises if the drone does not
        answer: nothing is flying yet). djitellopy's own ``connect`` waits its fixed 7 s."""
        self.tello.send_control_command("command", timeout=sdk_timeout(self.timeout))
        deadline = self.clock() + state_wait_s
        while self.state_age() is None and self.clock() < deadline:
            time.sleep(0.02)
        if self.state_age() is None:
            raise ConnectionError("the Tello answered 'command' but sends no state packets")

    def takeoff(self) -> None:
        """Take off (djitellopy waits for the acknowledgement). ``flying`` is set first:
        a take-off that raised may still have flown, and landing must not be skipped."""
        if self.landing:
            raise RuntimeError("take-off refused: landing already started")
        self.flying = True
        self._takeoff_unanswered = True
        self.tello.takeoff()  # not under the lock: a land from another thread must not wait 20 s
        self._takeoff_unanswered = False

    def send(self, rc) -> bool:
        """Send body-frame rc integers [forward, left, up, yaw]; False if refused or failed."""
        values, usable = safe_rc(rc)
        if not usable:
            self.rejected_rc += 1
            log.error("refused rc %r: not four finite numbers; sending hover", rc)
        with self._lock:
            if self.landing:
                return False
            fwd, left, up, yaw = values
            if self._first_rc_t is None:
                self._first_rc_t = self.clock()
            try:
                # the SDK's rc: left_right (right positive), forward_backward, up_down, yaw (clockwise
                # positive); sent directly: djitellopy's send_rc_control drops rc within 1 ms of the
                # last by time.time(), and a wall-clock step backwards would drop them all
                self.tello.send_command_without_return(f"rc {-left} {fwd} {up} {-yaw}")
                self.sent_rc += 1
                self._last_rc_t = self.clock()
                self.ok = True
            except Exception as exc:  # socket errors, SDK errors: fail safe, do not crash mid-flight
                if self.ok:  # log the first of a run of failures, not each
                    log.error("rc command failed: %s", exc)
                self.failed_rc += 1
                self.ok = False
        return self.ok and usable

    def rc_age(self) -> float | None:
        """Seconds since an rc last left without an error (since the first try, if none
        has): the supervisor lands when rc stops reaching the drone. None before any rc."""
        if self._first_rc_t is None:
            return None
        return self.clock() - (self._first_rc_t if self._last_rc_t is None else self._last_rc_t)

    def hover(self) -> bool:
        return self.send((0, 0, 0, 0))

    def land(self, attempts: int = 5, timeout_s: float | None = None) -> bool:
        """Hover, then ``land`` until acknowledged; True once the drone acknowledged. Never raises.

        Each attempt takes its full ``timeout_s`` (s), even when sending fails at once (a
        link that is down now may be back for the next attempt); djitellopy's reply queue is
        emptied first, so a late reply to an earlier command is not taken for the land's."""
        timeout_s = self.timeout if timeout_s is None else float(timeout_s)
        locked = self._lock.acquire(timeout=0.5)  # a stuck sender must not keep the land from leaving
        if not locked:
            log.error("the driver lock is held: landing without it")
        try:
            if self.landed:
                return True
            if not self.landing:
                self.landing = True
                try:
                    self.tello.send_command_without_return("rc 0 0 0 0")
                except Exception as exc:
                    log.error("hover before land failed: %s", exc)
            for attempt in range(1, max(1, int(attempts)) + 1):
                deadline = self.clock() + timeout_s
                if self._land_once(timeout_s, attempt, attempts):
                    return True
                time.sleep(max(0.0, deadline - self.clock()))
            return False
        finally:
            if locked:
                self._lock.release()

    def _land_once(self, timeout_s: float, attempt: int, attempts: int) -> bool:
        try:
            with contextlib.suppress(Exception):  # djitellopy: stale replies; a negative sleep after a clock step
                self.tello.get_own_udp_object()["responses"].clear()
                t_last = self.tello.last_received_command_timestamp
                self.tello.last_received_command_timestamp = min(t_last, time.time())
            # djitellopy's land() waits its 7 s default and raises; ask directly
            if self.tello.send_control_command("land", timeout=sdk_timeout(timeout_s)):
                if self._takeoff_unanswered:
                    # the take-off's own late "ok" may be what arrived (a drone still climbing ignores a
                    # land): not proof of landing. Once, then the next attempt's reply counts
                    self._takeoff_unanswered = False
                    log.warning("an 'ok' after an unanswered take-off may be the take-off's: sending land again")
                    return False
                self.landed, self.flying = True, False
                with contextlib.suppress(Exception):
                    self.tello.is_flying = False
                log.info("land acknowledged (attempt %d)", attempt)
                return True
            log.error("land not acknowledged (attempt %d of %d)", attempt, attempts)
        except Exception as exc:
            log.error("land attempt %d of %d failed: %s", attempt, attempts, exc)
        return False

    def close(self) -> None:
        try:
            self.tello.is_flying = False  # land() already retried; djitellopy's end() would wait 7 s more
            self.tello.stream_on = False  # the video driver sent its streamoff; end() would wait 7 s more
            self.tello.end()
        except Exception as exc:
            log.error("closing the Tello: %r", exc)
        finally:
            # djitellopy's __del__ calls end() again, which deletes the process-wide entry for this
            # host: a newer Tello on the same address would lose its replies. Point it elsewhere.
            with contextlib.suppress(Exception):
                self.tello.address = (f"closed-{id(self.tello)}", self.tello.address[1])
