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


@pytest.mark.parametrize(  # 6, 7 of the 8 slots: masked slabs rank among the nearest
    ("exact_planes", "objectives"), [(1, "jaxview"), (7, "paper"), (16, "jaxview")]
)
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


@pytest.mark.parametrize(("exact_segments", "objectives"), [(1, "paper"), (6, "jaxview")])
def test_arm_distances_and_c2_match_the_per_pose_terms(random_world, exact_segments, objectives):
    """The hand-made polyline repeats a point: its zero-length segment has degenerate axes."""
    ctx, states = random_world
    cfg = dataclasses.replace(CostParams(), exact_segments=exact_segments, objectives=objectives)
    d_ref = jax.jit(jax.vmap(lambda x: ob.d_dr_mc(x, ctx, cfg)))(states)
    d = jax.jit(lambda s: batched.d_dr_mc(_columns(s)[:3], ctx, cfg))(states)
    np.testing.assert_allclose(np.asarray(d), np.asarray(d_ref), rtol=1e-5, atol=2e-6)
    assert (np.asarray(d_ref) < 0).any() and (np.asarray(d_ref) > 0.3).any()
    c2_ref = jax.jit(jax.vmap(lambda x: ob.c2_manipulator_collision(x, ctx, cfg)))(states)
    c2 = jax.jit(lambda s: batched.c2_manipulator_collision(_columns(s), ctx, cfg))(states)
    np.testing.assert_allclose(np.asarray(c2), np.asarray(c2_ref), rtol=1e-4, atol=1e-5)


def test_nearest_ranks_per_row_match_the_geometry_with_ties():
    key = jnp.asarray([[0.3, 0.1, 0.3, -1.0, 0.1], [2.0, 2.0, 2.0, 2.0, 2.0], [5.0, 4.0, 3.0, 2.0, 1.0]])
    want = np.stack([np.asarray(geometry.nearest_ranks(row)) for row in key])
    np.testing.assert_array_equal(np.asarray(batched.nearest_ranks(key)), want)


def _bundled(panel_scene):
    arm = shared_arm(None)
    cfg = jv.Config.for_scene(panel_scene)
    planes = Planes.from_list(panel_scene.planes)
    q = jnp.asarray(panel_scene.q0, jnp.float32)
    return cfg, arm_context(arm, jv.ArmState(joints=q), planes, jnp.zeros(4, jnp.float32))


def _workspace_states(cfg, n, seed):
    lo, hi = np.asarray(cfg.search.workspace_min), np.asarray(cfg.search.workspace_max)
    rng = np.random.default_rng(seed)
    return jnp.asarray(np.c_[rng.uniform(lo, hi, (n, 3)), rng.uniform(-np.pi, np.pi, n)], jnp.float32)


def test_c1_and_c2_match_term_by_term_on_the_bundled_scene(panel_scene):
    """Its panels are axis-aligned, so the edge-pair ties of `box_slabs_distance` arise."""
    cfg, ctx = _bundled(panel_scene)
    rng = np.random.default_rng(3)
    centres = np.r_[np.asarray(ctx.planes.center)[np.asarray(ctx.planes.mask)], np.asarray(ctx.arm_points)]
    states = _states_near(rng, centres, 4000, spread=0.4)
    for name, fn in (("c1", batched.c1_environment_collision), ("c2", batched.c2_manipulator_collision)):
        ref = np.asarray(jax.jit(jax.vmap(lambda x, name=name: ob.TERM_FUNCTIONS[name](x, ctx, cfg.cost)))(states))
        got = np.asarray(jax.jit(lambda s, fn=fn: fn(_columns(s), ctx, cfg.cost))(states))
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5, err_msg=name)
        assert np.count_nonzero(ref > 1e-3) > 100, name


def test_total_costs_match_the_vmapped_objectives_on_the_bundled_scene(panel_scene):
    """Every view + collision term, over states in the workspace (two chunks, the last padded)."""
    n = batched.CHUNK + 5
    cfg, ctx = _bundled(panel_scene)
    states = _workspace_states(cfg, n, n)
    terms = ob.VIEW_COLLISION_TERMS
    ref = jax.jit(jax.vmap(lambda x: ob.total_cost(x, ctx, cfg.cost, terms)))(states)
    got = jax.jit(lambda s: batched.total_costs(s, ctx, cfg.cost, terms))(states)
    assert got.shape == (n,)
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-4, atol=1e-3)


def test_total_costs_of_no_states_is_empty(panel_scene):
    cfg, ctx = _bundled(panel_scene)
    assert batched.total_costs(jnp.zeros((0, 4), jnp.float32), ctx, cfg.cost, ob.VIEW_COLLISION_TERMS).shape == (0,)


def test_chunks_shrink_with_the_plane_count():
    assert batched.chunk_size(10, 16) == 10 and batched.chunk_size(250_000, 16) == batched.CHUNK
    assert batched.chunk_size(250_000, 64) == batched.CHUNK // 16 and batched.chunk_size(250_000, 1024) == 64
