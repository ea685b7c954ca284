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
import math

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
        self._bound = tuple(float(b) for b in self.p.disturbance)
        self._wobbles = any(b > 0 for b in self._bound)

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
        back to a velocity through the same calibration (`PDGains.rc_scale`).

        Written on Python floats, like `TelloPD.rc` (120 Hz on the loop's thread); the
        same arithmetic as the array form, tested against it."""
        g = self.p.gains
        fwd, left, up, yaw_rc = (min(max(float(r), -100.0), 100.0) for r in rc)
        u0, u1, u2, u3 = fwd / g.rc_per_mps_h, left / g.rc_per_mps_h, up / g.rc_per_mps_v, yaw_rc / g.rc_per_radps
        x, y, z, yaw = (float(v) for v in self.nominal)
        c, s = math.cos(yaw), math.sin(yaw)
        target = (c * u0 - s * u1, s * u0 + c * u1, u2, u3)
        dt = self.dt
        alpha = 1.0 - math.exp(-dt / self.p.lag_s)
        v = [vi + alpha * (ti - vi) for vi, ti in zip(self.velocity.tolist(), target, strict=True)]
        self.velocity = np.array(v)
        self.nominal = np.array([x + v[0] * dt, y + v[1] * dt, z + v[2] * dt, float(wrap_angle(yaw + v[3] * dt))])
        if self._wobbles:
            theta = dt / self.p.wobble_time_s
            gain = math.sqrt(2 * theta)
            noise = self.rng.normal(size=3).tolist()
            self.wobble = np.array(
                [
                    min(max(w * (1 - theta) + n * b * gain, -b), b)
                    for w, n, b in zip(self.wobble.tolist(), noise, self._bound, strict=True)
                ]
            )
        return self.pose
