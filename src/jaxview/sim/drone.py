"""A simulated Ryze Tello: 4-DoF (x, y, z, yaw), driven like the real one.

The paper's PD velocity controller runs at 120 Hz on the error between the
commanded and measured pose: horizontal u = k_h e + d_h (e - e_prev) in the
drone's yaw frame, vertical u = k_v e + d_v (e - e_prev), yaw rate
u = k_yaw e (per-tick differences, so d has units of s^-1 x tick). Commands are
clamped to the Tello's limits and quantised like its ``rc`` integers
(-100..100 of the limit), the body velocity follows with a first-order lag,
and a bounded disturbance (an Ornstein-Uhlenbeck wobble clipped to
+-disturbance) is added to the true pose on top of the controlled motion, so
the worst-case tracking error while hovering is the disturbance bound
(Delta-p by default).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxview.config import Config


def wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclasses.dataclass(frozen=True)
class TelloParams:
    k_h: float = 0.8
    d_h: float = 5.0
    k_v: float = 3.0
    d_v: float = 2.0
    k_yaw: float = 3.0
    max_v_h: float = 0.2  # m/s
    max_v_v: float = 0.3  # m/s
    max_yaw_rate: float = 2.0  # rad/s
    rate_hz: float = 120.0
    lag_s: float = 0.25  # first-order velocity response
    disturbance: tuple[float, float, float] = (0.05, 0.05, 0.02)  # m, bound of the wobble per axis
    wobble_time_s: float = 0.7  # correlation time of the wobble

    @staticmethod
    def from_config(cfg: Config) -> "TelloParams":
        return TelloParams(cfg.k_h, cfg.d_h, cfg.k_v, cfg.d_v, cfg.k_yaw, cfg.max_v_h, cfg.max_v_v,
                           cfg.max_yaw_rate, cfg.control_rate_hz, disturbance=tuple(cfg.dp))


def quantise_rc(u: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Velocity commands as the Tello receives them: integers -100..100 of each limit."""
    rc = np.clip(np.round(100.0 * u / limits), -100, 100)
    return rc * limits / 100.0


class SimulatedTello:
    """The simulated drone. ``pose`` is the true pose [x, y, z, yaw]."""

    def __init__(self, start, params: TelloParams | None = None, seed: int = 0):
        self.p = params or TelloParams()
        self.nominal = np.asarray(start, float).copy()
        self.velocity = np.zeros(4)  # world-frame vx, vy, vz and yaw rate
        self.wobble = np.zeros(3)
        self.prev_error = np.zeros(4)
        self.rng = np.random.default_rng(seed)
        self.limits = np.array([self.p.max_v_h, self.p.max_v_h, self.p.max_v_v, self.p.max_yaw_rate])

    @property
    def dt(self) -> float:
        return 1.0 / self.p.rate_hz

    @property
    def pose(self) -> np.ndarray:
        out = self.nominal.copy()
        out[:3] += self.wobble
        return out

    def controller(self, command: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """The PD velocity command (body frame: forward, left, up, yaw rate), quantised."""
        err = np.asarray(command, float) - measured
        err[3] = wrap(err[3])
        c, s = np.cos(measured[3]), np.sin(measured[3])
        body = np.array([c * err[0] + s * err[1], -s * err[0] + c * err[1], err[2], err[3]])
        d_err = body - self.prev_error
        self.prev_error = body
        u = np.array([self.p.k_h * body[0] + self.p.d_h * d_err[0],
                      self.p.k_h * body[1] + self.p.d_h * d_err[1],
                      self.p.k_v * body[2] + self.p.d_v * d_err[2],
                      self.p.k_yaw * body[3]])
        h = np.linalg.norm(u[:2])
        if h > self.p.max_v_h:
            u[:2] *= self.p.max_v_h / h
        u[2:] = np.clip(u[2:], -self.limits[2:], self.limits[2:])
        return quantise_rc(u, self.limits)

    def tick(self, command: np.ndarray, measured: np.ndarray | None = None) -> np.ndarray:
        """Advance one controller period (1/rate_hz s) towards ``command``; returns the true pose.

        The PD acts on ``measured`` if given, else on the smooth (nominal) pose: the
        wobble stands for fast oscillations the controller cannot follow, which is
        what bounds the hover error by the disturbance."""
        measured = self.nominal if measured is None else measured
        u = self.controller(command, measured)
        c, s = np.cos(self.nominal[3]), np.sin(self.nominal[3])
        target = np.array([c * u[0] - s * u[1], s * u[0] + c * u[1], u[2], u[3]])
        alpha = 1.0 - np.exp(-self.dt / self.p.lag_s)
        self.velocity += alpha * (target - self.velocity)
        self.nominal += self.velocity * self.dt
        self.nominal[3] = wrap(self.nominal[3])
        bound = np.asarray(self.p.disturbance, float)
        if np.any(bound > 0):
            theta = self.dt / self.p.wobble_time_s
            noise = self.rng.normal(size=3) * bound * np.sqrt(2 * theta)
            self.wobble = np.clip(self.wobble * (1 - theta) + noise, -bound, bound)
        return self.pose
