"""The paper's PD velocity controller for the Tello, shared by the simulator and `hw/`.

At 120 Hz, on the error between the commanded and measured pose, in the
drone's yaw frame: horizontal u = k_h e + d_h (e - e_prev), vertical
u = k_v e + d_v (e - e_prev) (per-tick differences), yaw rate u = k_yaw e;
clamped to the Tello's limits and quantised to its ``rc`` integers (-100..100
of each limit). Returns body-frame [forward, left, up, yaw rate] commands.
"""

from __future__ import annotations

import numpy as np

from jaxview.config import PDGains
from jaxview.frames import wrap_angle

__all__ = ["PDGains", "TelloPD", "quantise_rc"]


def quantise_rc(u: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Velocity commands as the Tello receives them: integers -100..100 of each limit."""
    return np.clip(np.round(100.0 * np.asarray(u) / limits), -100, 100)


class TelloPD:
    """Stateful PD (it remembers the previous error)."""

    def __init__(self, gains: PDGains | None = None):
        self.gains = gains or PDGains()
        self.prev_error = None

    def reset(self) -> None:
        self.prev_error = None

    def rc(self, command: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """The rc integers [forward, left, up, yaw] (each -100..100) for this tick."""
        g = self.gains
        err = np.asarray(command, float) - np.asarray(measured, float)
        err[3] = wrap_angle(err[3])
        c, s = np.cos(measured[3]), np.sin(measured[3])
        body = np.array([c * err[0] + s * err[1], -s * err[0] + c * err[1], err[2], err[3]])
        d_err = np.zeros(4) if self.prev_error is None else body - self.prev_error
        self.prev_error = body
        u = np.array(
            [
                g.k_h * body[0] + g.d_h * d_err[0],
                g.k_h * body[1] + g.d_h * d_err[1],
                g.k_v * body[2] + g.d_v * d_err[2],
                g.k_yaw * body[3],
            ]
        )
        h = np.linalg.norm(u[:2])
        if h > g.max_v_h:
            u[:2] *= g.max_v_h / h
        u[2:] = np.clip(u[2:], -g.limits[2:], g.limits[2:])
        return quantise_rc(u, g.limits)

    def velocity(self, rc: np.ndarray) -> np.ndarray:
        """Body-frame velocity (m/s, rad/s) an rc command asks for."""
        return np.asarray(rc, float) * self.gains.limits / 100.0
