"""The simulator's parts: MuJoCo ground truth on hand-built cases, the simulated
Tello, task files and their errors, drone characterisation."""

import numpy as np
import pytest
import yaml

import jaxview as jv
from helpers import PANEL_SCENE, ROOT
from jaxview.control import PDGains, quantise_rc, safe_rc
from jaxview.frames import wrap_angle
from jaxview.ik import IK
from jaxview.sim.characterize import characterize_log, deviations, hover_log
from jaxview.sim.drone import SimulatedTello, TelloParams
from jaxview.sim.loop import check_reachable, closed_on_error, rising_edges
from jaxview.sim.tasks import TaskError, load_task, plan_goals, pointing_into
from jaxview.sim.world import GroundTruthWorld

Q_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])  # EE at (0.307, 0, 0.487)


@pytest.fixture(scope="module")
def wall_world():
    wall = jv.Plane("wall", (0.7, 0.0, 0.5), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (1.0, 1.0))
    return GroundTruthWorld(jv.Scene("wall", (wall,)))


def look(world, pose):
    pose = np.asarray(pose, float)
    world.set_state(Q_READY, pose)
    return world.visible(pose), world.in_collision(), world.clearance()


def test_ground_truth_visible_in_the_open(wall_world):
    ee = np.array([0.307, 0.0, 0.487])
    pose = [ee[0] - 0.6, 0.3, ee[2], np.arctan2(-0.3, 0.6)]
    visible, collision, clearance = look(wall_world, pose)
    assert visible and not collision and clearance > 0.1


def test_ground_truth_behind_a_panel_is_not_visible(wall_world):
    visible, collision, _ = look(wall_world, [1.1, 0.0, 0.49, np.pi])
    assert not visible and not collision


def test_ground_truth_outside_the_field_of_view(wall_world):
    visible, _, _ = look(wall_world, [-0.3, 0.0, 0.49, np.pi])  # looking away
    assert not visible
    # 40 deg to the side: outside the 32.6 deg half field of view
    visible, _, _ = look(wall_world, [-0.3, 0.0, 0.49, np.radians(40)])
    assert not visible


def test_ground_truth_collision_and_clearance(wall_world):
    _, collision, clearance = look(wall_world, [0.7, 0.0, 0.5, 0.0])  # drone box inside the wall
    assert collision and clearance < 0
    _, collision, clearance = look(wall_world, [0.7 - 0.01 - 0.09 - 0.2, 0.4, 0.9, 0.0])
    assert not collision
    assert clearance == pytest.approx(0.2, abs=1e-6)  # 0.2 m to the wall (true box, not inflated)


def test_ground_truth_ignores_hand_but_not_links(wall_world):
    # Looking straight down at the EE from above: the ray passes the hand and fingers only
    visible, _, _ = look(wall_world, [0.307 - 0.3, 0.0, 0.487, 0.0])
    assert visible
    # from behind the arm at shoulder height: the upper arm hides the EE
    wall_world.set_state(np.zeros(7), np.array([-0.5, 0.0, 0.7, 0.0]))
    ee = wall_world.ee
    pose = np.array([-0.6, 0.0, 0.8, 0.0])
    pose[3] = np.arctan2(ee[1] - pose[1], ee[0] - pose[0])
    wall_world.set_state(np.zeros(7), pose)
    assert wall_world.in_fov(pose) and not wall_world.ray_clear(pose)


def test_world_keypoints_match_the_planners_forward_kinematics(wall_world):
    """The simulator logs MuJoCo's keypoints; the planner plans on its own FK of the same sites."""
    planner = jv.ViewpointPlanner(jv.Scene("wall", ()))
    arm = wall_world.arm
    for q in np.random.default_rng(1).uniform(arm.q_min, arm.q_max, (10, 7)):
        wall_world.set_state(q, np.array([3.0, 3.0, 1.0, 0.0]))
        np.testing.assert_allclose(wall_world.keypoints, planner.keypoints(q), atol=2e-5)
        np.testing.assert_allclose(wall_world.keypoints[-1], wall_world.ee)


def test_tello_hover_error_is_bounded_by_the_disturbance():
    p = TelloParams()
    drone = SimulatedTello([0.0, 0.0, 1.0, 0.0], p, seed=3)
    errs = np.array([drone.tick(np.array([0.0, 0.0, 1.0, 0.0]))[:3] - [0, 0, 1] for _ in range(120 * 30)])
    worst = np.abs(errs[240:]).max(axis=0)
    assert np.all(worst <= np.asarray(p.disturbance) * 1.3 + 0.005)
    assert np.all(worst >= np.asarray(p.disturbance) * 0.4)  # the bound is actually reached
    again = SimulatedTello([0.0, 0.0, 1.0, 0.0], p, seed=3)
    np.testing.assert_array_equal(
        again.tick(np.array([0.0, 0, 1, 0])),
        SimulatedTello([0.0, 0.0, 1.0, 0.0], p, seed=3).tick(np.array([0.0, 0, 1, 0])),
    )


def test_tello_reaches_a_goal_within_speed_limits():
    drone = SimulatedTello([0.0, 0.0, 1.0, 0.0], TelloParams(disturbance=(0.0, 0.0, 0.0)))
    poses = np.array([drone.tick(np.array([0.5, -0.3, 1.3, 1.0])) for _ in range(120 * 15)])
    np.testing.assert_allclose(poses[-1], [0.5, -0.3, 1.3, 1.0], atol=0.02)
    speed = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1) * 120
    assert speed.max() <= 0.2 + 1e-6
    # the reference driver's calibration: rc = 100 v (m/s); yaw 50 per rad/s; clipped at 100
    rc = quantise_rc(np.array([0.1234, -1.3, 0.05, 2.5]), PDGains().rc_scale)
    np.testing.assert_array_equal(rc, [12, -100, 5, 100])
    # the PD's full horizontal speed (0.2 m/s) is rc 20, and the drone inverts the same scale
    drone.pd.reset()
    yaw = drone.nominal[3]
    ahead = drone.nominal + [5 * np.cos(yaw), 5 * np.sin(yaw), 0, 0]
    np.testing.assert_array_equal(drone.pd.rc(ahead, drone.nominal), [20, 0, 0, 0])
    np.testing.assert_allclose(drone.pd.velocity(np.array([20, -10, 30, 50])), [0.2, -0.1, 0.3, 1.0])


def test_safe_rc_never_passes_garbage():
    assert safe_rc([1.4, -2.6, 300, -1e9]) == ((1, -3, 100, -100), True)
    for bad in ([np.nan, 0, 0, 0], [np.inf, 0, 0, 0], [1, 2, 3], "rc", None, [[1, 2], [3, 4, 5]]):
        assert safe_rc(bad) == ((0, 0, 0, 0), False)


def test_tasks_load_and_plan(panel_scene):
    for name in ("task1", "task2", "task3"):
        task = load_task(name)  # bundled, by name
        assert task.steps and task.duration > 10
        linked = load_task(ROOT / "examples" / "tasks" / f"{name}.yaml")  # the repository's examples link
        assert [s.name for s in linked.steps] == [s.name for s in task.steps]
        np.testing.assert_array_equal([s.position for s in linked.steps], [s.position for s in task.steps])
    task = load_task("task1")
    p, R, idx = plan_goals(task, np.array([0.3, 0, 0.5]), np.eye(3), 100.0)
    assert len(p) == int(task.duration * 100) and np.allclose(p[-1], task.steps[-1].position)
    R0 = pointing_into(np.array([-1.0, 0, 0]))
    np.testing.assert_allclose(R0[:, 2], [1, 0, 0])  # gripper approaches the panel along +x
    np.testing.assert_allclose(R0.T @ R0, np.eye(3), atol=1e-12)


def _task(tmp_path, steps, scene="panel"):
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump({"scene": str(PANEL_SCENE) if scene == "panel" else scene, "steps": steps}))
    return path


def test_bad_tasks_are_clear_errors(tmp_path):
    with pytest.raises(TaskError, match="not found"):
        load_task(tmp_path / "none.yaml")
    with pytest.raises(TaskError, match="no target named 'nope'"):
        load_task(_task(tmp_path, [{"target": "nope"}]))
    with pytest.raises(TaskError, match="exactly one"):
        load_task(_task(tmp_path, [{"target": "e-stop", "position": [0, 0, 0]}]))
    with pytest.raises(TaskError, match="position"):
        load_task(_task(tmp_path, [{"position": [0, float("nan"), 0]}]))
    with pytest.raises(TaskError, match="scene file not found"):
        load_task(_task(tmp_path, [{"target": "e-stop"}], scene="missing.yaml"))
    with pytest.raises(TaskError, match="non-empty"):
        load_task(_task(tmp_path, []))


def test_unreachable_waypoint_fails_before_the_run(tmp_path, panel_scene):
    task = load_task(_task(tmp_path, [{"target": "e-stop"}, {"name": "far", "position": [1.6, 0.0, 0.5]}]))
    with pytest.raises(TaskError, match=r"step #2 \(far\) is not reachable"):
        check_reachable(task, IK(), np.asarray(panel_scene.q0))


def test_characterize_leaves_out_moves_and_writes_only_dp(tmp_path):
    """A simulator trajectory's moves to an alternate (mode 1: the command a waypoint ahead)
    are not pose uncertainty; the YAML written holds Delta-p alone."""
    log = hover_log(seconds=20, seed=1)
    n = len(log["t"])
    mode = np.zeros(n, np.int8)
    mode[n // 2 : n // 2 + 100] = 1
    moved = {**log, "drone": log["drone"].copy(), "mode": mode}
    moved["drone"][n // 2 : n // 2 + 100, 0] += 0.5  # 0.5 m behind the waypoint while moving
    np.savez(tmp_path / "hover.npz", **{**log, "mode": np.zeros(n, np.int8)})
    np.savez(tmp_path / "moved.npz", **moved)
    assert characterize_log(tmp_path / "moved.npz", tmp_path / "dp.yaml") == characterize_log(tmp_path / "hover.npz")
    assert yaml.safe_load((tmp_path / "dp.yaml").read_text()).keys() == {"cost"}
    assert jv.Config.load_yaml(tmp_path / "dp.yaml").cost.dp == pytest.approx(
        tuple(characterize_log(tmp_path / "hover.npz")[a] for a in "xyz")
    )


def test_characterize_recovers_the_disturbance_bound(tmp_path):
    log = hover_log(seconds=40, seed=1)
    np.savez(tmp_path / "log.npz", **log)
    dev = characterize_log(tmp_path / "log.npz", tmp_path / "cfg.yaml")
    bound = TelloParams().disturbance
    for axis, b in zip("xyz", bound, strict=False):
        assert 0.4 * b <= dev[axis] <= 1.3 * b + 0.005
    cfg = jv.Config.load_yaml(tmp_path / "cfg.yaml")
    assert cfg.cost.dp == pytest.approx((dev["x"], dev["y"], dev["z"]))
    with pytest.raises(ValueError, match="non-finite"):
        deviations(np.full((3, 4), np.nan), np.zeros((3, 4)))


def test_rising_edges():
    assert rising_edges(np.array([0, 1, 1, 0, 1, 0], bool)) == 2
    assert rising_edges(np.array([1, 1, 0], bool)) == 1


def test_camera_metrics_and_move_durations_on_a_synthetic_log():
    from jaxview.sim.loop import camera_metrics, move_durations

    n = 100  # 1 s at 100 Hz, judged every 10th tick
    t = np.arange(n) * 0.01
    judged = np.arange(n) % 10 == 0
    mode = np.zeros(n, np.int8)
    mode[60:80] = 1  # one 0.2 s move
    grip = np.ones(n)
    grip[20:40] = 0.3  # judged frames 20 and 30 occluded while tracking
    grip[70] = 0.0  # occluded while moving: counts over the run only
    fing = np.where(np.arange(n) < 50, 1.0, 0.2)
    m = camera_metrics({"t": t, "judged": judged, "mode": mode, "gripper_fraction": grip, "fingertip_fraction": fing})
    assert m["judged_frames"] == 10
    assert m["camera_occluded_pct"] == pytest.approx(100 * 2 / 8)  # 8 judged tracking frames, 2 occluded
    assert m["camera_occluded_run_pct"] == pytest.approx(100 * 3 / 10)
    assert m["camera_occluded_s"] == pytest.approx(0.2) and m["camera_occlusion_events"] == 1
    assert m["fingertips_seen_pct"] == pytest.approx(100 * 5 / 8)
    assert move_durations(mode, 0.01) == pytest.approx([0.2])
    assert move_durations(np.zeros(5), 0.01) == []


def test_operator_latency_is_a_whole_number_of_judge_periods():
    from jaxview.sim.loop import OperatorPolicy

    assert OperatorPolicy().frames_late == 1 and OperatorPolicy(frames_late=np.int64(0)).frames_late == 0
    for bad in (-1, 0.5, True, None):
        with pytest.raises(ValueError, match="frames_late"):
            OperatorPolicy(frames_late=bad)


def test_the_operator_looks_at_the_alternates_only_when_a_switch_could_follow():
    """`switch_wanted` gates the cost lookup: wherever it is False the full rule (occluded or
    a high cost for long enough, with a good enough alternate, or occluded past giving up)
    does not switch, whatever the alternate costs; and it is True whenever the rule could."""
    from jaxview.sim.loop import OperatorPolicy, switch_wanted

    rng = np.random.default_rng(0)
    for policy in (OperatorPolicy(), OperatorPolicy(occluded_s=3.0, give_up_s=1.0, high_cost_s=0.2)):
        for occluded_for, high_for in rng.uniform(0.0, 4.0, (4000, 2)):
            could = False
            for best, view_cost in ((0.0, 1.0), (np.inf, 1.0), (2.0, 1.0)):
                unhappy = (
                    occluded_for >= policy.occluded_s or high_for >= policy.high_cost_s
                ) and best < policy.improvement * view_cost
                could |= bool(np.isfinite(best) and (unhappy or occluded_for >= policy.give_up_s))
            assert switch_wanted(policy, occluded_for, high_for) == could


def test_the_operator_sees_the_judged_frame_frames_late_periods_back():
    from jaxview.sim.loop import operator_frame

    frames = ["t0", "t10", "t20"]  # judged at ticks 0, 10, 20 (10 Hz)
    assert operator_frame(frames, 0) == "t20" and operator_frame(frames, 1) == "t10"
    assert operator_frame(frames, 2) == "t0" and operator_frame(frames, 3) is None
    assert operator_frame([], 0) is None


def _array_pd_rc(g, prev, command, measured, moving):
    """The PD in its numpy array form (the first release's code), the reference for `TelloPD.rc`."""
    err = np.asarray(command, float) - np.asarray(measured, float)
    err[3] = wrap_angle(err[3])
    c, s = np.cos(measured[3]), np.sin(measured[3])
    body = np.array([c * err[0] + s * err[1], -s * err[0] + c * err[1], err[2], err[3]])
    d_err = np.zeros(4) if prev is None else body - prev
    k_h = g.move_k_h if moving else g.k_h
    u = np.array([k_h * body[0] + g.d_h * d_err[0], k_h * body[1] + g.d_h * d_err[1]])
    u = np.r_[u, g.k_v * body[2] + g.d_v * d_err[2], g.k_yaw * body[3]]
    v_h, v_v = (g.move_v_h, g.move_v_v) if moving else (g.max_v_h, g.max_v_v)
    h = np.linalg.norm(u[:2])
    if h > v_h:
        u[:2] *= v_h / h
    u[2] = np.clip(u[2], -v_v, v_v)
    u[3] = np.clip(u[3], -g.max_yaw_rate, g.max_yaw_rate)
    rc = quantise_rc(u, g.rc_scale)
    if np.linalg.norm(rc[:2] / g.rc_scale[:2]) > v_h:
        rc[:2] = np.trunc(u[:2] * g.rc_scale[:2])
    return rc, body


def test_scalar_pd_and_drone_step_match_their_array_form(rng):
    """`TelloPD.rc` and `SimulatedTello.apply_rc` run on Python floats for speed: the same
    rc integers and the same motion (to rounding) as the numpy array form, over random
    commands, poses, headings, tracking and moving."""
    p = TelloParams(disturbance=(0.0, 0.0, 0.0))
    g = p.gains
    drone = SimulatedTello([0.3, -0.2, 1.0, 2.5], p)
    nominal, velocity, prev = drone.nominal.copy(), np.zeros(4), None
    alpha = 1.0 - np.exp(-drone.dt / p.lag_s)
    for k in range(600):
        moving = k % 200 >= 150
        if k % 50 == 0:  # a new goal now and then, with a little jitter every tick
            goal = nominal + rng.normal(0.0, [0.5, 0.5, 0.3, 2.0])
        command = goal + rng.normal(0.0, [0.01, 0.01, 0.01, 0.05])
        rc_ref, prev = _array_pd_rc(g, prev, command, nominal, moving)
        rc = drone.pd.rc(command, drone.nominal, moving)
        np.testing.assert_array_equal(rc, rc_ref)
        # the drone's step in array form
        u = np.clip(rc_ref, -100, 100) / g.rc_scale
        c, s = np.cos(nominal[3]), np.sin(nominal[3])
        velocity = velocity + alpha * (np.array([c * u[0] - s * u[1], s * u[0] + c * u[1], u[2], u[3]]) - velocity)
        nominal = nominal + velocity * drone.dt
        nominal[3] = wrap_angle(nominal[3])
        pose = drone.apply_rc(rc)
        np.testing.assert_allclose(pose, nominal, rtol=0, atol=1e-12)
    assert np.abs(nominal[:3] - [0.3, -0.2, 1.0]).max() > 0.05  # it flew somewhere


def _log(tmp_path, n=400, **arrays):
    rows = np.zeros((n, 4))
    data = {"command": rows, "drone": rows + 0.01, "t": np.arange(n) / 120.0, **arrays}
    path = tmp_path / "log.npz"
    np.savez(path, **data)
    return path


@pytest.mark.parametrize(
    "arrays,fragment",
    [
        ({"t": np.float64(3.0)}, "one time"),
        ({"t": np.zeros((400, 2))}, "one time"),
        ({"t": np.arange(10) / 120.0}, "one time"),
        ({"t": np.array(["a"] * 400)}, "real numbers"),
        ({"t": np.r_[np.arange(399) / 120.0, np.nan]}, "non-decreasing"),
        ({"t": np.arange(400)[::-1] / 120.0}, "non-decreasing"),
        ({"command": np.zeros(400, dtype=[("x", float), ("y", float)])}, "real numbers"),
        ({"command": np.zeros((400, 4), bool)}, "real numbers"),
        ({"drone": np.full((400, 4), 1e308), "command": np.full((400, 4), -1e308)}, "not finite"),
    ],
    ids=["t-0d", "t-2d", "t-short", "t-strings", "t-nan", "t-decreasing", "structured", "bool", "huge-poses"],
)
def test_characterize_refuses_malformed_logs(tmp_path, arrays, fragment):
    """A log whose time stamps or poses cannot be read as numbers is a ValueError naming the
    file (found by a fault hunt: tracebacks, or inf and NaN returned as Delta-p)."""
    path = _log(tmp_path, **arrays)
    with pytest.raises(ValueError, match=fragment) as err:
        characterize_log(path)
    assert str(path) in str(err.value)


def test_a_failed_run_closes_its_recording_once():
    """`closed_on_error`: the recording opens before the compile, so a run that fails (or is
    interrupted) anywhere after that closes it; one already closed is left alone."""

    class Logger:
        def __init__(self):
            self.closed, self.calls = False, []

        def close(self, timeout_s=None):
            self.closed = True
            self.calls.append(timeout_s)

    failed = Logger()
    with pytest.raises(KeyboardInterrupt), closed_on_error(failed):
        raise KeyboardInterrupt  # Ctrl-C during the compile
    assert failed.calls == [5.0]
    done = Logger()
    with pytest.raises(RuntimeError), closed_on_error(done):
        done.close()
        raise RuntimeError("after the recording was complete")
    assert done.calls == [None]  # not closed twice
    with closed_on_error(None):  # no recording asked for
        pass


def test_evaluate_flies_the_config_file_in_every_arm(tmp_path, monkeypatch):
    """`jaxview evaluate --config`: every arm flies the file's values (here faster moves and another
    w1), ours with our objectives and the paper's with its formulation over the file's other values;
    the config is written beside the results. Without a file the arms are the built-in ones."""
    from jaxview import cli
    from jaxview.config import Config, CostParams
    from jaxview.sim import evaluate

    assert evaluate.objectives_config("jaxview") == Config()
    assert evaluate.objectives_config("paper") == Config(cost=CostParams.paper())
    path = tmp_path / "fast.yaml"
    path.write_text("pd: {move_v_h: 0.8, move_v_v: 0.8}\ncost: {w1: 3.0, objectives: paper}\n")
    flown = []
    monkeypatch.setattr(evaluate, "run_sim", lambda task, run_dir, **k: flown.append((run_dir.name, k)) or {})
    monkeypatch.setattr(evaluate, "summarise_rows", lambda rows: [])
    monkeypatch.setattr(evaluate, "markdown_table", lambda summary: "")
    monkeypatch.setattr(evaluate, "plot", lambda out, seeds: None)
    out = tmp_path / "eval"
    args = ["evaluate", "--config", str(path), "--seeds", "1", "--ablation-seeds", "1", "--out", str(out), "--quiet"]
    assert cli.main(args) == 0
    assert len(flown) == 12  # 3 tasks x (ours, the paper's) x (with, without Delta-p) x 1 seed
    for name, kwargs in flown:
        cfg = kwargs["config"]
        assert (cfg.pd.move_v_h, cfg.pd.move_v_v, cfg.cost.w1) == (0.8, 0.8, 3.0), name
        if "-paper-" in name:
            assert (cfg.cost.objectives, cfg.cost.w7, cfg.cost.occlusion_reach) == ("paper", 100.0, 0.0), name
        else:  # the file asked for the paper's objectives; our arm flies ours
            assert cfg.cost.objectives == "jaxview" and cfg.cost.w7 == Config().cost.w7, name
    assert Config.load_yaml(out / "config.yaml") == Config.load_yaml(path)
