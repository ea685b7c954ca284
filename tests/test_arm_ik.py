"""The Panda model: FK backends vs C MuJoCo and Franka's published poses; IK (its math
against numpy and scipy references, posture, limits, singularities, recovery); teleop frames."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxview import ik as ikm
from jaxview import ik_recovery as rec
from jaxview.arm import Arm
from jaxview.ik import IK
from jaxview.ik_kinematics import jacfwd_kinematics, panda_kinematics, panda_pose
from jaxview.kinematics import PANDA_Q_READY
from jaxview.teleop import TeleopState, exp_so3, rot_z
from jaxview.types import IKWeights


@pytest.fixture(scope="module")
def arms():
    return Arm(), Arm(backend="mjx")


def test_fk_backends_equal_mujoco_on_random_q(arms, rng):
    analytic, mjx_arm = arms
    f_a = jax.jit(analytic.keypoints)
    f_m = jax.jit(mjx_arm.keypoints)
    worst_a = worst_m = 0.0
    for _ in range(50):
        q = rng.uniform(analytic.q_min, analytic.q_max)
        ref = analytic.mujoco_keypoints(q)
        worst_a = max(worst_a, np.abs(np.asarray(f_a(jnp.asarray(q))) - ref).max())
        worst_m = max(worst_m, np.abs(np.asarray(f_m(jnp.asarray(q, jnp.float32))) - ref).max())
    assert worst_a < 1e-9  # float64
    assert worst_m < 1e-5  # MJX in float32


def test_published_panda_poses(arms):
    analytic, _ = arms
    # Franka: flange at (0.088, 0, 0.926) in the zero pose; the ready pose's flange at (0.307, 0, 0.590)
    zero_ee, _ = analytic.ee_pose(jnp.zeros(7, jnp.float64))
    np.testing.assert_allclose(zero_ee, [0.088, 0.0, 0.926 - 0.1034], atol=2e-3)
    ready_ee, R = analytic.ee_pose(jnp.asarray(PANDA_Q_READY))
    np.testing.assert_allclose(ready_ee, [0.307, 0.0, 0.590 - 0.1034], atol=3e-3)
    np.testing.assert_allclose(np.asarray(R)[:, 2], [0, 0, -1], atol=1e-9)  # gripper pointing down
    kp = np.asarray(analytic.keypoints(jnp.zeros(7, jnp.float64)))
    np.testing.assert_allclose(
        kp[:6],
        [[0, 0, 0], [0, 0, 0.333], [0, 0, 0.649], [0.0825, 0, 0.649], [0, 0, 1.033], [0.088, 0, 1.033]],
        atol=1e-9,
    )


def test_vmapped_fk_matches_loop(arms, rng):
    analytic, _ = arms
    Q = rng.uniform(analytic.q_min, analytic.q_max, (16, 7))
    batched = jax.vmap(analytic.keypoints)(jnp.asarray(Q))
    for i in range(16):
        np.testing.assert_allclose(batched[i], analytic.keypoints(jnp.asarray(Q[i])), atol=1e-12)


@pytest.fixture(scope="module")
def ik():
    return IK()


def goal_of(ik, q):
    p, R = ik.arm.ee_pose(jnp.asarray(q))
    return np.asarray(p, np.float64), np.asarray(R, np.float64)


def test_ik_reaches_targets_from_ready_within_1mm_1deg(ik, rng):
    for _ in range(8):
        q_target = np.clip(PANDA_Q_READY + rng.uniform(-0.8, 0.8, 7), ik.lo, ik.hi)
        p, R = goal_of(ik, q_target)
        q = PANDA_Q_READY.copy()
        for _ in range(300):  # 3 s at 100 Hz
            q_next = ik.solve(q, p, R)
            assert np.all(np.abs(q_next - q) <= np.asarray(ik.step_max) + 1e-6)  # bounded joint velocity
            assert np.all(q_next >= np.asarray(ik.lo) - 1e-6) and np.all(q_next <= np.asarray(ik.hi) + 1e-6)
            q = q_next
        pos_err, rot_err = ik.errors(q, p, R)
        assert pos_err < 1e-3 and np.degrees(rot_err) < 1.0, (pos_err, np.degrees(rot_err))


def test_ik_follows_a_moving_target(ik):
    q = PANDA_Q_READY.copy()
    p0, R = goal_of(ik, q)
    errs = []
    for i in range(300):
        t = i / 100
        p = p0 + np.array([0.0, 0.15 * np.sin(t), 0.05 * np.sin(2 * t)])  # <= 0.15 m/s
        q = ik.solve(q, p, R)
        errs.append(ik.errors(q, p, R)[0])
    assert max(errs[50:]) < 5e-3


def test_unreachable_target_gives_closest_pose_without_nan(ik):
    """At the edge of the workspace (a singular, stretched arm) the speed stays bounded and
    the arm comes to rest at the closest pose; the IK says the goal is unreachable and how far."""
    ik.reset()
    q = PANDA_Q_READY.copy()
    p, R = np.array([2.0, 0.0, 0.5]), goal_of(ik, q)[1]
    steps = []
    for _ in range(400):
        q_next = ik.solve(q, p, R)
        steps.append(np.abs(q_next - q))
        q = q_next
    assert np.all(np.isfinite(q))
    ee = np.asarray(ik.arm.ee_pose(jnp.asarray(q))[0])
    assert ee[0] > 0.75  # stretched out towards it
    assert np.all(np.array(steps) <= np.asarray(ik.step_max) + 1e-6)
    assert np.max(steps[-100:]) < 0.01 * np.min(np.asarray(ik.step_max))  # at rest, no chatter at the singularity
    state = ik.state
    assert ik.status is rec.Status.UNREACHABLE and state.recoveries == 0  # no swing for an unreachable goal
    assert state.closest[0] == pytest.approx(np.linalg.norm(ee - p), abs=0.02)  # the closest pose found, reported
    with pytest.raises(ValueError):
        ik.solve(q, [np.nan, 0, 0], R)
    with pytest.raises(ValueError, match="R_goal"):
        ik.solve(q, p, np.eye(4))


# --------------------------------------------------------------------------- IK math against references
def random_rotations(rng, n):
    return Rotation.random(n, random_state=int(rng.integers(1 << 31))).as_matrix()


def test_panda_closed_form_kinematics_match_the_arm_and_finite_differences(arms, rng):
    analytic, _ = arms
    generic = jax.jit(jacfwd_kinematics(analytic.ee_pose))
    closed, pose = jax.jit(panda_kinematics), jax.jit(panda_pose)
    for _ in range(20):
        q = rng.uniform(analytic.q_min, analytic.q_max)
        p, R, J = (np.asarray(a) for a in closed(jnp.asarray(q)))
        p_ref, R_ref = (np.asarray(a) for a in analytic.ee_pose(jnp.asarray(q)))
        np.testing.assert_allclose(p, p_ref, atol=1e-12)
        np.testing.assert_allclose(R, R_ref, atol=1e-12)
        np.testing.assert_allclose(J, np.asarray(generic(jnp.asarray(q))[2]), atol=1e-12)
        # central differences: linear rows dp/dq, angular rows the rotation vector of R(q + h e_i) R(q)^T / h
        h = 1e-6
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            (pp, Rp), (pm, Rm) = (pose(jnp.asarray(q + s * dq)) for s in (1, -1))
            np.testing.assert_allclose((np.asarray(pp) - np.asarray(pm)) / (2 * h), J[:3, i], atol=1e-7)
            w = Rotation.from_matrix(np.asarray(Rp) @ np.asarray(Rm).T).as_rotvec() / (2 * h)
            np.testing.assert_allclose(w, J[3:, i], atol=1e-7)
    p32 = np.asarray(jax.jit(panda_pose)(jnp.asarray(PANDA_Q_READY, jnp.float32))[0])
    np.testing.assert_allclose(p32, analytic.ee_pose(jnp.asarray(PANDA_Q_READY))[0], atol=1e-6)  # float32


def test_rotation_error_is_scipys_rotation_vector_at_any_angle(rng):
    R0 = random_rotations(rng, 40)
    axes = Rotation.random(40, random_state=3).as_rotvec()
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.r_[0.0, 1e-6, 1e-3, 0.5, 2.0, 3.0, np.pi - 1e-3, np.pi - 1e-5, rng.uniform(0, np.pi, 32)]
    err = jax.jit(ikm.rotation_error)
    for R, axis, angle in zip(R0, axes, angles, strict=True):
        Rg = Rotation.from_rotvec(axis * angle).as_matrix() @ R
        ref = Rotation.from_matrix(Rg @ R.T).as_rotvec()
        got = np.asarray(err(jnp.asarray(R), jnp.asarray(Rg)))
        if angle > np.pi - 1e-4:  # +-axis are the same rotation at pi
            got = got if got @ ref > 0 else -got
        np.testing.assert_allclose(got, ref, atol=1e-9)
        q = np.asarray(ikm.quaternion_of(jnp.asarray(Rg)))
        q_ref = Rotation.from_matrix(Rg).as_quat()[[3, 0, 1, 2]]
        np.testing.assert_allclose(abs(q @ q_ref), 1.0, atol=1e-12)
        assert ikm.rotation_angle(R, Rg) == pytest.approx(angle, abs=1e-9)


def test_gauss_newton_step_minimises_the_linearised_objective(rng):
    """The motion term is Levenberg-Marquardt damping: the DLS step equals the numpy normal
    equations of the objective linearised at q, and a step lowers `ik_cost`."""
    arm = Arm()
    lo, hi = arm.q_min + ikm.LIMIT_MARGIN, arm.q_max - ikm.LIMIT_MARGIN
    w = IKWeights(posture=0.0, barrier=0.0, manipulability=0.0)  # no null-space task, no singularity damping
    q_range = arm.q_max - arm.q_min
    step = jax.jit(partial(ikm.gauss_newton_step, z=None, fk=panda_pose, kin=panda_kinematics))
    cost_of = jax.jit(partial(ikm.ik_cost, lo=arm.q_min, hi=arm.q_max, fk=panda_pose))
    for _ in range(10):
        q = rng.uniform(lo, hi)
        q_goal = np.clip(q + rng.uniform(-0.05, 0.05, 7), lo, hi)  # within what one step aims at
        p_goal, R_goal = (np.asarray(a) for a in panda_pose(jnp.asarray(q_goal)))
        p, R, J = (np.asarray(a) for a in panda_kinematics(jnp.asarray(q)))
        e = np.r_[p_goal - p, Rotation.from_matrix(R_goal @ R.T).as_rotvec()]
        W = np.diag([w.position] * 3 + [w.rotation] * 3)
        D = w.motion * np.diag(1 / q_range**2)
        dq_ref = np.linalg.solve(J.T @ W @ J + D, J.T @ W @ e)
        tw = np.sqrt(np.diag(W))
        dq = ikm.dls_step(jnp.asarray(J * tw[:, None]), jnp.asarray(e * tw), jnp.asarray(q_range**2), w.motion)
        np.testing.assert_allclose(dq, dq_ref, rtol=1e-7, atol=1e-10)
        box = (jnp.asarray(lo - 10.0), jnp.asarray(hi + 10.0))
        q1 = step(jnp.asarray(q), p_goal, R_goal, *box, q_range=jnp.asarray(q_range), weights=w)
        np.testing.assert_allclose(q1, q + dq_ref, atol=1e-9)
        cost = [float(cost_of(jnp.asarray(x), jnp.asarray(q), p_goal, R_goal, weights=w)) for x in (q, np.asarray(q1))]
        assert cost[1] < 0.1 * cost[0]


def test_nullspace_projection_against_numpy(rng):
    J = rng.normal(size=(6, 7))
    z = rng.normal(size=7)
    m = rng.uniform(0.5, 30.0, 7)
    # unweighted: (I - pinv(J) J) z
    got = np.asarray(ikm.nullspace_projection(jnp.asarray(J), jnp.asarray(z), jnp.ones(7), eps=1e-12))
    np.testing.assert_allclose(got, (np.eye(7) - np.linalg.pinv(J) @ J) @ z, atol=1e-8)
    # M-weighted: the M-closest point to z in the null space of J
    M_inv = np.diag(m)
    ref = z - M_inv @ J.T @ np.linalg.solve(J @ M_inv @ J.T, J @ z)
    got = np.asarray(ikm.nullspace_projection(jnp.asarray(J), jnp.asarray(z), jnp.asarray(m), eps=1e-12))
    np.testing.assert_allclose(got, ref, atol=1e-8)
    np.testing.assert_allclose(J @ got, 0.0, atol=1e-9)
    # a locked joint does not move; with five free joints the null space is empty
    m_locked = m.copy()
    m_locked[[2, 5]] = 0.0
    got = np.asarray(ikm.nullspace_projection(jnp.asarray(J), jnp.asarray(z), jnp.asarray(m_locked)))
    assert got[2] == 0.0 and got[5] == 0.0 and np.all(np.isfinite(got))
    np.testing.assert_allclose(got, 0.0, atol=1e-3 * np.linalg.norm(z))


def test_manipulability_damping_and_barrier_gradient(rng):
    J = rng.normal(size=(6, 7))
    assert float(ikm.manipulability(jnp.asarray(J))) == pytest.approx(np.sqrt(np.linalg.det(J @ J.T)), rel=1e-9)
    regular = float(ikm.manipulability(jnp.asarray(J)))
    J[5] = J[4]  # rank 5: singular
    assert float(ikm.manipulability(jnp.asarray(J))) < 1e-4 * regular
    assert float(ikm.singularity_damping(0.0, 0.01, 20.0)) == 20.0
    assert float(ikm.singularity_damping(0.005, 0.01, 20.0)) == pytest.approx(5.0)
    assert float(ikm.singularity_damping(0.02, 0.01, 20.0)) == 0.0
    arm = Arm()
    q = rng.uniform(arm.q_min + 0.05, arm.q_max - 0.05)
    w = IKWeights(posture=0.0, barrier=1.0)
    v = np.asarray(ikm.secondary_velocity(jnp.asarray(q), jnp.zeros(7), arm.q_min, arm.q_max, w))
    h = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        fd = ikm.joint_limit_barrier(q + dq, arm.q_min, arm.q_max) - ikm.joint_limit_barrier(
            q - dq, arm.q_min, arm.q_max
        )
        assert -v[i] == pytest.approx(float(fd) / (2 * h), rel=1e-5)  # the velocity descends the barrier


def test_posture_moves_in_the_null_space_without_biasing_the_goal():
    """A static goal with a strong posture pull: the goal is held to micrometres while the
    arm's redundancy moves it towards the posture."""
    q_goal = np.array([0.4, -0.3, 0.5, -2.0, 0.3, 2.0, 0.5])
    p, R = (np.asarray(a) for a in panda_pose(jnp.asarray(q_goal)))
    rest = np.array([0.0, -0.5, -0.8, -2.2, -0.4, 1.8, 0.9])
    finals = {}
    for posture in (0.0, 3.0):
        ik = IK(weights=IKWeights(posture=posture), posture=rest)
        q = q_goal.copy()
        for _ in range(300):
            q = ik.solve(q, p, R)
        pos, rot = ik.errors(q, p, R)
        assert pos < 1e-5 and rot < 1e-4, (posture, pos, rot)
        finals[posture] = q
    assert np.linalg.norm(finals[3.0] - rest) < np.linalg.norm(finals[0.0] - rest) - 0.1


def test_smooth_trapezoid_profile():
    T, ramp = 2.0, 0.4
    t = np.linspace(-0.1, T + 0.1, 4001)
    s = np.asarray(jax.vmap(lambda x: rec.smooth_trapezoid(x, T, ramp))(jnp.asarray(t)))
    assert s[0] == 0.0 and s[-1] == pytest.approx(1.0, abs=1e-12)
    v = np.diff(s) / np.diff(t)
    assert np.all(v >= -1e-9)
    assert v.max() == pytest.approx(1 / (T - ramp), rel=1e-3)  # the peak speed the blend time is built on
    assert np.abs(np.diff(v)).max() < 1e-2  # no velocity jump
    T, r = rec.blend_time(np.zeros(2), np.array([1.0, -3.0]), np.array([2.0, 2.0]), 1.0, 0.4, 7.5)
    assert float(T) == pytest.approx(1.5 + 0.4) and float(r) == pytest.approx(0.4)  # full speed: the longest ramp
    T, r = rec.blend_time(np.zeros(2), np.array([0.1, 0.0]), np.array([2.0, 2.0]), 1.0, 0.4, 7.5)
    ramp = np.sqrt(np.pi * 0.1 / (2 * 7.5))  # a short move: ramps that keep the acceleration at 7.5 rad/s^2
    assert float(r) == pytest.approx(ramp) and float(T) == pytest.approx(2 * ramp)
    t = np.linspace(0, float(T), 2001)
    s = np.asarray(jax.vmap(lambda x: rec.smooth_trapezoid(x, T, r))(jnp.asarray(t)))
    assert np.max(np.abs(np.diff(s, 2))) / (t[1] - t[0]) ** 2 * 0.1 == pytest.approx(7.5, rel=0.01)


# --------------------------------------------------------------------------- recovery
def trapped_case(ik):
    """The ready pose with q7 near its limit, and a goal turned 1.5 rad further about the
    gripper axis: the local IK runs q7 into its limit; another configuration reaches it."""
    q = PANDA_Q_READY.copy()
    q[6] = 2.75
    p, R = goal_of(ik, q)
    return q, p, R @ rot_z(1.5)


def test_trapped_recovers_within_velocity_limits_and_unreachable_does_not_swing():
    stuck = IK(recovery=rec.RecoveryParams(blend=False))
    q0, p, R = trapped_case(stuck)
    q = q0.copy()
    for _ in range(300):
        q = stuck.solve(q, p, R)
    assert stuck.status is rec.Status.TRAPPED  # told apart: the goal is reachable, this configuration is stuck
    assert stuck.errors(q, p, R)[1] > np.radians(5)
    assert stuck.reach(p, R).reachable

    ik = IK()
    q = q0.copy()
    statuses, steps = [], []
    for _ in range(500):
        q_next = ik.solve(q, p, R)
        steps.append(np.abs(q_next - q) / np.asarray(ik.step_max))
        statuses.append(ik.status)
        q = q_next
    assert rec.Status.TRAPPED in statuses and ik.state.recoveries >= 1
    assert np.max(steps) <= 1 + 1e-5  # the blend never jumps and stays within the joint velocity limits
    pos, rot = ik.errors(q, p, R)
    assert pos < 1e-3 and rot < np.radians(1), (pos, np.degrees(rot))
    assert ik.status is rec.Status.TRACKING


def test_warm_up_compiles_recovery_and_keeps_the_state():
    ik = IK()
    assert ik.warm_up() > 0 and ik.state is None
    q = ik.solve(PANDA_Q_READY, *goal_of(ik, PANDA_Q_READY))
    before = ik.state
    ik.warm_up(q)
    np.testing.assert_array_equal(ik.state.q, before.q)


def test_ik_solve_runs_the_same_update_as_the_jitted_scan():
    """`IK.solve` (the tick and the reach check as two jitted calls) and `ik_update` (the
    two in one function, as the sequence tests scan it) give the same commands."""
    ik = IK()
    q0, p, R = trapped_case(ik)
    q = q0.copy()
    host = []
    for _ in range(250):
        q = ik.solve(q, p, R)
        host.append(q)
    update = jax.jit(lambda s, p, R, params: rec.ik_update(s, s.q, p, R, params, **ik.tick_args))
    state = rec.initial_state(jnp.asarray(q0, jnp.float32))
    pj, Rj = jnp.asarray(p, jnp.float32), jnp.asarray(R, jnp.float32)
    scanned = []
    for _ in range(250):
        state = update(state, pj, Rj, ik.params)
        scanned.append(np.asarray(state.q, np.float64))
    assert int(state.recoveries) == int(ik.state.recoveries) >= 1
    np.testing.assert_allclose(np.array(scanned), np.array(host), atol=1e-5)


def test_solve_goals_returns_what_the_per_tick_solves_return():
    """`IK.solve_goals` (jitted scans of GOALS_CHUNK ticks) against the same ticks as `solve`
    calls: a sequence through a trap and its recovery, across a chunk boundary and split
    into two calls (the IK's state carries over; the padded tail does not advance it)."""
    from jaxview.ik import GOALS_CHUNK

    q0, p, R = trapped_case(IK())
    T = GOALS_CHUNK + 44
    s = np.linspace(0.0, 1.0, T)[:, None]
    p_goals = (1 - s) * goal_of(IK(), q0)[0] + s * p  # a straight approach, then the turned goal held
    p_goals[T // 2 :] = p
    R_goals = np.repeat(R[None], T, 0)

    def host_run(nudge_at=None, nudge=0.0):  # T solve calls; the measured q nudged once
        ik, q, out = IK(), q0.copy(), []
        for k in range(T):
            q = ik.solve(q + (nudge if k == nudge_at else 0.0), p_goals[k], R_goals[k])
            out.append(q)
        return ik, np.array(out)

    host_ik, host = host_run()
    once = IK().solve_goals(q0, p_goals, R_goals)
    assert host_ik.state.recoveries >= 1
    np.testing.assert_allclose(once, host, atol=1e-5)
    # split in two at tick 150, inside the recovery's blend (ticks 119-299), the second part from a
    # measured q 0.3 rad off the last command: past abort_rad (0.2), so the blend must be dropped
    nudge = np.r_[0.3, np.zeros(6)]
    host_ik, host_nudged = host_run(150, nudge)
    split = IK()
    first = split.solve_goals(q0, p_goals[:150], R_goals[:150])
    assert int(split.state.mode) == 1  # blending at the split
    second = split.solve_goals(first[-1] + nudge, p_goals[150:], R_goals[150:])
    np.testing.assert_allclose(np.concatenate([first, second]), host_nudged, atol=1e-5)
    assert int(split.state.recoveries) == int(host_ik.state.recoveries)
    with pytest.raises(ValueError, match="finite"):
        IK().solve_goals(q0, np.full((3, 3), np.nan), R_goals[:3])


def test_twist_following_at_025_m_per_s_stays_within_5mm():
    """The teleoperation path: the operator's twist -> `TeleopState` EE goal -> IK at 100 Hz."""
    ik = IK()
    q = PANDA_Q_READY.copy()
    p0, R0 = goal_of(ik, q)
    goal = TeleopState(p0.copy(), R0.copy())
    v = 0.25
    legs = [  # (twist, frame, seconds): a square in y-z at 0.25 m/s, some of it turning, in two frames
        ([0, v, 0, 0, 0, 0], "base", 0.8),
        ([0, 0, v, 0, 0, 0.3], "base", 0.6),
        ([0, -v, 0, 0.3, 0, 0], "base", 1.6),
        ([v, 0, 0, 0, 0, 0], "ee", 0.6),  # the EE frame's x: along the gripper's x axis
        ([0, 0, -v, 0, -0.3, 0], "base", 0.6),
        ([0, v * np.cos(0.5), v * np.sin(0.5), 0, 0, 0], "base", 0.8),
    ]
    errs, ratios = [], []
    for twist, frame, seconds in legs:
        for _ in range(int(round(seconds * 100))):
            extra = {"ee_rotation": goal.rotation} if frame == "ee" else {}
            goal.apply_twist(twist, 0.01, frame, **extra)
            q_next = ik.solve(q, goal.position, goal.rotation)
            ratios.append(np.max(np.abs(q_next - q) / np.asarray(ik.step_max)))
            q = q_next
            pos, rot = ik.errors(q, goal.position, goal.rotation)
            errs.append((pos, rot))
    errs = np.array(errs)
    print(f"\ntwist following at 0.25 m/s: max {errs[:, 0].max() * 1e3:.2f} mm, {np.degrees(errs[:, 1].max()):.3f} deg")
    assert errs[:, 0].max() < 5e-3, errs[:, 0].max()
    assert np.degrees(errs[:, 1].max()) < 1.0
    assert max(ratios) <= 1 + 1e-5


def test_teleop_frames():
    s = TeleopState(np.zeros(3), np.eye(3))
    s.apply_twist([0.1, 0, 0, 0, 0, 0], 1.0, frame="drone", drone_yaw=np.pi / 2)
    np.testing.assert_allclose(s.position, [0, 0.1, 0], atol=1e-12)  # forward for a drone facing +y
    s.apply_twist([0, 0, 0.1, 0, 0, 0], 1.0, frame="ee", ee_rotation=rot_z(0.3) @ exp_so3(np.array([np.pi, 0, 0])))
    np.testing.assert_allclose(s.position, [0, 0.1, -0.1], atol=1e-12)  # EE z points down
    s.apply_twist([0, 0, 0, 0, 0, 0.5], 1.0, frame="base")
    np.testing.assert_allclose(s.rotation, rot_z(0.5), atol=1e-12)
    viewer = exp_so3(np.array([0, 0, np.pi]))
    s.apply_twist([0.2, 0, 0, 0, 0, 0], 0.5, frame="viewer", viewer_rotation=viewer)
    np.testing.assert_allclose(s.position, [-0.1, 0.1, -0.1], atol=1e-12)
    assert s.toggle_gripper() is False and s.toggle_gripper() is True
    with pytest.raises(ValueError):
        s.apply_twist([0, 0, 0, 0, 0, 0], 0.1, frame="drone")
    with pytest.raises(ValueError):
        s.apply_twist([np.nan] * 6, 0.1)
