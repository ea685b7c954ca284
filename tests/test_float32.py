"""Production precision: this module runs with x64 off (the rest of the suite
turns it on to compare against float64), so float32 inputs, kernels and
outputs are checked as a deployed planner computes them."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxview as jv


@pytest.fixture(scope="module", autouse=True)
def x64_off():
    jax.config.update("jax_enable_x64", False)
    yield
    jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="module")
def planner(panel_scene):
    return jv.ViewpointPlanner(panel_scene, jv.Config.for_scene(panel_scene, jv.Config(global_restarts=64)))


def test_kernels_stay_float32_and_finite(planner, panel_scene):
    assert not jax.config.jax_enable_x64
    q, x = np.asarray(panel_scene.q0), np.asarray(panel_scene.drone_start)
    res = planner.step_result(x, x, q)
    assert res.status is jv.Status.OK and np.isfinite(res.command).all()
    assert res.info.cost.dtype == jnp.float32
    poses, costs = planner.search_candidates(jax.random.PRNGKey(0), x, q)
    assert poses.dtype == jnp.float32 and costs.dtype == jnp.float32 and np.isfinite(np.asarray(costs)).all()
    grid = planner.cost_map(q, resolution=16)
    assert np.isfinite(grid).all()


def test_float32_tracks_like_the_float64_reference(panel_scene):
    """100 local steps in float32 (x64 off) land within 2 mm of the same steps run in
    float64 on the same inputs (each cost agrees to ~1e-7 m; chained steps amplify it)."""
    q, x = np.asarray(panel_scene.q0), np.asarray(panel_scene.drone_start, float)
    p32 = jv.ViewpointPlanner(panel_scene)
    cmd32 = x.copy()
    for _ in range(100):
        cmd32 = p32.step(cmd32, cmd32, q)
    with jax.enable_x64(True):
        p64 = jv.ViewpointPlanner(panel_scene, dtype=jnp.float64)
        cmd64 = x.copy()
        for _ in range(100):
            cmd64 = p64.step(cmd64, cmd64, q)
    np.testing.assert_allclose(cmd32[:3], cmd64[:3], atol=2e-3)
    assert abs(float(jv.frames.wrap_angle(cmd32[3] - cmd64[3]))) < 1e-2
    assert np.linalg.norm(cmd32[:3] - x[:3]) > 0.05  # the steps did move the drone
