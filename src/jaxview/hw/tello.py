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
* ``battery()`` reads the newest state packet, never blocks; a packet without a
  usable reading keeps the last one for `BATTERY_HOLD_S`, then None (land).
  djitellopy's process-wide state receiver is replaced by one that a malformed
  datagram cannot end (`jaxview.hw.tello_state`; ``state_dropped`` counts them).
* ``takeoff(abort=...)`` waits for the climb's acknowledgement while asking
  ``abort()`` every `POLL_S` whether to stop (the caller's supervision of the
  climb). Every reply (``command``, ``takeoff``, ``land``) is awaited here, on
  the injected monotonic clock (`ask`), not by djitellopy on ``time.time()``.

The rc sends and the land hold one lock, so a land from the watchdog thread is
never interleaved with an rc from the control thread (connect and take-off come
before the flight's threads start).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable

from jaxview.control import safe_rc
from jaxview.hw import tello_state

log = logging.getLogger("jaxview.hw.tello")


TAKEOFF_TIMEOUT_S = 20.0  # s: djitellopy's own take-off wait (the drone answers once it has climbed)
BATTERY_HOLD_S = 1.0  # s: a state packet without a usable battery reading keeps the last one this long
POLL_S = 0.02  # s: how often a wait for a reply looks at the reply queue (and asks its ``abort``)


class TakeoffAborted(RuntimeError):
    """The take-off's wait was ended by its ``abort`` (a land request, a stale pose...): land."""


class TakeoffFailed(RuntimeError):
    """The drone did not acknowledge the take-off (it may still have flown): land."""


def is_ok(reply: str | None) -> bool:
    """Whether an SDK reply acknowledges its command ("ok"; djitellopy's test, case-blind)."""
    return reply is not None and "ok" in reply.lower()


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
            tello_state.ensure_state_receiver()  # one bad datagram must not end it
            tello = Tello(host=host, retry_count=1)
            if port is not None:
                tello.address = (host, int(port))
        self.tello = tello
        self.host = host  # the drone's address (``close`` points the client's ``address`` elsewhere)
        self._dropped_before = tello_state.dropped[host]
        self.timeout = response_timeout_s
        self.clock = clock
        self.ok = True
        self.flying = False
        self.landing = False  # latched by the first land(): no rc after it
        self.landed = False  # the drone acknowledged a land
        self._takeoff_unanswered = False  # a take-off was sent and its reply never read (Ctrl-C, a timeout)
        self.rejected_rc = 0
        self._closed = False
        self.sent_rc = 0
        self.failed_rc = 0  # rc writes that raised (socket or SDK errors)
        self._first_rc_t: float | None = None  # when the first rc was tried
        self._last_rc_t: float | None = None  # when the newest rc left without an error
        self._lock = threading.RLock()
        self._state_obj = self._current_state()
        self._state_seen: float | None = None
        self._battery: tuple[float, float] | None = None  # the last usable reading (%) and when (s)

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

    @property
    def state_dropped(self) -> int:
        """State datagrams from this drone's address dropped as malformed since this driver
        was made (`jaxview.hw.tello_state`)."""
        return tello_state.dropped[self.host] - self._dropped_before

    def battery(self) -> float | None:
        """Battery (%) from the newest state packet; when that packet has no usable reading
        (djitellopy drops a field it cannot parse), the last one for up to `BATTERY_HOLD_S`,
        then None (the supervisor lands: a flight must not go on blind to its battery)."""
        self.state_age()  # take the newest packet
        try:
            value = float(self._state_obj["bat"]) if self._state_obj else None
        except (KeyError, TypeError, ValueError):
            value = None
        now = self.clock()
        if value is not None:
            self._battery = (value, now)
            return value
        if self._battery is not None and now - self._battery[1] <= BATTERY_HOLD_S:
            return self._battery[0]
        return None

    # ------------------------------------------------------------------ commands
    def connect(self, state_wait_s: float = 1.0) -> None:
        """Enter SDK mode and wait for the first state packet (raises if the drone does not
        answer: nothing is flying yet). djitellopy's own ``connect`` waits its fixed 7 s."""
        reply = self.ask("command", self.timeout)
        if not is_ok(reply):
            raise ConnectionError(f"the Tello did not enter SDK mode: {'no reply' if reply is None else repr(reply)}")
        deadline = self.clock() + state_wait_s
        while self.state_age() is None and self.clock() < deadline:
            time.sleep(0.02)
        if self.state_age() is None:
            raise ConnectionError("the Tello answered 'command' but sends no state packets")

    def takeoff(self, timeout_s: float | None = None, abort: Callable[[], str | None] | None = None) -> None:
        """Take off and wait for the acknowledgement (the drone sends it once it has climbed,
        about 5 s), at most ``timeout_s`` (s; default `TAKEOFF_TIMEOUT_S`). Nothing else supervises a climbing drone, so
        ``abort()`` is asked every `POLL_S` meanwhile: a reason it returns ends the wait with
        `TakeoffAborted` (the caller lands). A missing or refused acknowledgement raises
        `TakeoffFailed`. ``flying`` is set first: a take-off that raised may still have flown,
        and landing must not be skipped. The caller lands on the same thread (`HardwareRun`:
        the take-off comes before its other threads start); two waits for replies at once would
        share djitellopy's one reply queue."""
        if self.landing:
            raise RuntimeError("take-off refused: landing already started")
        self.flying = True
        self._takeoff_unanswered = True
        timeout_s = TAKEOFF_TIMEOUT_S if timeout_s is None else float(timeout_s)
        reply = self.ask("takeoff", timeout_s, abort)
        if not is_ok(reply):
            why = f"no acknowledgement in {timeout_s:.1f} s" if reply is None else f"the drone replied {reply!r}"
            raise TakeoffFailed(f"take-off: {why}")
        self._takeoff_unanswered = False
        with contextlib.suppress(Exception):
            self.tello.is_flying = True

    def ask(self, command: str, timeout_s: float, abort: Callable[[], str | None] | None = None) -> str | None:
        """Send an SDK ``command`` and wait for its reply, at most ``timeout_s`` (s) on
        ``clock`` (monotonic): the reply text, or None when none came. djitellopy's own wait
        runs on ``time.time()``, so a wall clock stepped back an hour waited an hour, with no
        re-send and signals ignored (a fault hunt). Its reply queue is emptied first, so a
        late reply to an earlier command is not taken for this one. ``abort()`` (see
        `takeoff`) is asked every `POLL_S`; a reason ends the wait with `TakeoffAborted`."""
        try:  # djitellopy's per-host reply queue; gone if another client of this host ended (its __del__)
            responses = self.tello.get_own_udp_object()["responses"]
            responses.clear()
        except Exception as exc:
            log.error("no reply queue for the drone (%r): sending %r without reading its reply", exc, command)
            responses = None
        self.tello.send_command_without_return(command)  # sent whatever the queue's state: a land must leave
        deadline = self.clock() + float(timeout_s)
        while True:
            if responses:
                try:
                    raw = responses.pop(0)
                except IndexError:  # emptied meanwhile by another waiter
                    continue
                return raw.decode("utf-8", errors="replace").strip() if isinstance(raw, bytes) else str(raw).strip()
            if abort is not None and (why := abort()) is not None:
                raise TakeoffAborted(why)
            if self.clock() >= deadline:
                return None
            time.sleep(POLL_S)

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
            reply = self.ask("land", timeout_s)  # djitellopy's land() waits its 7 s default, on the wall clock
            if is_ok(reply):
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
            log.error("land not acknowledged (attempt %d of %d): %s", attempt, attempts, reply or "no reply")
        except Exception as exc:
            log.error("land attempt %d of %d failed: %s", attempt, attempts, exc)
        return False

    def close(self) -> None:
        """End the djitellopy client (no command is sent: the landing comes first); once."""
        if self._closed:
            return
        self._closed = True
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
