"""The paper's PD velocity controller for the Tello, shared by the simulator and `hw/`.

At 120 Hz, on the error between the commanded and measured pose, in the
drone's yaw frame: horizontal u = k_h e + d_h (e - e_prev), vertical
u = k_v e + d_v (e - e_prev) (per-tick differences), yaw rate u = k_yaw e;
clamped to the speed limits and quantised to the Tello's ``rc`` integers
(-100..100) through the rc calibration (`PDGains.rc_scale`, rc per m/s and per
rad/s; default rc = 100 v as in the authors' reference driver). Returns
body-frame [forward, left, up, yaw rate] commands. `safe_rc` is the last gate
before any rc leaves for a drone: finite integers in -100..100, or hover.
"""

from __future__ import annotations

import math

import numpy as np

from jaxview.config import PDGains
from jaxview.frames import wrap_angle

__all__ = ["PDGains", "TelloPD", "quantise_rc", "safe_rc"]


def quantise_rc(u: np.ndarray, rc_scale: np.ndarray) -> np.ndarray:
    """Velocity commands (m/s, rad/s) as the Tello receives them: rc integers
    ``round(u * rc_scale)`` clipped to -100..100."""
    return np.clip(np.round(np.asarray(u, float) * rc_scale), -100, 100)


def safe_rc(rc) -> tuple[tuple[int, int, int, int], bool]:
    """The four rc integers to send, and whether ``rc`` was usable. Anything that is
    not four finite numbers becomes hover (0, 0, 0, 0), never an exception."""
    try:
        a = np.asarray(rc, dtype=float).reshape(4)
    except (TypeError, ValueError, OverflowError):
        return (0, 0, 0, 0), False
    if not np.all(np.isfinite(a)):
        return (0, 0, 0, 0), False
    fwd, left, up, yaw = (int(v) for v in np.clip(np.round(a), -100, 100))
    return (fwd, left, up, yaw), True


def _clip(x: float, limit: float) -> float:
    """x clamped to [-limit, limit]."""
    return min(max(x, -limit), limit)


class TelloPD:
    """Stateful PD (it remembers the previous error)."""

    def __init__(self, gains: PDGains | None = None):
        self.gains = gains or PDGains()
        self.prev_error = None

    def reset(self) -> None:
        self.prev_error = None

    def rc(self, command: np.ndarray, measured: np.ndarray, moving: bool = False) -> np.ndarray:
        """The rc integers [forward, left, up, yaw] (each -100..100) for this tick;
        ``moving``: flying to an alternate, with the move gain and speed limits (``move_k_h``,
        ``move_v_h``, ``move_v_v``).

        Written on Python floats: it runs at 120 Hz on the loop's thread, where numpy's
        per-call cost on 4-vectors was most of the simulated drone's time (the same
        arithmetic as the array form, tested against it)."""
        g = self.gains
        cx, cy, cz, cyaw = (float(v) for v in command)
        mx, my, mz, myaw = (float(v) for v in measured)
        ex, ey = cx - mx, cy - my
        c, s = math.cos(myaw), math.sin(myaw)
        body = (c * ex + s * ey, -s * ex + c * ey, cz - mz, float(wrap_angle(cyaw - myaw)))
        prev = self.prev_error
        d = (0.0, 0.0, 0.0, 0.0) if prev is None else tuple(b - p for b, p in zip(body, prev, strict=True))
        self.prev_error = body
        k_h = g.move_k_h if moving else g.k_h
        u0, u1 = k_h * body[0] + g.d_h * d[0], k_h * body[1] + g.d_h * d[1]
        u2, u3 = g.k_v * body[2] + g.d_v * d[2], g.k_yaw * body[3]
        v_h, v_v = (g.move_v_h, g.move_v_v) if moving else (g.max_v_h, g.max_v_v)
        h = math.sqrt(u0 * u0 + u1 * u1)
        if h > v_h:
            u0, u1 = u0 * (v_h / h), u1 * (v_h / h)
        u2 = _clip(u2, v_v)
        u3 = _clip(u3, g.max_yaw_rate)
        k_fwd, k_up, k_yaw = g.rc_per_mps_h, g.rc_per_mps_v, g.rc_per_radps
        rc = [_clip(float(round(u * k)), 100.0) for u, k in ((u0, k_fwd), (u1, k_fwd), (u2, k_up), (u3, k_yaw))]
        if math.sqrt((rc[0] / k_fwd) ** 2 + (rc[1] / k_fwd) ** 2) > v_h:  # rounding up must not exceed the limit
            rc[0], rc[1] = float(math.trunc(u0 * k_fwd)), float(math.trunc(u1 * k_fwd))
        return np.array(rc)

    def velocity(self, rc: np.ndarray) -> np.ndarray:
        """Body-frame velocity (m/s, rad/s) an rc command asks for."""
        return np.asarray(rc, float) / self.gains.rc_scale
