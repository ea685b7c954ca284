"""The paper's PD velocity controller for the Tello, shared by the simulator and `hw/`.

At 120 Hz, on the error between the commanded and measured pose, in the
drone's yaw frame: horizontal u = k_h e + d_h (e - e_prev), vertical
u = k_v e + d_v (e - e_prev) (per-tick differences), yaw rate u = k_yaw e;
clamped to the Tello's limits and quantised to its ``rc`` integers (-100..100
of each limit). Returns body-frame [forward, left, up, yaw rate] commands.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxview.config import Config


def wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclasses.dataclass(frozen=True)
class PDGains:
    k_h: float = 0.8
    d_h: float = 5.0
    k_v: float = 3.0
    d_v: float = 2.0
    k_yaw: float = 3.0
    max_v_h: float = 0.2  # m/s
    max_v_v: float = 0.3  # m/s
    max_yaw_rate: float = 2.0  # rad/s

    @staticmethod
    def from_config(cfg: Config) -> "PDGains":
        return PDGains(cfg.k_h, cfg.d_h, cfg.k_v, cfg.d_v, cfg.k_yaw, cfg.max_v_h, cfg.max_v_v, cfg.max_yaw_rate)

    @property
    def limits(self) -> np.ndarray:
        return np.array([self.max_v_h, self.max_v_h, self.max_v_v, self.max_yaw_rate])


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
        err[3] = wrap(err[3])
        c, s = np.cos(measured[3]), np.sin(measured[3])
        body = np.array([c * err[0] + s * err[1], -s * err[0] + c * err[1], err[2], err[3]])
        d_err = np.zeros(4) if self.prev_error is None else body - self.prev_error
        self.prev_error = body
        u = np.array([g.k_h * body[0] + g.d_h * d_err[0], g.k_h * body[1] + g.d_h * d_err[1],
                      g.k_v * body[2] + g.d_v * d_err[2], g.k_yaw * body[3]])
        h = np.linalg.norm(u[:2])
        if h > g.max_v_h:
            u[:2] *= g.max_v_h / h
        u[2:] = np.clip(u[2:], -g.limits[2:], g.limits[2:])
        return quantise_rc(u, g.limits)

    def velocity(self, rc: np.ndarray) -> np.ndarray:
        """Body-frame velocity (m/s, rad/s) an rc command asks for."""
        return np.asarray(rc, float) * self.gains.limits / 100.0
