"""The manipulator's inverse kinematics: one jitted tick at the control rate, and a
batched multi-start solve for recovery and reachability (`jaxview.ik_recovery`).

Each tick minimises the paper's objective

    100 |p(q) - p*|^2 + 10 rot(q)^2 + sum_i ((q_i - q_prev_i) / (hi_i - lo_i))^2

with the joints in a box 0.1 rad inside the limits that also bounds each
joint's motion per tick by its velocity limit times dt (so joint velocity is
bounded by construction), warm-started from the current q, float32 by default.

Departures from the paper's IK (the reference minimised the objective above
plus 0.1 barrier(q) by gradient descent, here projected Barzilai-Borwein):

* Solver: ``iters`` (3) Gauss-Newton steps per tick. Linearised, the
  objective is damped least squares: the motion term is Levenberg-Marquardt
  damping (lambda^2 = ``weights.motion`` in the metric M of joint motion over
  joint range), dq = M^-1 J^T (J M^-1 J^T + lambda^2 I)^-1 e with J and e
  weighted by sqrt(position), sqrt(rotation). Gradient descent left
  millimetres on this ill-conditioned problem. A step is shortened (not
  clipped) to stay in the box and the longest of 1, 0.3, 0.1 times it that
  does not raise the pose cost is taken, else none: the error never grows
  within a tick, so a stretched arm at an unreachable goal comes to rest
  instead of oscillating across the singular ridge. One step aims at most
  0.1 m and 0.5 rad of the error (both shortened by one factor, so the step
  stays a descent direction).
* Rotation error: the rotation vector of R* R^T (via a quaternion, exact at
  any angle), not |R - R*|_F / sqrt(2) (whose gradient vanishes at 180 deg).
* Singularities: lambda^2 grows as the manipulability w = sqrt(det J J^T)
  drops below ``weights.manipulability`` (Nakamura and Hanafusa's damping,
  ``weights.damping`` at w = 0), scaled by the pose cost up to that of a 1 cm
  error (as in Sugihara's Levenberg-Marquardt), so speed near the edge of the
  workspace stays bounded and smooth while a goal at a near-singular
  configuration is still converged to.
* Posture and joint limits in the null space: the first step of a tick adds
  dt times the joint velocity ``posture`` (q_rest - q) - ``barrier`` grad
  barrier(q) (1/s, rad/s; the reference's barrier, now a velocity field)
  projected into the null space of the weighted Jacobian (M-orthogonally).
  It uses the arm's redundancy and does not bias the solution at the goal,
  which is why the barrier has the reference's weight, 0.1, again (in the
  objective it biased the goal by up to 18 mm and had been lowered to 0.001).
  q_rest defaults to the Panda's ready pose; `set_posture` or ``posture=``
  sets it (the scene's q0 for the Pilot).
* Joint limits as active constraints: a joint at its box bound whose step
  points out of the box is locked and the step solved again without it, so
  the other joints take over.
* Recovery (`jaxview.ik_recovery`): a stalled error triggers a vmapped
  multi-start solve of the same Gauss-Newton kernel (32 starts, 40 steps,
  trust region 0.3 rad per joint, no backtracking: a start may cross worse
  ground on its way). If some start reaches the goal the arm is "trapped" and
  blends to the best one within its velocity limits; if none does the goal is
  "unreachable" and the arm stays at the closest pose (`IK.status`).
* Kinematics: for the bundled Panda a closed-form pose and geometric Jacobian
  (`jaxview.ik_kinematics`); other arms differentiate their FK.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxview.arm import Arm
from jaxview.ik_kinematics import kinematics_for
from jaxview.kinematics import PANDA_Q_READY
from jaxview.types import IKWeights, SolveInfo

LIMIT_MARGIN = 0.1  # rad
E_MAX_POSITION = 0.1  # m: the position error one Gauss-Newton step aims at (longer errors are shortened)
E_MAX_ROTATION = 0.5  # rad: the same for the rotation error
BACKTRACK = (1.0, 0.3, 0.1)  # step fractions tried, longest first
GOALS_CHUNK = 256  # ticks per jitted scan of `IK.solve_goals`
ACCEPT_RTOL, ACCEPT_ATOL = 1e-4, 1e-6  # a step may raise the pose cost by this much (weighted units)
DAMPING_FULL_COST = 1e-2  # weighted pose cost (a 1 cm error) from which the singularity damping is in full
NULLSPACE_EPS = 1e-4  # the null-space projector's regularisation, relative to the mean eigenvalue of J M^-1 J^T


# --------------------------------------------------------------------------- geometry
def quaternion_of(R):
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    t = jnp.trace(R)
    cands = jnp.stack(
        [
            jnp.stack([1 + t, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]),
            jnp.stack([R[2, 1] - R[1, 2], 1 + R[0, 0] - R[1, 1] - R[2, 2], R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]]),
            jnp.stack([R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1 - R[0, 0] + R[1, 1] - R[2, 2], R[1, 2] + R[2, 1]]),
            jnp.stack([R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1 - R[0, 0] - R[1, 1] + R[2, 2]]),
        ]
    )
    c = cands[jnp.argmax(jnp.diagonal(cands))]  # each row is 4 q_k q: take the best-conditioned
    c = c / jnp.linalg.norm(c)
    return jnp.where(c[0] < 0, -c, c)


ROTATION_TOLERANCE = 1e-3  # max |R^T R - I| of a goal rotation (float32 forward kinematics: ~1e-7)


def check_rotations(R: np.ndarray) -> None:
    """A ValueError unless every (3, 3) of ``R`` (T, 3, 3) is a rotation: orthonormal within
    `ROTATION_TOLERANCE` and right-handed (a zero, scaled or mirrored matrix would steer the
    arm toward a meaningless orientation)."""
    R = np.asarray(R, np.float64)
    off = np.abs(np.einsum("tji,tjk->tik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.nonzero((off > ROTATION_TOLERANCE) | (det <= 0))[0]
    if len(bad):
        k = int(bad[0])
        raise ValueError(
            f"IK goal rotation {k} is not a rotation matrix (|R^T R - I| = {off[k]:.3g}, det = {det[k]:.3g})"
        )


def rotation_error(R, R_goal):
    """Rotation vector (rad, world frame) of R_goal R^T: the rotation that takes R to R_goal."""
    qt = quaternion_of(R_goal @ R.T)
    s = jnp.linalg.norm(qt[1:])
    scale = jnp.where(s > 1e-7, 2 * jnp.arctan2(s, qt[0]) / jnp.maximum(s, 1e-7), 2 / jnp.maximum(qt[0], 1e-7))
    return qt[1:] * scale


def rotation_angle(R, R_goal) -> float:
    """The angle (rad) between two rotation matrices, numpy float64: atan2(|sin|, cos) of R^T R_goal."""
    D = np.asarray(R, np.float64).T @ np.asarray(R_goal, np.float64)
    sin = np.linalg.norm([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]]) / 2
    return float(np.arctan2(sin, (np.trace(D) - 1) / 2))


def error_scale(e):
    """The factor (<= 1) that shortens a pose error (6,) to what one step aims at: at most
    E_MAX_POSITION and E_MAX_ROTATION, both parts by the same factor (so the Gauss-Newton
    step stays a descent direction of the unshortened cost)."""
    n_p, n_r = jnp.linalg.norm(e[:3]), jnp.linalg.norm(e[3:])
    return jnp.minimum(
        1.0, jnp.minimum(E_MAX_POSITION / jnp.maximum(n_p, 1e-12), E_MAX_ROTATION / jnp.maximum(n_r, 1e-12))
    )


def manipulability(J):
    """Yoshikawa's manipulability sqrt(det(J J^T)) of a (6, n) Jacobian (0 at a singularity)."""
    L = jnp.linalg.cholesky(J @ J.T + 1e-12 * jnp.eye(J.shape[0], dtype=J.dtype))
    return jnp.nan_to_num(jnp.prod(jnp.diagonal(L)))


def singularity_damping(w, w0, damping_max):
    """Nakamura-Hanafusa damping: damping_max (1 - w/w0)^2 below the manipulability w0, else 0."""
    return jnp.where(w < w0, damping_max * (1 - w / w0) ** 2, 0.0)


def spd_solve(A, b):
    """A^-1 b for a symmetric positive definite A (Cholesky)."""
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(A), b)


def dls_step(J, e, m_inv, damping):
    """Damped least squares in the joint metric M = diag(1/m_inv):
    argmin |e - J dq|^2 + damping |dq|_M^2 = M^-1 J^T (J M^-1 J^T + damping I)^-1 e."""
    A = (J * m_inv) @ J.T + damping * jnp.eye(J.shape[0], dtype=J.dtype)
    return m_inv * (J.T @ spd_solve(A, e))


def nullspace_projection(J, z, m_inv, damping=0.0, eps=NULLSPACE_EPS):
    """z projected into the null space of J, M-orthogonally: (I - J_M^+ J) z with the
    M-weighted pseudo-inverse J_M^+ regularised by ``damping`` plus ``eps`` times the mean
    eigenvalue of J M^-1 J^T (so a rank-deficient J stays finite); joints with m_inv = 0 do not move."""
    z = jnp.where(m_inv > 0, z, 0.0)
    scale = jnp.trace((J * m_inv) @ J.T) / J.shape[0]
    return z - dls_step(J, J @ z, m_inv, damping + eps * scale + 1e-12)


# --------------------------------------------------------------------------- objective terms
def joint_limit_barrier(q, lo, hi):
    """The reference's barrier: sum 0.2 (1/sqrt(0.5 - x) - sqrt(2)), x = |(q - lo)/(hi - lo) - 0.5|."""
    x = jnp.abs((q - lo) / (hi - lo) - 0.5)
    return jnp.sum(0.2 * (jax.lax.rsqrt(jnp.maximum(0.5 - x, 1e-6)) - jnp.sqrt(2.0)))


def secondary_velocity(q, q_rest, lo, hi, weights: IKWeights):
    """The null-space task (rad/s): ``posture`` (q_rest - q) - ``barrier`` d barrier / dq,
    the barrier on the joint limits ``lo``, ``hi`` themselves."""
    return weights.posture * (q_rest - q) - weights.barrier * jax.grad(joint_limit_barrier)(q, lo, hi)


def task_weights(weights: IKWeights, dtype):
    """(6,) sqrt of the position and rotation weights, per Jacobian row."""
    sp, sr = jnp.sqrt(weights.position), jnp.sqrt(weights.rotation)
    return jnp.stack([sp, sp, sp, sr, sr, sr]).astype(dtype)


def pose_error(p, R, p_goal, R_goal):
    """(6,) position error (m) and rotation vector (rad) from (p, R) to the goal."""
    return jnp.concatenate([p_goal - p, rotation_error(R, R_goal)])


def pose_errors(fk, q, p_goal, R_goal):
    """(position error m, rotation error rad) of q against a goal, in JAX."""
    p, R = fk(q)
    return jnp.linalg.norm(p - p_goal), jnp.linalg.norm(rotation_error(R, R_goal))


def weighted_cost(p, R, p_goal, R_goal, weights: IKWeights):
    """position |p - p*|^2 + rotation |rot(R* R^T)|^2: the pose part of the IK objective."""
    e = pose_error(p, R, p_goal, R_goal)
    return weights.position * jnp.sum(e[:3] ** 2) + weights.rotation * jnp.sum(e[3:] ** 2)


def ik_cost(q, q_prev, p_goal, R_goal, lo, hi, weights: IKWeights, fk):
    """The paper's objective without its barrier (see the module docstring); ``lo``/``hi``
    are the joint limits themselves."""
    motion = jnp.sum(((q - q_prev) / (hi - lo)) ** 2)
    return weighted_cost(*fk(q), p_goal, R_goal, weights) + weights.motion * motion


# --------------------------------------------------------------------------- the kernel


def gauss_newton_step(q, p_goal, R_goal, box_lo, box_hi, z, q_range, weights: IKWeights, *, fk, kin, backtrack=True):
    """One Gauss-Newton step of the IK objective from q, joints kept in [box_lo, box_hi],
    plus (if ``z`` is not None) the null-space projection of the joint motion z (rad).
    Joints at a bound that the step pushes out are locked and the step is solved again.
    With ``backtrack``, the step is then shortened to stay in the box and the longest of its
    BACKTRACK fractions that does not raise the pose cost is taken, else none (so the arm
    cannot oscillate across a singular ridge, e.g. fully stretched); without, it is clipped."""
    p, R, J = kin(q)
    e = pose_error(p, R, p_goal, R_goal)
    tw = task_weights(weights, q.dtype)
    cost = jnp.sum((e * tw) ** 2)
    e = e * error_scale(e)
    Jw, ew = J * tw[:, None], e * tw
    # the singularity damping fades with the error (as in Sugihara's Levenberg-Marquardt), so a goal at a
    # near-singular configuration is still converged to; far from the goal it keeps the speed bounded
    extra = singularity_damping(manipulability(J), weights.manipulability, weights.damping)
    extra = extra * jnp.minimum(1.0, cost / DAMPING_FULL_COST)
    m_full = q_range**2  # M = diag(1 / range^2): the paper's motion metric

    def step(m_inv):
        dq = dls_step(Jw, ew, m_inv, jnp.maximum(weights.motion, 1e-6) + extra)
        return dq if z is None else dq + nullspace_projection(Jw, z, m_inv, extra)

    dq = step(m_full)
    tiny = 1e-6
    locked = ((q >= box_hi - tiny) & (dq > 0)) | ((q <= box_lo + tiny) & (dq < 0))
    dq = step(jnp.where(locked, 0.0, m_full))
    if not backtrack:
        return jnp.clip(q + dq, box_lo, box_hi)
    dq = dq * step_fraction_in_box(q, dq, box_lo, box_hi)  # shortened, not clipped: still a descent direction
    trials = jnp.clip(q + jnp.asarray(BACKTRACK, q.dtype)[:, None] * dq, box_lo, box_hi)
    costs = jax.vmap(lambda x: weighted_cost(*fk(x), p_goal, R_goal, weights))(trials)
    ok = costs <= cost * (1 + ACCEPT_RTOL) + ACCEPT_ATOL  # room for the null-space motion's second-order error
    return jnp.where(jnp.any(ok), trials[jnp.argmax(ok)], q)  # the longest acceptable step, else none


def step_fraction_in_box(q, dq, box_lo, box_hi):
    """The largest a <= 1 with q + a dq inside [box_lo, box_hi] (q inside it)."""
    room = jnp.where(dq > 0, box_hi - q, q - box_lo)
    return jnp.clip(jnp.min(jnp.where(jnp.abs(dq) > 0, room / jnp.maximum(jnp.abs(dq), 1e-30), jnp.inf)), 0.0, 1.0)


def velocity_box(q_prev, lo, hi, step_max):
    """[box_lo, box_hi]: the limits intersected with q_prev +- step_max; when q_prev is
    outside the limits, the box is the step towards them."""
    return jnp.clip(lo, q_prev - step_max, q_prev + step_max), jnp.clip(hi, q_prev - step_max, q_prev + step_max)


def ik_step(q_prev, p_goal, R_goal, lo, hi, step_max, q_rest, weights: IKWeights, *, fk, kin, iters: int, dt: float):
    """One warm-started control tick: ``iters`` Gauss-Newton steps from q_prev, q within
    [lo, hi] (the limits shrunk by LIMIT_MARGIN) and within +-step_max of q_prev; the
    first step adds the null-space projection of dt `secondary_velocity`.
    Returns (q, the last step's largest joint change over step_max: 0 when converged)."""
    box_lo, box_hi = velocity_box(q_prev, lo, hi, step_max)
    q = jnp.clip(q_prev, box_lo, box_hi)
    q_range = hi - lo + 2 * LIMIT_MARGIN
    z = dt * secondary_velocity(q_prev, q_rest, lo - LIMIT_MARGIN, hi + LIMIT_MARGIN, weights)

    def step(q, z):
        q_next = gauss_newton_step(q, p_goal, R_goal, box_lo, box_hi, z, q_range, weights, fk=fk, kin=kin)
        return q_next, jnp.max(jnp.abs(q_next - q) / step_max)

    if iters == 0:
        return q, jnp.zeros((), q.dtype)
    q, moved = step(q, z)  # the first step carries the null-space motion; the others are a loop (compiled once)
    return jax.lax.fori_loop(0, iters - 1, lambda _, c: step(c[0], None), (q, moved))


def solve_from(q0, p_goal, R_goal, lo, hi, q_rest, weights: IKWeights, *, fk, kin, iters: int, trust: float, dt: float):
    """A full solve from q0 (no velocity box): ``iters`` Gauss-Newton steps of at most
    ``trust`` rad per joint each, each with the null-space projection of dt `secondary_velocity`,
    without backtracking (a start may cross a worse region on its way; only its end counts).
    Returns q."""
    q_range = hi - lo + 2 * LIMIT_MARGIN
    step = jnp.full_like(q0, trust)

    def body(_, q):
        box_lo, box_hi = velocity_box(q, lo, hi, step)
        z = dt * secondary_velocity(q, q_rest, lo - LIMIT_MARGIN, hi + LIMIT_MARGIN, weights)
        return gauss_newton_step(
            q, p_goal, R_goal, box_lo, box_hi, z, q_range, weights, fk=fk, kin=kin, backtrack=False
        )

    return jax.lax.fori_loop(0, iters, body, jnp.clip(q0, lo, hi))


@functools.lru_cache(maxsize=64)
def _jitted(fn, items):
    return jax.jit(functools.partial(fn, **dict(items)))


def jitted(fn, **static):
    """jax.jit of fn with these keyword arguments bound, one per distinct set (IK objects share compilations)."""
    return _jitted(fn, tuple(sorted(static.items())))


@functools.lru_cache(maxsize=16)
def jitted_fk(fk):
    """jax.jit(fk), one per FK."""
    return jax.jit(fk)


class IK:
    """Warm-started IK for an `Arm` at a fixed control rate (Hz), with posture, limit
    avoidance and recovery (`jaxview.ik_recovery`). ``posture``: the comfortable
    configuration (rad) the null space pulls towards (default: the Panda's ready pose,
    else mid-range); ``recovery``: an `ik_recovery.RecoveryParams`."""

    def __init__(
        self,
        arm: Arm | None = None,
        rate_hz: float = 100.0,
        iters: int = 3,
        weights: IKWeights | None = None,
        dtype=jnp.float32,
        *,
        posture=None,
        recovery=None,
    ):
        from jaxview import ik_recovery as rec

        self.arm = arm or Arm()
        self.dtype = dtype
        self.weights = weights or IKWeights()
        self.rate_hz = float(rate_hz)
        self.iters = int(iters)
        self.lo = jnp.asarray(self.arm.q_min + LIMIT_MARGIN, dtype)
        self.hi = jnp.asarray(self.arm.q_max - LIMIT_MARGIN, dtype)
        self.step_max = jnp.asarray(self.arm.qd_max / rate_hz, dtype)
        self.recovery = recovery or rec.RecoveryParams()
        self.params = rec.make_params(self, self.default_posture() if posture is None else posture)
        self.fk, self.kin = kinematics_for(self.arm)
        self.kernel_args = {"fk": self.fk, "kin": self.kin, "recovery": self.recovery}
        self.tick_args = {**self.kernel_args, "iters": self.iters, "dt": 1.0 / self.rate_hz}
        self._tick = jitted(rec.packed_tick, **self.tick_args)
        self._recover = jitted(rec.packed_recover, **self.kernel_args, dt=1.0 / self.rate_hz)
        self._reach = jitted(rec.reach, **self.kernel_args)
        self._packed = None

    # ------------------------------------------------------------------ configuration
    def default_posture(self) -> np.ndarray:
        if self.arm.backend == "analytic" and self.arm.n_joints == 7:
            return PANDA_Q_READY.copy()
        return (self.arm.q_min + self.arm.q_max) / 2

    def set_posture(self, q_rest) -> None:
        """The comfortable configuration (rad) the null space pulls towards (no recompile)."""
        from jaxview import ik_recovery as rec

        self.params = rec.make_params(self, q_rest)

    @property
    def posture(self) -> np.ndarray:
        return np.asarray(self.params.q_rest, np.float64)

    def _checked(self, q, p_goal, R_goal) -> list[np.ndarray]:
        args = [np.asarray(a, np.float64) for a in (q, p_goal, R_goal)]
        shapes = [(self.arm.n_joints,), (3,), (3, 3)]
        if [a.shape for a in args] != shapes:
            raise ValueError(f"IK needs q {shapes[0]}, p_goal (3,) and R_goal (3, 3); got {[a.shape for a in args]}")
        if not all(np.isfinite(a).all() for a in args):
            raise ValueError("IK needs finite q and EE goal")
        check_rotations(args[2][None])
        return [a.astype(self.dtype) for a in args]

    # ------------------------------------------------------------------ the 100 Hz tick
    def solve(self, q, p_goal, R_goal) -> np.ndarray:
        """One control tick: the next joint angles towards the EE goal (m, rotation matrix),
        within the joint velocity limits; recovers from a trap (see `status`).

        Non-finite goals or q raise ValueError (nothing is commanded)."""
        from jaxview import ik_recovery as rec

        q, p_goal, R_goal = self._checked(q, p_goal, R_goal)
        if self._packed is None:
            self._packed = rec.pack(rec.initial_state(jnp.asarray(q)))
        self._packed = self._tick(self._packed, rec.pack_inputs(q, p_goal, R_goal), self.params)
        host = np.asarray(self._packed)
        if host[-1]:  # stalled: the reach check (trapped -> blend, or unreachable)
            self._packed = self._recover(self._packed, p_goal, R_goal, self.params)
        return host[: q.size].astype(np.float64)

    def solve_goals(self, q, p_goals, R_goals) -> np.ndarray:
        """The joint angles (T, n) rad of T ticks along a goal sequence (p (T, 3) m, R (T, 3, 3)),
        each tick from the last one's command: what T calls of `solve` return (the same
        recovery), in jitted scans of `GOALS_CHUNK` ticks (one compilation for every length;
        about 4x faster than the calls). For an arm that follows its commands, as the
        simulator's does; the IK's state continues from the last tick."""
        from jaxview import ik_recovery as rec

        p_goals, R_goals = np.asarray(p_goals, np.float64), np.asarray(R_goals, np.float64)
        T = len(p_goals)
        if p_goals.shape != (T, 3) or R_goals.shape != (T, 3, 3):
            raise ValueError(f"IK goals must be p (T, 3) and R (T, 3, 3); got {p_goals.shape} and {R_goals.shape}")
        if T == 0:
            return np.zeros((0, self.arm.n_joints))
        q, _, _ = self._checked(q, p_goals[0], R_goals[0])
        if not (np.isfinite(p_goals).all() and np.isfinite(R_goals).all()):
            raise ValueError("IK needs finite q and EE goals")
        check_rotations(R_goals)
        state = rec.initial_state(jnp.asarray(q)) if self._packed is None else rec.unpack(self._packed, q.size)
        carry = (state, jnp.asarray(q))  # the first tick starts from the caller's q, as `solve` does
        pad = -T % GOALS_CHUNK  # the last chunk repeats the last goal; its extra ticks are dropped
        p = np.concatenate([p_goals, np.repeat(p_goals[-1:], pad, 0)]).astype(self.dtype)
        R = np.concatenate([R_goals, np.repeat(R_goals[-1:], pad, 0)]).astype(self.dtype)
        active = np.arange(T + pad) < T
        scan = jitted(rec.track_goals, **self.tick_args)
        out = []
        for i in range(0, T, GOALS_CHUNK):
            chunk = slice(i, i + GOALS_CHUNK)
            carry, qs = scan(*carry, p[chunk], R[chunk], active[chunk], self.params)
            out.append(np.asarray(qs))
        self._packed = rec.pack(carry[0])
        return np.concatenate(out)[:T].astype(np.float64)

    def warm_up(self, q=None) -> float:
        """Compile the tick, the reach check of recovery and `reach` (at ``q``, default the
        posture) so the first trap does not stall the loop; the IK's state is left as it was.
        Returns the seconds it took."""
        from jaxview import ik_recovery as rec

        t0 = time.perf_counter()
        q = self.posture if q is None else q
        p, R = (np.asarray(a, np.float64) for a in jitted_fk(self.fk)(np.asarray(q, self.dtype)))
        q, p, R = self._checked(q, p, R)
        packed = rec.pack(rec.initial_state(jnp.asarray(q)))
        packed = self._tick(packed, rec.pack_inputs(q, p, R), self.params)
        jax.block_until_ready(self._recover(packed, p, R, self.params))
        jax.block_until_ready(self._reach(q, p, R, self.params))
        return time.perf_counter() - t0

    def reset(self) -> None:
        """Forget the recovery state (a blend under way, the stall detector)."""
        self._packed = None

    @property
    def state(self):
        """The `ik_recovery.IKState` after the last tick (None before the first)."""
        from jaxview import ik_recovery as rec

        return None if self._packed is None else rec.unpack(np.asarray(self._packed), self.arm.n_joints)

    @property
    def status(self):
        """The last tick's `ik_recovery.Status` (tracking, trapped, unreachable)."""
        from jaxview import ik_recovery as rec

        state = self.state
        return rec.Status.TRACKING if state is None else rec.Status(int(state.status))

    @property
    def last_info(self) -> SolveInfo | None:
        """The last tick as a `SolveInfo`: cost = weighted squared pose error, projected_gradient =
        the last Gauss-Newton step's largest joint change over the velocity box (0: converged)."""
        state = self.state
        if state is None:
            return None
        w = self.weights
        cost = w.position * state.error[0] ** 2 + w.rotation * state.error[1] ** 2
        return SolveInfo(cost, cost, state.moved, np.int32(self.iters))

    # ------------------------------------------------------------------ offline
    def reach(self, p_goal, R_goal, q=None):
        """Can any start reach the goal? The batched multi-start solve of recovery (starts:
        ``q`` (default the posture), the posture and the stored set). Returns an `ik_recovery.Reach`."""
        from jaxview import ik_recovery as rec

        q = self.posture if q is None else q
        q, p_goal, R_goal = self._checked(q, p_goal, R_goal)
        return rec.Reach.from_result(self._reach(q, p_goal, R_goal, self.params), self.recovery)

    def errors(self, q, p_goal, R_goal) -> tuple[float, float]:
        """(position error m, rotation error rad) of q against a goal (the angle by atan2, exact near 0)."""
        p, R = (np.asarray(a, np.float64) for a in jitted_fk(self.fk)(np.asarray(q, self.dtype)))
        return float(np.linalg.norm(p - np.asarray(p_goal, np.float64))), rotation_angle(R, R_goal)
