"""The Panda model: FK backends vs C MuJoCo and Franka's published poses; IK; teleop frames."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxview.arm import Arm
from jaxview.ik import IK
from jaxview.kinematics import PANDA_Q_READY
from jaxview.teleop import TeleopState, exp_so3, rot_z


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
    q = PANDA_Q_READY.copy()
    p, R = np.array([2.0, 0.0, 0.5]), goal_of(ik, q)[1]
    for _ in range(400):
        q = ik.solve(q, p, R)
    assert np.all(np.isfinite(q))
    ee = np.asarray(ik.arm.ee_pose(jnp.asarray(q))[0])
    assert ee[0] > 0.75  # stretched out towards it
    with pytest.raises(ValueError):
        ik.solve(q, [np.nan, 0, 0], R)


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
