"""The planner's call forms and input checks: typed step results, explicit joint
angles or keypoints, one validation path with clear errors."""

import jax
import numpy as np
import pytest

import jaxview as jv


@pytest.fixture(scope="module")
def planner(panel_scene):
    return jv.ViewpointPlanner(panel_scene, jv.Config.for_scene(panel_scene, jv.Config(global_restarts=32)))


def test_step_result_wraps_step(planner, panel_scene):
    q, x = np.asarray(panel_scene.q0), np.asarray(panel_scene.drone_start)
    res = planner.step_result(x, x, q)
    assert isinstance(res, jv.StepResult) and res.status is jv.Status.OK
    assert float(res.info.cost) <= float(res.info.start_cost)
    np.testing.assert_array_equal(planner.step(x, x, q), res.command)
    assert planner.last_status == "ok" and planner.last_info is not None


def test_keypoints_are_an_explicit_argument(planner, panel_scene):
    q, x = np.asarray(panel_scene.q0), np.asarray(panel_scene.drone_start)
    pts = planner.keypoints(q)
    by_joints = planner.step(x, x, q)
    by_points = planner.step(x, x, keypoints=pts)
    old_form = planner.step(x, x, pts)  # the first release passed keypoints as q
    np.testing.assert_allclose(by_points, by_joints, atol=1e-5)
    np.testing.assert_array_equal(old_form, by_points)
    assert planner.cost(x, keypoints=pts)[0] == pytest.approx(planner.cost(x, q)[0], rel=1e-4)
    with pytest.raises(ValueError, match="exactly one"):
        planner.step(x, x, q, keypoints=pts)
    with pytest.raises(ValueError, match="exactly one"):
        planner.step(x, x)


@pytest.mark.parametrize("call", ["step", "search", "cost"])
def test_wrong_shapes_are_value_errors(planner, panel_scene, call):
    q, x = np.asarray(panel_scene.q0), np.asarray(panel_scene.drone_start)
    key = jax.random.PRNGKey(0)
    run = {
        "step": lambda d, qq: planner.step(d, x, qq),
        "search": lambda d, qq: planner.search(key, d, qq),
        "cost": lambda d, qq: planner.cost(d, qq),
    }[call]
    with pytest.raises(ValueError, match="7 joint angles"):
        run(x, q[:3])
    with pytest.raises(ValueError, match=r"\[x, y, z, yaw\]"):
        run(x[:3], q)
    with pytest.raises(ValueError, match="keypoints"):
        run(x, np.zeros((1, 3)))


def test_non_finite_cost_inputs_raise(planner, panel_scene):
    q, x = np.asarray(panel_scene.q0), np.asarray(panel_scene.drone_start)
    with pytest.raises(ValueError, match="finite"):
        planner.cost([np.nan, 0, 1, 0], q)
    with pytest.raises(ValueError, match="finite"):
        planner.cost(x, q, current=[0, np.inf, 1, 0])


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_budgets_and_resolutions_must_be_positive_integers(planner, panel_scene, bad):
    q, x = np.asarray(panel_scene.q0), np.asarray(panel_scene.drone_start)
    with pytest.raises(ValueError, match="positive integer"):
        planner.search(jax.random.PRNGKey(0), x, q, n=bad)
    with pytest.raises(ValueError, match="positive integer"):
        planner.search(jax.random.PRNGKey(0), x, q, k=bad)
    with pytest.raises(ValueError, match="positive integer"):
        planner.cost_map(q, resolution=bad)


def test_planners_of_one_arm_share_compiled_kernels(panel_scene):
    """A second planner of the bundled arm reuses the first one's jitted kernels (its
    compiles); a planner given its own Arm object gets its own."""
    from jaxview.planner import shared_arm

    a = jv.ViewpointPlanner(panel_scene)
    b = jv.ViewpointPlanner(panel_scene, jv.Config.for_scene(panel_scene).replace(local_iters=3))
    assert a.arm is b.arm is shared_arm(panel_scene.arm_model)
    assert a._step is b._step and a._search is b._search
    own = jv.ViewpointPlanner(panel_scene, arm=jv.Arm())
    assert own._step is not a._step
