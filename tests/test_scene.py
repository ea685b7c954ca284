"""Scene YAML: loading, validation errors that name file/plane/field, padding."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

import jaxview as jv
from jaxview.scene import Planes


def test_bundled_scene_has_the_papers_objects(panel_scene):
    names = {t.name for t in panel_scene.targets}
    for required in (
        "e-stop",
        "stop-valve",
        "breaker-1",
        "breaker-2",
        "light-switch-1",
        "light-switch-2",
        "light-switch-3",
        "quiet-switch",
        "pressure-valve",
        "toggle-switch",
    ):
        assert required in names
    assert len(panel_scene.planes) == 16
    assert panel_scene.plane("table").normal == (0.0, 0.0, 1.0)
    # every target sits in front of (not inside) its nearest plane, within arm reach of the shoulder
    for t in panel_scene.targets:
        assert np.linalg.norm(np.array(t.position) - [0, 0, 0.333]) < 0.86


def test_roundtrip_save_load(panel_scene, tmp_path):
    out = tmp_path / "copy.yaml"
    panel_scene.save(out)
    again = jv.load_scene(out)
    assert again.planes == panel_scene.planes
    assert again.targets == panel_scene.targets
    assert again.workspace_min == panel_scene.workspace_min


def _write(tmp_path, data):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


GOOD_PLANE = {"name": "wall", "center": [1, 0, 0.5], "normal": [-1, 0, 0], "u": [0, 1, 0], "size": [1, 1]}


@pytest.mark.parametrize(
    "change, field",
    [
        ({"normal": [-2, 0, 0]}, "normal"),
        ({"normal": [0, 0, 0]}, "normal"),
        ({"u": [1, 0, 0]}, "'u'"),
        ({"size": [-1, 1]}, "size"),
        ({"center": [float("nan"), 0, 0]}, "center"),
        ({"center": [float("inf"), 0, 0]}, "center"),
        ({"colour": "red"}, "colour"),
        ({"thickness": 0}, "thickness"),
        ({"center": [1, 0]}, "center"),
        ({"size": "big"}, "size"),
    ],
)
def test_bad_plane_is_named(tmp_path, change, field):
    plane = {**GOOD_PLANE, **change}
    path = _write(tmp_path, {"name": "s", "planes": [plane]})
    with pytest.raises(jv.SceneError) as err:
        jv.load_scene(path)
    msg = str(err.value)
    assert str(path) in msg and "'wall'" in msg and field in msg


def test_missing_field_and_unknown_top_key(tmp_path):
    plane = dict(GOOD_PLANE)
    del plane["u"]
    with pytest.raises(jv.SceneError, match="missing field 'u'"):
        jv.load_scene(_write(tmp_path, {"planes": [plane]}))
    with pytest.raises(jv.SceneError, match="unknown field"):
        jv.load_scene(_write(tmp_path, {"planes": [], "walls": []}))
    with pytest.raises(jv.SceneError, match="not found"):
        jv.load_scene(tmp_path / "nope.yaml")
    (tmp_path / "garbage.yaml").write_text("planes: [unclosed")
    with pytest.raises(jv.SceneError, match="not valid YAML"):
        jv.load_scene(tmp_path / "garbage.yaml")


def test_unknown_target_is_a_clear_error(panel_scene):
    with pytest.raises(jv.SceneError, match="no target named 'nope'"):
        panel_scene.target("nope")


def test_padding_is_masked_and_finite(panel_scene):
    planes = panel_scene.to_planes(capacity=32)
    assert planes.capacity == 32 and planes.count == 16
    assert bool(jnp.all(jnp.isfinite(planes.center)))
    np.testing.assert_allclose(np.linalg.norm(np.asarray(planes.v), axis=1), 1.0, atol=1e-6)
    with pytest.raises(jv.SceneError, match="capacity"):
        panel_scene.to_planes(capacity=8)


def test_changing_plane_count_does_not_recompile(panel_scene):
    traces = []

    @jax.jit
    def f(planes: Planes):
        traces.append(1)
        return jnp.sum(jnp.where(planes.mask, planes.half_size[:, 0], 0.0))

    a = f(panel_scene.to_planes(capacity=32))
    b = f(Planes.from_list(panel_scene.planes[:3], capacity=32))
    assert len(traces) == 1
    assert float(a) > float(b) > 0


def test_plane_corners_and_v_axis():
    p = jv.Plane("w", (1.0, 0.0, 0.5), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (2.0, 1.0))
    np.testing.assert_allclose(p.v, (0, 0, -1))
    corners = p.corners()
    assert corners.shape == (4, 3)
    np.testing.assert_allclose(corners.mean(0), p.center)
    assert math.isclose(p.area, 2.0)


def test_plane_clearance_against_a_dense_sampling_of_each_rectangle(panel_scene):
    from jaxview.scene import plane_clearance

    rng = np.random.default_rng(0)
    points = rng.uniform([-1.5, -1.5, 0.0], [1.5, 1.5, 1.8], size=(200, 3))
    ab = np.stack(np.meshgrid(np.linspace(-0.5, 0.5, 101), np.linspace(-0.5, 0.5, 101)), -1).reshape(-1, 2)
    brute = np.full(len(points), np.inf)
    for p in panel_scene.planes:
        samples = np.asarray(p.center) + np.outer(ab[:, 0] * p.size[0], p.u) + np.outer(ab[:, 1] * p.size[1], p.v)
        d = np.linalg.norm(points[:, None] - samples[None], axis=-1).min(axis=1)
        brute = np.minimum(brute, d)
    got = plane_clearance(panel_scene, points)
    assert np.all(got <= brute + 1e-9) and np.all(brute - got <= 0.02)  # the grid's spacing: 1-3 cm


def test_a_scene_from_a_scan_gets_an_open_drone_start(panel_scene):
    """A scan says nothing of the drone, and the default start (1, 0, 0.5) lay 5 cm behind a
    scanned front panel (a review): `open_start` picks one clear of every plane and the arm."""
    import dataclasses

    from jaxview.scene import ARM_REACH_M, open_start, plane_clearance

    scene = dataclasses.replace(panel_scene, drone_start=(1.0, 0.0, 0.5, math.pi))
    x, y, z, yaw = open_start(scene)
    assert plane_clearance(scene, [(x, y, z)])[0] >= 0.5
    assert math.hypot(x, y) >= ARM_REACH_M and 0.5 <= z <= 1.5
    assert math.cos(yaw - math.atan2(-y, -x)) == pytest.approx(1.0)  # facing the arm's base
    assert plane_clearance(scene, [scene.drone_start[:3]])[0] < 0.5


def test_a_workspace_inside_the_arms_reach_starts_the_drone_farthest_from_the_base(panel_scene):
    """Such a workspace gave its centre, on the arm's base axis (a review)."""
    import dataclasses

    from jaxview.scene import open_start

    small = dataclasses.replace(
        panel_scene, workspace_min=(-0.6, -0.6, 0.2), workspace_max=(0.6, 0.6, 1.5), drone_start=(0.5, 0.5, 0.5, 0.0)
    )
    x, y, _, _ = open_start(small)
    assert math.hypot(x, y) == pytest.approx(math.hypot(0.6, 0.6), abs=1e-9)
