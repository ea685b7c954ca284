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
        ``move_v_h``, ``move_v_v``)."""
        g = self.gains
        err = np.asarray(command, float) - np.asarray(measured, float)
        err[3] = wrap_angle(err[3])
        c, s = np.cos(measured[3]), np.sin(measured[3])
        body = np.array([c * err[0] + s * err[1], -s * err[0] + c * err[1], err[2], err[3]])
        d_err = np.zeros(4) if self.prev_error is None else body - self.prev_error
        self.prev_error = body
        k_h = g.move_k_h if moving else g.k_h
        u = np.array(
            [
                k_h * body[0] + g.d_h * d_err[0],
                k_h * body[1] + g.d_h * d_err[1],
                g.k_v * body[2] + g.d_v * d_err[2],
                g.k_yaw * body[3],
            ]
        )
        v_h, v_v = (g.move_v_h, g.move_v_v) if moving else (g.max_v_h, g.max_v_v)
        h = np.linalg.norm(u[:2])
        if h > v_h:
            u[:2] *= v_h / h
        u[2] = np.clip(u[2], -v_v, v_v)
        u[3] = np.clip(u[3], -g.max_yaw_rate, g.max_yaw_rate)
        rc = quantise_rc(u, g.rc_scale)
        if np.linalg.norm(rc[:2] / g.rc_scale[:2]) > v_h:  # rounding up must not exceed the limit
            rc[:2] = np.trunc(u[:2] * g.rc_scale[:2])
        return rc

    def velocity(self, rc: np.ndarray) -> np.ndarray:
        """Body-frame velocity (m/s, rad/s) an rc command asks for."""
        return np.asarray(rc, float) / self.gains.rc_scale
