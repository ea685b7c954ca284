"""The operator's views in rerun: a `jaxview sim` recording read back with rerun's own tools (entities,
archetypes, frame counts at the logging rates, the blueprint), live streaming to a viewer, replay,
and the geometry, renders and figures behind them."""

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

import jaxview as jv
from jaxview import objectives as ob
from jaxview import viz
from jaxview.cli import main
from jaxview.hw.video import CAMERA_ENTITY
from jaxview.viz import paths as P
from jaxview.viz import replay, shapes

# one worker runs both modules' in-process `jaxview sim` (the same arguments): compiled once
pytestmark = pytest.mark.xdist_group("sim-in-process")

SIM_S = 2.0  # simulated seconds of the recorded run
RATES = viz.LogRates()
ENV = {**os.environ, "RERUN_ANALYTICS": "false"}

ARCHETYPES = {  # entity -> the archetype logged there
    P.PLANES: "Mesh3D",
    P.ARM_COLLISION: "Capsules3D",
    P.ARM_OCCLUSION: "Capsules3D",
    P.ARM_AXIS: "LineStrips3D",
    P.EE: "Transform3D",
    P.DRONE_BOX: "Boxes3D",
    P.COMMAND_BOX: "Boxes3D",
    P.VIEWING_HULL: "Mesh3D",
    P.ALTERNATES: "Points3D",
    P.DRONE: "Transform3D",
    P.DRONE_CAMERA: "Pinhole",
    P.DRONE_IMAGE: "EncodedImage",
    P.COST_MAP_IMAGE: "Image",
    P.COST_MAP_MARKS: "Points2D",
    P.COST_PLANE: "Mesh3D",
    **{P.term(k): "Scalars" for k in ob.TERMS},
    **{P.metric(k): "Scalars" for k in ("view_cost", "visible", "occluded", "gripper_fraction", "collision")},
}
VIEWS = {
    ("2D", "drone camera"),
    ("3D", "end effector"),
    ("3D", "overview"),
    ("TimeSeries", "cost terms (weighted)"),
    ("TimeSeries", "visibility"),
    ("2D", "cost map at EE height (log)"),
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def viewer_stand_in(path):
    """rerun's own server, saving whatever a recording streams to it (a headless stand-in for a viewer)."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "rerun", "--port", str(port), "--save", str(path)],
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # `python -m rerun` runs the rerun binary as its child: stop them together
    )
    try:
        deadline = time.monotonic() + 30
        while True:  # until it listens
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert proc.poll() is None and time.monotonic() < deadline, "rerun did not start"
            time.sleep(0.1)
        yield port
    finally:
        time.sleep(0.5)  # let the last messages arrive
        with contextlib.suppress(ProcessLookupError):  # it may have died at start (the assert above says so)
            os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    """A short `jaxview sim`, saved to OUT/run.rrd and --save FILE and streamed live to a stand-in viewer."""
    tmp = tmp_path_factory.mktemp("viz")
    out, extra, live = tmp / "sim", tmp / "copy.rrd", tmp / "live.rrd"
    with viewer_stand_in(live) as port:
        argv = ["sim", "--max-seconds", str(SIM_S), "--restarts", "16", "--quiet", "--out", str(out)]
        assert main([*argv, "--save", str(extra), "--connect", str(port)]) == 0
    return out, extra, live


def test_recording_reads_back_with_rerun(sim_run):
    out, extra, live = sim_run
    rrd = out / "run.rrd"
    info = replay.summary(rrd)  # rerun.chunk.RrdReader
    entities = info["entities"]
    for entity, archetype in ARCHETYPES.items():
        assert archetype in entities.get("/" + entity, {}).get("archetypes", []), (entity, archetype)
    assert VIEWS <= set(info["views"]), info["views"]  # the blueprint is in the file

    # frame counts = the run's ticks at each stream's rate
    n = len(np.load(out / "trajectory.npz")["t"])
    assert n == int(SIM_S * 100)

    def rows(entity):
        return entities["/" + entity]["rows"]

    for k in ob.TERMS:
        assert rows(P.term(k)) == n, k  # every tick
    assert rows(P.metric("visible")) == n
    for entity in (P.DRONE, P.DRONE_BOX, P.COMMAND_BOX, P.VIEWING_HULL):
        assert rows(entity) == n * RATES.pose_hz / 100, entity
    for entity in (P.ARM_COLLISION, P.ARM_OCCLUSION, P.EE):
        assert rows(entity) == n * RATES.pose_hz / 100, entity
    assert rows(P.DRONE_IMAGE) == n * RATES.image_hz / 100
    for entity in (P.COST_MAP_IMAGE, P.COST_PLANE):
        assert rows(entity) == n * RATES.map_hz / 100
    assert entities["/" + P.DRONE_CAMERA]["static_rows"] >= 1 and info["t1"] == pytest.approx(SIM_S - 0.01)

    stats = json.loads((out / "metrics.json").read_text())["logging"]
    assert stats["dropped"] == 0 and stats["images"] == rows(P.DRONE_IMAGE)

    # rerun's command line reads it too
    printed = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "print", str(rrd)], capture_output=True, text=True, env=ENV, timeout=120
    )
    assert printed.returncode == 0, printed.stderr
    for entity in ("/drone/camera/image", "/world/arm/collision_hull", "/cost/c7", "/view/"):
        assert entity in printed.stdout

    # --save wrote the same recording; --connect streamed it live
    assert replay.summary(extra)["entities"] == entities
    got = replay.summary(live)
    assert got["entities"]["/" + P.DRONE_IMAGE]["rows"] == rows(P.DRONE_IMAGE)
    assert got["entities"]["/" + P.term("c4")]["rows"] == n and VIEWS <= set(got["views"])


def test_logged_terms_are_the_planners(sim_run, panel_scene):
    """cost/* hold the weighted terms of the drone's measured pose (the previous tick's true pose),
    with c8 and c9 of the step to the command; metrics/view_cost is c1..c7 + fov, computed at the
    judge's ticks (10 Hz: every 10th) and held in between."""
    out, _, _ = sim_run
    a = np.load(out / "trajectory.npz")
    planner = jv.ViewpointPlanner(panel_scene, jv.Config.for_scene(panel_scene))
    terms = {k: replay.scalars(out / "run.rrd", P.term(k))[1] for k in ob.TERMS}
    _, view_cost = replay.scalars(out / "run.rrd", P.VIEW_COST)
    np.testing.assert_allclose(view_cost, a["view_cost"], rtol=1e-6)
    judged = np.flatnonzero(a["judged"])
    assert np.all(a["view_cost"][judged[0] : judged[1]] == a["view_cost"][judged[0]])  # held between
    for i in (10, 60, 150):
        assert a["judged"][i]
        _, expected = planner.cost(a["drone"][i - 1], a["q"][i], current=a["command"][i])
        for k in ob.TERMS:
            assert terms[k][i] == pytest.approx(expected[k], rel=2e-3, abs=1e-4), (i, k)
        assert sum(terms[k][i] for k in ob.VIEW_COLLISION_TERMS) == pytest.approx(view_cost[i], rel=2e-3, abs=1e-4)


def test_replay_command(sim_run, tmp_path, capsys, monkeypatch):
    rrd = sim_run[0] / "run.rrd"
    assert main(["replay", "--summary", str(rrd)]) == 0
    printed = capsys.readouterr().out
    assert "/drone/camera/image" in printed and "EncodedImage" in printed and "TimeSeries 'visibility'" in printed
    calls = []
    monkeypatch.setattr(replay.subprocess, "call", lambda cmd: calls.append(cmd) or 0)
    assert main(["replay", str(rrd)]) == 0 and main(["replay", "--web", str(rrd)]) == 0
    assert calls == [replay.viewer_command(rrd), replay.viewer_command(rrd, web=True)]
    assert calls[0][-3:] == ["-m", "rerun", str(rrd)] and "--web-viewer" in calls[1]
    assert main(["replay", str(tmp_path / "missing.rrd")]) == 2
    (tmp_path / "bad.rrd").write_text("not a recording")
    assert main(["replay", "--summary", str(tmp_path / "bad.rrd")]) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_planes_live_and_saved(tmp_path, capsys):
    from jaxview.scan import synthetic_scan

    scene = jv.load_scene("panel_workspace")
    pts, _ = synthetic_scan(list(scene.planes)[:3], [[0.2, 0.0, 1.0]], density=800, seed=0)
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, pts)
    with viewer_stand_in(tmp_path / "live.rrd") as port:
        argv = ["planes", str(cloud), "-o", str(tmp_path / "s.yaml"), "--save", str(tmp_path / "p.rrd")]
        assert main([*argv, "--connect", f"127.0.0.1:{port}"]) == 0
    for f in ("p.rrd", "live.rrd"):
        info = replay.summary(tmp_path / f)
        assert "Points3D" in info["entities"]["/map/cloud"]["archetypes"], f
        assert ("3D", "cloud -> planes") in info["views"], f
    with pytest.raises(SystemExit):  # argparse refuses it, before any work
        main(["planes", str(cloud), "--connect", "not an address"])
    assert "--connect" in capsys.readouterr().err


def test_spawn_streams_to_the_spawned_viewer(tmp_path, monkeypatch):
    spawned = []
    with viewer_stand_in(tmp_path / "live.rrd") as port:  # what rr.spawn would have started
        monkeypatch.setattr(viz.stream.rr, "spawn", lambda **kw: spawned.append(kw))
        rec = viz.recording(tmp_path / "f.rrd", spawn=True, port=port, blueprint=viz.operator_blueprint())
        rec.log("world/p", viz.rr.Points3D([[0.0, 0.0, 0.0]]))
        viz.close(rec)
    assert spawned == [{"port": port, "connect": False, "recording": rec}]
    for f in ("f.rrd", "live.rrd"):
        assert "/world/p" in replay.summary(tmp_path / f)["entities"], f


def test_an_unreachable_viewer_loses_nothing(tmp_path, caplog):
    rec = viz.recording(tmp_path / "f.rrd", connect=free_port())  # nobody listens there
    for i in range(50):
        rec.set_time("sim_time", duration=i * 0.01)
        rec.log("metrics/x", viz.rr.Scalars(float(i)))
    viz.close(rec)  # rerun gives up on the viewer after a few seconds: a warning, not an error
    assert "rerun:" in caplog.text
    assert replay.summary(tmp_path / "f.rrd")["entities"]["/metrics/x"]["rows"] == 50


def test_summary_reads_each_timeline_kind_in_its_own_unit(tmp_path, capsys):
    """rerun stores duration and timestamp timelines in nanoseconds and a sequence as its step
    numbers: the span is seconds for the first two and steps for a sequence (which had been
    read as nanoseconds, step 10 as 1e-8 s)."""
    from jaxview.cli import main

    rec = viz.rr.RecordingStream("jaxview-test")
    rec.save(str(tmp_path / "t.rrd"))
    for i in range(5):
        rec.set_time("frame", sequence=10 + i)
        rec.set_time("sim_time", duration=0.5 * i)
        rec.set_time("wall", timestamp=1.7e9 + i)
        rec.log("x", viz.rr.Scalars(float(i)))
    rec.flush()
    rec.disconnect()
    spans = {tl: replay.summary(tmp_path / "t.rrd", tl) for tl in ("frame", "sim_time", "wall", "absent")}
    assert [(s["t0"], s["t1"], s["timeline_kind"]) for s in spans.values()] == [
        (10.0, 14.0, "sequence"),
        (0.0, 2.0, "duration"),
        (1.7e9, 1.7e9 + 4, "timestamp"),
        (None, None, None),
    ]
    t, v = replay.scalars(tmp_path / "t.rrd", "x", timeline="frame")
    assert t.tolist() == [10, 11, 12, 13, 14] and v.tolist() == [0, 1, 2, 3, 4]
    assert main(["replay", str(tmp_path / "t.rrd"), "--summary", "--timeline", "frame"]) == 0
    assert "frame 10.00..14.00 steps" in capsys.readouterr().out


def test_viewer_addresses():
    assert viz.grpc_url(9876) == viz.grpc_url("9876") == "rerun+http://127.0.0.1:9876/proxy"
    assert viz.grpc_url("lab-pc:9877") == "rerun+http://lab-pc:9877/proxy"
    assert viz.grpc_url("rerun+http://10.0.0.2:9876/proxy") == "rerun+http://10.0.0.2:9876/proxy"
    for bad in ("", "host", "http://x:1/proxy", "1.2.3.4:port"):
        with pytest.raises(ValueError):
            viz.grpc_url(bad)
    assert P.DRONE_IMAGE == CAMERA_ENTITY  # the hardware's video sink logs there: one blueprint for both


# --------------------------------------------------------------------------- renders and the logger
@pytest.fixture(scope="module")
def world(panel_scene):
    from jaxview.sim.world import GroundTruthWorld

    w = GroundTruthWorld(panel_scene)
    w.set_state(np.asarray(panel_scene.q0), np.asarray(panel_scene.drone_start))
    return w


def test_drone_camera_render_and_pinhole(world):
    r = viz.CameraRenderer(world.model, world.camera_model, width=320)
    try:
        frames = r.render(world.data.qpos)
    finally:
        r.close()
    img = frames["drone"].image
    assert img.shape == (180, 320, 3) and "ee" not in frames  # the bundled Panda has no camera
    assert img.std() > 10 and len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    cam = world.camera_model.scaled(320)
    assert cam.fx / cam.width == pytest.approx(1000 / 1280)  # the design intrinsics, scaled


def test_an_arm_camera_is_rendered_and_logged(panel_scene, tmp_path):
    from jaxview.arm import PANDA_XML, Arm
    from jaxview.sim.world import GroundTruthWorld

    xml = PANDA_XML.read_text().replace(
        '<site name="ee" pos="0 0 0.1034"/>',
        '<site name="ee" pos="0 0 0.1034"/><camera name="wrist" pos="0.06 0 0.02" xyaxes="1 0 0 0 -1 0" fovy="70"/>',
    )
    (tmp_path / "panda_cam.xml").write_text(xml)
    world = GroundTruthWorld(panel_scene, Arm(tmp_path / "panda_cam.xml"))
    world.set_state(np.asarray(panel_scene.q0), np.asarray(panel_scene.drone_start))
    planner = jv.ViewpointPlanner(panel_scene)
    rec = viz.recording(tmp_path / "ee.rrd")
    logger = viz.RunLogger(
        rec, planner, renderer=viz.CameraRenderer(world.model), threaded=False, rates=viz.LogRates(map_hz=0)
    )
    pts = planner.keypoints(np.asarray(panel_scene.q0))
    d = np.asarray(panel_scene.drone_start)
    for i in range(3):
        logger.tick(viz.TickSample(i * 0.01, d, d, pts, qpos=world.data.qpos.copy()))
    logger.close()
    info = replay.summary(tmp_path / "ee.rrd")["entities"]
    assert "EncodedImage" in info["/" + P.EE_IMAGE]["archetypes"] and "Pinhole" in info["/" + P.EE_CAMERA]["archetypes"]
    _, blobs = replay.rows(tmp_path / "ee.rrd", P.EE_IMAGE, "EncodedImage:blob")
    assert len(blobs) == 1 and len(bytes(blobs[0][0])) > 1000  # one image at 10 Hz, a real JPEG


def test_logging_failures_surface(panel_scene, tmp_path):
    class Broken:
        ee_camera = None
        data = type("D", (), {"qpos": np.zeros(3)})()

        def render(self, qpos):
            raise RuntimeError("no GL")

        def close(self):
            pass

    planner = jv.ViewpointPlanner(panel_scene)
    logger = viz.RunLogger(viz.recording(tmp_path / "x.rrd"), planner, renderer=None, rates=viz.LogRates(map_hz=0))
    logger._renderer = Broken()  # fails in the worker, on the first image
    pts = planner.keypoints(np.asarray(panel_scene.q0))
    d = np.asarray(panel_scene.drone_start)
    with pytest.raises(RuntimeError, match="no GL"):
        try:
            for i in range(200):
                logger.tick(viz.TickSample(i * 0.01, d, d, pts, qpos=np.zeros(3)))
                time.sleep(0.001)
        finally:
            logger.close()


def test_first_release_calls_still_work(tmp_path):
    rec = viz.recording(tmp_path / "old.rrd")
    viz.log_scene(rec, jv.load_scene("panel_workspace"))
    d = np.array([1.0, 0.0, 0.5, 3.1])
    from helpers import ARM_POINTS

    viz.log_tick(rec, 0.0, d, d, ARM_POINTS, (0.09, 0.09, 0.02), {"c1": 1.0}, np.array([d, d + 0.5]), 1)
    viz.log_cost_map(rec, np.random.default_rng(0).uniform(0.1, 10, (8, 8)))
    viz.close(rec)
    entities = replay.summary(tmp_path / "old.rrd")["entities"]
    for e in ("/world/drone", "/world/arm/collision_hull", "/world/alternates", "/cost/c1", "/cost_map/image"):
        assert entities[e]["rows"] == 1, e


# --------------------------------------------------------------------------- geometry and figures
def test_viewing_hull_mesh_is_the_convex_hull(rng):
    for _ in range(300):
        center, half = rng.normal(size=3), rng.uniform(0.005, 0.3, 3)
        apex = center + rng.normal(size=3) * rng.uniform(0.0, 1.5)
        verts, tris = shapes.cuboid_apex_hull(center, half, apex)
        assert shapes.mesh_volume(verts, tris) == pytest.approx(ConvexHull(verts).volume, rel=1e-9)
    verts, tris = shapes.cuboid_apex_hull([0, 0, 0], [0.1, 0.2, 0.3], [0.05, 0, 0])  # apex inside: the box
    assert shapes.mesh_volume(verts, tris) == pytest.approx(0.2 * 0.4 * 0.6)
    verts, tris = shapes.cuboid_apex_hull([0, 0, 0], [0, 0, 0], [1.0, 0.5, 0])  # Delta-p = 0: a segment
    assert shapes.mesh_volume(verts, tris) == pytest.approx(0.0, abs=1e-12)


def test_capsules_follow_the_polyline(rng):
    pts = np.vstack([rng.normal(size=(6, 3)), [[0, 0, -5.0]], [[0, 0, -5.0]]])  # straight down, then zero length
    lengths, origins, quats = shapes.polyline_capsules(pts)
    ends = origins + Rotation.from_quat(quats).apply([0, 0, 1]) * lengths[:, None]
    np.testing.assert_allclose(ends, pts[1:], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0)
    occ = shapes.occlusion_axis(pts, 0.5)
    np.testing.assert_allclose(occ[-1], (pts[-2] + pts[-1]) / 2)


def test_cost_map_image_orientation_and_pixels():
    grid = np.outer(np.linspace(1.0, 100.0, 5), np.ones(4))  # rows y: the cost grows with y
    rgb = shapes.cost_map_rgb(grid)
    assert rgb.shape == (5, 4, 3)
    assert rgb[-1].astype(int).sum() > rgb[0].astype(int).sum()  # north up: the top row is the dearest (darkest)
    np.testing.assert_array_equal(rgb[-1, 0], shapes.MAGMA_R[0])
    px = shapes.map_pixels([[-2, 2], [2, -2]], (-2, -2), (2, 2), (5, 4))
    np.testing.assert_allclose(px, [[0.5, 0.5], [3.5, 4.5]])  # top-left and bottom-right pixel centres


def test_cost_map_figure_is_not_blank(panel_scene):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxview.viz import figures

    planner = jv.ViewpointPlanner(panel_scene)
    q = np.asarray(panel_scene.q0)
    drone = np.asarray(panel_scene.drone_start)
    alts = np.array([[0.1, 1.0, 0.6, -1.3], [-0.7, -0.3, 0.6, 0.2]])
    fig, ax, grid = figures.cost_map_figure(planner, q, drone=drone, local_min=drone, alternates=alts, resolution=40)
    stats = figures.figure_stats(fig)
    assert stats["std"] > 40 and stats["colors"] > 200 and stats["nonwhite"] > 0.3, stats
    assert len(ax.images) == 1 and ax.images[0].norm.__class__.__name__ == "LogNorm"
    blank, _ = plt.subplots()
    empty = figures.figure_stats(blank)  # what a blank figure looks like: axes, ticks, labels
    assert empty["colors"] < 60 and empty["nonwhite"] < 0.05, empty
    plt.close("all")
    maps = figures.term_maps(planner, q, resolution=40)
    np.testing.assert_allclose(sum(maps.values()), grid, rtol=1e-3, atol=1e-3)


def test_closing_a_logger_whose_sink_is_stuck_gives_up_after_its_timeout():
    """After a flight's landing the hardware loop closes its rerun logger with a timeout: a
    worker stuck in a sink (a dead viewer, a full disk) with its queue full used to hang the
    process for good, with Ctrl-C ignored during the landing."""
    import queue
    import threading

    stuck = threading.Event()
    lg = viz.RunLogger.__new__(viz.RunLogger)  # only the worker's side: no planner to compile
    lg._queue = queue.Queue(maxsize=1)
    lg._queue.put("a sample the worker never takes")
    lg._thread = threading.Thread(target=stuck.wait, daemon=True)
    lg._thread.start()
    t0 = time.monotonic()
    with pytest.raises(queue.Full):
        lg.close(timeout_s=0.2)
    lg._queue.get()  # room in the queue, the worker still stuck
    with pytest.raises(RuntimeError, match="did not finish within 0.2 s"):
        lg.close(timeout_s=0.2)
    assert time.monotonic() - t0 < 2.0
    stuck.set()
