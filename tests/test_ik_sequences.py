"""Issue 11: an operator's sequence of reachable goals is followed through the whole workspace.

Goals are the FK of joint configurations drawn uniformly inside the IK's box
(the joint limits shrunk by LIMIT_MARGIN), so every goal is reachable; the
gripper's approach direction (its z axis) is whatever that configuration
gives, so it is random too. The EE goal moves from one goal to the next along
a minimum-jerk profile (position; orientation by slerp) at a mean speed of
SPEED (0.15 m/s), or ANGULAR_SPEED when the turn takes longer, then holds
still for SETTLE_S (3 s). A goal is reached when it is within 1 mm and 1 deg
at the end of its hold. The default test tracks 4 sequences of 50 goals, the
slow one all 20; every failure is printed with its final error.

The runner is `ik_update` (the tick and its reach check: the code `IK.solve`
runs as two jitted calls) in jitted `lax.scan`s over the ticks of a sequence,
so a 50-goal sequence (~40 000 ticks) takes a couple of seconds.

Also the issue's scenes (tests/fixtures): targets near the edge of the reach
on walls and side shelves, followed through their tasks.
"""

import dataclasses
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxview import ik_recovery as rec
from jaxview.ik import IK
from jaxview.sim.loop import check_reachable
from jaxview.sim.tasks import TaskError, load_task, plan_goals

SPEED = 0.15  # m/s, mean EE speed of an approach
ANGULAR_SPEED = 0.75  # rad/s, mean EE angular speed of an approach (when the rotation takes longer)
MIN_APPROACH_S = 0.5  # s
SETTLE_S = 3.0  # s the goal holds still before it is judged (the slowest recovery measured needed 2.8 s)
POS_TOL, ROT_TOL = 1e-3, np.radians(1.0)


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R (rad), numpy, any angle."""
    cos = np.clip((np.trace(R) - 1) / 2, -1, 1)
    theta = np.arccos(cos)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-9:
        return w / 2
    if np.pi - theta < 1e-6:
        vals, vecs = np.linalg.eigh((R + R.T) / 2)
        return vecs[:, np.argmax(vals)] * theta
    return w * theta / (2 * np.sin(theta))


def exp_so3_batch(w: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of N rotation vectors (Rodrigues), numpy."""
    theta = np.linalg.norm(w, axis=1)[:, None, None]
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K -= K.transpose(0, 2, 1)
    small = theta < 1e-9
    a = np.where(small, 1.0, np.sin(theta) / np.where(small, 1.0, theta))
    b = np.where(small, 0.5, (1 - np.cos(theta)) / np.where(small, 1.0, theta) ** 2)
    return np.eye(3) + a * K + b * K @ K


def minimum_jerk(s):
    return s**3 * (10 - 15 * s + 6 * s**2)


@dataclasses.dataclass
class Sequence:
    q_goals: np.ndarray  # (G, n) configurations whose FK are the goals
    p_goals: np.ndarray  # (G, 3)
    R_goals: np.ndarray  # (G, 3, 3)
    p: np.ndarray  # (T, 3) the EE goal per tick
    R: np.ndarray  # (T, 3, 3)
    judge_at: np.ndarray  # (G,) tick index at which goal k is judged (end of its settling)
    arrive_at: np.ndarray  # (G,) tick index at which the approach to goal k ends


def make_sequence(ik, rng: np.random.Generator, n_goals: int, q_start: np.ndarray) -> Sequence:
    """A sequence of ``n_goals`` random reachable goals from the EE pose of ``q_start``."""
    lo, hi = np.asarray(ik.lo, float), np.asarray(ik.hi, float)
    q_goals = rng.uniform(lo, hi, (n_goals, lo.size))
    P, Rm = (np.asarray(a, float) for a in _fk_batch(ik.fk, jnp.asarray(q_goals, jnp.float64)))
    poses = list(zip(P, Rm, strict=True))
    p_prev, R_prev = (np.asarray(a, float) for a in ik.fk(jnp.asarray(q_start, jnp.float64)))
    dt = 1.0 / ik.rate_hz
    ps, Rs, judge = [], [], []
    n_settle = int(round(SETTLE_S / dt))
    for p_k, R_k in poses:
        w = rotation_log(R_prev.T @ R_k)
        T = max(np.linalg.norm(p_k - p_prev) / SPEED, np.linalg.norm(w) / ANGULAR_SPEED, MIN_APPROACH_S)
        n = int(np.ceil(T / dt))
        s = minimum_jerk(np.arange(1, n + 1) / n)
        ps.append(p_prev + s[:, None] * (p_k - p_prev))
        Rs.append(R_prev @ exp_so3_batch(w[None] * s[:, None]))
        ps.append(np.repeat(p_k[None], n_settle, 0))
        Rs.append(np.repeat(R_k[None], n_settle, 0))
        judge.append(sum(len(a) for a in ps) - 1)
        p_prev, R_prev = p_k, R_k
    return Sequence(
        q_goals,
        np.stack([p for p, _ in poses]),
        np.stack([R for _, R in poses]),
        np.concatenate(ps),
        np.concatenate(Rs),
        np.asarray(judge),
        np.asarray(judge) - n_settle,
    )


@partial(jax.jit, static_argnums=0)
def _fk_batch(fk, q):
    return jax.vmap(fk)(q)


@partial(jax.jit, static_argnames=("kw",))
def _scan(state, p, R, params, kw):
    kwargs = dict(kw)

    def tick(s, goal):
        s = rec.ik_update(s, s.q, goal[0], goal[1], params, **kwargs)
        return s, (s.q, s.status, s.error, jnp.stack([s.checks, s.recoveries]))

    return jax.lax.scan(tick, state, (p, R))


CHUNK = 4096  # ticks per jitted scan (one compilation for every sequence length)


def run_sequence(ik, seq: Sequence, q_start: np.ndarray) -> dict:
    """Track a sequence with `ik_update` in jitted scans of CHUNK ticks (the last chunk
    padded with the last goal). Returns per tick q (T, n), status (T,), errors (T, 2)
    (m, rad) and the counts of reach checks and recoveries (T, 2)."""
    dtype = ik.dtype
    state = rec.initial_state(jnp.asarray(q_start, dtype))
    kw = tuple(sorted(ik.tick_args.items()))
    T = len(seq.p)
    pad = -T % CHUNK
    p = np.concatenate([seq.p, np.repeat(seq.p[-1:], pad, 0)]).astype(dtype)
    R = np.concatenate([seq.R, np.repeat(seq.R[-1:], pad, 0)]).astype(dtype)
    out = []
    for i in range(0, T, CHUNK):
        state, ticks = _scan(state, p[i : i + CHUNK], R[i : i + CHUNK], ik.params, kw)
        out.append([np.asarray(a) for a in ticks])
    q, status, err, counts = (np.concatenate(parts)[:T] for parts in zip(*out, strict=True))
    return {"q": q.astype(np.float64), "status": status.astype(int), "error": err.astype(np.float64), "counts": counts}


def judge(ik, seq: Sequence, run: dict, q_start: np.ndarray) -> dict:
    """Per goal: reached (bool), final position (m) and rotation (rad) errors; the largest
    joint velocity over its limit; NaN count; recoveries and reach checks."""
    err = run["error"][seq.judge_at]
    reached = (err[:, 0] <= POS_TOL) & (err[:, 1] <= ROT_TOL)
    q = np.concatenate([np.asarray(q_start, float)[None], run["q"]])
    qd = np.abs(np.diff(q, axis=0)) * ik.rate_hz
    within = (run["error"][:, 0] <= POS_TOL) & (run["error"][:, 1] <= ROT_TOL)
    settled_s = []  # s after the approach ends until the error stays within tolerance (inf: never)
    for a, j in zip(seq.arrive_at, seq.judge_at, strict=True):
        bad = np.flatnonzero(~within[a : j + 1])
        settled_s.append(0.0 if not bad.size else (np.inf if bad[-1] == j - a else (bad[-1] + 1) / ik.rate_hz))
    return {
        "reached": reached,
        "settled_s": np.asarray(settled_s),
        "pos_err": err[:, 0],
        "rot_err": err[:, 1],
        "velocity_ratio": float(np.max(qd / ik.arm.qd_max)),
        "nan": int(np.sum(~np.isfinite(run["q"]))),
        "checks": int(run["counts"][-1, 0]),
        "recoveries": int(run["counts"][-1, 1]),
        "ticks": len(run["q"]),
    }


FIXTURES = Path(__file__).parent / "fixtures"
TASKS = ("wall_shelf_task.yaml", "corner_shelves_task.yaml")


@pytest.fixture(scope="module")
def ik():
    return IK()


def run_sequences(ik, n_sequences: int, n_goals: int = 50, seed: int = 100) -> dict:
    """Track n_sequences random sequences; returns the pooled per-goal results and the failures."""
    q0 = ik.posture
    reached, pos, rot, settled, failures = [], [], [], [], []
    velocity, nan, recoveries = 0.0, 0, 0
    for k in range(n_sequences):
        seq = make_sequence(ik, np.random.default_rng(seed + k), n_goals, q0)
        run = run_sequence(ik, seq, q0)
        j = judge(ik, seq, run, q0)
        reached.append(j["reached"])
        pos.append(j["pos_err"])
        rot.append(j["rot_err"])
        settled.append(j["settled_s"])
        velocity, nan, recoveries = max(velocity, j["velocity_ratio"]), nan + j["nan"], recoveries + j["recoveries"]
        for g in np.flatnonzero(~j["reached"]):
            status = int(run["status"][seq.judge_at[g]])
            failures.append(
                f"sequence {k} goal {g}: {j['pos_err'][g] * 1e3:.2f} mm, {np.degrees(j['rot_err'][g]):.2f} deg "
                f"(status {status})"
            )
    out = {
        "reached": np.concatenate(reached),
        "pos_err": np.concatenate(pos),
        "rot_err": np.concatenate(rot),
        "settled_s": np.concatenate(settled),
        "velocity_ratio": velocity,
        "nan": nan,
        "recoveries": recoveries,
        "failures": failures,
    }
    print(
        f"\n{n_sequences}x{n_goals} goals: {out['reached'].mean():.2%} reached; "
        f"worst {out['pos_err'].max() * 1e3:.3g} mm {np.degrees(out['rot_err'].max()):.3g} deg; "
        f"max joint speed {velocity:.4f} of its limit; NaN {nan}; recoveries {recoveries}; "
        f"settling needed p99 {np.percentile(out['settled_s'], 99):.2f} s, max {out['settled_s'].max():.2f} s",
        *failures,
        sep="\n  ",
    )
    return out


def check(results: dict, n: int) -> None:
    assert results["nan"] == 0
    assert results["velocity_ratio"] <= 1 + 1e-5  # float32 rounding of q
    assert results["reached"].size == n
    assert results["reached"].mean() >= 0.99, "\n".join(results["failures"])


def test_goal_sequences_are_followed(ik):
    check(run_sequences(ik, 4), 200)


@pytest.mark.long
def test_twenty_goal_sequences_are_followed(ik):
    check(run_sequences(ik, 20), 1000)


def test_sequence_goals_are_reachable_and_the_approach_is_min_jerk_at_015_m_per_s(ik):
    seq = make_sequence(ik, np.random.default_rng(7), 5, ik.posture)
    assert np.all(seq.q_goals >= np.asarray(ik.lo)) and np.all(seq.q_goals <= np.asarray(ik.hi))
    np.testing.assert_allclose(seq.p[seq.judge_at], seq.p_goals, atol=1e-12)
    np.testing.assert_allclose(seq.R[seq.arrive_at], seq.R_goals, atol=1e-9)
    starts = np.r_[0, seq.judge_at[:-1] + 1]
    for a, b, e in zip(starts, seq.arrive_at, seq.judge_at, strict=True):
        path = seq.p[a : b + 1]
        seconds = (b - a + 1) / ik.rate_hz
        distance = np.linalg.norm(path[-1] - (seq.p[a - 1] if a else path[0]))
        if distance / SPEED >= MIN_APPROACH_S and seconds > 1:  # a position-limited approach
            assert distance / seconds <= SPEED + 1e-3
        v = np.linalg.norm(np.diff(path, axis=0), axis=1) * ik.rate_hz
        assert v[0] < 0.05 * v.max() + 1e-9 and v[-1] < 0.05 * v.max() + 1e-9  # starts and ends at rest
        np.testing.assert_allclose(seq.p[b : e + 1], np.repeat(seq.p[e : e + 1], e - b + 1, 0), atol=1e-12)  # holds


@pytest.mark.parametrize("name", TASKS)
def test_issue_scenes_are_reachable_and_followed_through_their_tasks(ik, name):
    """Targets near the edge of the reach on walls and side shelves: `check_reachable`
    accepts the task, and the IK follows the simulator's goals (`plan_goals`) to every step
    within 1 mm and 1 deg by the end of its dwell. (On the old main, the reach check
    refused both tasks and the IK stalled 3-8 cm away in joint limits.)"""
    task = load_task(FIXTURES / name)
    q0 = np.asarray(task.scene.q0, float)
    check_reachable(task, ik, q0)
    ik.reset()
    p0, R0 = (np.asarray(a, float) for a in ik.arm.ee_pose(np.asarray(q0, np.float32)))
    P, R, idx = plan_goals(task, p0, R0, ik.rate_hz)
    ends = np.r_[np.flatnonzero(np.diff(idx)), len(idx) - 1]
    q, worst_speed = q0.copy(), 0.0
    for i in range(len(P)):
        q_next = ik.solve(q, P[i], R[i])
        worst_speed = max(worst_speed, float(np.max(np.abs(q_next - q) * ik.rate_hz / ik.arm.qd_max)))
        q = q_next
        if i in ends:
            pos, rot = ik.errors(q, P[i], R[i])
            assert pos < 1e-3 and np.degrees(rot) < 1.0, (task.steps[idx[i]].name, pos, np.degrees(rot))
    assert worst_speed <= 1 + 1e-5


def test_reach_check_refuses_only_what_no_start_reaches(ik, tmp_path):
    task = load_task(FIXTURES / TASKS[0])
    bad = tmp_path / "far.yaml"
    bad.write_text(
        f"scene: {FIXTURES / 'wall_shelf.yaml'}\n"
        "steps:\n  - {target: breaker}\n  - {name: far, position: [0.77, 0.0, 1.15]}\n"
    )
    with pytest.raises(TaskError, match=r"step #2 \(far\) is not reachable from any of 32 starts: closest EE pose is"):
        check_reachable(load_task(bad), ik, np.asarray(task.scene.q0))
    reach = ik.reach(np.array([0.77, 0.0, 1.15]), task.steps[0].rotation)
    assert not reach.reachable and 0.01 < reach.position_error < 0.2  # a few cm beyond the reach, and says so


@pytest.mark.long
@pytest.mark.parametrize("name", TASKS)
def test_issue_scenes_run_in_the_simulator(tmp_path, name):
    """The whole simulator on the issue's scenes: every step is reached within the joint
    velocity limits. The scripted operator never switches views here: the loop freezes the
    arm's goals while the drone moves to an alternate, and the run would end before the task."""
    from jaxview.sim.loop import OperatorPolicy, run_sim

    task = load_task(FIXTURES / name)
    never = OperatorPolicy(occluded_s=np.inf, high_cost_s=np.inf, give_up_s=np.inf)
    run_sim(task, tmp_path / "run", restarts=32, progress=False, record=False, policy=never)
    log = np.load(tmp_path / "run" / "trajectory.npz")
    ik = IK()
    p0, R0 = (np.asarray(a, float) for a in ik.arm.ee_pose(np.asarray(task.scene.q0, np.float32)))
    _, _, idx = plan_goals(task, p0, R0, ik.rate_hz)
    assert not np.any(log["mode"])  # no transition: tick i follows goal i
    for k, end in enumerate(np.r_[np.flatnonzero(np.diff(idx)), len(idx) - 1]):
        error = np.linalg.norm(log["ee"][end] - task.steps[k].position)
        assert error < 1e-3, (task.steps[k].name, error)
    assert np.max(np.abs(np.diff(log["q"], axis=0)) * ik.rate_hz / ik.arm.qd_max) <= 1 + 1e-5
