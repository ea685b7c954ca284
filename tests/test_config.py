"""Config: the paper's constants by section, YAML round trip (nested and the old
flat form), field routing, PyTree behaviour under jit."""

import math
import warnings

import jax
import pytest

import jaxview as jv


def test_defaults_match_the_paper_table():
    cost, search, bank, cam = jv.Config().cost, jv.Config().search, jv.Config().bank, jv.Config().cost.camera
    # the paper's weights, but w7 (2000, not 100: a documented departure, see CostParams)
    assert (cost.w1, cost.w2, cost.w3, cost.w4, cost.w5, cost.w6, cost.w8, cost.w9) == (
        50,
        50,
        10,
        10,
        5,
        5000,
        1000,
        1,
    )
    assert cost.w7 == 2000 and cost.occlusion_reach == 0.5
    assert cost.dp == (0.05, 0.05, 0.02) and cost.drone_half_size == (0.09, 0.09, 0.02)
    assert cost.robot_width == 0.1 and cost.f_fov == 2 and cost.d_min == 0.3 and cost.sigma == 0.1 and cost.P == 3
    assert math.isclose(cost.theta_ref, 2 * math.pi / 3) and cost.eps == 0.1
    assert search.local_box_xyz == 0.01 and search.local_box_yaw == 0.1
    assert search.workspace_min == (-2, -2, 0.2) and search.workspace_max == (2, 2, 2)
    assert bank.merge_radius == 0.2 and bank.keep == 5 and bank.expire_s == 5
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.offset) == (1280, 720, 1000, 1000, 0.05)
    pd, rates = jv.Config().pd, jv.Config().rates
    assert (pd.k_h, pd.d_h, pd.k_v, pd.d_v, pd.k_yaw) == (0.8, 5, 3, 2, 3)
    assert (pd.max_v_h, pd.max_v_v, pd.max_yaw_rate) == (0.2, 0.3, 2)
    assert (rates.local_hz, rates.global_hz, rates.control_hz) == (100, 5, 120)


def test_field_names_route_to_their_section():
    c = jv.Config(global_restarts=64, w7=200.0)
    assert c.search.global_restarts == 64 and c.cost.w7 == 200.0
    d = c.replace(dp=(0.0, 0.0, 0.0), keep=3)
    assert d.cost.dp == (0.0, 0.0, 0.0) and d.bank.keep == 3 and d.search.global_restarts == 64 and d.cost.w7 == 200
    assert c.cost.dp == (0.05, 0.05, 0.02)  # frozen: replace made a copy
    with pytest.raises(ValueError, match="unknown field"):
        jv.Config(w42=1.0)
    with pytest.warns(DeprecationWarning, match="cost.w7"):
        assert c.w7 == 200.0  # the first release's flat read still works


def test_for_scene_takes_the_workspace(panel_scene):
    c = jv.Config.for_scene(panel_scene, jv.Config(w1=7.0))
    assert c.search.workspace_min == panel_scene.workspace_min and c.cost.w1 == 7.0


def test_a_config_without_a_workspace_searches_the_scenes(panel_scene):
    """A review found ``ViewpointPlanner(scene, Config(global_restarts=256))`` searching the
    default +-2 m box of a +-1 m scene, whose workspace is also the hardware geofence."""
    import dataclasses

    small = dataclasses.replace(panel_scene, workspace_min=(-1.0, -1.0, 0.2), workspace_max=(1.0, 1.0, 1.5))
    cfg = jv.Config.resolve_for_scene(small, jv.Config(global_restarts=256))
    assert cfg.search.workspace_min == (-1.0, -1.0, 0.2) and cfg.search.workspace_max == (1.0, 1.0, 1.5)
    assert cfg.search.global_restarts == 256
    assert jv.Config.resolve_for_scene(small, None) == jv.Config.for_scene(small)
    inside = jv.Config(workspace_min=(-0.5, -0.5, 0.3), workspace_max=(0.5, 0.5, 1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert jv.Config.resolve_for_scene(small, inside) is inside  # set on purpose, inside: kept quietly
    wide = jv.Config(workspace_min=(-1.5, -1.0, 0.2), workspace_max=(1.0, 1.0, 1.5))
    with pytest.warns(UserWarning, match="outside the scene's"):
        assert jv.Config.resolve_for_scene(small, wide) is wide


def test_yaml_roundtrip_is_nested(tmp_path):
    c = jv.Config(w6=1234.0, dp=(0.0, 0.0, 0.0), global_restarts=64, camera=jv.Camera(fx=500.0))
    path = tmp_path / "cfg.yaml"
    c.dump_yaml(path)
    text = path.read_text()
    assert "cost:" in text and "search:" in text and "\nw6:" not in text
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a nested file loads without a deprecation warning
        assert jv.Config.load_yaml(path) == c


def test_old_flat_yaml_loads_with_a_deprecation_message(tmp_path):
    path = tmp_path / "old.yaml"
    path.write_text(
        "w1: 60\nglobal_restarts: 64\nfx: 900\nalternates_keep: 3\nlocal_rate_hz: 50\nplane_thickness: 0.02\n"
    )
    with pytest.warns(DeprecationWarning, match="cost.w1"):
        c = jv.Config.load_yaml(path)
    assert c.cost.w1 == 60 and c.search.global_restarts == 64 and c.cost.camera.fx == 900
    assert c.bank.keep == 3 and c.rates.local_hz == 50


def test_yaml_rejects_unknown_and_bad(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("w42: 1\n")
    with pytest.raises(ValueError, match="unknown config key"):
        jv.Config.load_yaml(path)
    path.write_text("cost: {global_restarts: 3}\n")  # a field in the wrong section
    with pytest.raises(ValueError, match="unknown config key cost.global_restarts"):
        jv.Config.load_yaml(path)
    with pytest.raises(ValueError, match="sigma"):
        jv.Config(sigma=0.0)
    with pytest.raises(ValueError, match="workspace"):
        jv.Config(workspace_min=(0, 0, 3.0))
    with pytest.raises(ValueError, match="global_screen"):
        jv.Config(global_screen=0)


def test_float_fields_are_leaves_static_fields_are_not():
    cost = jv.Config().cost
    leaves = jax.tree_util.tree_leaves(cost)
    assert 50.0 in leaves and 3 not in leaves and 1280 not in leaves  # P and the image size are static
    traces = []

    @jax.jit
    def f(c):
        traces.append(1)
        return c.w1 * c.P

    assert float(f(cost)) == 150.0
    assert float(f(jv.Config(w1=10.0).cost)) == 30.0
    assert len(traces) == 1  # a new weight value did not recompile
    f(jv.Config(P=2).cost)
    assert len(traces) == 2  # a new order P did (it is static)
    search = jv.Config().search
    assert jax.tree_util.tree_structure(search).num_leaves == 8  # box (2) + workspace (6); budgets are static


def test_first_release_names_still_work_with_a_warning():
    with pytest.warns(DeprecationWarning, match="rates.local_hz"):
        c = jv.Config(local_rate_hz=50.0)
    with pytest.warns(DeprecationWarning, match="bank.keep"):
        c = c.replace(alternates_keep=3)
    assert c.rates.local_hz == 50.0 and c.bank.keep == 3
    with pytest.warns(DeprecationWarning, match="cost.camera.fx"):
        assert jv.Config(fx=900.0).fx == 900.0
    with pytest.warns(DeprecationWarning):
        d = jv.Config.from_dict({"cost": {"camera": {"offset": 0.1}}, "fx": 900, "search": None})
    assert d.cost.camera.offset == 0.1 and d.cost.camera.fx == 900  # flat keys refine the nested camera
    assert jv.PDGains.from_config(c) is c.pd


def test_objectives_accept_a_whole_config(panel_scene):
    import jax
    import jax.numpy as jnp

    from helpers import ARM_POINTS
    from jaxview import objectives as ob

    ctx = ob.make_context(panel_scene.to_planes(dtype=jnp.float64), ARM_POINTS, [0.5, 0.5, 1.0, 0.0])
    x = jnp.asarray([0.2, -0.6, 0.8, 0.9])
    whole = jax.jit(lambda x: ob.total_cost(x, ctx, jv.Config()))  # jitted: eager dispatch of every op is slow
    section = jax.jit(lambda x: ob.total_cost(x, ctx, jv.Config().cost))
    assert float(whole(x)) == float(section(x))


def test_list_values_for_tuple_fields_are_accepted_as_tuples():
    """``Config(link_radii=[...])`` was refused ("must be a number"): a list is what a user types."""
    cfg = jv.Config(link_radii=[0.05] * 6).replace(workspace_min=[-1.0, -1.0, 0.1])
    assert cfg.cost.link_radii == (0.05,) * 6 and cfg.search.workspace_min == (-1.0, -1.0, 0.1)
    assert hash(cfg) == hash(jv.Config(link_radii=(0.05,) * 6).replace(workspace_min=(-1.0, -1.0, 0.1)))
    with pytest.raises(ValueError, match="link_radii"):
        jv.Config(link_radii=[0.05, float("nan")] + [0.05] * 4)
