"""One copy of each shared idea: the camera model (JAX objectives, numpy ground
truth, MJCF), angle wrapping, the plane rectangle, the bundled files."""

import math

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jaxview as jv
from helpers import ROOT, random_plane
from jaxview import bundled, geometry
from jaxview.camera import Camera, camera_coordinates, camera_direction, camera_position
from jaxview.frames import wrap_angle
from jaxview.sim.world import GroundTruthWorld


def test_camera_numpy_and_jax_agree(rng):
    for _ in range(20):
        x = rng.uniform([-2, -2, 0.2, -4], [2, 2, 2, 4])
        p = rng.uniform(-1, 1, 3)
        np.testing.assert_allclose(camera_position(jnp.asarray(x), 0.05), camera_position(x, 0.05), atol=1e-12)
        np.testing.assert_allclose(camera_direction(jnp.asarray(x[3])), camera_direction(x[3]), atol=1e-12)
        np.testing.assert_allclose(
            np.array(camera_coordinates(jnp.asarray(x), jnp.asarray(p), 0.05)),
            np.array(camera_coordinates(x, p, 0.05)),
            atol=1e-12,
        )
    assert isinstance(camera_position(np.zeros(4), 0.05), np.ndarray)


def test_mujoco_camera_is_the_same_camera(panel_scene, rng):
    cam = Camera(width=320, height=180, fx=250.0, fy=250.0, offset=0.07)
    world = GroundTruthWorld(panel_scene, config=jv.Config(camera=cam))
    m, d = world.model, world.data
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "drone_cam")
    assert m.cam_fovy[cid] == pytest.approx(2 * math.degrees(math.atan(90 / 250)))
    assert (m.vis.global_.offwidth, m.vis.global_.offheight) == (320, 180)
    for _ in range(5):
        x = rng.uniform([-1, -1, 0.5, -3], [1, 1, 1.5, 3])
        world.set_state(np.asarray(panel_scene.q0), x)
        mujoco.mj_camlight(m, d)  # camera poses (mj_kinematics leaves them)
        np.testing.assert_allclose(d.cam_xpos[cid], camera_position(x, 0.07), atol=1e-9)
        optical_axis = -d.cam_xmat[cid].reshape(3, 3)[:, 2]  # MuJoCo cameras look along their -z
        np.testing.assert_allclose(optical_axis, camera_direction(x[3]), atol=1e-9)
    h, v = cam.half_fov()
    assert (h, v) == (math.atan(160 / 250), math.atan(90 / 250))
    small = Camera().scaled(256)
    assert small.width == 256 and small.height == 144 and small.half_fov() == pytest.approx(Camera().half_fov())


def test_wrap_angle_on_floats_numpy_and_jax():
    a = np.linspace(-20, 20, 401)
    w = wrap_angle(a)
    assert np.all((w >= -np.pi) & (w < np.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-9)
    np.testing.assert_allclose(np.asarray(wrap_angle(jnp.asarray(a))), w, atol=1e-9)
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)


def test_plane_helpers_match_the_jax_geometry(rng):
    for _ in range(20):
        plane = random_plane(rng)
        point = rng.uniform(-1, 1, 3)
        cp = geometry.point_rectangle_closest(
            jnp.asarray(point),
            jnp.asarray(plane.center),
            jnp.asarray(plane.u),
            jnp.asarray(plane.v),
            jnp.asarray(plane.size) / 2,
        )
        np.testing.assert_allclose(plane.closest_point(point), cp, atol=1e-9)
        inner = 0.999 * (plane.closest_point(point) - np.asarray(plane.center)) + np.asarray(plane.center)
        assert plane.contains(inner, 1e-9)
    wall = jv.Plane("w", (0, 0, 1), (1, 0, 0), (0, 1, 0), (2.0, 1.0))
    pts = np.array([[0.0, 0.9, 1.4], [0.005, 0, 1], [0.1, 0, 1], [0, 1.1, 1]])
    np.testing.assert_array_equal(wall.contains(pts, 0.01), [True, True, False, False])
    assert not wall.contains([0.0, 1.0001, 1.0], 0.01)  # the tolerance is off the plane, not past the edges


def test_bundled_files_resolve_by_name_or_path(tmp_path):
    assert bundled.names("tasks") == ["task1", "task2", "task3"] and "panel_workspace" in bundled.names("scenes")
    assert bundled.resolve("task2", "tasks") == bundled.path("tasks", "task2")
    assert jv.load_scene("panel_workspace").name == jv.load_scene(ROOT / "examples/scenes/panel_workspace.yaml").name
    own = tmp_path / "task2"  # an existing file wins over the bundled name
    own.write_text("x")
    assert bundled.resolve(own, "tasks") == own
    with pytest.raises(FileNotFoundError, match="no bundled task named 'nope'"):
        bundled.path("tasks", "nope")
    with pytest.raises(jv.SceneError, match="not found"):
        jv.load_scene("no_such_scene")
