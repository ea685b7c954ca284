"""The camera-true judge on hand-built views: it must see what a person watching
the drone's video would see."""

import numpy as np
import pytest

import jaxview as jv
from jaxview.sim.judge import OCCLUDED_BELOW, CameraJudge
from jaxview.sim.world import GroundTruthWorld

Q0 = np.array([0, -0.34, 0, -1.66, 0, 1.32, 0.8])


def clear_view(world, judge, distance=0.6):
    """The best of 48 camera points around the EE (16 azimuths x 3 heights) in an empty
    world: where the wrist hides least of the gripper."""
    ee = world.ee
    best, best_view = None, None
    for az in np.linspace(0, 2 * np.pi, 16, endpoint=False):
        for dz in (-0.15, 0.0, 0.15):
            cam = ee + [distance * np.cos(az), distance * np.sin(az), dz]
            view = _judge(world, judge, facing(ee, cam))
            if best_view is None or view.gripper_fraction > best_view.gripper_fraction:
                best, best_view = cam, view
    return best, best_view


def facing(point, camera_at, yaw_offset=0.0):
    """The drone state at ``camera_at`` (the drone centre, m) looking at ``point``, yaw shifted by an offset."""
    p = np.asarray(camera_at, float)
    return np.r_[p, np.arctan2(point[1] - p[1], point[0] - p[0]) + yaw_offset]


@pytest.fixture(scope="module")
def open_world():
    world = GroundTruthWorld(jv.Scene("open", ()))
    judge = CameraJudge(world)
    yield world, judge
    judge.close()


def _judge(world, judge, drone, q=Q0):
    world.set_state(q, drone)
    return judge.judge()


def test_no_arm_link_reaches_into_the_gripper():
    """The gripper is mounted on the flange: a wrist link's geom inside a gripper geom is a
    modelling error that the judge would count as the arm hiding the hand (the old link7
    capsule's cap reached 3.5 cm into the hand box). link6 and link7 are the links whose gap
    to the gripper no joint but joint 7 changes; checked over random joint angles with
    MuJoCo's own distance."""
    import mujoco

    world = GroundTruthWorld(jv.Scene("open", ()))
    m = world.model
    gripper = np.flatnonzero(m.geom_group == 2)
    links = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"link{k}_geom") for k in (6, 7)]
    assert len(gripper) == 3 and min(links) >= 0
    lo, hi = world.arm.q_min, world.arm.q_max
    fromto = np.zeros(6)
    for q in np.random.default_rng(0).uniform(lo, hi, (20, 7)):
        world.set_state(q, np.array([5.0, 5.0, 1.0, 0.0]))
        gaps = [mujoco.mj_geomDistance(m, world.data, a, g, 0.5, fromto) for a in links for g in gripper]
        assert min(gaps) > 0.005, min(gaps)


def test_gripper_in_the_open_is_visible(open_world):
    world, judge = open_world
    world.set_state(Q0, np.zeros(4))
    _, view = clear_view(world, judge)
    assert view.gripper_fraction > 0.95 and view.fingertip_fraction >= OCCLUDED_BELOW and not view.occluded
    assert view.gripper_pixels > 200  # the gripper is a real blob at 256 x 144, not a speck


def test_gripper_behind_a_plane_is_occluded():
    world = GroundTruthWorld(jv.Scene("open", ()))
    world.set_state(Q0, np.zeros(4))
    ee = world.ee
    cam = ee + np.array([-0.8, 0.0, 0.0])
    wall = jv.Plane("wall", tuple(ee + [-0.4, 0, 0]), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.6, 0.6))
    walled = GroundTruthWorld(jv.Scene("walled", (wall,)))
    with CameraJudge(walled) as judge:
        view = _judge(walled, judge, facing(ee, cam))
    assert view.gripper_fraction == 0.0 and view.occluded and view.total_pixels > 0


def test_gripper_half_out_of_frame_is_occluded(open_world):
    world, judge = open_world
    world.set_state(Q0, np.zeros(4))
    ee = world.ee
    cam, _ = clear_view(world, judge)
    half_h = np.arctan(640 / 1000)
    inside = _judge(world, judge, facing(ee, cam, 0.5 * half_h))
    at_edge = _judge(world, judge, facing(ee, cam, half_h))  # the TCP on the image's side edge
    gone = _judge(world, judge, facing(ee, cam, 2.0 * half_h))
    assert inside.gripper_fraction > 0.95
    assert at_edge.occluded and 0.0 < at_edge.gripper_fraction < OCCLUDED_BELOW
    assert at_edge.total_pixels >= 0.8 * inside.total_pixels  # the part outside the frame is counted, as hidden
    assert gone.gripper_fraction == 0.0 and gone.occluded


def test_forearm_across_the_view_is_occluded(open_world):
    world, judge = open_world
    world.set_state(Q0, np.zeros(4))
    ee = world.ee
    pts = jv.Arm().mujoco_keypoints(Q0)
    forearm = 0.5 * (pts[3] + pts[4])  # joint 4 .. joint 6: the forearm
    away = (forearm - ee) / np.linalg.norm(forearm - ee)
    cam = forearm + 0.5 * away  # behind the forearm, looking at the EE past it
    view = _judge(world, judge, facing(ee, cam))
    assert view.occluded and view.total_pixels > 0, view


def test_truth_worker_measures_in_order_what_a_synchronous_judge_sees():
    """`GroundTruthWorker` (its own thread, the world's MuJoCo state touched only there) gives
    each tick what `measure` and `CameraJudge.judge` give called in the loop's thread on a
    second world; between judged ticks it holds the last judged frame; a failure in the
    worker reaches the caller at ``result()``."""
    from jaxview.sim.truth import UNSEEN, GroundTruthWorker, measure

    rng = np.random.default_rng(3)
    ref_world = GroundTruthWorld(jv.Scene("open", ()))
    ee = (ref_world.set_state(Q0, np.zeros(4)), ref_world.ee)[1]
    states = []
    for k in range(12):
        q = Q0 + rng.normal(0.0, 0.05, 7)
        cam = ee + [0.6 * np.cos(k / 2), 0.6 * np.sin(k / 2), 0.1 * rng.normal()]
        states.append((q, facing(ee, cam), k % 4 == 1))  # judged at ticks 1, 5, 9: tick 0 has no frame yet
    worker_world = GroundTruthWorld(jv.Scene("open", ()))
    with CameraJudge(ref_world) as ref_judge:
        with GroundTruthWorker(worker_world) as worker:  # its judge lives on the worker's thread
            futures = [worker.submit(q, drone, judged) for q, drone, judged in states]
            got = [f.result() for f in futures]
        held = UNSEEN
        for (q, drone, judged), truth in zip(states, got, strict=True):
            want = measure(ref_world, q, drone)
            if judged:
                held = ref_judge.judge()
            assert (truth.visible, truth.collision) == (want.visible, want.collision)
            assert truth.clearance == pytest.approx(want.clearance, abs=1e-9)
            np.testing.assert_allclose(truth.keypoints, want.keypoints, atol=1e-12)
            assert truth.view == held
        assert got[0].view is UNSEEN and got[1].view.total_pixels > 0
        assert len(worker.render_ms) == 3
        with GroundTruthWorker(worker_world) as broken:
            bad = broken.submit(np.zeros(3), states[0][1], False)  # 3 joint angles for a 7-joint arm
            with pytest.raises(ValueError):
                bad.result()
            with pytest.raises(RuntimeError, match="ground truth failed"):  # the next tick stops the loop
                broken.submit(*states[0])


def test_pixel_counts_match_mujocos_own_segmentation_output(open_world):
    """The judge decodes the ID colours itself; MuJoCo's segmentation rendering (object id
    and type per pixel) must give the same per-geom counts and border contact."""
    import mujoco

    world, judge = open_world
    reference = mujoco.Renderer(judge.model, judge.camera.height, judge.camera.width)
    reference.enable_segmentation_rendering()
    ee = (world.set_state(Q0, np.zeros(4)), world.ee)[1]
    cut = []
    try:
        # turned by about the half field of view, the frame's border cuts the gripper
        for k, (distance, turn) in enumerate(((0.35, 0.57), (0.3, 0.0), (0.7, 0.0))):
            drone = facing(ee, ee + [distance * np.cos(k), distance * np.sin(k), 0.05], turn)
            world.set_state(Q0, drone)
            mujoco.mj_camlight(judge.model, world.data)
            for option in (judge.scene_all, judge.scene_gripper):
                counts, border = judge._render_counts(judge.view, "drone_cam", option)
                reference.update_scene(world.data, camera="drone_cam", scene_option=option)
                seg = reference.render()
                ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
                want = np.bincount(ids[ids >= 0], minlength=judge.model.ngeom)
                np.testing.assert_array_equal(counts, want)
                edges = np.concatenate([ids[0], ids[-1], ids[:, 0], ids[:, -1]])
                assert border == bool((edges >= 0).any())
            assert counts[judge.gripper].sum() > 0
            cut.append(border)
    finally:
        reference.close()
    assert cut[0] and not cut[-1]  # the border case and the whole gripper in frame are both exercised
