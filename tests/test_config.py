"""Config: the paper's constants, YAML round trip, PyTree behaviour under jit."""

import math

import jax
import pytest

import jaxview as jv


def test_defaults_match_design_table():
    c = jv.Config()
    assert (c.w1, c.w2, c.w3, c.w4, c.w5, c.w6, c.w7, c.w8, c.w9) == (50, 50, 10, 10, 5, 5000, 100, 1000, 1)
    assert c.dp == (0.05, 0.05, 0.02) and c.drone_half_size == (0.09, 0.09, 0.02)
    assert c.robot_width == 0.1 and c.f_fov == 2 and c.d_min == 0.3 and c.sigma == 0.1 and c.P == 3
    assert math.isclose(c.theta_ref, 2 * math.pi / 3) and c.eps == 0.1
    assert c.local_box_xyz == 0.01 and c.local_box_yaw == 0.1
    assert c.workspace_min == (-2, -2, 0.2) and c.workspace_max == (2, 2, 2)
    assert c.merge_radius == 0.2 and c.alternates_keep == 5 and c.alternates_expire_s == 5
    assert (c.image_width, c.image_height, c.fx, c.fy) == (1280, 720, 1000, 1000)


def test_yaml_roundtrip(tmp_path):
    c = jv.Config().replace(w6=1234.0, dp=(0.0, 0.0, 0.0), global_restarts=64)
    path = tmp_path / "cfg.yaml"
    c.dump_yaml(path)
    assert jv.Config.load_yaml(path) == c


def test_yaml_rejects_unknown_and_bad(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("w42: 1\n")
    with pytest.raises(ValueError, match="unknown config key"):
        jv.Config.load_yaml(path)
    with pytest.raises(ValueError, match="sigma"):
        jv.Config(sigma=0.0)
    with pytest.raises(ValueError, match="workspace"):
        jv.Config(workspace_min=(0, 0, 3.0))


def test_float_fields_are_leaves_ints_are_static():
    c = jv.Config()
    leaves = jax.tree_util.tree_leaves(c)
    assert 50.0 in leaves and len(leaves) > 20
    traces = []

    @jax.jit
    def f(cfg):
        traces.append(1)
        return cfg.w1 * cfg.P

    assert float(f(c)) == 150.0
    assert float(f(c.replace(w1=10.0))) == 30.0
    assert len(traces) == 1  # a new weight value did not recompile
    f(c.replace(P=2))
    assert len(traces) == 2  # a new order P did (it is static)
