"""The collision distance terms d_dr->pl (c1) and d_dr->mc (c2) against MuJoCo's own
`mj_geomDistance` on 1000 random drone/arm configurations of the bundled scene: the exact
distances for every pair, and the terms' nearest-K refinement where it is exact."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import jaxview as jv
from jaxview import bundled
from jaxview import objectives as ob
from jaxview.planner import arm_context
from jaxview.types import ArmState

N = 1000
DIST_MAX = 0.5  # m: the terms matter within a few sigma (0.1 m); farther pairs are skipped


def world_xml(scene, half, n_segments: int, radius: float) -> str:
    """The scene's plane slabs, a drone box of half-extents ``half`` and one capsule per arm
    segment (placed per configuration), as MuJoCo geoms."""
    geoms = [
        f'<body name="drone" mocap="true"><geom name="drone" type="box" size="{half[0]} {half[1]} {half[2]}"/></body>'
    ]
    for i, p in enumerate(scene.planes):
        v = np.cross(p.normal, p.u)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.stack([p.u, v, p.normal], axis=1).ravel())
        size = f"{p.size[0] / 2} {p.size[1] / 2} {p.thickness / 2}"
        pos = " ".join(map(str, p.center))
        geoms.append(f'<geom name="plane{i}" type="box" size="{size}" pos="{pos}" quat="{" ".join(map(str, quat))}"/>')
    for i in range(n_segments):
        geoms.append(
            f'<body name="seg{i}" mocap="true"><geom name="seg{i}" type="capsule" size="{radius} 0.1"/></body>'
        )
    return "<mujoco><worldbody>" + "".join(geoms) + "</worldbody></mujoco>"


def place_capsule(m, d, gid, p, q):
    """Put capsule geom ``gid`` (on a mocap body, capsule axis z) along the segment p -> q."""
    mocap = m.body_mocapid[m.geom_bodyid[gid]]
    d.mocap_pos[mocap] = (p + q) / 2
    half_len = max(np.linalg.norm(q - p) / 2, 1e-6)
    m.geom_size[gid, 1] = half_len
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, (q - p) / (2 * half_len))
    d.mocap_quat[mocap] = quat


def test_distance_terms_match_mj_geom_distance_on_1000_configurations():
    scene = jv.load_scene(bundled.data_dir("scenes") / "panel_workspace.yaml")
    cfg = jv.Config().cost
    arm = jv.Arm()
    rng = np.random.default_rng(7)
    half = np.asarray(ob.collision_half_extents(cfg, jnp.float64))
    planes = scene.to_planes(dtype=jnp.float64)
    qs = rng.uniform(arm.q_min, arm.q_max, (N, 7))
    drones = np.concatenate([rng.uniform([-1.5, -1.5, 0.2], [1.5, 1.5, 1.8], (N, 3)), np.zeros((N, 1))], axis=1)

    every = dataclasses.replace(cfg, exact_planes=64, exact_segments=64)  # every pair exact

    @jax.jit
    def ours(x, q):
        ctx = arm_context(arm, ArmState(joints=q), planes, x)
        c12 = [ob.c1_environment_collision(x, ctx, c) + ob.c2_manipulator_collision(x, ctx, c) for c in (every, cfg)]
        return ob.d_dr_pl(x, ctx, every), ob.d_dr_mc(x, ctx, every), ctx.arm_points, ob.d_dr_pl(x, ctx, cfg), c12

    d_pl, d_mc, pts, d_near, c12 = jax.vmap(ours)(jnp.asarray(drones, jnp.float64), jnp.asarray(qs, jnp.float64))
    d_pl, d_mc, pts, d_near = (np.asarray(a) for a in (d_pl, d_mc, pts, d_near))
    n_seg = pts.shape[1] - 1
    m = mujoco.MjModel.from_xml_string(world_xml(scene, half, n_seg, cfg.robot_width))
    d = mujoco.MjData(m)
    fromto = np.zeros(6)
    plane_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"plane{i}") for i in range(len(scene.planes))]
    seg_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"seg{i}") for i in range(n_seg)]
    drone = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "drone")
    compared = {"planes": 0, "arm": 0, "certified": 0}
    for k in range(N):
        d.mocap_pos[m.body_mocapid[m.geom_bodyid[drone]]] = drones[k, :3]
        for i, gid in enumerate(seg_ids):
            place_capsule(m, d, gid, pts[k, i], pts[k, i + 1])
        mujoco.mj_kinematics(m, d)
        for i, gid in enumerate(plane_ids):
            ref = mujoco.mj_geomDistance(m, d, drone, gid, DIST_MAX, fromto)
            if 1e-4 < ref < DIST_MAX:
                assert abs(d_pl[k, i] - ref) <= 0.05 * ref, (k, i, d_pl[k, i], ref)
                compared["planes"] += 1
                # the terms' refinement: a lower bound, exact for the cfg.exact_planes nearest by SAT
                assert d_near[k, i] <= ref * 1.0001 + 1e-9, (k, i, d_near[k, i], ref)
                exact_here = ref <= np.sort(d_near[k])[cfg.exact_planes]  # no other plane is closer
                if exact_here:
                    assert abs(d_near[k, i] - ref) <= 0.05 * ref, (k, i, d_near[k, i], ref)
                compared["certified"] += bool(exact_here)
        ref_arm = min(mujoco.mj_geomDistance(m, d, drone, gid, DIST_MAX, fromto) for gid in seg_ids)
        if 1e-4 < ref_arm < DIST_MAX:
            assert abs(d_mc[k] - ref_arm) <= 0.05 * ref_arm, (k, d_mc[k], ref_arm)
            compared["arm"] += 1
        elif ref_arm < 0:
            assert d_mc[k] < 1e-6  # both call it a collision
    assert compared["planes"] > 300 and compared["arm"] > 100 and compared["certified"] > 300, compared
    # the collision terms c1 + c2 on the refined distances against every pair exact: the same
    # wherever few planes crowd the drone (random poses in this cluttered scene: nearly all)
    exact, refined = (np.asarray(c) for c in c12)
    assert np.all(refined >= exact - 1e-9)  # lower-bound distances: never a cheaper collision
    same = np.abs(refined - exact) <= 0.01 * exact + 1e-6
    assert same.mean() >= 0.97, same.mean()
