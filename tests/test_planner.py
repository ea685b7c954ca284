"""Local step, global search and cost map of `ViewpointPlanner`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxview as jv
from jaxview.alternates import distinct_best
from jaxview.frames import wrap_angle
from jaxview.planner import ViewpointPlanner, optimised_count
from jaxview.solvers import minimize_box


@pytest.fixture(scope="module")
def planner(panel_scene):
    return ViewpointPlanner(panel_scene, jv.Config(global_restarts=256))


def test_local_step_stays_in_box_and_never_increases_cost(planner, panel_scene, rng):
    q = np.asarray(panel_scene.q0)
    cfg = planner.config.search
    for _ in range(25):
        last = rng.uniform([-1.5, -1.5, 0.2, -np.pi], [1.5, 1.5, 2.0, np.pi])
        last[2] = rng.choice([0.2, 2.0, rng.uniform(0.2, 2.0)])  # sometimes on the workspace boundary
        drone = last + rng.normal(0, 0.02, 4)
        cmd = planner.step(drone, last, q)
        dyaw = float(wrap_angle(jnp.asarray(cmd[3] - last[3])))
        assert np.all(np.abs(cmd[:3] - last[:3]) <= cfg.local_box_xyz + 1e-6)
        assert abs(dyaw) <= cfg.local_box_yaw + 1e-5
        assert cfg.workspace_min[2] - 1e-6 <= cmd[2] <= cfg.workspace_max[2] + 1e-6
        assert -np.pi - 1e-6 <= cmd[3] < np.pi + 1e-6
        before = planner.cost(last, q, current=drone)
        after = planner.cost(cmd, q, current=drone)

        def local(br):
            return sum(v for k, v in br.items() if k != "c9")

        assert local(after[1]) <= local(before[1]) * (1 + 1e-5) + 1e-6
        info = planner.last_info
        assert float(info.cost) <= float(info.start_cost) and 0 <= int(info.accepted) <= cfg.local_iters


def test_yaw_wraps_across_pi(planner, panel_scene):
    q = np.asarray(panel_scene.q0)
    last = np.array([1.3, 0.0, 0.7, np.pi - 0.02])  # EE at -x: the best yaw is near +-pi
    cmd = planner.step(last, last, q)
    assert -np.pi <= cmd[3] < np.pi
    dyaw = float(wrap_angle(jnp.asarray(cmd[3] - last[3])))
    assert abs(dyaw) <= 0.1 + 1e-6


def test_converges_to_analytic_viewpoint_in_the_open():
    """No planes and an arm far away: c3 = 0 facing the EE and c4 = 0 at d_min."""
    scene = jv.Scene("open", ())
    arm = np.array(
        [[0, 0, 0], [0, 0, 0.01], [0, 0, 0.02], [0, 0, 0.03], [0, 0, 0.04], [0, 0, 0.05], [0, 0, 1.0]]
    )  # a stub arm at the origin, EE 1 m up
    cfg = jv.Config(w2=0.0, w7=0.0, w8=0.0)  # only the view terms remain
    planner = ViewpointPlanner(scene, cfg)
    cmd = np.array([0.9, 0.3, 1.0, 2.0])
    for _ in range(400):
        cmd = planner.step(cmd, cmd, arm)
    d = np.linalg.norm(cmd[:3] - arm[-1])
    yaw_to_ee = np.arctan2(-cmd[1], -cmd[0])
    assert d == pytest.approx(cfg.cost.d_min, abs=2e-3)
    assert float(wrap_angle(jnp.asarray(cmd[3] - yaw_to_ee))) == pytest.approx(0.0, abs=1e-2)


def test_global_search_finds_both_sides_of_a_panel():
    """The paper's Figure 1: EE at the end of a free-standing panel seen from either side."""
    panel = jv.Plane("divider", (0.6, 0.0, 0.9), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.8, 1.4))
    scene = jv.Scene("divider", (panel,))
    arm = np.array(
        [[0, 0, 0], [0, 0, 0.333], [0, 0, 0.333], [0.1, 0, 0.7], [0.5, 0, 0.95], [0.75, 0, 1.0], [1.05, 0.0, 0.9]]
    )  # the EE just past the panel's free edge
    planner = ViewpointPlanner(scene, jv.Config(global_restarts=128))  # the hardware script's count
    alts = planner.search(jax.random.PRNGKey(0), [1.6, 0.6, 0.9, -2.0], arm)
    good = np.asarray(alts.poses)[np.asarray(alts.costs) < 2.0]
    assert (good[:, 1] > 0.1).any() and (good[:, 1] < -0.1).any(), np.asarray(alts.poses)


def test_search_candidates_match_their_costs(planner, panel_scene):
    q = np.asarray(panel_scene.q0)
    poses, costs = planner.search_candidates(jax.random.PRNGKey(3), panel_scene.drone_start, q, n=128)
    m = 128 // planner.config.search.global_screen  # the screened starts that were optimised
    assert poses.shape == (m, 4) and costs.shape == (m,)
    for i in range(0, m, 8):
        np.testing.assert_allclose(planner.cost(poses[i], q)[0], costs[i], rtol=1e-4, atol=1e-5)
    assert np.all(np.asarray(poses[:, 2]) >= planner.config.search.workspace_min[2] - 1e-6)


@pytest.fixture(scope="module")
def one_iteration_searches(panel_scene):
    """Candidates of two one-iteration searches from the same 64 starts (key 5): every start
    optimised (screening off) and the 4 that a quarter-screen capped at 4 keeps."""
    q = np.asarray(panel_scene.q0)
    full = ViewpointPlanner(panel_scene, jv.Config(global_screen=1, global_iters=1))
    capped = ViewpointPlanner(panel_scene, jv.Config(global_screen=4, global_optimised=4, global_iters=1))
    _, c_full = full.search_candidates(jax.random.PRNGKey(5), panel_scene.drone_start, q, n=64)
    _, c_cap = capped.search_candidates(jax.random.PRNGKey(5), panel_scene.drone_start, q, n=64)
    return full, capped, np.asarray(c_full), np.asarray(c_cap)


def test_screening_keeps_the_cheapest_starts(one_iteration_searches):
    """With screening off every start is optimised; with it, the best of them survive."""
    _, _, c_full, c_cap = one_iteration_searches
    assert c_full.shape == (64,) and c_cap.shape == (4,)
    # one iteration barely moves the starts: the screened set's costs are the low end of the full set's
    assert np.median(c_cap) < np.median(c_full)


def test_screening_optimises_at_most_global_optimised(one_iteration_searches):
    """The cap on optimised starts: n // global_screen unless above global_optimised; the
    survivors of the capped screen are the screen's 4 cheapest starts, optimised as when every start is."""
    full, capped, c_full, c_cap = one_iteration_searches
    wide = jv.Config(global_screen=4, global_iters=1).search
    assert optimised_count(64, capped.config.search) == 4
    assert optimised_count(64, wide) == 16
    assert optimised_count(64, full.config.search) == 64  # screening off
    assert optimised_count(4096, wide) == 64  # the default cap
    assert optimised_count(2, capped.config.search) == 1  # at least one start
    # the same starts, each optimised alone: the capped results are the full set's first 4, the
    # starts the screen ranks cheapest (both come back in the screen's order)
    np.testing.assert_allclose(c_cap, c_full[:4], rtol=1e-4, atol=1e-4)


def test_warm_starts_are_optimised_and_empty_ones_change_nothing(planner, panel_scene):
    """A seeded search re-optimises each seed (its result is never costlier than the
    seed itself); NaN rows, however many, are no start (a search without seeds runs the same
    kernel with every row NaN), and the other slots hold results of the search without seeds."""
    q = np.asarray(panel_scene.q0)
    key, drone = jax.random.PRNGKey(7), panel_scene.drone_start
    plain_p, plain_c = planner.search_candidates(key, drone, q, n=128)
    nan_p, nan_c = planner.search_candidates(key, drone, q, n=128, seeds=np.full((3, 4), np.nan))
    np.testing.assert_array_equal(np.asarray(nan_p), np.asarray(plain_p))
    np.testing.assert_array_equal(np.asarray(nan_c), np.asarray(plain_c))
    # the kernel without a seed block at all (the paper's search, the code before warm starts)
    arm = planner.arm_state(q)
    old_p, old_c = planner._search(key, jnp.asarray(drone, jnp.float32), arm, planner.planes, *planner._params(), n=128)
    np.testing.assert_array_equal(np.asarray(old_p), np.asarray(plain_p))
    np.testing.assert_array_equal(np.asarray(old_c), np.asarray(plain_c))
    # seeds: three optima of another search (key 1) that this one's random starts miss
    other_p, other_c = (np.asarray(a) for a in planner.search_candidates(jax.random.PRNGKey(1), drone, q, n=128))
    missed = [
        i for i, x in enumerate(other_p) if np.linalg.norm(np.asarray(plain_p)[:, :3] - x[:3], axis=1).min() > 0.3
    ]
    distinct = []  # and at least 0.3 m from each other, so that each result can be told apart
    for i in missed:
        if all(np.linalg.norm(other_p[i, :3] - other_p[j, :3]) > 0.3 for j in distinct):
            distinct.append(i)
    assert len(distinct) >= 2
    seeds, seed_costs = other_p[distinct], other_c[distinct]
    seeded_p, seeded_c = (np.asarray(a) for a in planner.search_candidates(key, drone, q, n=128, seeds=seeds))
    assert seeded_p.shape == plain_p.shape  # the seeds take slots of the optimised batch
    # a warm start always wins its slot, so the seeds take the first slots, in order
    s = len(seeds)
    for k, (seed_cost, x, c) in enumerate(zip(seed_costs, seeded_p[:s], seeded_c[:s], strict=True)):
        # re-optimised from its seed: never costlier, nearest to that seed of all the seeds, and
        # nearer to it than to any result of the unseeded search (the seeds lie > 0.3 m from all of
        # them). A result may slide along a flat valley of the cost (a seed 6 cm from one of these
        # slid 0.36 m down, 15.8 -> 14.6), so "near its seed" is not a fixed radius.
        to_seeds = np.linalg.norm(seeds[:, :3] - x[:3], axis=1)
        to_plain = np.linalg.norm(plain_p[:, :3] - x[:3], axis=1).min()
        assert c <= seed_cost * (1 + 1e-5) and to_seeds.argmin() == k and to_seeds[k] < to_plain, (k, x, c)
    # the other slots hold the unseeded search's best-screened starts, optimised alike
    np.testing.assert_allclose(seeded_c[s:], np.asarray(plain_c)[: len(plain_c) - s], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(seeded_p[s:], np.asarray(plain_p)[: len(plain_p) - s], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(
    "seeds",
    [np.zeros((2, 3)), np.zeros(8), np.array([[0.0, 0.0, 1.0, np.inf]]), np.array([[0.0, np.nan, 1.0, 0.0]])],
    ids=["3 columns", "flat", "inf", "partly NaN"],
)
def test_malformed_seeds_are_refused(planner, panel_scene, seeds):
    with pytest.raises(ValueError, match="seeds"):
        planner.search_candidates(jax.random.PRNGKey(0), panel_scene.drone_start, panel_scene.q0, n=128, seeds=seeds)


def test_distinct_best_keeps_cheapest_and_spreads():
    poses = jnp.asarray([[0, 0, 1, 0], [0.05, 0, 1, 0], [1, 0, 1, 0], [1, 1, 1, 0.0]])
    costs = jnp.asarray([1.0, 0.5, 2.0, jnp.nan])
    alts = distinct_best(poses, costs, 3, 0.2)
    np.testing.assert_allclose(alts.costs[:2], [0.5, 2.0])
    np.testing.assert_allclose(alts.poses[0], poses[1])
    assert not np.isfinite(float(alts.costs[2]))


def test_non_finite_inputs_hold_the_last_command(planner, panel_scene):
    q = np.asarray(panel_scene.q0)
    last = np.array([0.0, -1.0, 0.8, 1.2])
    for drone, qq in (([np.nan, 0, 0, 0], q), (last, np.full(7, np.nan))):
        cmd = planner.step(drone, last, qq)
        np.testing.assert_array_equal(cmd, last)
        assert planner.last_status.startswith("held")
    with pytest.raises(ValueError, match="last_command"):
        planner.step(last, [np.nan, 0, 0, 0], q)
    with pytest.raises(ValueError, match="finite"):
        planner.search(jax.random.PRNGKey(0), [np.nan, 0, 1, 0], q)


def test_minimize_box_on_a_quadratic_with_active_bounds():
    target = jnp.asarray([0.3, -2.0, 0.5, 5.0])
    z, info = minimize_box(lambda z: jnp.sum((z - target) ** 2), jnp.zeros(4), -jnp.ones(4), jnp.ones(4), 40)
    np.testing.assert_allclose(z, [0.3, -1.0, 0.5, 1.0], atol=1e-4)
    assert float(info.projected_gradient) < 1e-3 and float(info.cost) <= float(info.start_cost)


def test_cost_map_matches_pointwise_cost(planner, panel_scene):
    q = np.asarray(panel_scene.q0)
    grid = planner.cost_map(q, resolution=21)
    assert grid.shape == (21, 21) and np.all(np.isfinite(grid))
    ee = planner.keypoints(q)[-1]
    xs = np.linspace(-2, 2, 21)
    for iy, ix in ((3, 5), (10, 17), (20, 0)):
        x, y = xs[ix], xs[iy]
        pose = [x, y, ee[2], np.arctan2(ee[1] - y, ee[0] - x)]
        np.testing.assert_allclose(grid[iy, ix], planner.cost(pose, q)[0], rtol=1e-4, atol=1e-4)


def test_set_planes_does_not_recompile(planner, panel_scene):
    q = np.asarray(panel_scene.q0)
    x = np.array([0.0, -1.0, 0.8, 1.2])
    planner.step(x, x, q)
    n_before = planner._step._cache_size()
    planner.set_planes(panel_scene.with_planes(panel_scene.planes[:4]))
    planner.step(x, x, q)
    assert planner._step._cache_size() == n_before
    planner.set_planes(panel_scene)


def test_slice_and_volume_match_pointwise_cost(planner, panel_scene):
    q = np.asarray(panel_scene.q0)
    ee = planner.keypoints(q)[-1]
    sl = planner.cost_slice(q, resolution=21)  # the map's shape in the test above: its compiled kernel
    vol = planner.cost_volume(q, resolution=10)  # the shape of test_bench's dense reference: one compile
    assert sl.shape == (21, 21) and vol.shape == (10, 10, 10)
    xs, zs = np.linspace(-2, 2, 21), np.linspace(0.2, 2.0, 21)
    for iz, ix in ((14, 6), (3, 18)):
        pose = [xs[ix], ee[1], zs[iz], np.arctan2(0.0, ee[0] - xs[ix])]
        np.testing.assert_allclose(sl[iz, ix], planner.cost(pose, q)[0], rtol=1e-4, atol=1e-4)
    gx, gy, gz = np.linspace(-2, 2, 10), np.linspace(-2, 2, 10), np.linspace(0.2, 2.0, 10)
    for ix, iy, iz in ((1, 8, 9), (6, 2, 3)):
        pose = [gx[ix], gy[iy], gz[iz], np.arctan2(ee[1] - gy[iy], ee[0] - gx[ix])]
        np.testing.assert_allclose(vol[ix, iy, iz], planner.cost(pose, q)[0], rtol=1e-4, atol=1e-4)
