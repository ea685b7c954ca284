"""The paper's manipulator pose optimisation (inverse kinematics), one jitted kernel.

Minimises, as the reference implementation does,

    100 |p(q) - p*|^2 + 10 rot(q)^2 + sum_i ((q_i - q_prev_i) / (hi_i - lo_i))^2 + 0.1 barrier(q)

with rot^2 = |R(q) - R*|_F^2 / 2 (= 2 (1 - cos theta), theta^2 for small
angles, smooth where the angle's arccos is not), the reference's
joint-limit barrier on the limits, a box shrunk 0.1 rad inside them that
also bounds each joint's motion per call by its velocity limit times dt, so
joint velocity is bounded by construction. Warm-started from the current q,
fixed budget (`solvers.minimize_box`), float32 by default.

Tuning: the reference weighted the barrier 0.1. With hard bounds already
keeping q 0.1 rad inside the limits, that barrier only biases the answer:
on targets within +-0.8 rad of the ready pose it left up to 18 mm of error;
at 0.001 the worst was 0.3 mm and 0.04 deg (tests/test_arm_ik.py pins 1 mm, 1 deg).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxview.arm import Arm
from jaxview.solvers import minimize_box
from jaxview.types import IKWeights, SolveInfo

LIMIT_MARGIN = 0.1  # rad


def joint_limit_barrier(q, lo, hi):
    """The reference's barrier: sum 0.2 (1/sqrt(0.5 - x) - sqrt(2)), x = |(q - lo)/(hi - lo) - 0.5|."""
    x = jnp.abs((q - lo) / (hi - lo) - 0.5)
    return jnp.sum(0.2 * (jax.lax.rsqrt(jnp.maximum(0.5 - x, 1e-6)) - jnp.sqrt(2.0)))


def ik_cost(q, q_prev, p_goal, R_goal, lo, hi, weights: IKWeights, fk):
    """The weighted IK objective; ``lo``/``hi`` are the joint limits themselves."""
    p, R = fk(q)
    pos = jnp.sum((p - p_goal) ** 2)
    rot = 0.5 * jnp.sum((R - R_goal) ** 2)
    motion = jnp.sum(((q - q_prev) / (hi - lo)) ** 2)
    return (
        weights.position * pos
        + weights.rotation * rot
        + weights.motion * motion
        + weights.barrier * joint_limit_barrier(q, lo, hi)
    )


def ik_step(q_prev, p_goal, R_goal, lo, hi, step_max, weights: IKWeights, *, fk, iters: int):
    """One warm-started solve: q within [lo, hi] (the limits shrunk by LIMIT_MARGIN)
    and within +-step_max of q_prev."""
    box_lo = jnp.maximum(lo, q_prev - step_max)
    box_hi = jnp.minimum(hi, q_prev + step_max)
    center = jnp.clip(q_prev, box_lo, box_hi)
    scale = jnp.maximum((box_hi - box_lo) / 2, 1e-6)
    mid = (box_hi + box_lo) / 2
    limit_lo, limit_hi = lo - LIMIT_MARGIN, hi + LIMIT_MARGIN
    fun = lambda z: ik_cost(mid + scale * z, q_prev, p_goal, R_goal, limit_lo, limit_hi, weights, fk)  # noqa: E731
    z, info = minimize_box(fun, (center - mid) / scale, -jnp.ones_like(q_prev), jnp.ones_like(q_prev), iters)
    return mid + scale * z, info


class IK:
    """Warm-started IK for an `Arm` at a fixed control rate (Hz)."""

    def __init__(
        self,
        arm: Arm | None = None,
        rate_hz: float = 100.0,
        iters: int = 10,
        weights: IKWeights | None = None,
        dtype=jnp.float32,
    ):
        self.arm = arm or Arm()
        self.dtype = dtype
        self.weights = weights or IKWeights()
        self.lo = jnp.asarray(self.arm.q_min + LIMIT_MARGIN, dtype)
        self.hi = jnp.asarray(self.arm.q_max - LIMIT_MARGIN, dtype)
        self.step_max = jnp.asarray(self.arm.qd_max / rate_hz, dtype)
        self._step = jax.jit(partial(ik_step, fk=self.arm.ee_pose, iters=iters))
        self.last_info: SolveInfo | None = None

    def solve(self, q, p_goal, R_goal) -> np.ndarray:
        """One control tick: the next joint angles towards the EE goal (m, rotation matrix).

        Non-finite goals or q raise ValueError (nothing is commanded)."""
        args = [np.asarray(a, np.float64) for a in (q, p_goal, R_goal)]
        if not all(np.all(np.isfinite(a)) for a in args):
            raise ValueError("IK needs finite q and EE goal")
        q_new, info = self._step(
            *(jnp.asarray(a, self.dtype) for a in args), self.lo, self.hi, self.step_max, self.weights
        )
        self.last_info = info
        return np.asarray(q_new, np.float64)

    def errors(self, q, p_goal, R_goal) -> tuple[float, float]:
        """(position error m, rotation error rad) of q against a goal."""
        p, R = self.arm.ee_pose(jnp.asarray(q, self.dtype))
        cos = (np.trace(np.asarray(R, np.float64).T @ np.asarray(R_goal)) - 1) / 2
        return float(np.linalg.norm(np.asarray(p) - p_goal)), float(np.arccos(np.clip(cos, -1, 1)))
