"""A simulated Ryze Tello: 4-DoF (x, y, z, yaw), driven like the real one.

The paper's PD velocity controller (`jaxview.control`, the same code `hw/`
runs) turns the pose error into the Tello's ``rc`` integers at 120 Hz, the
body velocity follows them with a first-order lag,
and a bounded disturbance (an Ornstein-Uhlenbeck wobble clipped to
+-disturbance) is added to the true pose on top of the controlled motion, so
the worst-case tracking error while hovering is the disturbance bound
(Delta-p by default).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxview.config import Config, CostParams, Rates
from jaxview.control import PDGains, TelloPD
from jaxview.frames import wrap_angle


@dataclasses.dataclass(frozen=True)
class TelloParams:
    """The simulated drone: controller gains, rate, response lag and disturbance."""

    gains: PDGains = PDGains()
    rate_hz: float = Rates.control_hz
    lag_s: float = 0.25  # first-order velocity response
    disturbance: tuple[float, float, float] = CostParams.dp  # m, bound of the wobble per axis (Delta-p)
    wobble_time_s: float = 0.7  # correlation time of the wobble

    @staticmethod
    def from_config(cfg: Config) -> TelloParams:
        """The config's PD gains and control rate; the wobble bounded by its Delta-p."""
        return TelloParams(cfg.pd, cfg.rates.control_hz, disturbance=tuple(cfg.cost.dp))


class SimulatedTello:
    """The simulated drone. ``pose`` is the true pose [x, y, z, yaw]."""

    def __init__(self, start, params: TelloParams | None = None, seed: int = 0):
        self.p = params or TelloParams()
        self.nominal = np.asarray(start, float).copy()
        self.velocity = np.zeros(4)  # world-frame vx, vy, vz and yaw rate
        self.wobble = np.zeros(3)
        self.pd = TelloPD(self.p.gains)
        self.rng = np.random.default_rng(seed)

    @property
    def dt(self) -> float:
        return 1.0 / self.p.rate_hz

    @property
    def pose(self) -> np.ndarray:
        out = self.nominal.copy()
        out[:3] += self.wobble
        return out

    def tick(self, command: np.ndarray, measured: np.ndarray | None = None, moving: bool = False) -> np.ndarray:
        """Advance one controller period (1/rate_hz s) towards ``command``; returns the true pose.

        The PD acts on ``measured`` if given, else on the smooth (nominal) pose: the
        wobble stands for fast oscillations the controller cannot follow, which is
        what bounds the hover error by the disturbance. ``moving``: the PD's move speed limits."""
        measured = self.nominal if measured is None else measured
        return self.apply_rc(self.pd.rc(command, measured, moving))

    def apply_rc(self, rc: np.ndarray) -> np.ndarray:
        """Advance one controller period under body-frame rc integers [forward, left,
        up, yaw] (what a real Tello receives); returns the true pose. The rc is read
        back to a velocity through the same calibration (`PDGains.rc_scale`)."""
        u = self.pd.velocity(np.clip(np.asarray(rc, float), -100, 100))
        c, s = np.cos(self.nominal[3]), np.sin(self.nominal[3])
        target = np.array([c * u[0] - s * u[1], s * u[0] + c * u[1], u[2], u[3]])
        alpha = 1.0 - np.exp(-self.dt / self.p.lag_s)
        self.velocity += alpha * (target - self.velocity)
        self.nominal += self.velocity * self.dt
        self.nominal[3] = wrap_angle(self.nominal[3])
        bound = np.asarray(self.p.disturbance, float)
        if np.any(bound > 0):
            theta = self.dt / self.p.wobble_time_s
            noise = self.rng.normal(size=3) * bound * np.sqrt(2 * theta)
            self.wobble = np.clip(self.wobble * (1 - theta) + noise, -bound, bound)
        return self.pose
