"""Pure geometric queries in JAX: shapes, support intervals and SAT distances.

Every convex shape here is described by its *support interval* on an axis:
the [lo, hi] range of its projection. The separating-axis theorem (SAT) then
gives a signed separation for a pair of shapes and a candidate axis set:

    sat(A, B) = max over axes a of  max(lo_B(a) - hi_A(a), lo_A(a) - hi_B(a))

With a *complete* candidate set (face normals of both shapes and cross
products of their edge directions, which is what each query below uses):

* the sign is exact: sat > 0 iff the shapes are disjoint;
* when they overlap, -sat is the exact penetration depth (minimum
  translation distance), because every axis bounds it from above and the
  optimal one is in the set;
* when they are disjoint, sat is a lower bound on the Euclidean distance
  (projections are 1-Lipschitz), equal to it when the closest features are
  face-vertex, face-face or edge-edge, and at worst 1/sqrt(3) of it for
  vertex-vertex closest features (tests bound this against scipy).

The value is continuous and piecewise smooth in the shapes' poses (a max of
smooth functions), so gradients exist almost everywhere and are finite
everywhere; degenerate axes (zero cross products) are masked out.

Shapes (world frame, metres):
* drone collision cuboid: axis-aligned box, centre = drone position,
  half-extents = drone half-size + Delta-p (yaw-invariant, as the reference);
* viewing hull: convex hull of the axis-aligned Delta-p cuboid centred on the
  camera and the end-effector point;
* plane: rectangle thickened to a slab (oriented box);
* arm: polyline segments; its radius (robot width) is subtracted by callers.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxview.types import Planes

TINY = 1e-20
AXIS_EPS = 1e-9  # squared norm below which a candidate axis is degenerate
NEG = -1e6  # separation given to a masked axis (never wins the max)
EE_CONTACT = 0.02  # m: an EE this close to a plane's surface touches it (c6)
TIE_TOL = 1e-6  # relative size of an edge-cross axis component treated as zero (box_slabs_distance)

_EYE = np.eye(3)
_CORNER_SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # (8, 3)


def _edge_table() -> tuple[np.ndarray, np.ndarray]:
    """The 12 cuboid edges as (direction e_k, offset of the edge line from the centre in units of half)."""
    dirs, offsets = [], []
    for k in range(3):
        others = [i for i in range(3) if i != k]
        for s1, s2 in itertools.product((-1.0, 1.0), repeat=2):
            o = np.zeros(3)
            o[others[0]], o[others[1]] = s1, s2
            dirs.append(_EYE[k])
            offsets.append(o)
    return np.array(dirs), np.array(offsets)


_EDGE_DIRS, _EDGE_OFFSETS = _edge_table()


# --------------------------------------------------------------------------- safe primitives
def safe_norm(x: jax.Array, axis: int = -1, keepdims: bool = False) -> jax.Array:
    """Euclidean norm with a zero (not NaN) gradient at the origin."""
    return safe_sqrt(jnp.sum(x * x, axis=axis, keepdims=keepdims))


def safe_sqrt(sq: jax.Array) -> jax.Array:
    """sqrt of a squared norm, 0 with a zero (not NaN) gradient at 0."""
    ok = sq > TINY
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def safe_atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """atan2 that returns 0 with finite gradients at (0, 0)."""
    ok = (x * x + y * y) > TINY
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


def angle_between(a: jax.Array, b: jax.Array) -> jax.Array:
    """Unsigned angle (rad, in [0, pi]) between vectors; 0 if either is zero."""
    return safe_atan2(safe_norm(cross3(a, b)), dot3(a, b))


def dot3(a: jax.Array, b: jax.Array) -> jax.Array:
    """Dot product over the last axis (size 3) as plain elementwise math, which
    XLA fuses into one loop instead of many tiny matrix products."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def cross3(a: jax.Array, b: jax.Array) -> jax.Array:
    """Cross product over the last axis, elementwise (broadcasting)."""
    return jnp.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def components(a: jax.Array) -> list[jax.Array]:
    """[a[..., 0], a[..., 1], a[..., 2]]: a vector as its x, y, z arrays (the component form
    of the `*_components` functions, whose broadcast axes are then the innermost ones)."""
    return [a[..., i] for i in range(3)]


def vdot(a: list, b: list) -> jax.Array:
    """`dot3` of vectors in component form."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def vcross(a: list, b: list) -> list:
    """`cross3` of vectors in component form."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def normalize_axes(axes: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Unit axes (M, 3) and a validity mask (M,) that drops degenerate ones."""
    sq = dot3(axes, axes)[..., None]
    ok = sq > AXIS_EPS
    unit = axes / jnp.sqrt(jnp.where(ok, sq, 1.0))
    return jnp.where(ok, unit, 0.0), ok[:, 0]


# --------------------------------------------------------------------------- shapes
def cuboid_corners(center: jax.Array, half: jax.Array) -> jax.Array:
    """(8, 3) corners of an axis-aligned cuboid."""
    return center + jnp.asarray(_CORNER_SIGNS, center.dtype) * half


# --------------------------------------------------------------------------- support intervals
def aabb_interval(center: jax.Array, half: jax.Array, axes: jax.Array) -> tuple[jax.Array, jax.Array]:
    c = dot3(axes, center)
    r = dot3(jnp.abs(axes), half)
    return c - r, c + r


def slab_interval(center, u, v, n, half_size, half_thickness, axes):
    """Projection of a plane slab (oriented box) on each axis."""
    c = dot3(axes, center)
    r = (
        jnp.abs(dot3(axes, u)) * half_size[0]
        + jnp.abs(dot3(axes, v)) * half_size[1]
        + jnp.abs(dot3(axes, n)) * half_thickness
    )
    return c - r, c + r


def hull_interval(cam: jax.Array, half: jax.Array, apex: jax.Array, axes: jax.Array):
    """Projection of conv(cuboid(cam, half) U {apex}) on each axis."""
    lo, hi = aabb_interval(cam, half, axes)
    e = dot3(axes, apex)
    return jnp.minimum(lo, e), jnp.maximum(hi, e)


def segment_interval(p: jax.Array, q: jax.Array, axes: jax.Array):
    a, b = dot3(axes, p), dot3(axes, q)
    return jnp.minimum(a, b), jnp.maximum(a, b)


def sat_separation(interval_a, interval_b, valid: jax.Array) -> jax.Array:
    """Signed separation (m) of two convex sets from their intervals on valid axes."""
    lo_a, hi_a = interval_a
    lo_b, hi_b = interval_b
    gap = jnp.maximum(lo_b - hi_a, lo_a - hi_b)
    return jnp.max(jnp.where(valid, gap, NEG))


# --------------------------------------------------------------------------- axis sets
def _crosses(a: jax.Array, b: jax.Array) -> jax.Array:
    """All pairwise cross products a_i x b_j, flattened to (|a||b|, 3)."""
    return cross3(a[:, None, :], b[None, :, :]).reshape(-1, 3)


def hull_face_normals(cam: jax.Array, half: jax.Array, apex: jax.Array) -> jax.Array:
    """Candidate face normals of the viewing hull: the cuboid's 3 and the 12
    triangles spanned by each cuboid edge and the apex (unnormalised)."""
    edge_points = cam + jnp.asarray(_EDGE_OFFSETS, cam.dtype) * half
    return jnp.concatenate(
        [jnp.asarray(_EYE, cam.dtype), cross3(jnp.asarray(_EDGE_DIRS, cam.dtype), edge_points - apex)]
    )


def hull_edge_directions(cam: jax.Array, half: jax.Array, apex: jax.Array) -> jax.Array:
    """Edge directions of the viewing hull: the cuboid's 3 and the 8 corner-to-apex rays."""
    return jnp.concatenate([jnp.asarray(_EYE, cam.dtype), cuboid_corners(cam, half) - apex])


# --------------------------------------------------------------------------- distances
def segment_box_separation(p, q, center, half) -> jax.Array:
    """SAT separation (m) between segment [p, q] and an axis-aligned box (6 axes)."""
    eye = jnp.asarray(_EYE, center.dtype)
    axes, ok = normalize_axes(jnp.concatenate([eye, cross3(q - p, eye)]))
    return sat_separation(segment_interval(p, q, axes), aabb_interval(center, half, axes), ok)


def hull_slab_separation(cam, half, apex, slab_center, u, v, n, half_size, half_thickness) -> jax.Array:
    """SAT separation (m) between the viewing hull and a plane slab (51 axes)."""
    slab_axes = jnp.stack([u, v, n])
    raw = jnp.concatenate(
        [hull_face_normals(cam, half, apex), slab_axes, _crosses(hull_edge_directions(cam, half, apex), slab_axes)]
    )
    axes, ok = normalize_axes(raw)
    return sat_separation(
        hull_interval(cam, half, apex, axes), slab_interval(slab_center, u, v, n, half_size, half_thickness, axes), ok
    )


# --------------------------------------------------------------------------- viewing rays (hot path)
def viewing_ray_origins(cam: jax.Array, half: jax.Array) -> jax.Array:
    """(9, 3) origins of the rays that span the viewing hull: the 8 corners of
    the Delta-p cuboid and the camera centre; every ray ends at the apex (EE)."""
    return jnp.concatenate([cuboid_corners(cam, half), cam[None, :]])


def relative_projection(points: jax.Array, axes: jax.Array, centers: jax.Array) -> jax.Array:
    """(R, C): (points_r - centers_c) . axes_c, for points (R, 3) and per-plane axes and
    centres (C, 3), written per component so that no (R, C, 3) difference is formed: its
    gradient was the costliest part of c6 under vmap (measured 2x on the whole term)."""
    per_point = points[:, None, 0] * axes[None, :, 0] + points[:, None, 1] * axes[None, :, 1]
    return per_point + points[:, None, 2] * axes[None, :, 2] - dot3(centers, axes)[None, :]


SMALL_BLOCK = (8, 16)  # rays x planes per block of `rays_planes_penetration`: 128 float32, 512 bytes


def rays_planes_penetration(origins: jax.Array, apex: jax.Array, planes: Planes, drone_side: bool = False) -> jax.Array:
    """(C,) how deep each plane cuts the viewing hull (m, >= 0), from its rays
    (`ray_block_penetration`), computed in blocks of at most `SMALL_BLOCK` rays x planes.

    Why blocks: XLA:CPU runs a compiled loop's kernels one after another on the calling
    thread when every buffer is at most 512 bytes, and hands each kernel to its thread pool
    otherwise; the 9 rays x 16 planes of the viewing hull (576 bytes) were the only larger
    buffers in the local step, which then cost 0.93-1.06 ms and 1.4 ms of CPU a step
    against 0.58-0.65 ms and 0.67 ms in blocks (jaxlib 0.10.2; README, "Performance").
    The same values: the blocks' maxima over rays, concatenated over planes."""
    n_rays, n_planes = SMALL_BLOCK
    columns = []
    for j in range(0, planes.center.shape[0], n_planes):
        block = jax.tree_util.tree_map(lambda a, j=j: a[j : j + n_planes], planes)
        depth = None
        for i in range(0, origins.shape[0], n_rays):
            d = ray_block_penetration(origins[i : i + n_rays], apex, block, drone_side)
            depth = d if depth is None else jnp.maximum(depth, d)
        columns.append(depth)
    return columns[0] if len(columns) == 1 else jnp.concatenate(columns)


def ray_block_penetration(origins: jax.Array, apex: jax.Array, planes: Planes, drone_side: bool = False) -> jax.Array:
    """(C,) how deep each plane cuts the viewing hull (m, >= 0), from its rays, in one block:
    the largest of `ray_block_depths` over the rays."""
    return jnp.max(ray_block_depths(origins, apex, planes, drone_side), axis=0)


def ray_block_depths(origins: jax.Array, apex: jax.Array, planes: Planes, drone_side: bool = False) -> jax.Array:
    """(R, C) how deep each plane cuts each ray origin -> apex (m, >= 0).

    For each ray (origin -> apex) and plane rectangle (mid-surface) this is
    the exact minimum translation that separates them: the ray stops touching
    the rectangle when an end crosses the plane (distance |h| of the nearer
    end) or when the pierce point leaves through an edge; moving the ray by w
    moves the pierce point by w projected along the ray, so leaving through
    the u-edges takes (a - |p_u|) |n.d| / sqrt((n.d)^2 + (u.d)^2), likewise v.
    A plane's value for the hull is the largest over the rays (`ray_block_penetration`).

    Relation to the exact penetration depth of the hull into the slab: every
    ray lies in the hull, the rectangle in the slab, and penetration depth is
    monotone under inclusion, so this is a lower bound; it is zero only if
    no ray pierces the rectangle, which for a hull cut by the plane misses
    only a rectangle corner poking between the rays (tests measure how deep
    such a miss can be). Continuous and piecewise smooth; elementwise math
    over (rays x planes), the hot path of c6.

    ``drone_side``: count only the ways out that move the ray's origin (the
    drone): its end crossing the plane (|h| of the origin) or the pierce point
    leaving through an edge, not the apex end crossing it. The apex (the EE) does
    not move with the drone, so with the plane closer to the EE than to the
    drone the plain depth is |h| of the EE, a plateau with zero gradient. A plane
    the EE touches (within its half-thickness + ``EE_CONTACT``: a button the
    gripper presses) then occludes only a drone behind it.
    """
    e = apex[None, :] - planes.center  # (C, 3)
    n, u, v = planes.normal, planes.u, planes.v
    h_o, u_o, v_o = (relative_projection(origins, ax, planes.center) for ax in (n, u, v))  # (R, C)
    h_e, u_e, v_e = dot3(e, n), dot3(e, u), dot3(e, v)  # (C,)
    crosses = h_o * h_e < 0.0
    if drone_side:  # the EE within the slab or just in front of it: the plane it works on
        touching = (h_e >= -planes.half_thickness) & (h_e <= planes.half_thickness + EE_CONTACT)
        crosses = jnp.where(touching, h_o < 0.0, crosses)
    nd, ud, vd = h_e - h_o, u_e - u_o, v_e - v_o  # ray direction in plane coordinates
    crosses = crosses & (nd != 0.0)
    t = h_o / jnp.where(crosses, -nd, 1.0)
    in_u = planes.half_size[:, 0] - jnp.abs(u_o + t * ud)
    in_v = planes.half_size[:, 1] - jnp.abs(v_o + t * vd)
    exit_u = in_u * jnp.abs(nd) * jax.lax.rsqrt(jnp.maximum(nd * nd + ud * ud, TINY))
    exit_v = in_v * jnp.abs(nd) * jax.lax.rsqrt(jnp.maximum(nd * nd + vd * vd, TINY))
    clear = jnp.abs(h_o) if drone_side else jnp.minimum(jnp.abs(h_o), jnp.abs(h_e))
    pierced = crosses & (in_u > 0.0) & (in_v > 0.0)
    return jnp.where(pierced, jnp.minimum(jnp.minimum(exit_u, exit_v), clear), 0.0)


def _safe_div(num: jax.Array, den: jax.Array, small: float) -> jax.Array:
    ok = den > small
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def segments_distance(p1, q1, p2, q2) -> jax.Array:
    """Euclidean distance between segments [p1, q1] and [p2, q2] (broadcasting
    over leading axes); exact, including parallel and zero-length segments
    (closest-point clamping, Ericson 2005, sec. 5.1.9), except that segments
    within ~3e-5 rad of parallel (sin^2 of the angle under 1e-9) are solved as
    parallel, which may overstate the distance by up to max length x sin(angle)
    (a V of 1 m segments at 6e-8 rad: 6e-8 m)."""
    return segments_closest(p1, q1, p2, q2)[2]


def segments_closest(p1, q1, p2, q2) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Closest points of segments [p1, q1] and [p2, q2]: their parameters s, t in
    [0, 1] along each segment and the distance (m), broadcasting over leading axes.

    The math runs on the x, y, z components as separate arrays, so that the broadcast
    axes (rays x segments, say) are the innermost, vectorised ones and no (..., 3)
    intermediate is formed (measured 1.5-2x on the vmapped gradients of c2 and c7)."""
    return segments_closest_components(*(components(jnp.asarray(a)) for a in (p1, q1, p2, q2)))


def segments_closest_components(p1, q1, p2, q2) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`segments_closest` of points given as [x, y, z] lists of broadcasting arrays."""
    small = 1e-12
    d1 = [q - p for p, q in zip(p1, q1, strict=True)]
    d2 = [q - p for p, q in zip(p2, q2, strict=True)]
    r = [a - b for a, b in zip(p1, p2, strict=True)]
    a, e, f = vdot(d1, d1), vdot(d2, d2), vdot(d2, r)
    b, c = vdot(d1, d2), vdot(d1, r)
    denom = a * e - b * b
    s = jnp.clip(_safe_div(b * f - c * e, denom, 1e-9 * a * e + small), 0.0, 1.0)
    t_free = _safe_div(b * s + f, e, small)
    s = jnp.where(
        t_free < 0.0,
        jnp.clip(_safe_div(-c, a, small), 0.0, 1.0),
        jnp.where(t_free > 1.0, jnp.clip(_safe_div(b - c, a, small), 0.0, 1.0), s),
    )
    s = jnp.where(e > small, s, jnp.clip(_safe_div(-c, a, small), 0.0, 1.0))
    t = jnp.clip(t_free, 0.0, 1.0)
    return s, t, safe_sqrt(sum((r[i] + s * d1[i] - t * d2[i]) ** 2 for i in range(3)))


def rays_polyline_distance(origins: jax.Array, apex: jax.Array, points: jax.Array) -> jax.Array:
    """Smallest distance (m) between the viewing rays and a polyline (K, 3).

    An upper bound on the hull-to-polyline distance (the rays lie in the hull);
    with the polyline's 0.1 m radius, a capsule that enters the hull between
    the 9 rays without touching any of them is not possible for Delta-p
    cuboids smaller than the radius."""
    p1 = origins[:, None, :]
    q1 = jnp.broadcast_to(apex, p1.shape)
    return jnp.min(segments_distance(p1, q1, points[None, :-1, :], points[None, 1:, :]))


def point_rectangle_closest(point, center, u, v, half_size) -> jax.Array:
    """Closest point (m) of a plane rectangle (its mid-surface) to a point."""
    rel = point - center
    a = jnp.clip(rel @ u, -half_size[0], half_size[0])
    b = jnp.clip(rel @ v, -half_size[1], half_size[1])
    return center + a * u + b * v


# --------------------------------------------------------------------------- against all planes / the arm
def box_planes_separation(center: jax.Array, half: jax.Array, planes: Planes) -> jax.Array:
    """(C,) SAT separation (m) of an axis-aligned box from every plane slab.

    The complete SAT axis set of a box and a slab, 15 axes (box normals e_k,
    slab axes s in {u, v, n}, and e_k x s), written in closed form so that the work is
    elementwise over planes (the hot path of c1)."""
    delta = planes.center - center  # (C, 3)
    u, v, n = planes.u, planes.v, planes.normal
    a, b, t = planes.half_size[:, 0], planes.half_size[:, 1], planes.half_thickness
    abs_u, abs_v, abs_n = jnp.abs(u), jnp.abs(v), jnp.abs(n)
    # box normals e_k: slab radius |u_k| a + |v_k| b + |n_k| t
    slab_r = abs_u * a[:, None] + abs_v * b[:, None] + abs_n * t[:, None]
    gaps = [jnp.max(jnp.abs(delta) - half - slab_r, axis=-1)]
    # slab axes
    for s_axis, s_half in ((u, a), (v, b), (n, t)):
        gaps.append(jnp.abs(dot3(delta, s_axis)) - dot3(jnp.abs(s_axis), half) - s_half)
    # e_k x s: |w| = sqrt(1 - s_k^2); slab radius from (e_k x s).(u, v, n) = e_k.(s x (u, v, n))
    s_cross_delta = {"u": cross3(u, delta), "v": cross3(v, delta), "n": cross3(n, delta)}
    # radius of the slab on e_k x s, for s = u, v, n:  e_k x u -> |n_k| b + |v_k| t, etc.
    slab_r_cross = {
        "u": abs_n * b[:, None] + abs_v * t[:, None],
        "v": abs_n * a[:, None] + abs_u * t[:, None],
        "n": abs_v * a[:, None] + abs_u * b[:, None],
    }
    for key, s_axis in (("u", u), ("v", v), ("n", n)):
        abs_s = jnp.abs(s_axis)
        # box radius on e_k x s: sum over the other two components j, l of |s_l| h_j
        box_r = jnp.stack(
            [
                abs_s[:, 2] * half[1] + abs_s[:, 1] * half[2],
                abs_s[:, 2] * half[0] + abs_s[:, 0] * half[2],
                abs_s[:, 1] * half[0] + abs_s[:, 0] * half[1],
            ],
            axis=-1,
        )
        w_sq = 1.0 - s_axis * s_axis
        ok = w_sq > AXIS_EPS
        w_norm = jnp.sqrt(jnp.where(ok, w_sq, 1.0))
        gap = (jnp.abs(s_cross_delta[key]) - box_r - slab_r_cross[key]) / w_norm
        gaps.append(jnp.max(jnp.where(ok, gap, NEG), axis=-1))
    return jnp.max(jnp.stack(gaps), axis=0)


def polyline_box_separation(points: jax.Array, center, half) -> jax.Array:
    """Smallest SAT separation between the segments of a polyline (K, 3) and a box."""
    return jnp.min(jax.vmap(lambda p, q: segment_box_separation(p, q, center, half))(points[:-1], points[1:]))


def closest_plane_point(point: jax.Array, planes: Planes) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Closest point on the nearest valid plane: (point (3,), distance (m), any_valid).

    The choice of plane is not differentiated (argmin); the point is, within it.
    With no valid plane it returns the query point itself and distance 0.
    """
    cps = jax.vmap(lambda c, u, v, hs: point_rectangle_closest(point, c, u, v, hs))(
        planes.center, planes.u, planes.v, planes.half_size
    )
    dists = safe_norm(cps - point)
    k = jnp.argmin(jnp.where(planes.mask, dists, jnp.inf))
    any_valid = jnp.any(planes.mask)
    cp = jnp.where(any_valid, cps[k], point)
    return cp, jnp.where(any_valid, dists[k], 0.0), any_valid


# --------------------------------------------------------------------------- exact distances (disjoint shapes)
def point_box_distance(point, center, axes, half) -> jax.Array:
    """Euclidean distance (m) of points (..., 3) to a solid oriented box (0 inside):
    ``axes`` (3, 3) holds the box's unit axes as rows, ``half`` its half-extents."""
    local = jnp.stack([dot3(point - center, axes[k]) for k in range(3)], axis=-1)
    return safe_norm(jnp.maximum(jnp.abs(local) - half, 0.0))


def box_vertices(center, axes, half) -> jax.Array:
    """(8, 3) corners of an oriented box (axes as rows)."""
    return center + (jnp.asarray(_CORNER_SIGNS, center.dtype) * half) @ axes


def box_edges(center, axes, half) -> tuple[jax.Array, jax.Array]:
    """The 12 edges of an oriented box as (starts (12, 3), ends (12, 3))."""
    dirs = jnp.asarray(_EDGE_DIRS, center.dtype) * half  # (12, 3) half-edge, local
    mids = jnp.asarray(_EDGE_OFFSETS, center.dtype) * half
    return center + (mids - dirs) @ axes, center + (mids + dirs) @ axes


def box_box_distance_brute(center_a, axes_a, half_a, center_b, axes_b, half_b) -> jax.Array:
    """Exact Euclidean distance (m) between two disjoint oriented boxes by every
    feature pair: A's 8 vertices to B, B's 8 vertices to A, the 144 edge pairs (the
    closest features of disjoint polytopes are a vertex and a face or two edges).
    The reference the fast `box_slabs_distance` is tested against. Overlapping
    boxes get a positive value that means nothing."""
    va = point_box_distance(box_vertices(center_a, axes_a, half_a), center_b, axes_b, half_b)
    vb = point_box_distance(box_vertices(center_b, axes_b, half_b), center_a, axes_a, half_a)
    pa, qa = box_edges(center_a, axes_a, half_a)
    pb, qb = box_edges(center_b, axes_b, half_b)
    ee = segments_distance(pa[:, None], qa[:, None], pb[None], qb[None])
    return jnp.minimum(jnp.minimum(jnp.min(va), jnp.min(vb)), jnp.min(ee))


def _cross_e(k: int, s: jax.Array) -> jax.Array:
    """e_k x s for a unit basis vector e_k and vectors s (..., 3)."""
    return jnp.stack(cross_e_components(k, components(s)), axis=-1)


def cross_e_components(k: int, s: list) -> list:
    """`_cross_e` of a vector in component form."""
    zero = jnp.zeros_like(s[0])
    x, y, z = s
    return [(zero, -z, y), (z, zero, -x), (-y, x, zero)][k]


def box_slabs_distance(center: jax.Array, half: jax.Array, planes: Planes) -> jax.Array:
    """(C,) exact Euclidean distance (m) of an axis-aligned box to each disjoint plane slab.

    The closest features of two disjoint boxes are a vertex and the other box, or
    two edges whose common normal is the cross of their directions. So: the least
    of the box's 8 corners to the slab, the slab's 8 corners to the box (both exact
    by clamping) and, for the edge-edge case, the pairs of edges that support the two
    along each edge-cross axis w = e_k x s (k = x, y, z; s = u, v, n): the closest
    pair's common normal is one of these axes, and every pair is no closer than the
    answer. An edge pair counts only when its lines' closest points lie inside both edges
    (`interior_edges_distance`); otherwise an edge's end, a corner, is at least as close.
    25 small distances instead of 144 edge pairs, written out per component
    so that the work is elementwise over planes. Ties (w perpendicular to a box or slab
    axis: both edges along it are extreme) go to the other shape's side; sign() alone
    would pick the face midline and miss a contact that cuts a corner of the face (found
    in review, tested). Overlapping shapes get
    a positive value that means nothing: `signed_box_planes_distance` takes the sign
    and the depth from the SAT."""
    c, u, v, n = planes.center, planes.u, planes.v, planes.normal  # (C, 3)
    a, b, t = planes.half_size[:, 0], planes.half_size[:, 1], planes.half_thickness  # (C,)
    slab_axes, slab_half = (u, v, n), (a, b, t)
    d = c - center  # (C, 3) box centre -> slab centre
    signs = jnp.asarray(_CORNER_SIGNS, center.dtype)[:, None, :]  # (8, 1, 3)
    # the box's corners to each slab, clamped in the slab's frame (8, C)
    r = signs * half - d
    out = jnp.stack([jnp.abs(dot3(r, ax)) - h for ax, h in zip(slab_axes, slab_half, strict=True)], axis=-1)
    d_corners = jnp.min(safe_norm(jnp.maximum(out, 0.0)), axis=0)
    # each slab's corners to the box (8, C)
    corner = d + (signs[..., 0] * a)[..., None] * u + (signs[..., 1] * b)[..., None] * v
    corner = corner + (signs[..., 2] * t)[..., None] * n
    d_slab_corners = jnp.min(safe_norm(jnp.maximum(jnp.abs(corner) - half, 0.0)), axis=0)
    # the edge-edge case: for each of the 9 axes w = e_k x s, the edges that support the
    # two along it (all 9, not the one of largest separation: axis-aligned planes tie,
    # and a tie's supports can be face midlines that miss the contact); one batched call
    eye = np.eye(3)
    k_of, s_of = np.divmod(np.arange(9), 3)
    s_axis = jnp.stack([slab_axes[j] for j in s_of])  # (9, C, 3)
    s_half = jnp.stack([slab_half[j] for j in s_of])  # (9, C)
    w = jnp.stack([_cross_e(k, slab_axes[j]) for k, j in zip(k_of, s_of, strict=True)])  # unnormalised
    w = w * jnp.where(dot3(w, d) < 0.0, -1.0, 1.0)[..., None]  # box -> slab
    free_k = jnp.asarray(eye[k_of], center.dtype)[:, None, :]  # (9, 1, 3)
    box_half_edge = free_k * half
    # a component this small is a tie (rounding turns exact zeros into ~1e-17): choosing
    # either edge then changes the distance by at most 2 half-extents x TIE_TOL
    tie = TIE_TOL * jnp.sqrt(dot3(w, w))[..., None]
    slab_half_edge = s_half[..., None] * s_axis

    def box_support(toward):
        """The box's edge along e_k extreme along w; a tie (w perpendicular to an axis: both
        edges extreme) goes to the side of ``toward``."""
        side = jnp.where(jnp.abs(w) <= tie, jnp.sign(toward - center), jnp.sign(w))
        return center + (1.0 - free_k) * side * half

    def slab_support(toward):
        """The slab's edge along s extreme along -w; a tie goes to the side of ``toward``."""
        mid = c
        for i, (ax, h) in enumerate(zip(slab_axes, slab_half, strict=True)):
            other = jnp.asarray(s_of != i, center.dtype)[:, None]  # (9, 1)
            wa = dot3(w, ax)
            side = jnp.where(jnp.abs(wa) <= tie[..., 0], -jnp.sign(dot3(toward - c, ax)), jnp.sign(wa))
            mid = mid - (other * side * h)[..., None] * ax
        return mid

    # ties resolved toward the other shape: the box toward the slab's centre, the slab toward
    # that box edge, then the box again toward that slab edge (in a tie the closest edge is on
    # the other shape's side; when the other's edge spans the face instead, a corner or another
    # axis's pair realises the distance)
    slab_mid = slab_support(box_support(c))
    box_mid = box_support(slab_mid)
    slab_mid = slab_support(box_mid)
    box_mid = box_support(slab_mid)
    d_edges = interior_edges_distance(box_mid, box_half_edge, slab_mid, slab_half_edge)
    return jnp.minimum(jnp.minimum(d_corners, d_slab_corners), jnp.min(d_edges, axis=0))


FAR = 1e6  # m: the value of an edge pair whose closest points are not inside both edges


def interior_edges_distance(p1, d1, p2, d2) -> jax.Array:
    """Distance (m) between edges p1 +- d1 and p2 +- d2 (centres, half-edge vectors;
    broadcasting) when the closest points of their lines lie inside both edges, else `FAR`.

    What `box_slabs_distance` needs of an edge pair, at a fraction of `segments_distance`'s
    cost: when a closest point is an edge's end, that end is a corner of its shape, whose
    distance to the other shape (which the caller takes anyway) is no larger; edges within
    sqrt(AXIS_EPS) rad of parallel (the SAT's degenerate axes) are left to the corners too."""
    return interior_edges_distance_components(*(components(jnp.asarray(x)) for x in (p1, d1, p2, d2)))


def interior_edges_distance_components(p1, d1, p2, d2) -> jax.Array:
    """`interior_edges_distance` of points and half-edges in component form."""
    r = [p1[i] - p2[i] for i in range(3)]
    a, e, b = vdot(d1, d1), vdot(d2, d2), vdot(d1, d2)
    c, f = vdot(d1, r), vdot(d2, r)
    normal = vcross(d1, d2)
    denom = vdot(normal, normal)  # = a e - b^2, without the cancellation
    ok = denom > AXIS_EPS * a * e
    safe = jnp.where(ok, denom, 1.0)
    s = (b * f - c * e) / safe
    t = (a * f - b * c) / safe
    inside = ok & (jnp.abs(s) <= 1.0) & (jnp.abs(t) <= 1.0)
    return jnp.where(inside, jnp.abs(vdot(r, normal)) * jax.lax.rsqrt(safe), FAR)


def segment_box_distance(p, q, center, half) -> jax.Array:
    """Exact Euclidean distance (m) between a segment and a disjoint axis-aligned box:
    the least of its two ends to the box and of the segment to the box's 12 edges (the
    closest features are an end and the box, or the segment and an edge)."""
    ends = safe_norm(jnp.maximum(jnp.abs(jnp.stack([p, q]) - center) - half, 0.0))
    starts, stops = box_edges(center, jnp.eye(3, dtype=center.dtype), half)
    return jnp.minimum(jnp.min(ends), jnp.min(segments_distance(p, q, starts, stops)))


def nearest_ranks(key: jax.Array) -> jax.Array:
    """(N,) int32 rank of each item of ``key`` (N,) in ascending order, ties to the lower
    index (the order of a stable sort, and of `jax.lax.top_k` on ``-key``), from N^2
    elementwise comparisons instead of a sort."""
    n = key.shape[-1]
    index = jnp.arange(n)
    before = (key[None, :] < key[:, None]) | ((key[None, :] == key[:, None]) & (index[None, :] < index[:, None]))
    return jnp.sum(before, axis=-1, dtype=jnp.int32)


def one_hot_take(hot: jax.Array, a: jax.Array) -> jax.Array:
    """(k, ...) the items of ``a`` (N, ...) that the one-hot rows ``hot`` (k, N) pick, by a
    select and a sum (exact: one term is non-zero) instead of a gather."""
    a = jnp.asarray(a)
    mask = hot.reshape(hot.shape + (1,) * (a.ndim - 1))
    if a.dtype == jnp.bool_:
        return jnp.any(mask & a[None], axis=1)
    return jnp.sum(jnp.where(mask, a[None], jnp.zeros((), a.dtype)), axis=1)


PICKS = ("one_hot", "gather")  # how `refine_nearest` picks its k items


def refine_nearest(
    bound: jax.Array, exact_at, k: int, valid: jax.Array | None = None, pick: str = "one_hot"
) -> jax.Array:
    """(N,) distances (m) from cheap lower bounds ``bound`` (N,), refined by an exact
    distance for the ``k`` nearest by bound: ``exact_at(take)`` gives the exact (signed)
    distances (k,) of the items that ``take`` picks (``take(a)`` maps any per-item array
    a (N, ...) to theirs, (k, ...), nearest first), or of all N for ``take=None``. Invalid
    items (``valid`` False) rank last: they are picked only when fewer than k + 1 items are
    valid, and their values are then whatever ``exact_at`` gives (callers mask them).

    Refined item i: max(bound_i, min(exact_i, cap)), cap = the (k+1)-th smallest bound;
    the others keep their bound. So the result is a lower bound of the exact distance,
    *equal* to it for every item whose exact distance is at most cap (no item outside the
    k is closer than cap), and continuous where the ranking changes (the item leaving and
    the one entering both read cap there). The collision terms use it because their g
    vanishes beyond a few sigma: with cap past that reach, they are exact at the cost of k
    exact distances instead of N. With k >= N, every item is exact.

    ``pick``: ``"one_hot"`` ranks by `nearest_ranks` and picks by `one_hot_take` (no sort,
    gather or scatter: fewer, fusible kernels, which is what a single pose's solve is bound
    by; the local step 0.94-1.12 -> 0.80-0.83 ms); ``"gather"``, a top-k, a gather and a
    scatter (cheaper per pose in vmapped batches of many thousands). The same
    items in the same order either way (ties to the lower index), so the same values."""
    n = bound.shape[-1]
    if k >= n:
        return exact_at(None)
    if pick not in PICKS:
        raise ValueError(f"pick must be one of {PICKS}, got {pick!r}")
    key = bound if valid is None else jnp.where(valid, bound, jnp.inf)
    if pick == "gather":
        neg, idx = jax.lax.top_k(-key, k + 1)
        near, cap = idx[:k], -neg[k]
        refined = jnp.maximum(bound[near], jnp.minimum(exact_at(lambda a: jnp.asarray(a)[near]), cap))
        return bound.at[near].set(refined)
    rank = nearest_ranks(key)
    hot = rank[None, :] == jnp.arange(k)[:, None]  # (k, N): row r picks the item of rank r
    cap = jnp.sum(jnp.where(rank == k, key, jnp.zeros((), key.dtype)))  # the (k+1)-th smallest key

    def take(a):
        return one_hot_take(hot, a)

    refined = jnp.maximum(take(bound), jnp.minimum(exact_at(take), cap))
    return jnp.where(rank < k, one_hot_take(hot.T, refined), bound)


def signed_box_planes_distance(
    center: jax.Array, half: jax.Array, planes: Planes, nearest: int | None = None, pick: str = "one_hot"
):
    """(C,) signed distance (m) of an axis-aligned box to every plane slab: the exact
    Euclidean distance when disjoint, minus the exact penetration depth when they overlap
    (the sign and the depth from the SAT of `box_planes_separation`). Tested against a
    brute force, scipy and MuJoCo's `mj_geomDistance`.

    ``nearest``: only the ``nearest`` slabs by SAT bound get the exact distance
    (`refine_nearest`: exact for every slab closer than the next SAT bound, a lower
    bound beyond; ``pick`` as there); None: all of them."""
    sat = box_planes_separation(center, half, planes)

    def exact_at(take):
        sub, s = (planes, sat) if take is None else (jax.tree_util.tree_map(take, planes), take(sat))
        return jnp.where(s > 0.0, box_slabs_distance(center, half, sub), s)

    if nearest is None:
        return exact_at(None)
    return refine_nearest(sat, exact_at, nearest, planes.mask, pick)


def signed_polyline_box_distance(
    points: jax.Array, center, half, nearest: int | None = None, pick: str = "one_hot"
) -> jax.Array:
    """(K-1,) signed distance (m) of each segment of a polyline (K, 3) to an
    axis-aligned box: exact when disjoint, minus the SAT depth when overlapping;
    ``nearest`` as in `signed_box_planes_distance` (the segments nearest by SAT exact)."""
    points = jnp.asarray(points)
    p, q = points[:-1], points[1:]
    sat = jax.vmap(lambda a, b: segment_box_separation(a, b, center, half))(p, q)

    def exact_at(take):
        a, b, s = (p, q, sat) if take is None else (take(p), take(q), take(sat))
        return jnp.where(s > 0.0, jax.vmap(lambda a, b: segment_box_distance(a, b, center, half))(a, b), s)

    if nearest is None:
        return exact_at(None)
    return refine_nearest(sat, exact_at, nearest, pick=pick)
