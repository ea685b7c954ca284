"""The pose-innermost batch of c1, c2, c6 and c7 (`jaxview.batched`) against the per-pose
objectives they restate, vmapped: the same distances and costs to float32 rounding, and the
pruning rules of c6 and c7 against the per-pose geometry."""

import dataclasses
import functools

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


def _tiles_of_a_map(cfg, ctx, res, tile):
    """(res^2 / tile^2, tile^2, 4) the states of a res x res map at EE height, tile by tile."""
    lo, hi = np.asarray(cfg.search.workspace_min), np.asarray(cfg.search.workspace_max)
    x, y = np.meshgrid(np.linspace(lo[0], hi[0], res), np.linspace(lo[1], hi[1], res))
    ee = np.asarray(ctx.arm_points[-1])
    grid = np.stack([x, y, np.full_like(x, ee[2]), np.arctan2(ee[1] - y, ee[0] - x)], axis=-1)
    return batched.to_tiles(jnp.asarray(grid, jnp.float32), (tile, tile))


def _needed_columns(bound, k, matters):
    """How many columns some row needs exact (rank below k, positive bound, within reach)."""
    nearest = batched.nearest_ranks(bound) < k if k < bound.shape[-1] else True
    return jnp.sum(jnp.any(nearest & matters & (bound > 0.0), axis=0))


def test_exact_distances_only_where_needed_give_the_all_exact_costs(panel_scene):
    """c1 and c2 per tile of a map (`refine_needed`) against their costs with every exact
    distance (`d_dr_pl`, `d_dr_mc`); the tiles need none, a few, up to 8 and more of the
    16 planes, and none, up to 4 and more of the 6 arm segments."""
    cfg, ctx = _bundled(panel_scene)
    cost = cfg.cost
    half = ob.collision_half_extents(cost)
    pts = ctx.collision_polyline
    seg = (geometry.components(pts[:-1]), geometry.components(pts[1:]))

    @jax.jit
    def per_tile(states):
        p = _columns(states)[:3]
        mask = ctx.planes.mask
        c1_all = jnp.sum(jnp.where(mask, ob.collision_cost(batched.d_dr_pl(p, half, ctx.planes, cost), cost), 0.0), -1)
        c2_all = ob.collision_cost(batched.d_dr_mc(p, ctx, cost), cost)
        sat1 = jnp.where(mask, batched.box_planes_separation(p, half, ctx.planes), jnp.inf)
        sat2 = batched.segment_box_separation(p, *seg, half)
        n1 = _needed_columns(sat1, cost.exact_planes, mask & batched.within_reach(sat1, cost))
        n2 = _needed_columns(sat2, cost.exact_segments, batched.within_reach(sat2 - cost.robot_width, cost))
        c1 = batched.c1_environment_collision(_columns(states), ctx, cost)
        c2 = batched.c2_manipulator_collision(_columns(states), ctx, cost)
        return c1, c1_all, c2, c2_all, n1, n2

    out = [per_tile(tile) for tile in _tiles_of_a_map(cfg, ctx, 128, 32)]
    c1, c1_all, c2, c2_all, n1, n2 = (np.concatenate([np.ravel(o[i]) for o in out]) for i in range(6))
    np.testing.assert_allclose(c1, c1_all, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(c2, c2_all, rtol=1e-6, atol=1e-6)
    assert np.count_nonzero(c1 > 1e-3) > 100 and np.count_nonzero(c2 > 1e-3) > 100
    group = batched.NEED_GROUP
    assert {0, 1, 2, 3} <= {-(-int(n) // group) for n in n1}  # c1's tiles run 0, 1, 2, 3 groups of exact planes
    assert {0, 1, 2} == {-(-int(n) // group) for n in n2}  # c2's 0, 1, 2 groups of segments


@pytest.mark.parametrize(("sigma", "P"), [(0.1, 3), (0.05, 1), (0.3, 6)])
def test_the_reach_is_where_g_underflows(sigma, P):
    """Past the reach g is 0 (flushed subnormals end it 4-12 % earlier: P = 3 and 1)."""
    cfg = dataclasses.replace(CostParams(), sigma=sigma, P=P)
    d = jnp.linspace(0.0, 2.0, 20001, dtype=jnp.float32)
    inside = np.asarray(batched.within_reach(d, cfg))
    g = np.asarray(ob.collision_cost(d, cfg))
    assert (g[~inside] == 0.0).all() and inside.any() and (~inside).any()
    assert g[inside][-1] == 0.0 and np.count_nonzero(inside & (g == 0.0)) < 0.15 * np.count_nonzero(inside)


def test_tiles_list_the_cells_tile_by_tile_and_come_back():
    shape, tile = (6, 8), 2
    want = [
        (r, c)
        for tr in range(0, shape[0], tile)
        for tc in range(0, shape[1], tile)
        for r in range(tr, tr + tile)
        for c in range(tc, tc + tile)
    ]
    cells = np.stack(np.indices(shape), axis=-1)
    np.testing.assert_array_equal(np.asarray(batched.to_tiles(jnp.asarray(cells), (tile, tile))).reshape(-1, 2), want)
    for shape, tile in (((5, 7), (2, 3)), ((9, 4, 6), (4, 4, 4)), ((3, 3), (5, 5))):  # padded sides
        cells = jnp.asarray(np.stack(np.indices(shape), axis=-1))
        tiles = np.asarray(batched.to_tiles(cells, tile))
        assert tiles.shape[1] == np.prod(tile)
        assert (tiles.max(axis=1) - tiles.min(axis=1) < np.asarray(tile)).all()  # each tile a compact block
        back = batched.from_tiles(jnp.asarray(tiles[..., 0]), shape, tile)
        np.testing.assert_array_equal(np.asarray(back), np.asarray(cells[..., 0]))
    assert batched.tile_shape((500, 500), 4096) == (63, 63) and batched.tile_shape((64, 64, 64), 4096) == (16, 16, 16)
    assert batched.tile_shape((23, 21, 19), 4096) == (12, 11, 10) and batched.tile_shape((3, 700), 4096) == (3, 64)


def test_grid_costs_match_the_flat_costs_in_any_layout(panel_scene):
    """A map and a volume (tiled, several tiles of 64^2 and 16^3, sides not multiples of them)
    against `total_costs` of the flat states (the terms that depend on the position, to keep
    the compiles short)."""
    cfg, ctx = _bundled(panel_scene)
    terms = ("c1", "c2", "c4")
    for shape in ((70, 90), (23, 21, 19)):
        states = _workspace_states(cfg, int(np.prod(shape)), 11).reshape(*shape, 4)
        got = jax.jit(lambda s: batched.grid_costs(s, ctx, cfg.cost, terms))(states)
        ref = jax.jit(lambda s: batched.total_costs(s.reshape(-1, 4), ctx, cfg.cost, terms))(states)
        assert got.shape == shape
        np.testing.assert_allclose(np.asarray(got).ravel(), np.asarray(ref), rtol=1e-6, atol=1e-4)


def _occlusion_chunks(cfg, ctx):
    """Chunks on which the pruned c6 and c7 run their plane and segment selection: the
    tiles of a 192^2 map at EE height, and 2000 states over the workspace of which one is
    NaN (it must not void the rules for the others)."""
    spread = _workspace_states(cfg, 2000, 5).at[7].set(jnp.nan)
    return [*_tiles_of_a_map(cfg, ctx, 192, 32), spread]


@pytest.mark.parametrize("objectives", ["jaxview", "paper"])
def test_pruned_c6_and_c7_match_the_per_pose_terms(panel_scene, objectives):
    """c6 and c7 of the cost maps (only the planes and arm segments a chunk may need)
    against the per-pose terms the local step differentiates: c6 to float32 rounding
    (its sum over planes runs in another order), c7 to its last bit (a minimum is exact;
    on this CPU the two layouts round alike). The tiles need some but not all of the
    planes and segments."""
    cfg, ctx = _bundled(panel_scene)
    cost = dataclasses.replace(cfg.cost, objectives=objectives)
    half = jnp.asarray(cost.dp, jnp.float32)
    pts = ob.occlusion_polyline(ctx, cost)

    def per_chunk(states):
        cams = batched.camera_positions(states, cost)
        crossed = batched.planes_the_hull_may_cross(cams, ctx.ee, half, ctx.planes, objectives != "paper")
        near = batched.segments_the_rays_may_reach(cams, ctx.ee, pts, half, cost.robot_width)
        terms = (ob.c6_environment_occlusion, ob.c7_manipulator_occlusion)
        refs = [jax.vmap(lambda x, f=f: f(x, ctx, cost))(states) for f in terms]
        got = [batched.c6_environment_occlusion(states, ctx, cost), batched.c7_manipulator_occlusion(states, ctx, cost)]
        return *refs, *got, jnp.sum(crossed), jnp.sum(near)

    out = [jax.jit(per_chunk)(chunk) for chunk in _occlusion_chunks(cfg, ctx)]
    c6_ref, c7_ref, c6, c7 = (np.concatenate([np.ravel(o[i]) for o in out]) for i in range(4))
    np.testing.assert_allclose(c6, c6_ref, rtol=2e-6, atol=1e-9)
    np.testing.assert_allclose(c7, c7_ref, rtol=1e-6, atol=1e-12)
    assert np.count_nonzero(c6_ref > 1e-4) > 100 and np.count_nonzero(c7_ref > 1e-4) > 100
    planes, segments = ([int(o[k]) for o in out[:-1]] for k in (4, 5))
    assert min(planes) < batched.NEED_GROUP < max(planes) < int(np.sum(np.asarray(ctx.planes.mask))), planes
    assert min(segments) < max(segments) < len(pts) - 1, segments


def _shifted(ctx, states, offset):
    """The world and the states moved by ``offset`` (m) along x, y and z."""
    planes = dataclasses.replace(ctx.planes, center=ctx.planes.center + offset)
    moved = dataclasses.replace(ctx, planes=planes, arm_points=ctx.arm_points + offset)
    return moved, states.at[:, :3].add(offset)


@jax.jit
@functools.partial(jax.vmap, in_axes=(0, None, None))
def _pose_by_pose_pruning(x, ctx, cost):
    """Per pose (a chunk of one): the planes and occlusion segments the pruned c6 and c7
    compute, the per-pose depths and ray distances of all of them, and the pruned and the
    per-pose c6 and c7 (the world and the costs as arguments: one compile per shape)."""
    half = jnp.asarray(cost.dp, x.dtype)
    pts = ob.occlusion_polyline(ctx, cost)
    drone_side = cost.objectives != "paper"
    cam = ob.camera_position(x, cost.camera.offset)
    origins = geometry.viewing_ray_origins(cam, half)
    crossed = batched.planes_the_hull_may_cross(cam[None], ctx.ee, half, ctx.planes, drone_side)
    depth = geometry.rays_planes_penetration(origins, ctx.ee, ctx.planes, drone_side)
    near = batched.segments_the_rays_may_reach(cam[None], ctx.ee, pts, half, cost.robot_width)
    q1 = jnp.broadcast_to(ctx.ee, (9, 1, 3))
    rays = jnp.min(geometry.segments_distance(origins[:, None], q1, pts[None, :-1], pts[None, 1:]), axis=0)
    pruned = [f(x[None], ctx, cost)[0] for f in (batched.c6_environment_occlusion, batched.c7_manipulator_occlusion)]
    per_pose = [f(x, ctx, cost) for f in (ob.c6_environment_occlusion, ob.c7_manipulator_occlusion)]
    return crossed, depth, near, rays, jnp.stack(pruned), jnp.stack(per_pose)


@pytest.mark.parametrize("objectives", ["jaxview", "paper"])
def test_the_pruned_planes_and_segments_cost_nothing_pose_by_pose(random_world, objectives):
    """The pruning rules against the per-pose geometry, each pose its own chunk: six random
    slabs in a capacity of 8 (two masked) and of 6 (not a whole number of the rules' groups
    of 4), an arm, states in, at and around them; the default and a wide Delta-p, and the
    whole world 500 m from the origin. A skipped plane is cut by no ray (depth exactly 0), a
    skipped segment lies further than robot_width from every ray, and the pruned terms equal
    the per-pose ones (500 m out, to the rounding of float32 there: a 1e-7 m depth there is
    computed from coordinates rounded to 3e-5 m)."""
    ctx8, states0 = random_world
    ctx6 = dataclasses.replace(ctx8, planes=jax.tree_util.tree_map(lambda a: a[:6], ctx8.planes))
    cases = [(ctx8, (0.05, 0.05, 0.02), 0.0), (ctx6, (0.3, 0.1, 0.2), 0.0), (ctx8, (0.05, 0.05, 0.02), 500.0)]
    for world, dp, offset in cases:
        ctx, states = _shifted(world, states0, offset)
        cost = dataclasses.replace(CostParams(), objectives=objectives, dp=dp)
        crossed, depth, near, rays, pruned, per_pose = (np.asarray(a) for a in _pose_by_pose_pruning(states, ctx, cost))
        mask = np.asarray(ctx.planes.mask)
        case = (mask.size, dp, offset)
        assert (depth[~crossed & mask[None]] == 0.0).all(), case
        assert (depth > 0).any() and (~crossed[:, mask]).mean() > 0.3, case  # real cuts, and most pairs skipped
        assert (rays[~near] > cost.robot_width).all(), case
        assert (rays < cost.robot_width).any() and (~near).mean() > 0.15, case
        np.testing.assert_allclose(pruned, per_pose, rtol=1e-5, atol=1e-7 if offset == 0 else 2e-5, err_msg=str(case))
