"""The loop core shared by the simulator and the hardware script."""

import threading

import numpy as np
import pytest

import jaxview as jv
from jaxview.alternates import Transition


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@pytest.fixture(scope="module")
def pilot(panel_scene):
    return jv.Pilot(panel_scene, jv.Config.for_scene(panel_scene, jv.Config(global_restarts=32)), clock=FakeClock())


def test_tick_is_the_planners_local_step(pilot, panel_scene):
    q = np.asarray(panel_scene.q0)
    pose = np.asarray(panel_scene.drone_start)
    pilot.command = None
    res = pilot.tick(pose, q)
    assert res.status is jv.Status.OK and res.ok and res.info is not None
    np.testing.assert_array_equal(res.command, pilot.planner.step(pose, pose, q))  # warm-started on the pose
    res2 = pilot.tick(pose, q)
    np.testing.assert_array_equal(res2.command, pilot.planner.step(pose, res.command, q))  # then on its command


def test_held_input_is_reported_not_flown(pilot, panel_scene):
    q = np.asarray(panel_scene.q0)
    pilot.command = np.asarray(panel_scene.drone_start, float)
    res = pilot.tick([np.nan, 0, 0, 0], q)
    assert res.status is jv.Status.HELD_INPUT and not res.ok
    np.testing.assert_array_equal(res.command, panel_scene.drone_start)


def test_follow_moves_the_arm_within_its_velocity_bound(pilot, panel_scene):
    q = np.asarray(panel_scene.q0)
    p, R = (np.asarray(a, float) for a in pilot.arm.ee_pose(q.astype(np.float32)))
    q1 = pilot.follow(q, p + [0.0, 0.05, 0.0], R)
    assert np.all(np.abs(q1 - q) <= pilot.arm.qd_max / pilot.config.rates.local_hz + 1e-6)
    assert not np.allclose(q1, q)


def test_refresh_select_and_transition(pilot, panel_scene):
    q = np.asarray(panel_scene.q0)
    pose = np.asarray(panel_scene.drone_start, float)
    key_before = np.asarray(pilot.key).copy()
    alts = pilot.refresh(pose, q)
    assert len(alts) == pilot.config.bank.keep
    assert not np.array_equal(np.asarray(pilot.key), key_before)  # each refresh draws new starts
    assert len(pilot.bank) >= 1 and np.isfinite(pilot.best_alternate_cost())
    # stored costs are re-scored against this arm state
    for e in pilot.bank.entries:
        assert e.cost == pytest.approx(pilot.planner.cost(e.pose, q)[0], rel=1e-5, abs=1e-6)
    away = [e for e in pilot.bank.entries if not pilot.bank.is_current_view(e, pose)]
    assert len(away) >= 1  # the search offers views other than the drone's own
    best = away[0].pose.copy()  # the best entry that is not the drone's own view
    assert pilot.best_alternate_cost(pose) == away[0].cost
    pilot.toggle(+1)
    transition = pilot.select(pose, index=0)  # index overrides the highlight
    assert isinstance(transition, Transition) and pilot.moving
    np.testing.assert_allclose(transition.waypoints[-1], best)
    assert pilot.select(pose) is None  # one transition at a time
    assert transition.clear  # the move planner found a collision-free path
    res = pilot.tick(pose, q)
    assert res.status is jv.Status.MOVING and res.ok and res.info is not None  # the drone-only solve
    drone = pose.copy()
    for _ in range(5000):  # a perfect drone flies each command; the command walks the path
        res = pilot.tick(drone, q)
        drone = res.command
        if not pilot.moving:
            break
    assert not pilot.moving
    np.testing.assert_allclose(res.command[:3], best[:3], atol=transition.tolerance + 0.01)


def test_select_refuses_a_move_with_no_clear_path(panel_scene, monkeypatch, caplog):
    """An alternate that no path reaches with the drone's clearance is not flown to: it is
    dropped, kept in ``refused``, and said in a warning (a review found the flagged nearest
    path flown as if it were clear)."""
    pilot = jv.Pilot(panel_scene, clock=FakeClock())  # the shared kernels: nothing compiles
    pose = np.asarray(panel_scene.drone_start, float)
    goal = pose + [0.0, 1.2, 0.0, 0.0]
    pilot.bank.update(goal[None], [1.0])
    # every sample of every path 1 mm from an obstacle: no path keeps the 2-sigma margin
    monkeypatch.setattr(pilot.planner, "clearance", lambda poses, q: np.full(len(poses), 0.001))
    with caplog.at_level("WARNING", logger="jaxview.pilot"):
        assert pilot.select(pose, index=0) is None
    assert not pilot.moving and pilot.transition is None
    entry, path = pilot.refused
    np.testing.assert_array_equal(entry.pose, goal)
    np.testing.assert_allclose(path[-1], goal)
    assert len(pilot.bank) == 0  # dropped: the next search may offer it again
    assert "no clear path" in caplog.text
    monkeypatch.undo()
    pilot.bank.update(goal[None], [1.0])  # with the real clearance the same move is flown
    assert pilot.select(pose, index=0) is not None and pilot.refused is None and pilot.transition.clear


def test_refresh_may_run_on_another_thread(pilot, panel_scene):
    q = np.asarray(panel_scene.q0)
    pose = np.asarray(panel_scene.drone_start, float)
    pilot.command = pose.copy()
    errors = []

    def search():
        try:
            for _ in range(3):
                pilot.refresh(pose, q)
        except Exception as exc:  # reported below: a failure here must fail the test
            errors.append(exc)

    t = threading.Thread(target=search)
    t.start()
    results = [pilot.tick(pose, q) for _ in range(50)]
    for _ in range(20):
        pilot.toggle(+1)
    t.join(timeout=60)
    assert not errors and not t.is_alive()
    assert all(r.status is jv.Status.OK for r in results)


def test_warm_up_stores_nothing(panel_scene):
    pilot = jv.Pilot(panel_scene, jv.Config.for_scene(panel_scene, jv.Config(global_restarts=32)))
    key = np.asarray(pilot.key).copy()
    seconds = pilot.warm_up(panel_scene.drone_start, np.asarray(panel_scene.q0))
    assert seconds > 0 and len(pilot.bank) == 0 and pilot.command is None
    np.testing.assert_array_equal(np.asarray(pilot.key), key)


def test_search_from_then_merge_equals_refresh(pilot, panel_scene):
    """The simulator's pipelined search (search on a worker, merge a period later) draws
    the same keys and stores the same bank as `refresh` in the same order."""
    cfg = jv.Config.for_scene(panel_scene, jv.Config(global_restarts=32))
    q = np.asarray(panel_scene.q0)
    pose = np.asarray(panel_scene.drone_start, float)
    a, b = (jv.Pilot(panel_scene, cfg, clock=FakeClock(), seed=3) for _ in range(2))
    a.planner = b.planner = pilot.planner  # the compiled planner (the same configuration)
    for _ in range(2):
        a.refresh(pose, q)
        b.merge(b.search_from(pose, q), q)
    assert np.array_equal(np.asarray(a.key), np.asarray(b.key))
    assert [e.cost for e in a.bank.entries] == [e.cost for e in b.bank.entries]
    for ea, eb in zip(a.bank.entries, b.bank.entries, strict=True):
        np.testing.assert_array_equal(ea.pose, eb.pose)


def test_each_search_reoptimises_the_banks_alternates(pilot, panel_scene):
    """`bank.warm_starts`: the bank's alternates seed the next search (taken when it starts),
    and the best stored alternate comes back from it, re-optimised; with 0 the
    search is the paper's, random starts only."""
    q = np.asarray(panel_scene.q0)
    pose = np.asarray(panel_scene.drone_start, float)
    cfg = pilot.config.replace(warm_starts=5)
    a, b = (jv.Pilot(panel_scene, cfg, clock=FakeClock(), seed=11) for _ in range(2))
    a.planner = b.planner = pilot.planner  # compiled
    assert a.warm_starts().shape == (0, 4)
    for p in (a, b):
        p.refresh(pose, q)
    stored = a.warm_starts()
    assert stored.shape == (min(len(a.bank), a.config.bank.warm_starts), 4) and len(stored)
    c = jv.Pilot(panel_scene, cfg, clock=FakeClock(), seed=11)
    c.planner = pilot.planner
    c.refresh(pose, q)
    by_default = a.search_from(pose, q)  # the bank as of the call
    explicit = b.search_from(pose, q, stored)
    unseeded = c.search_from(pose, q, None)  # the same key, no warm starts
    np.testing.assert_array_equal(np.asarray(by_default.poses), np.asarray(explicit.poses))
    assert not np.array_equal(np.asarray(unseeded.poses), np.asarray(explicit.poses))
    best = a.bank.entries[0]
    again = np.asarray(by_default.poses)
    i = int(np.argmin(np.linalg.norm(again[:, :3] - best.pose[:3], axis=1)))
    assert np.linalg.norm(again[i, :3] - best.pose[:3]) < a.config.bank.merge_radius
    # not costlier (to within the float32 round trip through the search's box units)
    assert float(by_default.costs[i]) <= best.cost * (1 + 1e-2)
    paper = jv.Pilot(panel_scene, pilot.config, clock=FakeClock(), seed=11)  # the default
    assert pilot.config.bank.warm_starts == 0 and paper.warm_starts() is None
    with pytest.raises(ValueError, match="seeds"):
        a.search_from(pose, q, "banks")


def test_batched_costs_equal_one_pose_at_a_time(pilot, panel_scene):
    q = np.asarray(panel_scene.q0)
    rng = np.random.default_rng(0)
    poses = np.concatenate([rng.uniform([-1, -1, 0.5], [1, 1, 1.8], (5, 3)), rng.uniform(-3, 3, (5, 1))], axis=1)
    batched = pilot.planner.costs(poses, q)
    single = [pilot.planner.cost(p, q)[0] for p in poses]
    np.testing.assert_allclose(batched, single, rtol=1e-5)
    assert pilot.planner.costs(np.zeros((0, 4)), q).shape == (0,)
    with pytest.raises(ValueError):
        pilot.planner.costs(np.full((2, 4), np.nan), q)


def test_batched_costs_reject_a_non_finite_arm_and_bad_shapes(pilot, panel_scene):
    pose = np.asarray(panel_scene.drone_start, float)[None]
    with pytest.raises(ValueError):
        pilot.planner.costs(pose, np.full(7, np.nan))
    with pytest.raises(ValueError):
        pilot.planner.costs(pose[0], np.asarray(panel_scene.q0))  # (4,) is one pose, not (N, 4)
    padded = pilot.planner.costs(np.repeat(pose, 3, axis=0), np.asarray(panel_scene.q0), pad_to=5)
    assert padded.shape == (3,) and np.allclose(padded, padded[0])
