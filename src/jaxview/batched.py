"""Many poses at once: the view + collision cost of N drone states with the pose batch in
the innermost, vectorised dimension (the cost maps' kernel).

`jax.vmap` of the per-pose objectives puts the batch first and the x, y, z axis last,
so every (N, C, 3) intermediate is read with a stride of 3 and XLA materialises most of
them: c1 over a 500^2 cost map took 0.7 s, its SAT bound of 16 planes alone 107 ms.
Here a vector is a list of its three components, each an array of shape (N, 1) for the
poses or (C,) for the planes, so that every distance is elementwise over (N, C) and
fuses into a few loops (that SAT bound: 5 ms). Same formulas as `jaxview.geometry` and
`jaxview.objectives`, step for step, and tested equal to them (``tests/test_batched.py``).

c1 and c2 take exact distances only where they can change the cost (`refine_needed`:
past g's reach a SAT bound costs 0 as the exact distance would), for the columns some
pose of a chunk needs, and `grid_costs` evaluates a map tile by tile so that a chunk
needs few (c1 over a 500^2 map 0.15 -> 0.05 s, c2 0.09 -> 0.01 s). The viewing-ray terms
c6 and c7 likewise compute only the planes and the occlusion segments that some ray of a
chunk may reach (`planes_the_hull_may_cross`, and a bound from the camera's own ray), four
at a time, with the planes or segments outermost and the poses innermost, (G, N): over a
500^2 map c6 58 -> 22-25 ms and c7 106 -> 40 ms (jaxlib 0.10.2, 2 cores); vmapped per
pose, with 4 planes innermost, the same selection had made c6 slower (194 ms). The
pose-only terms (c3, c4, c5, fov) are vmapped per pose.

Under XLA's fusion emitters (the maps' kernel compiles with them) a reduction over a short
axis that is then used against the full array is slow, so the code sums and maximises
column by column, or over lists of arrays, where that happens (`column_sum`, `max_of`).

Forward values only: the solvers differentiate the per-pose objectives, and the flight's
own costs stay on that path so that they compare bit for bit.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from jaxview import geometry as geo
from jaxview import objectives as ob
from jaxview.config import CostParams
from jaxview.geometry import components, vcross, vdot
from jaxview.types import Context, Planes

Vec = list  # [x, y, z]: three arrays that broadcast together (`geometry.components`)


def vnorm(a: Vec) -> jax.Array:
    return geo.safe_sqrt(vdot(a, a))


def max_of(xs) -> jax.Array:
    """Elementwise maximum of arrays."""
    return functools.reduce(jnp.maximum, xs)


def min_of(xs) -> jax.Array:
    """Elementwise minimum of arrays."""
    return functools.reduce(jnp.minimum, xs)


def _signs():
    return [tuple(float(v) for v in s) for s in geo._CORNER_SIGNS]


def slab_parts(planes: Planes) -> tuple:
    """The slabs' centre, u, v and normal in component form, their half-sizes a, b and
    half-thickness t ((C,) each)."""
    c, u, v, n = (components(x) for x in (planes.center, planes.u, planes.v, planes.normal))
    return c, u, v, n, planes.half_size[:, 0], planes.half_size[:, 1], planes.half_thickness


# --------------------------------------------------------------------------- c1: box vs plane slabs
def box_planes_separation(p: Vec, half, planes: Planes) -> jax.Array:
    """(N, C) `geometry.box_planes_separation` of the boxes centred at p ((N, 1) each)."""
    c, u, v, n, a, b, t = slab_parts(planes)
    delta = [c[i] - p[i] for i in range(3)]
    au, av, an = ([jnp.abs(x) for x in s] for s in (u, v, n))
    # box normals e_k (their max first, as the reference's max over its last axis)
    gaps = [max_of(jnp.abs(delta[k]) - half[k] - (au[k] * a + av[k] * b + an[k] * t) for k in range(3))]
    for s_axis, abs_s, s_half in ((u, au, a), (v, av, b), (n, an, t)):
        gaps.append(
            jnp.abs(vdot(delta, s_axis)) - (abs_s[0] * half[0] + abs_s[1] * half[1] + abs_s[2] * half[2]) - s_half
        )
    slab_r_cross = {
        "u": [an[k] * b + av[k] * t for k in range(3)],
        "v": [an[k] * a + au[k] * t for k in range(3)],
        "n": [av[k] * a + au[k] * b for k in range(3)],
    }
    for key, s_axis, abs_s in (("u", u, au), ("v", v, av), ("n", n, an)):
        box_r = [
            abs_s[2] * half[1] + abs_s[1] * half[2],
            abs_s[2] * half[0] + abs_s[0] * half[2],
            abs_s[1] * half[0] + abs_s[0] * half[1],
        ]
        s_cross_delta = vcross(s_axis, delta)
        cross_gaps = []
        for k in range(3):
            w_sq = 1.0 - s_axis[k] * s_axis[k]
            ok = w_sq > geo.AXIS_EPS
            w_norm = jnp.sqrt(jnp.where(ok, w_sq, 1.0))
            g = (jnp.abs(s_cross_delta[k]) - box_r[k] - slab_r_cross[key][k]) / w_norm
            cross_gaps.append(jnp.where(ok, g, geo.NEG))
        gaps.append(max_of(cross_gaps))
    return max_of(gaps)


def box_slabs_distance(p: Vec, half, planes: Planes) -> jax.Array:
    """(N, C) `geometry.box_slabs_distance` (exact when disjoint) of the boxes at p."""
    c, u, v, n, a, b, t = slab_parts(planes)
    slab_axes, slab_half = (u, v, n), (a, b, t)
    d = [c[i] - p[i] for i in range(3)]
    found = []
    for s in _signs():  # the box's corners to each slab
        r = [s[i] * half[i] - d[i] for i in range(3)]
        out = [jnp.maximum(jnp.abs(vdot(r, ax)) - h, 0.0) for ax, h in zip(slab_axes, slab_half, strict=True)]
        found.append(vnorm(out))
    for s in _signs():  # each slab's corners to the box
        corner = [d[i] + s[0] * a * u[i] + s[1] * b * v[i] + s[2] * t * n[i] for i in range(3)]
        found.append(vnorm([jnp.maximum(jnp.abs(corner[i]) - half[i], 0.0) for i in range(3)]))
    zero = jnp.zeros_like(d[0])
    for k in range(3):  # edge pairs along each axis w = e_k x s
        free = [1.0 if i == k else 0.0 for i in range(3)]
        for j in range(3):
            s_axis, s_half = slab_axes[j], slab_half[j]
            w = geo.cross_e_components(k, s_axis)
            flip = jnp.where(vdot(w, d) < 0.0, -1.0, 1.0)
            w = [w[i] * flip for i in range(3)]
            tie = geo.TIE_TOL * jnp.sqrt(vdot(w, w))

            def box_support(toward, w=w, tie=tie, free=free):
                side = [jnp.where(jnp.abs(w[i]) <= tie, jnp.sign(toward[i] - p[i]), jnp.sign(w[i])) for i in range(3)]
                return [p[i] + (1.0 - free[i]) * side[i] * half[i] for i in range(3)]

            def slab_support(toward, w=w, tie=tie, j=j):
                mid = list(c)
                rel = [toward[i] - c[i] for i in range(3)]
                for i, (ax, h) in enumerate(zip(slab_axes, slab_half, strict=True)):
                    if i == j:
                        continue
                    wa = vdot(w, ax)
                    side = jnp.where(jnp.abs(wa) <= tie, -jnp.sign(vdot(rel, ax)), jnp.sign(wa))
                    mid = [mid[m] - side * h * ax[m] for m in range(3)]
                return mid

            slab_mid = slab_support(box_support(c))
            box_mid = box_support(slab_mid)
            slab_mid = slab_support(box_mid)
            box_mid = box_support(slab_mid)
            box_half_edge = [zero + free[i] * half[i] for i in range(3)]
            slab_half_edge = [s_half * s_axis[i] for i in range(3)]
            found.append(geo.interior_edges_distance_components(box_mid, box_half_edge, slab_mid, slab_half_edge))
    return min_of(found)


def column_sum(x: jax.Array) -> jax.Array:
    """(N, 1) sum of the columns of x (N, C), added column by column: XLA's fusion emitters
    fuse this into its consumers, where a reduction over the short last axis that is then
    broadcast back against (N, C) costs as much as the rest of c1 (the cap in
    `refine_nearest`: c1 over a 500^2 map 151 -> 91 ms). Exact where one entry per row is
    non-zero, as there."""
    return functools.reduce(jnp.add, [x[:, j : j + 1] for j in range(x.shape[-1])])


def nearest_ranks(key: jax.Array) -> jax.Array:
    """(N, C) `geometry.nearest_ranks` of each row of ``key`` (N, C)."""
    idx = jnp.arange(key.shape[-1])
    before = (key[:, None, :] < key[:, :, None]) | (
        (key[:, None, :] == key[:, :, None]) & (idx[None, None, :] < idx[None, :, None])
    )
    return jnp.sum(before, axis=-1, dtype=jnp.int32)


def nearest_and_cap(bound: jax.Array, k: int, valid=None) -> tuple[jax.Array, jax.Array]:
    """(N, C) whether each item ranks among the k nearest of its row by ``bound`` (invalid
    items last), and (N, 1) the cap: the (k+1)-th smallest bound."""
    key = bound if valid is None else jnp.where(valid, bound, jnp.inf)
    rank = nearest_ranks(key)
    return rank < k, column_sum(jnp.where(rank == k, key, jnp.zeros((), key.dtype)))


def refined(bound: jax.Array, exact: jax.Array, nearest: jax.Array, cap: jax.Array) -> jax.Array:
    """`geometry.refine_nearest`'s rule: max(bound, min(exact, cap)) for the nearest, else bound."""
    return jnp.where(nearest, jnp.maximum(bound, jnp.minimum(exact, cap)), bound)


def refine_nearest(bound: jax.Array, exact: jax.Array, k: int, valid=None) -> jax.Array:
    """(N, C) `geometry.refine_nearest` per row, from the exact values of every item."""
    if k >= bound.shape[-1]:
        return exact
    return refined(bound, exact, *nearest_and_cap(bound, k, valid))


NEED_GROUP = 4  # items (columns) whose exact distances `refine_needed` computes at a time


def needed_columns(needed: jax.Array, group: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The indices of the True items of ``needed`` (C,), padded with repeats of the first to
    whole groups of ``group``: (indices (slots,), whether each slot is a real one (slots,),
    the number of groups to visit)."""
    slots = -(-needed.shape[0] // group) * group
    count = jnp.sum(needed, dtype=jnp.int32)
    cols = jnp.nonzero(needed, size=slots)[0].astype(jnp.int32)
    real = jnp.arange(slots) < count
    return jnp.where(real, cols, cols[0]), real, -(-count // group)


def refine_needed(bound: jax.Array, exact_of, k: int, matters: jax.Array, valid=None) -> jax.Array:
    """(N, C) `refine_nearest` (bound, exact, k, valid) wherever it can change a collision
    cost, and ``bound`` elsewhere, computing exact distances only for the items (columns)
    that some row needs.

    The refined distance is at least the bound, and g vanishes beyond a few sigma (float32's
    exp underflows), so an item whose bound is past g's reach (``matters`` (N, C) False;
    the caller also clears it for masked items) costs exactly 0 either way. An item is
    needed by a row where it matters, its bound is positive and it ranks among the k
    nearest. The needed columns get exact distances `NEED_GROUP` at a time (a loop that
    runs as often as they need: one compiled copy of the distance),
    ``exact_of(idx)`` (N, G) for column indices idx (G,) (repeats pad the last group);
    ``exact_of`` may return anything where the bound is not positive. Where no row has more
    than k items that matter, the ranking is skipped (all of them rank below k, and the
    (k+1)-th is past g's reach). A chunk of nearby poses needs few columns: the 64 x 64 tiles
    of the bundled scene's 500^2 map need 2.5 of its 16 planes and 0.8 of its 6 arm
    segments on average."""
    n_items = bound.shape[-1]
    if n_items == 0:
        return bound
    group = min(NEED_GROUP, n_items)
    if k >= n_items:
        nearest, cap = jnp.ones(bound.shape, bool), None
    else:

        def uncrowded():
            return jnp.ones(bound.shape, bool), jnp.full((bound.shape[0], 1), jnp.inf, bound.dtype)

        crowded = jnp.any(jnp.sum(matters, axis=-1) > k)
        nearest, cap = jax.lax.cond(crowded, lambda: nearest_and_cap(bound, k, valid), uncrowded)

    cols, _, groups = needed_columns(jnp.any(nearest & matters & (bound > 0.0), axis=0), group)

    def refine_group(i, d):
        at = jax.lax.dynamic_slice(cols, (i * group,), (group,))
        b = bound[:, at]
        e = jnp.where(b > 0.0, exact_of(at), b)
        return d.at[:, at].set(e if cap is None else refined(b, e, nearest[:, at], cap))

    return jax.lax.fori_loop(0, groups, refine_group, bound)


def d_dr_pl(p: Vec, half, planes: Planes, cfg: CostParams) -> jax.Array:
    """(N, C) `objectives.d_dr_pl` of the drones at p."""
    sat = box_planes_separation(p, half, planes)
    exact = jnp.where(sat > 0.0, box_slabs_distance(p, half, planes), sat)
    return refine_nearest(sat, exact, cfg.exact_planes, planes.mask)


def within_reach(d: jax.Array, cfg: CostParams) -> jax.Array:
    """Where the collision cost of a distance at least d (m) may not be exactly 0: d below
    the distance where g's exponent reaches -L, L = 7 more than minus the log of d's
    dtype's smallest subnormal, beyond which exp is 0 (float32: L = 110, sigma sqrt(2 L^(1/P))
    = 0.31 m for the defaults; float64: L = 751, 0.43 m)."""
    limit = 7.0 - math.log(float(jnp.finfo(d.dtype).smallest_subnormal))
    return d < cfg.sigma * jnp.sqrt(2.0 * limit ** (1.0 / cfg.P))


def c1_environment_collision(p: Vec, ctx: Context, cfg: CostParams) -> jax.Array:
    """(N,) `objectives.c1_environment_collision`: `d_dr_pl`'s costs, with the exact
    distances only where they can change them (`refine_needed`)."""
    planes = ctx.planes
    half = ob.collision_half_extents(cfg, p[0].dtype)
    sat = box_planes_separation(p, half, planes)

    def exact_of(cols):
        return box_slabs_distance(p, half, jax.tree_util.tree_map(lambda a: a[cols], planes))

    matters = planes.mask & within_reach(sat, cfg)
    d = refine_needed(sat, exact_of, cfg.exact_planes, matters, planes.mask)
    return jnp.sum(jnp.where(planes.mask, ob.collision_cost(d, cfg), 0.0), axis=-1)


# --------------------------------------------------------------------------- c2: box vs the arm's capsules
def segment_box_separation(p: Vec, seg_p: Vec, seg_q: Vec, half) -> jax.Array:
    """(N, S) `geometry.segment_box_separation` of the segments [seg_p, seg_q] ((S,) each)
    from the boxes at p: the 6 axes e_k and (q - p) x e_k, normalised, degenerate ones dropped."""
    d = [seg_q[i] - seg_p[i] for i in range(3)]
    eye = [[1.0 if i == k else 0.0 for i in range(3)] for k in range(3)]
    raw = [[jnp.zeros_like(d[0]) + e[i] for i in range(3)] for e in eye] + [vcross(d, e) for e in eye]
    gaps = []
    for axis in raw:
        sq = vdot(axis, axis)
        ok = sq > geo.AXIS_EPS
        unit = [jnp.where(ok, axis[i] / jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0) for i in range(3)]
        a, b = vdot(unit, seg_p), vdot(unit, seg_q)
        lo_a, hi_a = jnp.minimum(a, b), jnp.maximum(a, b)
        centre = vdot(unit, p)
        radius = jnp.abs(unit[0]) * half[0] + jnp.abs(unit[1]) * half[1] + jnp.abs(unit[2]) * half[2]
        gaps.append(jnp.where(ok, jnp.maximum(centre - radius - hi_a, lo_a - (centre + radius)), geo.NEG))
    return max_of(gaps)


def segment_box_distance(p: Vec, seg_p: Vec, seg_q: Vec, half) -> jax.Array:
    """(N, S) `geometry.segment_box_distance` (exact when disjoint): the segment's ends to
    the boxes at p, and the segment to each box's 12 edges."""
    found = [vnorm([jnp.maximum(jnp.abs(end[i] - p[i]) - half[i], 0.0) for i in range(3)]) for end in (seg_p, seg_q)]
    for direction, offset in zip(geo._EDGE_DIRS, geo._EDGE_OFFSETS, strict=True):
        start = [p[i] + float(offset[i] - direction[i]) * half[i] for i in range(3)]
        stop = [p[i] + float(offset[i] + direction[i]) * half[i] for i in range(3)]
        found.append(geo.segments_closest_components(seg_p, seg_q, start, stop)[2])
    return min_of(found)


def arm_segments(ctx: Context) -> tuple[Vec, Vec]:
    """The collision polyline's segment starts and ends in component form ((S,) each)."""
    pts = ctx.collision_polyline
    return components(pts[:-1]), components(pts[1:])


def d_dr_mc(p: Vec, ctx: Context, cfg: CostParams) -> jax.Array:
    """(N,) `objectives.d_dr_mc` of the drones at p."""
    half = ob.collision_half_extents(cfg, p[0].dtype)
    seg_p, seg_q = arm_segments(ctx)
    sat = segment_box_separation(p, seg_p, seg_q, half)
    exact = jnp.where(sat > 0.0, segment_box_distance(p, seg_p, seg_q, half), sat)
    return jnp.min(refine_nearest(sat, exact, cfg.exact_segments), axis=-1) - cfg.robot_width


def c2_manipulator_collision(p: Vec, ctx: Context, cfg: CostParams) -> jax.Array:
    """(N,) `objectives.c2_manipulator_collision`: `d_dr_mc`'s costs, with the exact
    distances only where they can change them (`refine_needed`; a segment past g's reach
    can only be the nearest where the cost is 0)."""
    half = ob.collision_half_extents(cfg, p[0].dtype)
    seg_p, seg_q = arm_segments(ctx)
    sat = segment_box_separation(p, seg_p, seg_q, half)

    def exact_of(cols):
        return segment_box_distance(p, [x[cols] for x in seg_p], [x[cols] for x in seg_q], half)

    matters = within_reach(sat - cfg.robot_width, cfg)
    d = refine_needed(sat, exact_of, cfg.exact_segments, matters)
    return ob.collision_cost(jnp.min(d, axis=-1) - cfg.robot_width, cfg)


# --------------------------------------------------------------------------- c6, c7: the viewing rays
PRUNE_MARGIN = 1e-3  # m: slack on the pruning bounds below, far above float32 rounding in a room-sized scene
PRUNE_RELATIVE = 1e-5  # and per metre of the largest coordinate involved (float32 rounds 6e-8 of it per step)


def prune_margin(*arrays) -> jax.Array:
    """The pruning rules' slack (m): `PRUNE_MARGIN` plus `PRUNE_RELATIVE` of the largest
    finite coordinate in ``arrays``, so that the rules stay sound far from the origin (a pose
    of NaN in a chunk must not void the rules for the others)."""
    return PRUNE_MARGIN + PRUNE_RELATIVE * max_of(
        [jnp.max(jnp.where(jnp.isfinite(a), jnp.abs(a), 0.0)) for a in arrays]
    )


def camera_positions(states: jax.Array, cfg: CostParams) -> jax.Array:
    """(N, 3) camera centres (m) of states (N, 4)."""
    return jax.vmap(lambda x: ob.camera_position(x, cfg.camera.offset))(states)


def planes_the_hull_may_cross(cams: jax.Array, apex: jax.Array, half, planes: Planes, drone_side: bool) -> jax.Array:
    """(C,) whether some viewing ray of some camera (N, 3) may cross each plane, as
    `geometry.ray_block_depths` decides a crossing: a ray origin o and the apex on opposite
    sides of the mid-surface (h_o h_e < 0), or, for a plane the EE touches with
    ``drone_side``, o behind it (h_o < 0). The origins lie within r = sum_i |n_i| half_i of
    the camera along the normal, so a camera with s h_cam >= r + margin (s: the side a ray
    must leave; `prune_margin`) has none that crosses, and the plane's depth is exactly 0 for
    it. Planes whose h_e lies within the margin of 0 or of the touching bounds count as
    crossed (their side could round either way)."""
    n = planes.normal
    margin = prune_margin(cams, apex, jnp.where(planes.mask[:, None], planes.center, 0.0))
    h_e = geo.dot3(apex[None, :] - planes.center, n)
    side = jnp.sign(h_e)
    near = jnp.abs(h_e) < margin
    if drone_side:
        lo, hi = -planes.half_thickness, planes.half_thickness + geo.EE_CONTACT
        side = jnp.where((h_e >= lo) & (h_e <= hi), 1.0, side)
        near = near | (jnp.abs(h_e - lo) < margin) | (jnp.abs(h_e - hi) < margin)
    half = jnp.abs(half)
    reach = jnp.abs(n[:, 0]) * half[0] + jnp.abs(n[:, 1]) * half[1] + jnp.abs(n[:, 2]) * half[2]
    h_cam = geo.relative_projection(cams, n, planes.center)  # (N, C)
    crossed = jnp.any(side[None, :] * h_cam < reach[None, :] + margin, axis=0) & (side != 0.0)
    return planes.mask & (near | crossed)


def segments_the_rays_may_reach(cams: jax.Array, apex: jax.Array, points: jax.Array, half, width) -> jax.Array:
    """(S,) whether some viewing ray of some camera (N, 3) may come within ``width`` (m) of
    each segment of the polyline ``points`` (S + 1, 3). A ray from cam + offset to the apex
    stays within |offset| <= |Delta-p| of the camera's own ray at each parameter, so a
    segment at least width + |Delta-p| + margin (`prune_margin`) from every camera's ray is
    further than width from every ray."""
    seg_p, seg_q = components(points[:-1, None, :]), components(points[1:, None, :])  # [x, y, z] of (S, 1)
    central = geo.segments_closest_components(components(cams), components(apex), seg_p, seg_q)[2]  # (S, N)
    slack = width + geo.safe_norm(jnp.asarray(half)) + prune_margin(cams, apex, points)
    return jnp.any(central < slack, axis=1)


def viewing_ray_origins(cams: jax.Array, half) -> list[Vec]:
    """`geometry.viewing_ray_origins` of cameras (N, 3) in component form: 9 origins (the
    Delta-p cuboid's corners, then the camera), each [x, y, z] of (N,) arrays."""
    cam = components(cams)
    corners = [[cam[i] + float(sign[i]) * half[i] for i in range(3)] for sign in geo._CORNER_SIGNS]
    return [*corners, cam]


def ray_plane_depths(o: Vec, apex: jax.Array, block: Planes, drone_side: bool) -> jax.Array:
    """(G, N) `geometry.ray_block_depths` of one ray per pose, origin o ([x, y, z] of (N,)) to
    the apex, against G planes: the same formula step for step, with the poses innermost."""
    col = jax.tree_util.tree_map(lambda a: a[:, None] if a.ndim == 1 else a[:, None, :], block)
    n, u, v = (components(ax) for ax in (col.normal, col.u, col.v))  # [x, y, z] of (G, 1)
    c = components(col.center)

    def projection(axis):  # `geometry.relative_projection`, in its order of operations
        return o[0] * axis[0] + o[1] * axis[1] + o[2] * axis[2] - vdot(c, axis)

    e = [apex[i] - c[i] for i in range(3)]
    h_o, u_o, v_o = projection(n), projection(u), projection(v)  # (G, N)
    h_e, u_e, v_e = vdot(e, n), vdot(e, u), vdot(e, v)  # (G, 1)
    crosses = h_o * h_e < 0.0
    if drone_side:
        touching = (h_e >= -col.half_thickness) & (h_e <= col.half_thickness + geo.EE_CONTACT)
        crosses = jnp.where(touching, h_o < 0.0, crosses)
    nd, ud, vd = h_e - h_o, u_e - u_o, v_e - v_o
    crosses = crosses & (nd != 0.0)
    t = h_o / jnp.where(crosses, -nd, 1.0)
    in_u = col.half_size[..., 0] - jnp.abs(u_o + t * ud)
    in_v = col.half_size[..., 1] - jnp.abs(v_o + t * vd)
    exit_u = in_u * jnp.abs(nd) * jax.lax.rsqrt(jnp.maximum(nd * nd + ud * ud, geo.TINY))
    exit_v = in_v * jnp.abs(nd) * jax.lax.rsqrt(jnp.maximum(nd * nd + vd * vd, geo.TINY))
    clear = jnp.abs(h_o) if drone_side else jnp.minimum(jnp.abs(h_o), jnp.abs(h_e))
    pierced = crosses & (in_u > 0.0) & (in_v > 0.0)
    return jnp.where(pierced, jnp.minimum(jnp.minimum(exit_u, exit_v), clear), 0.0)


def c6_environment_occlusion(states: jax.Array, ctx: Context, cfg: CostParams) -> jax.Array:
    """(N,) `objectives.c6_environment_occlusion` of states (N, 4): the depths of only the
    planes that some ray of the chunk may cross (`planes_the_hull_may_cross`; every other
    plane's depth is exactly 0), `NEED_GROUP` planes at a time with the poses innermost. The
    same depths; the sum over the planes adds them in another order (float32 rounding where
    several planes cut the hull). A 63 x 63 tile of the bundled scene's 500^2 map needs 4.4
    of its 16 planes on average."""
    planes, drone_side = ctx.planes, cfg.objectives != "paper"
    if planes.center.shape[0] == 0:
        return jnp.zeros(states.shape[0], states.dtype)
    half = jnp.asarray(cfg.dp, states.dtype)
    cams = camera_positions(states, cfg)
    origins = viewing_ray_origins(cams, half)
    group = min(NEED_GROUP, planes.center.shape[0])
    cols, real, groups = needed_columns(planes_the_hull_may_cross(cams, ctx.ee, half, planes, drone_side), group)

    def add_group(i, total):
        at = jax.lax.dynamic_slice(cols, (i * group,), (group,))
        use = jax.lax.dynamic_slice(real, (i * group,), (group,))
        block = jax.tree_util.tree_map(lambda a: a[at], planes)
        depth = max_of([ray_plane_depths(o, ctx.ee, block, drone_side) for o in origins])  # (G, N)
        return total + jnp.sum(jnp.where(use[:, None], depth * depth, 0.0), axis=0)

    return jax.lax.fori_loop(0, groups, add_group, jnp.zeros(states.shape[0], states.dtype))


def c7_manipulator_occlusion(states: jax.Array, ctx: Context, cfg: CostParams) -> jax.Array:
    """(N,) `objectives.c7_manipulator_occlusion` of states (N, 4), the ray model: the
    distances of only the occlusion polyline's segments that some ray of the chunk may come
    within ``robot_width`` of, `NEED_GROUP` segments at a time with the poses innermost; the
    per-pose term's values (a minimum is exact).

    A segment that `segments_the_rays_may_reach` rules out is further than robot_width from
    every ray: dropping it changes the minimum only where that minimum is at least
    robot_width, where c7 = min(d - robot_width, 0)^2 is 0 either way. The cone model
    (``occlusion_model: cone``) is vmapped per pose."""
    if cfg.occlusion_model == "cone" and cfg.objectives != "paper":
        return jax.vmap(lambda x: ob.c7_manipulator_occlusion(x, ctx, cfg))(states)
    pts = ob.occlusion_polyline(ctx, cfg)
    half = jnp.asarray(cfg.dp, states.dtype)
    cams = camera_positions(states, cfg)
    origins = viewing_ray_origins(cams, half)
    apex = components(ctx.ee)
    seg_p, seg_q = components(pts[:-1, None, :]), components(pts[1:, None, :])  # [x, y, z] of (S, 1)
    group = min(NEED_GROUP, pts.shape[0] - 1)
    needed = segments_the_rays_may_reach(cams, ctx.ee, pts, half, cfg.robot_width)
    cols, _, groups = needed_columns(needed, group)

    def nearer(i, d):
        at = jax.lax.dynamic_slice(cols, (i * group,), (group,))
        starts, ends = [x[at] for x in seg_p], [x[at] for x in seg_q]
        dist = [geo.segments_closest_components(o, apex, starts, ends)[2] for o in origins]  # (G, N) each
        return jnp.minimum(d, jnp.min(min_of(dist), axis=0))

    d = jax.lax.fori_loop(0, groups, nearer, jnp.full(states.shape[0], jnp.inf, states.dtype))
    return jnp.minimum(d - cfg.robot_width, 0.0) ** 2


# --------------------------------------------------------------------------- the weighted sum
VECTORISED_TERMS = {"c1": c1_environment_collision, "c2": c2_manipulator_collision}
PRUNED_TERMS = {"c6": c6_environment_occlusion, "c7": c7_manipulator_occlusion}
"""Terms of states (N, 4) that `total_costs` computes for only the planes or arm segments a
chunk of poses may need (the same values)."""
CHUNK = 4096  # poses per chunk at 16 planes; fewer with more planes (`chunk_size`)


def chunk_size(n: int, planes: int) -> int:
    """Poses per chunk for ``n`` poses against ``planes`` plane slabs: `CHUNK` at 16 planes,
    shrinking as the planes grow so that a chunk's (poses x planes) intermediates and its
    (poses x planes x planes) rank comparisons stay bounded (at least 64, at most n)."""
    return max(1, min(n, max(64, CHUNK * 16 * 16 // max(planes, 16) ** 2)))


def _chunk_costs(states: jax.Array, ctx: Context, cfg: CostParams, terms: tuple[str, ...]) -> jax.Array:
    weights = cfg.weights()
    p = [states[:, i : i + 1] for i in range(3)]
    total = jnp.zeros(states.shape[0], states.dtype)
    for name in terms:
        if name in VECTORISED_TERMS:
            total = total + weights[name] * VECTORISED_TERMS[name](p, ctx, cfg)
        elif name in PRUNED_TERMS:
            total = total + weights[name] * PRUNED_TERMS[name](states, ctx, cfg)
    rest = tuple(name for name in terms if name not in VECTORISED_TERMS and name not in PRUNED_TERMS)
    if rest:
        total = total + jax.vmap(lambda x: ob.total_cost(x, ctx, cfg, rest))(states)
    return total


def total_costs(
    states: jax.Array, ctx: Context, cfg: CostParams, terms: tuple[str, ...], size: int | None = None
) -> jax.Array:
    """(N,) `objectives.total_cost` of each state (N, 4) over ``terms``: c1, c2, c6 and c7 in
    the pose-innermost layout, the other terms vmapped per pose, in chunks of ``size`` poses
    (default `chunk_size`; the last padded with copies of the final state); (0,) for no
    states. Forward values only (c1, c2, c6 and c7 loop a traced number of times, which
    reverse-mode differentiation does not go through)."""
    n = states.shape[0]
    if n == 0:
        return jnp.zeros(0, states.dtype)
    size = min(n, size or chunk_size(n, ctx.planes.center.shape[0]))
    pad = -n % size
    if pad:
        states = jnp.concatenate([states, jnp.broadcast_to(states[-1:], (pad, states.shape[1]))])
    out = jax.lax.map(lambda chunk: _chunk_costs(chunk, ctx, cfg, terms), states.reshape(-1, size, states.shape[1]))
    return out.reshape(-1)[:n]


def to_tiles(a: jax.Array, tile: tuple[int, ...]) -> jax.Array:
    """(tiles, prod(tile), F): the cells of a grid ``a`` (n_1, ..., n_d, F) listed tile by tile
    (``tile[i]`` cells along axis i; tiles, and the cells in each, in row-major order), each
    axis first padded to a multiple of its tile with copies of its last cell."""
    grid, d = a.shape[:-1], a.ndim - 1
    a = jnp.pad(a, [(0, -n % t) for n, t in zip(grid, tile, strict=True)] + [(0, 0)], mode="edge")
    counts = [n // t for n, t in zip(a.shape[:-1], tile, strict=True)]
    a = a.reshape([m for c, t in zip(counts, tile, strict=True) for m in (c, t)] + [a.shape[-1]])
    a = a.transpose([*range(0, 2 * d, 2), *range(1, 2 * d, 2), 2 * d])
    return a.reshape(-1, math.prod(tile), a.shape[-1])


def from_tiles(x: jax.Array, grid: tuple[int, ...], tile: tuple[int, ...]) -> jax.Array:
    """The grid (n_1, ..., n_d) back from its `to_tiles` listing x (tiles, prod(tile))."""
    d = len(grid)
    counts = [-(-n // t) for n, t in zip(grid, tile, strict=True)]
    x = x.reshape(counts + list(tile)).transpose([i for k in range(d) for i in (k, d + k)])
    return x.reshape([c * t for c, t in zip(counts, tile, strict=True)])[tuple(slice(0, n) for n in grid)]


def tile_shape(grid: tuple[int, ...], cells: int) -> tuple[int, ...]:
    """Tile sides for a grid: about cells^(1/d) each, evened out so that the tiles cover each
    axis with the least padding (a 500^2 map in tiles of 63 x 63 at 4096 cells, 504^2)."""
    side = max(1, math.floor(cells ** (1.0 / len(grid)) + 1e-9))
    return tuple(-(-n // -(-n // side)) for n in grid)


def grid_costs(states: jax.Array, ctx: Context, cfg: CostParams, terms: tuple[str, ...]) -> jax.Array:
    """`total_costs` of a grid of states (..., 4) (a map, a slice, a volume), the grid's shape
    back. A grid of 2 or more axes is evaluated tile by tile, one tile a chunk (`to_tiles`;
    tiles of at most `chunk_size` cells: 63 x 63 for a 500^2 map, 16^3 for a 64^3 volume,
    at 16 planes), so that each chunk is a compact block of space and needs the exact
    distances of few planes and arm segments (`refine_needed`)."""
    grid = tuple(states.shape[:-1])
    if len(grid) < 2 or math.prod(grid) == 0:
        return total_costs(states.reshape(-1, states.shape[-1]), ctx, cfg, terms).reshape(grid)
    tile = tile_shape(grid, chunk_size(math.prod(grid), ctx.planes.center.shape[0]))
    # materialised: fused into the chunks' loop, the tiling cost 15-20 % of the map
    tiles = jax.lax.optimization_barrier(to_tiles(states, tile))
    costs = total_costs(tiles.reshape(-1, states.shape[-1]), ctx, cfg, terms, size=math.prod(tile))
    return from_tiles(costs.reshape(tiles.shape[:2]), grid, tile)
