"""Objectives c1..c9: gradients vs finite differences, degenerate states,
jit vs eager, vmap vs loop, float32 vs float64, and the paper's intent."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxview as jv
from helpers import ARM_POINTS
from jaxview import objectives as ob
from jaxview.scene import Planes

CFG = jv.Config().cost


def context(scene, dtype=jnp.float64, arm=ARM_POINTS, current=(0.2, -0.6, 0.8, 0.5)):
    return ob.make_context(scene.to_planes(dtype=dtype), arm, current)


def random_states(rng, n):
    return rng.uniform([-1.5, -1.5, 0.2, -np.pi], [1.5, 1.5, 1.8, np.pi], (n, 4))


@pytest.mark.parametrize("term", ob.TERMS)
def test_gradient_matches_central_differences(term, panel_scene, rng):
    ctx = context(panel_scene)
    f = jax.jit(lambda x: ob.TERM_FUNCTIONS[term](x, ctx, CFG))
    g = jax.jit(jax.grad(lambda x: ob.TERM_FUNCTIONS[term](x, ctx, CFG)))
    h = 1e-6
    checked = 0
    for x in random_states(rng, 40):
        x = jnp.asarray(x)
        fd = np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in jnp.eye(4)])
        ad = np.asarray(g(x))
        # skip the rare state within h of a kink (max/min switch): there the one-sided slopes differ
        fwd = np.array([(f(x + h * e) - f(x)) / h for e in jnp.eye(4)])
        bwd = np.array([(f(x) - f(x - h * e)) / h for e in jnp.eye(4)])
        if np.max(np.abs(fwd - bwd)) > 1e-3 * (1 + np.max(np.abs(fd))):
            continue
        np.testing.assert_allclose(ad, fd, rtol=1e-4, atol=1e-6 * (1 + np.max(np.abs(fd))))
        checked += 1
    assert checked >= 30


def degenerate_contexts(scene):
    ee = ARM_POINTS[-1]
    arm_zero_seg = ARM_POINTS.copy()
    arm_zero_seg[2] = arm_zero_seg[1]  # joint 1 == joint 3 (zero-length segment)
    on_plane_arm = ARM_POINTS.copy()
    on_plane_arm[-1] = [0.8, 0.0, 0.55]  # EE exactly on the front panel's centre
    return {
        "drone at EE": (jnp.asarray([*ee, 0.0]), context(scene)),
        "zero-length arm segment": (jnp.asarray([0.3, -0.5, 0.7, 1.0]), context(scene, arm=arm_zero_seg)),
        "no valid planes": (
            jnp.asarray([0.3, -0.5, 0.7, 1.0]),
            ob.make_context(Planes.empty(16, jnp.float64), ARM_POINTS, [0, 0, 1, 0]),
        ),
        "EE on a plane": (jnp.asarray([0.3, -0.5, 0.7, 1.0]), context(scene, arm=on_plane_arm)),
        "drone at current": (jnp.asarray([0.2, -0.6, 0.8, 0.5]), context(scene)),
    }


def test_no_nan_at_degenerate_states(panel_scene):
    @jax.jit
    def all_terms(x, ctx, cfg):  # ctx and cfg are PyTrees: one compile per shape
        return {t: jax.value_and_grad(ob.TERM_FUNCTIONS[t])(x, ctx, cfg) for t in ob.TERMS}

    for name, (x, ctx) in degenerate_contexts(panel_scene).items():
        for cfg in (CFG, jv.Config(dp=(0.0, 0.0, 0.0)).cost):
            for term, (v, g) in all_terms(x, ctx, cfg).items():
                assert bool(jnp.isfinite(v)) and bool(jnp.all(jnp.isfinite(g))), (name, term, v, g)


def test_jit_equals_eager_and_vmap_equals_loop(panel_scene, rng):
    ctx = context(panel_scene)
    X = jnp.asarray(random_states(rng, 16))
    eager = [ob.weighted_cost(x, ctx, CFG, ob.TERMS)[0] for x in X]
    jitted = jax.jit(lambda x: ob.total_cost(x, ctx, CFG, ob.TERMS))
    batched = jax.jit(jax.vmap(lambda x: ob.total_cost(x, ctx, CFG, ob.TERMS)))(X)
    for i, x in enumerate(X):
        np.testing.assert_allclose(jitted(x), eager[i], rtol=1e-12)
    np.testing.assert_allclose(batched, np.array(eager), rtol=1e-12)


def test_float32_agrees_with_float64(panel_scene, rng):
    X = random_states(rng, 200)
    ctx64 = context(panel_scene)
    f64 = jax.jit(jax.vmap(lambda x: ob.total_cost(x, ctx64, CFG, ob.TERMS)))(jnp.asarray(X))
    ctx32 = context(panel_scene, dtype=jnp.float32)
    f32 = jax.jit(jax.vmap(lambda x: ob.total_cost(x, ctx32, CFG, ob.TERMS)))(jnp.asarray(X, jnp.float32))
    assert f32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(f32, np.float64), np.asarray(f64), rtol=2e-3, atol=2e-3)


def test_breakdown_sums_to_total_and_uses_weights(panel_scene):
    ctx = context(panel_scene)
    x = jnp.asarray([0.2, -0.6, 0.8, 0.9])
    total, br = ob.weighted_cost(x, ctx, CFG, ob.TERMS)
    np.testing.assert_allclose(total, sum(br.values()), rtol=1e-12)
    raw = ob.cost_terms(x, ctx, CFG)
    for k in ob.TERMS:
        np.testing.assert_allclose(br[k], CFG.weights()[k] * raw[k], rtol=1e-12)


def test_panel_scene_front_beats_behind_beats_inside():
    """EE in front of a panel: in front and looking at the EE is cheapest; behind
    the panel c6 is large; inside the panel c1 is large (the paper's intent)."""
    panel = jv.Plane("panel", (1.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (1.5, 1.5))
    scene = jv.Scene("one-panel", (panel,))
    arm = np.array(
        [[0, 0, 0.0], [0, 0, 0.333], [0, 0, 0.333], [0.1, 0, 0.7], [0.5, 0, 0.95], [0.6, 0, 1.0], [0.8, 0, 1.0]]
    )
    ctx = ob.make_context(scene.to_planes(dtype=jnp.float64), arm, [0.5, 0.5, 1.0, 0.0])
    ee = arm[-1]

    def look_at(p):
        return jnp.asarray([*p, np.arctan2(ee[1] - p[1], ee[0] - p[0])])

    front = look_at([0.6, 0.45, 1.0])  # ~0.5 m from the EE, at an angle to the panel
    behind = look_at([1.4, 0.3, 1.0])
    inside = look_at([1.0, 0.3, 1.0])
    c = {
        k: ob.weighted_cost(x, ctx, CFG, ob.VIEW_COLLISION_TERMS)
        for k, x in (("front", front), ("behind", behind), ("inside", inside))
    }
    assert c["front"][0] < c["behind"][0] and c["front"][0] < c["inside"][0]
    assert float(c["behind"][1]["c6"]) > 10 * max(float(c["front"][1]["c6"]), 1e-6)
    assert float(c["inside"][1]["c1"]) >= CFG.w1 * 0.99  # g(0) = 1 when intersecting
    assert float(c["front"][1]["c1"]) < 1.0


def test_analytic_values_of_simple_terms():
    ctx = ob.make_context(Planes.empty(4, jnp.float64), ARM_POINTS, [0.0, 0.0, 1.0, 0.0])
    ee = ARM_POINTS[-1]
    x = jnp.asarray([ee[0] - 0.5, ee[1], ee[2], 0.0])  # 0.5 m behind the EE, looking straight at it
    assert float(ob.c3_visual_target(x, ctx, CFG)) == pytest.approx(0.0, abs=1e-12)
    assert float(ob.c4_distance(x, ctx, CFG)) == pytest.approx((0.5 - 0.3) ** 2)
    assert float(ob.c5_perspective(x, ctx, CFG)) == 0.0  # no planes
    x90 = x.at[3].set(np.pi / 2)
    assert float(ob.c3_visual_target(x90, ctx, CFG)) == pytest.approx((np.pi / 2) ** 2)
    d = np.linalg.norm(np.array(x[:3]) - [0, 0, 1])
    assert float(ob.c8_motion(x, ctx, CFG)) == pytest.approx(d**6)
    assert float(ob.c9_alternate(x, ctx, CFG)) == pytest.approx(1 / (0.1 + d))
    assert float(ob.higher_order_gaussian(jnp.asarray(0.0), 0.1, 3)) == 1.0
    assert float(ob.higher_order_gaussian(jnp.asarray(0.1), 0.1, 3)) == pytest.approx(np.exp(-(0.5**3)))


def test_occlusion_hull_reaches_past_joint_7_by_occlusion_reach():
    """A camera behind the wrist, looking along it at the EE: the rays pass 0.15 m from
    joint 7 (clear of the paper's hull, which ends there) but close to the wrist near the
    EE, which the extended hull covers."""
    j7, ee = np.array([0.0, -0.5, 1.0]), np.array([0.0, 0.5, 1.0])
    arm = np.array([[0, -0.5, -1.0], [0, -0.5, -0.5], [0, -0.5, 0.0], [0, -0.5, 0.2], [0, -0.5, 0.5], j7, ee])
    ctx = ob.make_context(Planes.empty(4, jnp.float64), arm, [0.0, 0.0, 1.0, 0.0])
    drone = np.array([0.3, -1.5, 1.0])  # 2 m behind the EE along the wrist, 0.3 m aside
    x = jnp.asarray([*drone, np.arctan2(ee[1] - drone[1], ee[0] - drone[0])])
    paper = jv.CostParams.paper()
    reach = jv.CostParams.paper(occlusion_reach=0.8)
    np.testing.assert_allclose(ob.occlusion_polyline(ctx, paper)[-1], j7)  # the paper's hull ends at joint 7
    np.testing.assert_allclose(ob.occlusion_polyline(ctx, reach)[-1], j7 + 0.8 * (ee - j7))
    assert float(ob.c7_manipulator_occlusion(x, ctx, paper)) == 0.0
    assert float(ob.c7_manipulator_occlusion(x, ctx, reach)) > 0.0
    # ours: the wrist capsule joint 7 .. flange (occlusion_reach 0.5) lies across the view too
    starts, ends, _ = ob.occluder_capsules(ctx, CFG)
    np.testing.assert_allclose(ends[-2], j7 + 0.5 * (ee - j7))
    assert float(ob.c7_manipulator_occlusion(x, ctx, CFG)) > 0.0


# --------------------------------------------------------------------------- the departures from the paper
PAPER = jv.CostParams.paper()


def _wall_context(ee=(0.0, 0.0, 1.0)):
    wall = jv.Plane("wall", (1.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (2.0, 2.0))
    arm = np.array([[0, 0, 0.0], [0, 0, 0.3], [0, 0, 0.3], [0, 0, 0.6], [0, 0, 0.8], [0, 0, 0.9], list(ee)])
    return ob.make_context(jv.Scene("wall", (wall,)).to_planes(dtype=jnp.float64), arm, [0.0, 0.0, 1.0, 0.0])


@pytest.mark.parametrize("term", ["c1", "c2"])
def test_inside_a_collision_the_gradient_pushes_out(term):
    """The paper's g(d_+) is flat (1) inside a collision; ours adds (d_-/sigma)^2, whose
    gradient points out of the wall (c1) and off the arm (c2)."""
    ctx = _wall_context()
    x = jnp.asarray([0.95, 0.3, 1.0, 0.0]) if term == "c1" else jnp.asarray([0.05, 0.0, 0.7, 0.0])
    f = ob.TERM_FUNCTIONS[term]
    assert float(jnp.linalg.norm(jax.grad(f)(x, ctx, PAPER))) == pytest.approx(0.0, abs=1e-9)
    g = np.asarray(jax.grad(f)(x, ctx, CFG))
    if term == "c1":
        assert g[0] > 1.0  # descending -g moves the drone to -x, out of the wall at x = 1
    else:
        assert np.hypot(g[0], g[1]) > 1.0 and g[0] < 0.0  # off the arm's axis at x = y = 0, toward +x
    # deeper costs more: monotone in the depth
    deeper = x.at[0].add(0.02) if term == "c1" else x.at[0].add(-0.02)
    assert float(f(deeper, ctx, CFG)) > float(f(x, ctx, CFG))


def test_c6_has_no_plateau_when_the_occluding_plane_is_near_the_ee():
    """A panel 5 cm in front of the EE, the drone 1 m behind the panel: the paper's depth
    stops at the EE's 5 cm (no gradient for the drone); ours is the drone's way out."""
    panel = jv.Plane("panel", (0.5, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.6, 0.6))
    arm = np.array([[0, 0, 0.0], [0, 0, 0.3], [0, 0, 0.3], [0, 0, 0.6], [0.2, 0, 0.8], [0.35, 0, 1.0], [0.45, 0, 1.0]])
    ctx = ob.make_context(jv.Scene("p", (panel,)).to_planes(dtype=jnp.float64), arm, [0.0, 0.0, 1.0, 0.0])
    x = jnp.asarray([1.5, 0.05, 1.15, np.pi])
    g_paper = jax.grad(ob.c6_environment_occlusion)(x, ctx, PAPER)
    g_ours = jax.grad(ob.c6_environment_occlusion)(x, ctx, CFG)
    assert float(jnp.linalg.norm(g_paper[:3])) < 1e-9
    assert float(jnp.linalg.norm(g_ours[:3])) > 1e-3
    assert float(ob.c6_environment_occlusion(x, ctx, CFG)) > float(ob.c6_environment_occlusion(x, ctx, PAPER))


def test_c6_a_plane_the_ee_touches_occludes_only_a_drone_behind_it():
    ctx = _wall_context(ee=(0.985, 0.0, 1.0))  # the TCP 5 mm into the wall's 2 cm slab: pressing a button
    front = jnp.asarray([0.4, 0.2, 1.0, 0.0])
    assert float(ob.c6_environment_occlusion(front, ctx, CFG)) == 0.0


def test_cone_c7_grows_monotonically_as_a_link_crosses_the_line_of_sight():
    """Slide a forearm across the line of sight: the cone's c7 rises to one peak on the
    line and falls, with no dip between the paper's rays (whose c7 has one)."""
    ee = np.array([0.0, 0.0, 1.0])
    cone = jv.CostParams(occlusion_model="cone", w7=50.0)
    x = jnp.asarray([-1.0, 0.0, 1.0, 0.0])  # 1 m behind the EE, looking at it along +x
    values = []
    for y in np.linspace(-0.3, 0.3, 121):
        link = np.array([[-0.5, y, 0.0], [-0.5, y, 2.0]])  # a vertical link 0.5 m in front of the camera
        arm = np.array([link[0], link[0], link[0], link[0], link[0], link[1], ee])
        arm[5] = [-0.5, y, 2.0]
        ctx = ob.make_context(Planes.empty(4, jnp.float64), arm, [0.0, 0.0, 1.0, 0.0])
        values.append(float(ob.c7_manipulator_occlusion(x, ctx, cone)))
    v = np.asarray(values)
    peak = int(np.argmax(v))
    assert abs(np.linspace(-0.3, 0.3, 121)[peak]) < 0.01 and v[peak] > 0.5
    assert np.all(np.diff(v[: peak + 1]) >= -1e-12) and np.all(np.diff(v[peak:]) <= 1e-12)
    assert v[0] == 0.0 and v[-1] == 0.0


def test_cone_occluders_use_the_mjcf_radii_and_the_fk_hand_axis():
    """The cone's capsules carry the bundled Panda's collision radii, and the hand lies
    across the fingers (the EE site's y axis from forward kinematics)."""
    import mujoco

    arm = jv.Arm()
    m = arm.mj_model
    radius = {m.geom(i).name: float(m.geom_size[i, 0]) for i in range(m.ngeom)}
    expected = [radius[g] for g in ("link0_geom", "link2_geom", "link3_geom", "link4_geom", "link6_geom", "link7_geom")]
    np.testing.assert_allclose(CFG.link_radii, expected)
    q = np.array([0.3, -0.5, 0.2, -2.0, 0.4, 1.5, 0.9])
    d = mujoco.MjData(m)
    d.qpos[:7] = q
    mujoco.mj_kinematics(m, d)
    hand = d.geom_xmat[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "hand_geom")].reshape(3, 3)
    np.testing.assert_allclose(
        np.asarray(arm.hand_axis(jnp.asarray(q))), hand[:, 1], atol=1e-5
    )  # the MJCF quats have 6 digits
    from jaxview.planner import arm_context
    from jaxview.types import ArmState

    ctx = arm_context(arm, ArmState(joints=jnp.asarray(q)), Planes.empty(4, jnp.float64), jnp.zeros(4))
    starts, ends, radii = ob.occluder_capsules(ctx, CFG)
    np.testing.assert_allclose(np.asarray(radii), [*expected, CFG.hand_radius])
    np.testing.assert_allclose(
        np.asarray(ends[-1] - starts[-1]), 2 * CFG.hand_half_width * hand[:, 1], atol=1e-5
    )  # the MJCF quats have 6 digits


@pytest.mark.parametrize("term", ["c1", "c2", "c6", "c7"])
def test_paper_and_cone_forms_match_central_differences(term, panel_scene, rng):
    ctx = context(panel_scene)
    for cfg in (PAPER, jv.CostParams(occlusion_model="cone", w7=50.0)):
        f = jax.jit(lambda x, cfg=cfg: ob.TERM_FUNCTIONS[term](x, ctx, cfg))
        g = jax.jit(jax.grad(lambda x, cfg=cfg: ob.TERM_FUNCTIONS[term](x, ctx, cfg)))
        h, checked = 1e-6, 0
        for x in random_states(rng, 15):
            x = jnp.asarray(x)
            fwd = np.array([(f(x + h * e) - f(x)) / h for e in jnp.eye(4)])
            bwd = np.array([(f(x) - f(x - h * e)) / h for e in jnp.eye(4)])
            fd = (fwd + bwd) / 2
            if np.max(np.abs(fwd - bwd)) > 1e-3 * (1 + np.max(np.abs(fd))):
                continue  # within h of a kink
            np.testing.assert_allclose(np.asarray(g(x)), fd, rtol=1e-4, atol=1e-6 * (1 + np.max(np.abs(fd))))
            checked += 1
        assert checked >= 10


def test_objective_choices_are_validated():
    with pytest.raises(ValueError, match="objectives"):
        jv.Config(objectives="mine")
    with pytest.raises(ValueError, match="occlusion_model"):
        jv.Config.from_dict({"cost": {"occlusion_model": "voxels"}})
    assert jv.Config.from_dict({"cost": {"objectives": "paper"}}).cost.objectives == "paper"
