"""Collision-aware moves to an alternate (`jaxview.transition`), planned and flown."""

import numpy as np
import pytest

import jaxview as jv
from jaxview.alternates import Transition
from jaxview.scene import Plane
from jaxview.sim.drone import SimulatedTello, TelloParams
from jaxview.sim.world import GroundTruthWorld
from jaxview.transition import candidate_paths, path_time, plan_move, required_clearance, sample_path


def test_candidates_and_sampling():
    s, g = np.array([0.0, 0.0, 0.5, 0.0]), np.array([1.0, 0.0, 0.8, np.pi / 2])
    paths = candidate_paths(s, g, climb_height=1.0, ceiling=1.5)
    assert all(np.array_equal(p[0], s) and np.array_equal(p[-1], g) for p in paths)
    assert [p[1, 2] for p in paths[3:]] == [1.0, 1.25, 1.5]  # climbs from max(start, goal, 1.0 m) to the ceiling
    pts = sample_path(paths[0], step=0.02)
    steps = np.linalg.norm(np.diff(pts[:, :3], axis=0), axis=1)
    assert steps.max() <= 0.02 + 1e-12 and np.allclose(pts[-1], g)
    assert path_time(paths[0], 0.4, 0.4) == pytest.approx(1.0 / 0.4)  # horizontal leg dominates
    # near an end, the required clearance is that end's own plus the distance to it
    req = required_clearance(pts, np.full(len(pts), 0.05), margin=0.2)
    assert req[0] == pytest.approx(0.05) and req[len(pts) // 2] == pytest.approx(0.2)


def shelf_scene(panel_scene):
    """The panel scene and a 1.2 x 1.2 m shelf 0.4 m above the drone's start."""
    start = np.asarray(panel_scene.drone_start, float)
    shelf = Plane("low-shelf", (start[0], start[1], start[2] + 0.4), (0, 0, 1), (1, 0, 0), (1.2, 1.2))
    return panel_scene.with_planes((*panel_scene.planes, shelf)), start


def test_the_paper_climb_would_hit_the_shelf_the_planned_move_does_not(panel_scene):
    scene, start = shelf_scene(panel_scene)
    planner = jv.ViewpointPlanner(scene)
    q = np.asarray(scene.q0)
    goal = start + np.array([0.0, 1.6, 0.8, 0.0])  # above the shelf's level, beyond its edge
    clearance = lambda poses: planner.clearance(poses, q)  # noqa: E731
    paper = candidate_paths(start, goal, 2.0, 2.0)[-1]  # straight up to the ceiling, over, down
    assert clearance(sample_path(paper)).min() < 0  # its climb goes through the shelf
    path, clear = plan_move(start, goal, clearance, 1.0, 2.0, 0.4, 0.4, workspace=((-2, -2, 0.2), (2, 2, 2)))
    assert clear and clearance(sample_path(path)).min() > 0.15


def test_a_move_under_a_shelf_is_flown_without_collision(panel_scene):
    """Closed loop: the pilot's move (planned path, drone-only tracking solve, move gains)
    flown by the simulated Tello, judged by MuJoCo's collision detection."""
    scene, start = shelf_scene(panel_scene)
    cfg = jv.Config.for_scene(scene).replace(global_restarts=32)
    pilot = jv.Pilot(scene, cfg)
    world = GroundTruthWorld(scene, pilot.arm, cfg)
    q = np.asarray(scene.q0, float)
    goal = start + np.array([0.0, 1.6, 0.8, 0.0])  # above the shelf's level, beyond its edge
    pilot.bank.update([goal], [0.0])
    transition = pilot.select(start, index=0, q=q)
    assert isinstance(transition, Transition) and transition.clear
    drone = SimulatedTello(start, TelloParams.from_config(cfg), seed=0)
    collided, ticks, per_tick = False, 0, cfg.rates.control_hz / cfg.rates.local_hz
    while pilot.moving and ticks < 2000:
        command = pilot.tick(drone.pose, q).command
        for _ in range(int((ticks + 1) * per_tick) - int(ticks * per_tick)):  # 120 Hz control, 100 Hz planning
            drone.tick(command, moving=pilot.moving)
        world.set_state(q, drone.pose)
        collided |= world.in_collision()
        ticks += 1
    t = ticks / cfg.rates.local_hz
    assert not pilot.moving, "the move did not finish"
    assert not collided
    assert np.linalg.norm(drone.pose[:3] - goal[:3]) < transition.tolerance + 0.05
    assert t < path_time(transition.waypoints, cfg.pd.move_v_h, cfg.pd.move_v_v) + 4.0  # no crawling
