"""The pose-innermost batch of c1 and c2 (`jaxview.batched`) against the per-pose
objectives they restate, vmapped: the same distances and costs to float32 rounding."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxview as jv
from helpers import ARM_POINTS, random_plane
from jaxview import batched, geometry
from jaxview import objectives as ob
from jaxview.config import CostParams
from jaxview.planner import arm_context, shared_arm
from jaxview.types import Planes


def _states_near(rng, centres, n, spread=0.5):
    """(n, 4) states around the given points (many boxes touching or inside slabs)."""
    pick = rng.integers(len(centres), size=n)
    pos = np.asarray(centres)[pick] + rng.uniform(-spread, spread, (n, 3))
    return jnp.asarray(np.c_[pos, rng.uniform(-np.pi, np.pi, n)], jnp.float32)


def _columns(states):
    return [states[:, i : i + 1] for i in range(4)]


@pytest.fixture(scope="module")
def random_world():
    """Six random slabs in a capacity of 8 (two masked), a hand-made arm, states about them."""
    rng = np.random.default_rng(7)
    planes = Planes.from_list([random_plane(rng, f"p{i}", spread=0.6) for i in range(6)], capacity=8)
    ctx = ob.Context(planes, jnp.asarray(ARM_POINTS, jnp.float32), jnp.zeros(4, jnp.float32))
    centres = np.r_[np.asarray(planes.center[:6]), ARM_POINTS]
    return ctx, _states_near(rng, centres, 3000)


@pytest.mark.parametrize("exact_planes", [1, 4, 16])
@pytest.mark.parametrize("objectives", ["jaxview", "paper"])
def test_plane_distances_and_c1_match_the_per_pose_terms(random_world, exact_planes, objectives):
    ctx, states = random_world
    cfg = dataclasses.replace(CostParams(), exact_planes=exact_planes, objectives=objectives)
    half = ob.collision_half_extents(cfg)
    ref = jax.jit(jax.vmap(lambda x: ob.d_dr_pl(x, ctx, cfg)))(states)
    got = jax.jit(lambda s: batched.d_dr_pl(_columns(s)[:3], half, ctx.planes, cfg))(states)
    mask = np.asarray(ctx.planes.mask)
    np.testing.assert_allclose(np.asarray(got)[:, mask], np.asarray(ref)[:, mask], rtol=1e-5, atol=2e-6)
    assert (np.asarray(ref)[:, mask] < 0).any() and (np.asarray(ref)[:, mask] > 0).any()  # inside and apart
    c1_ref = jax.jit(jax.vmap(lambda x: ob.c1_environment_collision(x, ctx, cfg)))(states)
    c1 = jax.jit(lambda s: batched.c1_environment_collision(_columns(s), ctx, cfg))(states)
    np.testing.assert_allclose(np.asarray(c1), np.asarray(c1_ref), rtol=1e-4, atol=1e-5)
    assert np.count_nonzero(np.asarray(c1_ref)) > 100


def test_arm_distances_and_c2_match_the_per_pose_terms(random_world):
    """The hand-made polyline repeats a point: its zero-length segment has degenerate axes."""
    ctx, states = random_world
    cfg = CostParams()
    c2_ref = jax.jit(jax.vmap(lambda x: ob.c2_manipulator_collision(x, ctx, cfg)))(states)
    c2 = jax.jit(lambda s: batched.c2_manipulator_collision(_columns(s), ctx, cfg))(states)
    np.testing.assert_allclose(np.asarray(c2), np.asarray(c2_ref), rtol=1e-4, atol=1e-5)
    d_ref = jax.vmap(lambda x: ob.d_dr_mc(x, ctx, cfg))(states)
    assert (np.asarray(d_ref) < 0).any() and (np.asarray(d_ref) > 0.3).any()


def test_nearest_ranks_per_row_match_the_geometry_with_ties():
    key = jnp.asarray([[0.3, 0.1, 0.3, -1.0, 0.1], [2.0, 2.0, 2.0, 2.0, 2.0], [5.0, 4.0, 3.0, 2.0, 1.0]])
    want = np.stack([np.asarray(geometry.nearest_ranks(row)) for row in key])
    np.testing.assert_array_equal(np.asarray(batched.nearest_ranks(key)), want)


@pytest.mark.parametrize("n", [1, 777, batched.CHUNK + 5])
def test_total_costs_match_the_vmapped_objectives_on_the_bundled_scene(panel_scene, n):
    """Every view + collision term, over states in the workspace (the last chunk padded)."""
    arm = shared_arm(None)
    cfg = jv.Config.for_scene(panel_scene)
    planes = Planes.from_list(panel_scene.planes)
    q = jnp.asarray(panel_scene.q0, jnp.float32)
    ctx = arm_context(arm, jv.ArmState(joints=q), planes, jnp.zeros(4, jnp.float32))
    lo, hi = np.asarray(cfg.search.workspace_min), np.asarray(cfg.search.workspace_max)
    rng = np.random.default_rng(n)
    states = jnp.asarray(np.c_[rng.uniform(lo, hi, (n, 3)), rng.uniform(-np.pi, np.pi, n)], jnp.float32)
    terms = ob.VIEW_COLLISION_TERMS
    ref = jax.jit(jax.vmap(lambda x: ob.total_cost(x, ctx, cfg.cost, terms)))(states)
    got = jax.jit(lambda s: batched.total_costs(s, ctx, cfg.cost, terms))(states)
    assert got.shape == (n,)
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-4, atol=1e-3)
