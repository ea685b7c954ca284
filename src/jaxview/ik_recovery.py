"""IK recovery: tell a trapped arm from an unreachable goal, and get out of the trap.

The per-tick IK (`jaxview.ik.ik_step`) is local: it can stall at a joint limit
or a singularity while another configuration reaches the goal. `ik_update`
wraps it in a small state machine, one control tick at a time (`IK.solve`
runs its two halves, `ik_tick` and the rare `recover`, as two jitted calls):

* **stall detector**: the normalised error E = max(position / pos_tol,
  rotation / rot_tol) of the IK's solution is above 1 and has not dropped
  below ``progress`` times its best for ``stall_s``;
* **reach check** (then, at most every ``cooldown_s``, and not twice for the
  same goal): the same Gauss-Newton kernel, vmapped over starts (the current
  q, the posture and a stored quasi-random set), solves the goal without a
  velocity box (`jaxview.ik.solve_from`). Some start reaching it within
  tolerance means the arm is ``TRAPPED``; none means the goal is
  ``UNREACHABLE``: the arm stays at the closest pose the local IK holds
  (no swing for a goal nobody reaches) and ``closest`` says how far the
  best start got;
* **blend** (trapped): the start the arm gets to soonest (blend time, plus
  ``limit_cost_s`` per unit of joint-limit barrier at it) becomes a shadow
  configuration that keeps tracking the goal with the same IK, while the
  arm's offset from it decays along a `smooth_trapezoid` whose peak joint
  speed is ``blend_share`` of the limits. The command is also capped at the
  velocity limits against the measured q, so it never jumps; the blend ends
  when its time is up and the arm has caught up with the shadow. A shadow
  that stalls in turn triggers another reach check (from where the arm is).
"""

from __future__ import annotations

import dataclasses
import enum
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxview.ik import LIMIT_MARGIN, ik_step, joint_limit_barrier, pose_errors, solve_from, velocity_box
from jaxview.types import IKWeights, pytree

MIN_RAMP_S = 0.05  # s, the shortest ramp of a blend
BLEND_DONE_RAD = 1e-3  # rad: a blend ends once the arm is this close to the shadow (and its time is up)
STEP_SAFETY = 1e-4  # the kernel's velocity box is this fraction inside the limits (float32 rounding of q)


class Status(enum.IntEnum):
    """What the IK is doing (the last tick)."""

    TRACKING = 0  # following the goal (within tolerance, or converging)
    TRAPPED = 1  # the local IK stalled but some start reaches the goal: blending to it
    UNREACHABLE = 2  # no start reaches the goal: at the closest pose found


@dataclasses.dataclass(frozen=True)
class RecoveryParams:
    """Tolerances and timings of recovery (static: changing one recompiles)."""

    pos_tol: float = 1e-3  # m: the goal is reached within this ...
    rot_tol: float = math.radians(1.0)  # rad: ... and this
    stall_s: float = 0.3  # s without progress above tolerance: stalled
    progress: float = 0.9  # progress: the error drops below this fraction of its best
    busy: float = 0.95  # a tick whose fastest joint moves at this share of its limit is not stalled
    cooldown_s: float = 0.5  # s between reach checks
    n_seeds: int = 30  # stored start configurations (plus the current q and the posture)
    iters: int = 40  # Gauss-Newton steps of each start
    trust: float = 0.3  # rad: a start's largest joint step per iteration
    null_dt: float = 0.02  # s of null-space motion per iteration of a start
    blend_share: float = 1.0  # share of the velocity limits at the peak of the blend's offset decay
    shadow_share: float = 1.0  # share of the velocity limits the shadow IK may use while blending
    blend_ramp_s: float = 0.4  # s over which a blend's speed ramps up and down (at most)
    blend_accel: float = 7.5  # rad/s^2, peak joint acceleration of a short blend (Franka's lowest limit)
    blend: bool = True  # False: report TRAPPED but do not move (e.g. an arm without collision checks)
    limit_cost_s: float = 1.0  # s of blend time one unit of the joint-limit barrier at the target is worth
    abort_rad: float = 0.2  # a measured q this far from the blend's last command ends the blend


@pytree
@dataclasses.dataclass(frozen=True)
class IKParams:
    """The IK's arrays (leaves: changing one does not recompile)."""

    lo: jax.Array  # (n,) rad, the limits shrunk by LIMIT_MARGIN
    hi: jax.Array  # (n,)
    step_max: jax.Array  # (n,) rad per tick: velocity limit times dt, less STEP_SAFETY
    q_rest: jax.Array  # (n,) rad, the posture
    seeds: jax.Array  # (S, n) rad, the stored start configurations
    weights: IKWeights


@pytree
@dataclasses.dataclass(frozen=True)
class IKState:
    """The IK between ticks. Every field is a float array (counts and flags too, exact
    below 2^24), so the state packs into one vector (`pack`, `unpack`): one output
    buffer per tick instead of one per field."""

    q: jax.Array  # (n,) rad, the last command
    shadow: jax.Array  # (n,) rad, the blend's target configuration (it keeps tracking the goal)
    offset: jax.Array  # (n,) rad, the arm's offset from the shadow when the blend began
    mode: jax.Array  # () 0 tracking, 1 blending
    blend_t: jax.Array  # () s into the blend
    blend_T: jax.Array  # () s, the blend's duration
    blend_ramp: jax.Array  # () s, its speed ramps
    best: jax.Array  # () the stall detector's best normalised error (+inf within tolerance)
    since: jax.Array  # () ticks since the error last improved
    cooldown: jax.Array  # () ticks until the next reach check may run
    status: jax.Array  # () a `Status`
    error: jax.Array  # (2,) m, rad: this tick's error
    closest: jax.Array  # (2,) m, rad: the closest pose of the last reach check
    checked_goal: jax.Array  # (12,) p, R of the last reach check's goal (NaN: none, or a blend since)
    checks: jax.Array  # () reach checks run
    recoveries: jax.Array  # () blends started
    moved: jax.Array  # () the last Gauss-Newton step's largest joint change over the velocity box (0: converged)
    need: jax.Array  # () 1 when the stall detector asks for a reach check (`recover`)


STATE_FIELDS = tuple(f.name for f in dataclasses.fields(IKState))
assert STATE_FIELDS[-1] == "need"  # `IK.solve` reads the flag as the packed state's last element


def pack(state: IKState) -> jax.Array:
    """The state as one vector (fields in declaration order)."""
    return jnp.concatenate([jnp.ravel(getattr(state, f)) for f in STATE_FIELDS])


def unpack(vec: jax.Array, n: int) -> IKState:
    """The inverse of `pack` for an arm with n joints."""
    sizes = {"q": n, "shadow": n, "offset": n, "error": 2, "closest": 2, "checked_goal": 12}
    out, i = {}, 0
    for f in STATE_FIELDS:
        k = sizes.get(f, 1)
        out[f] = vec[i : i + k] if f in sizes else vec[i]
        i += k
    return IKState(**out)


def seed_configurations(lo, hi, n: int, seed: int = 0) -> np.ndarray:
    """(n, dof) quasi-random (scrambled Halton) configurations in [lo, hi] (rad)."""
    from scipy.stats import qmc

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    u = qmc.Halton(d=lo.size, scramble=True, seed=seed).random(n)
    return lo + u * (hi - lo)


def make_params(ik, q_rest) -> IKParams:
    """An `IK`'s parameters with the posture ``q_rest`` (clipped into its box)."""
    dtype = ik.dtype
    lo, hi = np.asarray(ik.lo, float), np.asarray(ik.hi, float)
    q_rest = np.asarray(q_rest, float)
    if q_rest.shape != lo.shape or not np.all(np.isfinite(q_rest)):
        raise ValueError(f"the posture must be {lo.size} finite joint angles, got {q_rest!r}")
    seeds = seed_configurations(lo, hi, ik.recovery.n_seeds)
    return IKParams(
        ik.lo,
        ik.hi,
        ik.step_max * (1 - STEP_SAFETY),
        jnp.asarray(np.clip(q_rest, lo, hi), dtype),
        jnp.asarray(seeds, dtype),
        jax.tree_util.tree_map(lambda w: jnp.asarray(w, dtype), ik.weights),
    )


def initial_state(q) -> IKState:
    """Tracking from q, nothing stalled."""
    q = jnp.asarray(q)
    zero = jnp.zeros((), q.dtype)
    return IKState(
        q=q,
        shadow=q,
        offset=jnp.zeros_like(q),
        mode=zero,
        blend_t=zero,
        blend_T=zero + 1,
        blend_ramp=zero + 0.5,
        best=zero + jnp.inf,
        since=zero,
        cooldown=zero,
        status=zero + Status.TRACKING,
        error=jnp.zeros(2, q.dtype),
        closest=jnp.zeros(2, q.dtype),
        checked_goal=jnp.full(12, jnp.nan, q.dtype),
        checks=zero,
        recoveries=zero,
        moved=zero,
        need=zero,
    )


def smooth_trapezoid(t, T, ramp):
    """Progress in [0, 1] at time t (s) of a move of duration T (s) whose speed ramps up
    and down over ``ramp`` s along half a cosine and is constant between (peak speed
    1 / (T - ramp); ramp <= T / 2)."""
    t = jnp.clip(t, 0.0, T)
    v = 1.0 / (T - ramp)

    def rising(u):  # progress after u s of the ramp
        return v * (u / 2 - ramp / (2 * jnp.pi) * jnp.sin(jnp.pi * u / ramp))

    return jnp.where(t < ramp, rising(t), jnp.where(t > T - ramp, 1 - rising(T - t), v * (t - ramp / 2)))


def goal_vector(p_goal, R_goal):
    """(12,) a goal as p and the rows of R."""
    return jnp.concatenate([p_goal, jnp.ravel(R_goal)])


def same_goal(a, b, recovery: RecoveryParams):
    """Two `goal_vector`s within the tolerances (|R_a - R_b|_F ~ sqrt(2) angle); False with a NaN."""
    return (jnp.linalg.norm(a[:3] - b[:3]) <= recovery.pos_tol) & (
        jnp.linalg.norm(a[3:] - b[3:]) <= jnp.sqrt(2.0) * recovery.rot_tol
    )


def normalised_error(pos, rot, recovery: RecoveryParams):
    """max(position / pos_tol, rotation / rot_tol): at most 1 within tolerance."""
    return jnp.maximum(pos / recovery.pos_tol, rot / recovery.rot_tol)


def blend_time(q_from, q_to, qd_max, share: float, ramp_max: float, accel: float):
    """(duration s, ramp s) of a `smooth_trapezoid` move q_from -> q_to whose peak joint
    speeds are at most ``share`` of qd_max (rad/s): ramps of ``ramp_max`` s, shorter for a
    short move (peak acceleration ``accel`` rad/s^2 when it never reaches full speed)."""
    cruise = jnp.max(jnp.abs(q_to - q_from) / (share * qd_max))
    ramp = jnp.clip(jnp.sqrt(jnp.pi * jnp.max(jnp.abs(q_to - q_from)) / (2 * accel)), MIN_RAMP_S, ramp_max)
    return jnp.maximum(cruise + ramp, 2 * ramp), ramp


def multi_start(q, p_goal, R_goal, params: IKParams, *, fk, kin, recovery: RecoveryParams):
    """Solve the goal from every start (q, the posture, the stored seeds), vmapped.
    Returns (qs (K, n), position errors (K,) m, rotation errors (K,) rad)."""
    starts = jnp.concatenate([q[None], params.q_rest[None], params.seeds])

    def one(q0):
        kw = {"fk": fk, "kin": kin, "iters": recovery.iters, "trust": recovery.trust, "dt": recovery.null_dt}
        q = solve_from(q0, p_goal, R_goal, params.lo, params.hi, params.q_rest, params.weights, **kw)
        return (q, *pose_errors(fk, q, p_goal, R_goal))

    return jax.vmap(one)(starts)


def reach(q, p_goal, R_goal, params: IKParams, *, fk, kin, recovery: RecoveryParams):
    """`multi_start` for the reachability check (see `Reach`)."""
    return multi_start(q, p_goal, R_goal, params, fk=fk, kin=kin, recovery=recovery)


@dataclasses.dataclass(frozen=True)
class Reach:
    """A reachability check's answer (host side)."""

    reachable: bool  # some start reaches the goal within tolerance
    q: np.ndarray  # (n,) the best start's solution (rad)
    position_error: float  # m, of the closest pose found
    rotation_error: float  # rad
    starts: int  # how many starts were solved

    @staticmethod
    def from_result(result, recovery: RecoveryParams) -> Reach:
        qs, pos, rot = (np.asarray(a, np.float64) for a in result)
        err = np.maximum(pos / recovery.pos_tol, rot / recovery.rot_tol)
        k = int(np.nanargmin(np.where(np.isfinite(err), err, np.inf)))
        return Reach(bool(err[k] <= 1.0), qs[k], float(pos[k]), float(rot[k]), len(err))


def stall_update(state: IKState, err, speed, recovery: RecoveryParams, dt: float):
    """The stall detector after a tick whose solution (the arm's, or the shadow's while
    blending) has the normalised error ``err`` and moved at ``speed`` (its largest joint
    step over the velocity box): (best, since, stalled). A tick at full speed (``busy``
    share of it) does not count: the arm is getting somewhere, as fast as it can."""
    within = err <= 1.0
    improved = err < recovery.progress * state.best
    best = jnp.where(within, jnp.inf, jnp.where(improved, err, state.best))
    since = jnp.where(within | improved, 0, jnp.where(speed >= recovery.busy, state.since, state.since + 1))
    return best, since, since >= int(round(recovery.stall_s / dt))


def recover(state: IKState, p_goal, R_goal, params: IKParams, *, fk, kin, recovery: RecoveryParams, dt: float):
    """The reach check from the state's q: trapped (start a blend, or restart one from where
    the arm is) or unreachable (carry on at the closest pose)."""
    qs, pos, rot = multi_start(state.q, p_goal, R_goal, params, fk=fk, kin=kin, recovery=recovery)
    err = normalised_error(pos, rot, recovery)
    err = jnp.where(jnp.isfinite(err), err, jnp.inf)
    ok = err <= 1.0
    qd_max = params.step_max / dt
    times, ramps = jax.vmap(
        lambda qk: blend_time(state.q, qk, qd_max, recovery.blend_share, recovery.blend_ramp_s, recovery.blend_accel)
    )(qs)
    margin = jax.vmap(lambda qk: joint_limit_barrier(qk, params.lo - LIMIT_MARGIN, params.hi + LIMIT_MARGIN))(qs)
    k = jnp.argmin(jnp.where(ok, times + recovery.limit_cost_s * margin, jnp.inf))
    closest = jnp.argmin(err)
    reachable = jnp.any(ok)
    status = jnp.where(reachable, Status.TRAPPED, Status.UNREACHABLE)
    trapped = reachable & recovery.blend
    f = state.q.dtype
    # trapped: (re)start a blend to the best start; unreachable: carry on
    return dataclasses.replace(
        state,
        mode=jnp.where(trapped, 1.0, state.mode).astype(f),
        shadow=jnp.where(trapped, qs[k], state.shadow),
        offset=jnp.where(trapped, state.q - qs[k], state.offset),
        blend_t=jnp.where(trapped, 0.0, state.blend_t).astype(f),
        blend_T=jnp.where(trapped, jnp.maximum(times[k], dt), state.blend_T).astype(f),
        blend_ramp=jnp.where(trapped, ramps[k], state.blend_ramp).astype(f),
        best=jnp.asarray(jnp.inf, f),
        since=jnp.zeros((), f),
        cooldown=jnp.asarray(round(recovery.cooldown_s / dt), f),
        status=status.astype(f),
        closest=jnp.stack([pos[closest], rot[closest]]).astype(f),
        checked_goal=goal_vector(p_goal, R_goal).astype(f),
        checks=state.checks + 1,
        recoveries=state.recoveries + trapped,
        need=jnp.zeros((), f),
    )


def ik_tick(state: IKState, q_in, p_goal, R_goal, params: IKParams, *, fk, kin, iters: int, dt: float, recovery):
    """The per-tick half of a control tick from the measured joints ``q_in``: track (or
    blend) and update the stall detector; ``state.need`` asks for `recover`."""
    f = state.q.dtype
    blending = (state.mode == 1) & (jnp.max(jnp.abs(q_in - state.q)) <= recovery.abort_rad)
    # one IK step either way: the arm's (tracking) or the shadow's (blending)
    start = jnp.where(blending, state.shadow, q_in)
    step_max = jnp.where(blending, recovery.shadow_share, 1.0) * params.step_max
    kw = {"fk": fk, "kin": kin, "iters": iters, "dt": dt}
    solved, moved = ik_step(start, p_goal, R_goal, params.lo, params.hi, step_max, params.q_rest, params.weights, **kw)
    t = jnp.where(blending, state.blend_t + dt, 0.0)
    planned = solved + (1 - smooth_trapezoid(t, state.blend_T, state.blend_ramp)) * state.offset
    box_lo, box_hi = velocity_box(q_in, params.lo, params.hi, params.step_max)
    q = jnp.where(blending, jnp.clip(planned, box_lo, box_hi), solved)  # a plan too fast for the limits lags
    caught_up = jnp.max(jnp.abs(q - solved)) <= BLEND_DONE_RAD
    still_blending = blending & ((t < state.blend_T) | ~caught_up)
    pos, rot = pose_errors(fk, q, p_goal, R_goal)
    err = normalised_error(pos, rot, recovery)
    # the stall detector watches the IK's own solution: the shadow's while blending (it may be trapped too)
    solved_err = normalised_error(*pose_errors(fk, solved, p_goal, R_goal), recovery)
    speed = jnp.max(jnp.abs(solved - start) / step_max)
    best, since, stalled = stall_update(state, solved_err, speed, recovery, dt)
    cooldown = jnp.maximum(state.cooldown - 1, 0)
    # the same goal again (no blend since) would get the same answer: no second reach check
    ask = stalled & (cooldown == 0) & ~same_goal(goal_vector(p_goal, R_goal), state.checked_goal, recovery)
    status = jnp.where(err <= 1.0, Status.TRACKING, state.status)
    status = jnp.where(blending, jnp.where(still_blending, Status.TRAPPED, Status.TRACKING), status)
    state = dataclasses.replace(
        state,
        q=q,
        shadow=jnp.where(blending, solved, state.shadow),
        mode=still_blending.astype(f),
        blend_t=t.astype(f),
        best=best.astype(f),
        since=since.astype(f),
        cooldown=cooldown.astype(f),
        status=status.astype(f),
        error=jnp.stack([pos, rot]).astype(f),
        moved=moved.astype(f),
        checked_goal=jnp.where(blending & ~still_blending, jnp.nan, state.checked_goal),
        need=ask.astype(f),
    )
    return state


def ik_update(state: IKState, q_in, p_goal, R_goal, params: IKParams, *, fk, kin, iters: int, dt: float, recovery):
    """`ik_tick`, then `recover` if it asks for a reach check: one whole control tick
    (``state.q`` of the result is the command). `IK.solve` runs the two halves as
    separate jitted calls (the check is rare; a conditional would cost every tick)."""
    state = ik_tick(state, q_in, p_goal, R_goal, params, fk=fk, kin=kin, iters=iters, dt=dt, recovery=recovery)
    return jax.lax.cond(
        state.need > 0,
        lambda s: recover(s, p_goal, R_goal, params, fk=fk, kin=kin, recovery=recovery, dt=dt),
        lambda s: s,
        state,
    )


def track_goals(state: IKState, q_in, p_goals, R_goals, active, params: IKParams, **kw):
    """`ik_update` along a goal sequence (p (T, 3) m, R (T, 3, 3)) in one `lax.scan`: the first
    tick from the measured joints ``q_in``, each later one from the last tick's command (an arm
    that follows its commands exactly); a tick whose ``active`` (T,) is False changes nothing
    (padding). Returns ((the last state, the next tick's q_in), q (T, n) rad per tick): what T
    calls of `IK.solve` return."""

    def tick(carry, goal):
        s, q = carry
        p, R, on = goal
        new = ik_update(s, q, p, R, params, **kw)
        s = jax.tree.map(lambda a, b: jnp.where(on, a, b), new, s)
        q = jnp.where(on, new.q, q)
        return (s, q), s.q

    return jax.lax.scan(tick, (state, q_in), (p_goals, R_goals, active))


def pack_inputs(q_in, p_goal, R_goal):
    """A tick's inputs as one vector (one host-to-device copy): q (n,), p (3,), R (9,)."""
    return np.concatenate([q_in, p_goal, np.ravel(R_goal)])


def unpack_inputs(x):
    """The inverse of `pack_inputs`: (q, p_goal, R_goal)."""
    n = x.shape[0] - 12
    return x[:n], x[n : n + 3], x[n + 3 :].reshape(3, 3)


def packed_tick(vec, inputs, params: IKParams, **kw):
    """`ik_tick` on a `pack`ed state and `pack_inputs`."""
    q_in, p_goal, R_goal = unpack_inputs(inputs)
    return pack(ik_tick(unpack(vec, q_in.shape[0]), q_in, p_goal, R_goal, params, **kw))


def packed_recover(vec, p_goal, R_goal, params: IKParams, **kw):
    """`recover` on a `pack`ed state."""
    return pack(recover(unpack(vec, params.lo.shape[0]), p_goal, R_goal, params, **kw))
