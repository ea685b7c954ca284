"""The paper's objectives c1..c9, one function per term, and their weighted sum.

Every term takes ``(x, ctx, cfg)``: the drone state ``x = [x, y, z, yaw]``
(m, rad), a `Context` (planes, arm keypoints, current pose) and a `Config`.
All are pure, differentiable, jit- and vmap-able.

Distances come from `jaxview.geometry`: for c1 and c2 the exact Euclidean
distance when apart and minus the exact penetration depth when overlapping, for the
``exact_planes`` slabs and ``exact_segments`` arm segments nearest by their SAT lower
bound (`geometry.refine_nearest`: exact for every pair closer than the next bound, the
bound beyond, where g has vanished); c6 and c7 from the viewing hull's rays.
Terms follow the paper's equations:

    c1 = sum_k g(d_dr->pl_k)_+          c2 = g(d_dr->mc)_+
    c3 = theta_alpha^2                  c4 = (d_dr->ee - f_fov d_ee->cp - d_min)^2
    c5 = (theta_beta - theta_ref)^2     c6 = sum_k ((d_vh->pl_k)_-)^2
    c7 = ((d_vh->mo)_-)^2               c8 = d_c->new^6
    c9 = 1 / (eps + d_c->new)

and our extension fov = ((|azimuth| - m h_h)_+)^2 + ((|elevation| - m h_v)_+)^2 of
the EE in the camera image (h: half fields of view, m: margin), weight w_fov;
with g(x) = exp(-(x^2 / (2 sigma^2))^P) and (.)_+ read as "of the distance
clamped at zero", so an intersecting hull costs g(0) = 1 per plane (the
reference implementation's ncollide distance is zero when intersecting).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxview import geometry as geo
from jaxview.camera import camera_coordinates, camera_direction, camera_position
from jaxview.config import Config, CostParams
from jaxview.types import Context, make_context

__all__ = ["Context", "make_context", "TERMS", "TERM_FUNCTIONS", "cost_terms", "weighted_cost", "total_cost"]

TERMS = (*(f"c{i}" for i in range(1, 10)), "fov")
VIEW_COLLISION_TERMS = ("c1", "c2", "c3", "c4", "c5", "c6", "c7", "fov")
LOCAL_TERMS = (*VIEW_COLLISION_TERMS, "c8")
GLOBAL_TERMS = (*VIEW_COLLISION_TERMS, "c9")


# --------------------------------------------------------------------------- building blocks
def higher_order_gaussian(x: jax.Array, sigma: float, P: int) -> jax.Array:
    """g(x) = exp(-(x^2 / (2 sigma^2))^P)."""
    return jnp.exp(-((x * x / (2.0 * sigma * sigma)) ** P))


def collision_half_extents(cfg: CostParams, dtype=jnp.float32) -> jax.Array:
    """Half-extents (m) of the drone collision cuboid inflated by Delta-p."""
    return jnp.asarray(cfg.drone_half_size, dtype) + jnp.asarray(cfg.dp, dtype)


def d_dr_pl(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """(C,) distance drone collision hull -> each plane slab (m): exact when apart,
    minus the exact penetration depth when intersecting, for the ``exact_planes`` nearest
    slabs by SAT bound; for the others (farther than the next bound) their SAT lower bound."""
    return geo.signed_box_planes_distance(
        x[:3], collision_half_extents(cfg, x.dtype), ctx.planes, nearest=cfg.exact_planes, pick=cfg.exact_pick
    )


def d_dr_mc(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """Distance drone collision hull -> manipulator collision hull (m): the polyline's
    capsules of radius ``robot_width``; exact when apart, minus the depth inside (the
    ``exact_segments`` segments nearest by SAT bound exact, as in `d_dr_pl`)."""
    half = collision_half_extents(cfg, x.dtype)
    seg = geo.signed_polyline_box_distance(
        ctx.collision_polyline, x[:3], half, nearest=cfg.exact_segments, pick=cfg.exact_pick
    )
    return jnp.min(seg) - cfg.robot_width


def penetration_penalty(d: jax.Array, sigma: float) -> jax.Array:
    """(d_-/sigma)^2: zero apart, growing with the depth d < 0 (m) of a collision, so
    that the optimiser is pushed out of it (g alone is flat, 1, inside)."""
    return (jnp.minimum(d, 0.0) / sigma) ** 2


def d_dr_ee(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """Distance drone centre -> end effector (m)."""
    return geo.safe_norm(ctx.ee - x[:3])


def d_ee_cp(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """Distance end effector -> closest point on the nearest plane (m); 0 without planes."""
    return geo.closest_plane_point(ctx.ee, ctx.planes)[1]


def viewing_hull(x, ctx: Context, cfg: CostParams):
    """(camera centre, half-extents Delta-p, apex = EE) of the viewing hull."""
    return camera_position(x, cfg.camera.offset), jnp.asarray(cfg.dp, x.dtype), ctx.ee


def d_vh_pl(x, ctx: Context, cfg: CostParams, penetration=geo.rays_planes_penetration) -> jax.Array:
    """(C,) viewing hull -> each plane: minus the depth the plane cuts the hull (m, <= 0).

    Only its negative part enters c6, so this is the penetration side of the
    signed distance, from the hull's spanning rays (``penetration``: by default
    `geometry.rays_planes_penetration`; the cost maps compute the same depths in
    `batched.c6_environment_occlusion`)."""
    cam, half, apex = viewing_hull(x, ctx, cfg)
    origins = geo.viewing_ray_origins(cam, half)
    return -penetration(origins, apex, ctx.planes, drone_side=cfg.objectives != "paper")


def occlusion_polyline(ctx: Context, cfg: CostParams) -> jax.Array:
    """(K, 3) the arm's occlusion hull axis: the polyline base .. joint 7, extended a
    fraction ``occlusion_reach`` of the way from joint 7 towards the EE (the wrist link
    and flange occlude the gripper too; 0 reproduces the paper's hull, which ends at
    joint 7). It stops short of the EE, which must not occlude itself."""
    pts = ctx.arm_points
    reach = pts[-2] + cfg.occlusion_reach * (pts[-1] - pts[-2])
    return jnp.concatenate([pts[:-1], reach[None]])


def occluder_capsules(ctx: Context, cfg: CostParams) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The arm's occlusion hull as capsules: (starts (M, 3), ends (M, 3), radii (M,)) m.

    The polyline segments base .. joint 7, then joint 7 .. flange (``occlusion_reach``
    of the way to the EE), each with its ``link_radii`` entry (``robot_width`` for all
    when the arm's polyline has another length), then the hand: across the fingers'
    opening direction ``ctx.hand_axis``, +-``hand_half_width`` around the hand's
    centre `hand_centre`, radius ``hand_radius``; without a hand axis (an arm given
    as keypoints), its core on the gripper axis, flange .. hand centre. Every capsule
    stops short of the EE, which must not occlude itself."""
    pts = ctx.arm_points
    j7, ee = pts[-2], pts[-1]
    flange = j7 + cfg.occlusion_reach * (ee - j7)
    starts = jnp.concatenate([pts[:-2], j7[None]])
    ends = jnp.concatenate([pts[1:-1], flange[None]])
    n = starts.shape[0]
    link_r = cfg.link_radii if len(cfg.link_radii) == n else (cfg.robot_width,) * n
    hand = hand_centre(ctx, cfg)
    if ctx.hand_axis is None:
        h0, h1 = flange, hand
    else:
        h0, h1 = hand - cfg.hand_half_width * ctx.hand_axis, hand + cfg.hand_half_width * ctx.hand_axis
    radii = jnp.concatenate([jnp.asarray(link_r, pts.dtype), jnp.asarray([cfg.hand_radius], pts.dtype)])
    return jnp.concatenate([starts, h0[None]]), jnp.concatenate([ends, h1[None]]), radii


def hand_centre(ctx: Context, cfg: CostParams) -> jax.Array:
    """(3,) the hand's centre (m): ``hand_reach`` of the way from joint 7 to the EE."""
    j7, ee = ctx.arm_points[-2], ctx.arm_points[-1]
    return j7 + cfg.hand_reach * (ee - j7)


def viewing_cone_radius(cfg: CostParams, dtype=jnp.float32) -> jax.Array:
    """Radius (m) at the camera of the cone that stands for the viewing hull: |Delta-p|,
    the half-diagonal of the Delta-p cuboid; the cone narrows linearly to the EE."""
    return geo.safe_norm(jnp.asarray(cfg.dp, dtype))


def occlusion_depths(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """(M,) how deep (m) each occluder capsule (`occluder_capsules`) enters the viewing
    cone (camera -> EE), counted from ``occlusion_margin`` before contact (negative: clear).

    Depth r + m + rho(s) - dist at the closest points of the cone's axis (parameter s)
    and the capsule's axis: grows monotonically as a link slides toward the line of
    sight and peaks on it, with no minima between rays (the paper's hull is sampled by
    rays, and a link between two of them looks less occluding)."""
    return _cone_depths(x, ctx, cfg, occluder_capsules(ctx, cfg))


def _cone_depths(x, ctx: Context, cfg: CostParams, capsules) -> jax.Array:
    cam = camera_position(x, cfg.camera.offset)
    starts, ends, radii = capsules
    s, _, dist = geo.segments_closest(cam, ctx.ee, starts, ends)
    rho = viewing_cone_radius(cfg, x.dtype) * (1.0 - s)
    return radii + cfg.occlusion_margin + rho - dist


def c7_cone(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """The monotone arm-occlusion term (``occlusion_model: cone``), unweighted: the sum
    over the occluder capsules of (depth_+ / full depth)^2, where the full depth
    r + m + rho_0 is a link lying on the line of sight at the camera, so a link fully
    across the view costs about 1 whatever its radius."""
    capsules = occluder_capsules(ctx, cfg)
    full = jnp.maximum(capsules[2] + cfg.occlusion_margin + viewing_cone_radius(cfg, x.dtype), 1e-3)
    return jnp.sum((jnp.maximum(_cone_depths(x, ctx, cfg, capsules), 0.0) / full) ** 2)


def d_vh_mo(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """Distance viewing hull -> manipulator occlusion hull (m), the paper's: the rays'
    distance to the occlusion polyline minus the robot width."""
    cam, half, apex = viewing_hull(x, ctx, cfg)
    return (
        geo.rays_polyline_distance(geo.viewing_ray_origins(cam, half), apex, occlusion_polyline(ctx, cfg))
        - cfg.robot_width
    )


def d_c_new(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """Distance current drone position -> proposed position (m)."""
    return geo.safe_norm(x[:3] - ctx.current[:3])


def theta_alpha(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """Angle (rad) between the camera direction and the vector drone -> EE."""
    return geo.angle_between(camera_direction(x[3]), ctx.ee - x[:3])


def theta_beta(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """Angle (rad) between EE -> closest plane point and EE -> drone projected to EE height."""
    cp = geo.closest_plane_point(ctx.ee, ctx.planes)[0]
    drone_at_ee_height = jnp.stack([x[0], x[1], ctx.ee[2]])
    return geo.angle_between(cp - ctx.ee, drone_at_ee_height - ctx.ee)


# --------------------------------------------------------------------------- the nine terms
def collision_cost(d: jax.Array, cfg: CostParams) -> jax.Array:
    """g(d_+), plus the penetration penalty inside a collision unless the paper's."""
    g = higher_order_gaussian(jnp.maximum(d, 0.0), cfg.sigma, cfg.P)
    return g if cfg.objectives == "paper" else g + penetration_penalty(d, cfg.sigma)


def c1_environment_collision(x, ctx: Context, cfg: CostParams) -> jax.Array:
    return jnp.sum(jnp.where(ctx.planes.mask, collision_cost(d_dr_pl(x, ctx, cfg), cfg), 0.0))


def c2_manipulator_collision(x, ctx: Context, cfg: CostParams) -> jax.Array:
    return collision_cost(d_dr_mc(x, ctx, cfg), cfg)


def c3_visual_target(x, ctx: Context, cfg: CostParams) -> jax.Array:
    return theta_alpha(x, ctx, cfg) ** 2


def c4_distance(x, ctx: Context, cfg: CostParams) -> jax.Array:
    return (d_dr_ee(x, ctx, cfg) - cfg.f_fov * d_ee_cp(x, ctx, cfg) - cfg.d_min) ** 2


def c5_perspective(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """Zero without planes: there is no surface to give perspective on."""
    has_planes = jnp.any(ctx.planes.mask)
    return jnp.where(has_planes, (theta_beta(x, ctx, cfg) - cfg.theta_ref) ** 2, 0.0)


def c6_environment_occlusion(x, ctx: Context, cfg: CostParams, penetration=geo.rays_planes_penetration) -> jax.Array:
    d = jnp.minimum(d_vh_pl(x, ctx, cfg, penetration), 0.0)
    return jnp.sum(jnp.where(ctx.planes.mask, d * d, 0.0))


def c7_manipulator_occlusion(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """((d_vh->mo)_-)^2, the paper's form, on the occlusion polyline to ``occlusion_reach``
    (at most robot_width^2 once a ray touches the arm, hence our w7 = 2000); with
    ``occlusion_model: cone``, `c7_cone` instead (give it w7 of about 50)."""
    if cfg.occlusion_model == "cone" and cfg.objectives != "paper":
        return c7_cone(x, ctx, cfg)
    return jnp.minimum(d_vh_mo(x, ctx, cfg), 0.0) ** 2


def c8_motion(x, ctx: Context, cfg: CostParams) -> jax.Array:
    return d_c_new(x, ctx, cfg) ** 6


def c9_alternate(x, ctx: Context, cfg: CostParams) -> jax.Array:
    return 1.0 / (cfg.eps + d_c_new(x, ctx, cfg))


def fov_field_of_view(x, ctx: Context, cfg: CostParams) -> jax.Array:
    """How far (rad, squared) the EE lies outside the margin of the camera's field of view."""
    forward, left, up = camera_coordinates(x, ctx.ee, cfg.camera.offset)
    azimuth = jnp.abs(geo.safe_atan2(left, forward))
    elevation = jnp.abs(geo.safe_atan2(up, forward))
    half_h, half_v = cfg.camera.half_fov()
    return (
        jnp.maximum(azimuth - cfg.fov_margin * half_h, 0.0) ** 2
        + jnp.maximum(elevation - cfg.fov_margin * half_v, 0.0) ** 2
    )


TERM_FUNCTIONS = {
    "c1": c1_environment_collision,
    "c2": c2_manipulator_collision,
    "c3": c3_visual_target,
    "c4": c4_distance,
    "c5": c5_perspective,
    "c6": c6_environment_occlusion,
    "c7": c7_manipulator_occlusion,
    "c8": c8_motion,
    "c9": c9_alternate,
    "fov": fov_field_of_view,
}


def cost_terms(
    x, ctx: Context, cfg: CostParams | Config, terms: tuple[str, ...] = TERMS, functions=TERM_FUNCTIONS
) -> dict[str, jax.Array]:
    """Unweighted values of the requested terms (``cfg``: the `CostParams`, or a whole `Config`;
    ``functions``: each term's function, by default `TERM_FUNCTIONS`)."""
    cfg = cfg.cost if isinstance(cfg, Config) else cfg
    return {name: functions[name](x, ctx, cfg) for name in terms}


def weighted_cost(
    x, ctx: Context, cfg: CostParams | Config, terms: tuple[str, ...] = LOCAL_TERMS, functions=TERM_FUNCTIONS
):
    """Total sum_i w_i c_i over ``terms`` and the per-term weighted breakdown."""
    cfg = cfg.cost if isinstance(cfg, Config) else cfg
    raw = cost_terms(x, ctx, cfg, terms, functions)
    weights = cfg.weights()
    breakdown = {name: weights[name] * value for name, value in raw.items()}
    total = sum(breakdown.values())
    return total, breakdown


def total_cost(
    x, ctx: Context, cfg: CostParams | Config, terms: tuple[str, ...] = LOCAL_TERMS, functions=TERM_FUNCTIONS
) -> jax.Array:
    """The weighted sum alone (what the solvers minimise)."""
    return weighted_cost(x, ctx, cfg, terms, functions)[0]
