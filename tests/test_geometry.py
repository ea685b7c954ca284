"""Geometry against independent references: analytic cases, scipy, brute force."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, minimize
from scipy.spatial.transform import Rotation

import jaxview as jv
from helpers import random_plane
from jaxview import geometry as geo
from jaxview.scene import Planes

F64 = jnp.float64


def slab_of(plane: jv.Plane):
    P = Planes.from_list([plane], capacity=1, dtype=F64)
    return P, (P.center[0], P.u[0], P.v[0], P.normal[0], P.half_size[0], P.half_thickness[0])


# --------------------------------------------------------------------------- references
def ref_box_slab_distance(center, half, plane: jv.Plane) -> float:
    """Exact distance between an axis-aligned box and a slab: a bound-constrained convex QP."""
    c, u, v, n = (np.array(a) for a in (plane.center, plane.u, plane.v, plane.normal))
    hs = np.array([plane.size[0] / 2, plane.size[1] / 2, plane.thickness / 2])
    basis = np.stack([u, v, n], axis=1)

    def f(z):
        d = z[:3] - (c + basis @ z[3:])
        return d @ d, np.concatenate([2 * d, -2 * basis.T @ d])

    bounds = [(center[i] - half[i], center[i] + half[i]) for i in range(3)] + [(-h, h) for h in hs]
    z0 = np.concatenate([center, np.zeros(3)])
    res = minimize(f, z0, jac=True, method="L-BFGS-B", bounds=bounds, options={"ftol": 1e-15, "gtol": 1e-12})
    return float(np.sqrt(max(res.fun, 0.0)))


def ref_segments_distance(p1, q1, p2, q2) -> float:
    def f(z):
        d = (p1 + z[0] * (q1 - p1)) - (p2 + z[1] * (q2 - p2))
        return d @ d, np.array([2 * d @ (q1 - p1), -2 * d @ (q2 - p2)])

    best = np.inf
    for z0 in ([0.5, 0.5], [0, 0], [1, 1], [0, 1], [1, 0]):
        res = minimize(
            f, z0, jac=True, method="L-BFGS-B", bounds=[(0, 1), (0, 1)], options={"ftol": 1e-15, "gtol": 1e-12}
        )
        best = min(best, res.fun)
    return float(np.sqrt(max(best, 0.0)))


def vertices_of_box(center, half):
    return np.asarray(center) + geo._CORNER_SIGNS * np.asarray(half)


def vertices_of_slab(plane: jv.Plane):
    c, u, v, n = (np.array(a) for a in (plane.center, plane.u, plane.v, plane.normal))
    hs = np.array([plane.size[0] / 2, plane.size[1] / 2, plane.thickness / 2])
    return c + (geo._CORNER_SIGNS * hs) @ np.stack([u, v, n])


def ref_penetration_depth(va: np.ndarray, vb: np.ndarray) -> float:
    """Minimum translation distance of two overlapping polytopes by brute force:
    the smallest projection overlap over 20k directions, refined by Nelder-Mead."""

    def overlap(d):
        d = d / np.linalg.norm(d)
        pa, pb = va @ d, vb @ d
        return min(pa.max() - pb.min(), pb.max() - pa.min())

    dirs = np.random.default_rng(0).normal(size=(20000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pa, pb = va @ dirs.T, vb @ dirs.T
    ov = np.minimum(pa.max(0) - pb.min(0), pb.max(0) - pa.min(0))
    best = dirs[np.argmin(ov)]
    res = minimize(lambda d: overlap(d), best, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-12})
    return float(min(ov.min(), res.fun))


def ref_hull_intersects_slab(cam, half, apex, plane: jv.Plane) -> bool:
    """LP feasibility: is some convex combination of hull vertices inside the slab?"""
    pts = np.vstack([vertices_of_box(cam, half), apex[None]])
    c, u, v, n = (np.array(a) for a in (plane.center, plane.u, plane.v, plane.normal))
    hs = np.array([plane.size[0] / 2, plane.size[1] / 2, plane.thickness / 2])
    A = np.stack([u, v, n]) @ (pts - c).T  # local coordinates of each vertex (3, 9)
    A_ub = np.vstack([A, -A])
    b_ub = np.concatenate([hs, hs])
    res = linprog(
        np.zeros(len(pts)),
        A_ub=A_ub,
        b_ub=b_ub,
        A_eq=np.ones((1, len(pts))),
        b_eq=[1.0],
        bounds=[(0, None)] * len(pts),
        method="highs",
    )
    return res.status == 0


# --------------------------------------------------------------------------- analytic cases
def test_drone_facing_a_wall_is_exact():
    wall = jv.Plane("wall", (1.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (2.0, 2.0), 0.02)
    P, _ = slab_of(wall)
    half = jnp.array([0.14, 0.14, 0.04])
    for gap in (0.5, 0.1, 0.0, -0.05):
        center = jnp.array([1.0 - 0.01 - 0.14 - gap, 0.2, 1.1])
        np.testing.assert_allclose(geo.box_planes_separation(center, half, P)[0], gap, atol=1e-12)


def test_hull_fully_behind_a_panel():
    # EE 0.2 m in front of a large panel at x = 0.5 (normal -x), drone behind it looking back.
    panel = jv.Plane("panel", (0.5, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (2.0, 2.0))
    P, slab = slab_of(panel)
    ee = jnp.array([0.3, 0.0, 1.0])
    cam = jnp.array([0.75, 0.0, 1.0])
    half = jnp.array([0.05, 0.05, 0.02])
    depth = geo.rays_planes_penetration(geo.viewing_ray_origins(cam, half), ee, P)[0]
    # the nearer end of every ray is the EE, 0.2 m in front of the mid-surface
    np.testing.assert_allclose(depth, 0.2, atol=1e-12)
    exact = -geo.hull_slab_separation(cam, half, ee, *slab)
    np.testing.assert_allclose(exact, 0.2 + 0.01, atol=1e-12)  # + half the slab thickness


def test_segment_grazing_an_edge():
    # a segment parallel to z passing 0.03 m beside the x-edge of a unit box
    p, q = jnp.array([0.53, 0.2, -1.0]), jnp.array([0.53, 0.2, 1.0])
    np.testing.assert_allclose(geo.segment_box_separation(p, q, jnp.zeros(3), jnp.full(3, 0.5)), 0.03, atol=1e-12)
    # two skew segments grazing at a known distance
    d = geo.segments_distance(
        jnp.array([-1.0, 0, 0]), jnp.array([1.0, 0, 0]), jnp.array([0.0, -1, 0.07]), jnp.array([0.0, 1, 0.07])
    )
    np.testing.assert_allclose(d, 0.07, atol=1e-12)


# --------------------------------------------------------------------------- random references
def test_box_slab_against_scipy_on_1000_cases(rng):
    half = np.array([0.14, 0.14, 0.04])
    errs, ratios, n_sep = [], [], 0
    f = jax.jit(lambda c, P: geo.box_planes_separation(c, jnp.asarray(half), P)[0])
    for _ in range(1000):
        plane = random_plane(rng)
        P, _ = slab_of(plane)
        center = rng.uniform(-0.8, 0.8, 3)
        sat = float(f(jnp.asarray(center), P))
        exact = ref_box_slab_distance(center, half, plane)
        if exact > 1e-6:
            n_sep += 1
            assert sat > 0, (sat, exact)  # the sign is exact
            assert sat <= exact + 1e-7  # a lower bound when disjoint
            ratios.append(sat / exact)
        else:
            assert sat <= 1e-7
        errs.append(abs(max(sat, 0) - exact))
    assert n_sep > 300
    # worst case is vertex-vertex closest features: 1/sqrt(3)
    assert min(ratios) >= 1 / np.sqrt(3) - 1e-6
    print(f"box-slab: {n_sep} disjoint cases, sat/exact min {min(ratios):.3f} median {np.median(ratios):.3f}")


def test_box_slab_penetration_is_exact(rng):
    half = np.array([0.14, 0.14, 0.04])
    worst, checked = 0.0, 0
    while checked < 60:
        plane = random_plane(rng, spread=0.1)
        center = rng.uniform(-0.15, 0.15, 3)
        P, _ = slab_of(plane)
        sat = float(geo.box_planes_separation(jnp.asarray(center), jnp.asarray(half), P)[0])
        if sat >= -1e-4:
            continue
        ref = ref_penetration_depth(vertices_of_box(center, half), vertices_of_slab(plane))
        assert -sat <= ref + 1e-9  # every SAT axis bounds the MTV from above; ref is a minimum
        worst = max(worst, ref - (-sat))
        checked += 1
    assert worst < 2e-3, worst


def test_segments_distance_against_scipy_on_1000_cases(rng):
    f = jax.jit(geo.segments_distance)
    errs = []
    for i in range(1000):
        p1, q1, p2, q2 = (rng.uniform(-1, 1, 3) for _ in range(4))
        if i % 10 == 0:
            q2 = p2 + 0.7 * (q1 - p1)  # parallel
        if i % 10 == 1:
            q1 = p1.copy()  # zero length
        if i % 10 == 2:
            q1, q2 = p1.copy(), p2.copy()  # both points
        d = float(f(*(jnp.asarray(a) for a in (p1, q1, p2, q2))))
        errs.append(abs(d - ref_segments_distance(p1, q1, p2, q2)))
    assert max(errs) < 1e-6, max(errs)
    print(f"segment-segment: max abs error {max(errs):.2e} m over 1000 cases")


def test_hull_slab_sign_against_lp_and_rays_bound_exact(rng):
    half = np.array([0.05, 0.05, 0.02])
    missed_depths, agree = [], 0
    separation = jax.jit(geo.hull_slab_separation)
    penetration = jax.jit(lambda cam, h, apex, P: geo.rays_planes_penetration(geo.viewing_ray_origins(cam, h), apex, P))
    for _ in range(1000):
        plane = random_plane(rng)
        P, slab = slab_of(plane)
        cam, apex = rng.uniform(-1, 1, 3), rng.uniform(-0.6, 0.6, 3)
        exact = float(separation(jnp.asarray(cam), jnp.asarray(half), jnp.asarray(apex), *slab))
        rays = float(penetration(jnp.asarray(cam), jnp.asarray(half), jnp.asarray(apex), P)[0])
        lp = ref_hull_intersects_slab(cam, half, apex, plane)
        if abs(exact) > 1e-7:
            assert (exact < 0) == lp
            agree += 1
        assert rays <= max(-exact, 0.0) + 1e-9  # lower bound of the exact penetration depth
        if rays == 0.0 and exact < 0:
            missed_depths.append(-exact)
    assert agree > 950
    # misses are corner pokes between rays: shallow compared with the panels
    assert not missed_depths or max(missed_depths) < 0.1


def test_segment_box_sign_and_bound(rng):
    half = np.array([0.14, 0.14, 0.04])
    for _ in range(300):
        p, q, c = rng.uniform(-0.6, 0.6, 3), rng.uniform(-0.6, 0.6, 3), rng.uniform(-0.3, 0.3, 3)

        def f(z, p=p, q=q):
            d = (p + z[0] * (q - p)) - z[1:]
            return d @ d

        bounds = [(0, 1)] + [(c[i] - half[i], c[i] + half[i]) for i in range(3)]
        exact = np.sqrt(
            max(
                minimize(
                    f, np.r_[0.5, c], method="L-BFGS-B", bounds=bounds, options={"ftol": 1e-15, "gtol": 1e-12}
                ).fun,
                0,
            )
        )
        sat = float(geo.segment_box_separation(jnp.asarray(p), jnp.asarray(q), jnp.asarray(c), jnp.asarray(half)))
        if exact > 1e-5:
            assert 0 < sat <= exact + 1e-7
        else:
            assert sat <= 1e-6


# --------------------------------------------------------------------------- properties
vec = st.lists(st.floats(-1, 1, allow_nan=False), min_size=3, max_size=3).map(np.array)


@settings(max_examples=150, deadline=None)
@given(vec, vec, vec, vec, st.floats(-np.pi, np.pi), vec)
@example(  # found by hypothesis: a V of two segments at 6e-8 rad, solved as parallel
    np.array([0.0, 1.0, 2**-24]),
    np.array([0.0, 0.0, 2**-24]),
    np.array([0.0, 0.0, 2**-24]),
    np.zeros(3) + [0, 1, 0],
    0.0,
    np.zeros(3),
)
def test_segments_distance_properties(p1, q1, p2, q2, angle, shift):
    d = float(geo.segments_distance(*(jnp.asarray(a) for a in (p1, q1, p2, q2))))
    assert d >= 0
    # a segment of about a micrometre or less is a point to the algorithm (squared length vs 1e-12),
    # which may move the result by up to its length: the tolerance allows that, and only that
    lengths = np.linalg.norm(q1 - p1), np.linalg.norm(q2 - p2)
    tol = 1e-9 + (2 * min(lengths) if min(lengths) < 1e-5 else 0.0)
    # segments within ~3e-5 rad of parallel are solved as parallel, which is off by at most
    # max length x sin(angle) (measured 0.95 of it on 3000 near-parallel cases against scipy),
    # e.g. two segments meeting in a V at 6e-8 rad: 6e-8 one way round, 0 the other
    sin = np.linalg.norm(np.cross(q1 - p1, q2 - p2)) / max(lengths[0] * lengths[1], 1e-300)
    tol += 2 * max(lengths) * sin if sin < 1e-4 else 0.0
    assert abs(d - float(geo.segments_distance(*(jnp.asarray(a) for a in (p2, q2, p1, q1))))) < tol
    R = Rotation.from_rotvec(angle * np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])).as_matrix()
    moved = [jnp.asarray(R @ a + shift) for a in (p1, q1, p2, q2)]
    assert abs(d - float(geo.segments_distance(*moved))) < tol


@settings(max_examples=100, deadline=None)
@given(vec, vec)
def test_box_slab_translation_invariant_and_disjoint_positive(center, shift):
    plane = jv.Plane("w", (0.2, -0.1, 0.3), (0.0, 0.6, 0.8), (1.0, 0.0, 0.0), (0.6, 0.4))
    moved = jv.Plane("w", tuple(np.array(plane.center) + shift), plane.normal, plane.u, plane.size)
    half = jnp.array([0.14, 0.14, 0.04])
    a = geo.box_planes_separation(jnp.asarray(center), half, slab_of(plane)[0])[0]
    b = geo.box_planes_separation(jnp.asarray(center + shift), half, slab_of(moved)[0])[0]
    assert abs(float(a) - float(b)) < 1e-9
    if ref_box_slab_distance(center, np.asarray(half), plane) > 1e-6:
        assert float(a) > 0


def test_degenerate_inputs_have_finite_gradients():
    z = jnp.zeros(3)
    fns = [
        lambda p: geo.segments_distance(p, p, z, z),  # two coincident points
        lambda p: geo.segment_box_separation(p, p, z, jnp.full(3, 0.1)),
        lambda p: geo.angle_between(p, z),
        lambda p: geo.safe_norm(p),
        lambda p: geo.rays_planes_penetration(geo.viewing_ray_origins(p, jnp.zeros(3)), p, Planes.empty(4, F64)).sum(),
    ]
    for f in fns:
        g = jax.grad(f)(z)
        assert bool(jnp.all(jnp.isfinite(g))), f


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_closest_plane_point(dtype, panel_scene):
    P = panel_scene.to_planes(dtype=dtype)
    ee = jnp.asarray([0.74, 0.2, 0.6], dtype)
    cp, dist, any_valid = geo.closest_plane_point(ee, P)
    np.testing.assert_allclose(cp, [0.8, 0.2, 0.6], atol=1e-6)
    np.testing.assert_allclose(dist, 0.06, atol=1e-6)
    assert bool(any_valid)
    cp, dist, any_valid = geo.closest_plane_point(ee, Planes.empty(8, dtype))
    assert not bool(any_valid) and float(dist) == 0.0


# --------------------------------------------------------------------------- exact distances
def _random_obb(rng):
    return rng.uniform(-1, 1, 3), Rotation.random(random_state=rng).as_matrix(), rng.uniform(0.005, 0.4, 3)


def _obb_sat(ca, Ra, ha, cb, Rb, hb) -> float:
    """Separation of two oriented boxes over their 15 SAT axes (numpy; > 0: disjoint)."""
    best = -np.inf
    for w in [*Ra, *Rb, *(np.cross(a, b) for a in Ra for b in Rb)]:
        if np.linalg.norm(w) < 1e-9:
            continue
        w = w / np.linalg.norm(w)
        best = max(best, abs(w @ (cb - ca)) - np.abs(Ra @ w) @ ha - np.abs(Rb @ w) @ hb)
    return best


def test_box_box_brute_force_against_scipy(rng):
    """The feature-pair reference itself against a bound-constrained QP."""
    for plane in (random_plane(rng) for _ in range(60)):
        center, half = rng.uniform(-1.5, 1.5, 3), rng.uniform(0.02, 0.3, 3)
        P, (c, u, v, n, hs, t) = slab_of(plane)
        d = float(geo.box_box_distance_brute(center, jnp.eye(3), half, c, jnp.stack([u, v, n]), jnp.append(hs, t)))
        if geo.box_planes_separation(jnp.asarray(center), jnp.asarray(half), P)[0] > 1e-6:
            assert d == pytest.approx(ref_box_slab_distance(center, half, plane), rel=1e-5, abs=1e-7)


def test_box_slabs_distance_equals_brute_force_on_1000_cases(rng):
    planes = Planes.from_list([random_plane(rng, f"p{i}") for i in range(1000)], capacity=1000, dtype=F64)
    centers, halves = jnp.asarray(rng.uniform(-1.5, 1.5, (1000, 3))), jnp.asarray(rng.uniform(0.02, 0.3, (1000, 3)))
    one = jax.tree.map(lambda a: a[:, None], planes)  # 1000 single-plane sets

    def both(c, h, p):
        sat = geo.box_planes_separation(c, h, p)[0]
        fast = geo.box_slabs_distance(c, h, p)[0]
        axes = jnp.stack([p.u[0], p.v[0], p.normal[0]])
        brute = geo.box_box_distance_brute(
            c, jnp.eye(3), h, p.center[0], axes, jnp.append(p.half_size[0], p.half_thickness[0])
        )
        return sat, fast, brute

    sat, fast, brute = (np.asarray(a) for a in jax.jit(jax.vmap(both))(centers, halves, one))
    apart = sat > 1e-9
    assert apart.sum() > 900
    np.testing.assert_allclose(fast[apart], brute[apart], rtol=1e-9, atol=1e-12)


def test_segment_box_distance_equals_brute_force(rng):
    p, q = jnp.asarray(rng.uniform(-1, 1, (1000, 3))), jnp.asarray(rng.uniform(-1, 1, (1000, 3)))
    centers, halves = jnp.asarray(rng.uniform(-0.5, 0.5, (1000, 3))), jnp.asarray(rng.uniform(0.02, 0.3, (1000, 3)))

    def both(p, q, c, h):
        starts, ends = geo.box_edges(c, jnp.eye(3), h)
        brute = jnp.minimum(
            jnp.min(geo.point_box_distance(jnp.stack([p, q]), c, jnp.eye(3), h)),
            jnp.min(geo.segments_distance(p, q, starts, ends)),
        )
        return geo.segment_box_separation(p, q, c, h), geo.segment_box_distance(p, q, c, h), brute

    sat, fast, brute = (np.asarray(a) for a in jax.jit(jax.vmap(both))(p, q, centers, halves))
    apart = sat > 1e-9
    assert apart.sum() > 800
    np.testing.assert_allclose(fast[apart], brute[apart], rtol=1e-9, atol=1e-12)


def test_obb_reference_sat_agrees_with_brute_force_sign(rng):
    """Disjoint random box pairs have a positive brute-force distance at least their SAT separation."""
    for _ in range(200):
        a, b = _random_obb(rng), _random_obb(rng)
        sep = _obb_sat(*a, *b)
        if sep > 1e-6:
            assert float(geo.box_box_distance_brute(*a, *b)) >= sep - 1e-9


def _slab(center, u, normal, size, thickness):
    u, n = np.asarray(u, float), np.asarray(normal, float)
    u, n = u / np.linalg.norm(u), n / np.linalg.norm(n)
    return Planes.from_list([jv.Plane("tie", tuple(center), tuple(n), tuple(u), tuple(size), thickness)], 1, F64)


def test_exact_ties_cutting_a_corner_of_a_face():
    """An edge-cross axis with an exact zero component (a yawed slab whose u is exactly
    horizontal) and a contact that cuts only a corner of the box's top face: supporting
    on sign(w) alone picks a face midline and read 0.22 m for 0.1 m (review of issue 10);
    ties go to the other shape's side."""
    s = np.sqrt(0.5)
    u = np.array([s, -s, 0.0])  # exactly horizontal, yawed 45 degrees
    tilt = np.radians(30)
    normal = np.cross(u, np.array([s * np.cos(tilt), s * np.cos(tilt), np.sin(tilt)]))
    normal = normal if normal[2] < 0 else -normal
    down = np.cross(normal, u)
    down = down if down[2] < 0 else -down  # along the slab, downhill
    edge_mid = np.array([0.85, 0.85, 1.1])  # its low edge 0.1 above the top face, over the (1, 1) corner
    center = edge_mid - down * 0.5
    planes = _slab(center, u, normal, (1.0, 1.0), 1e-3)
    box_c, box_h = jnp.zeros(3, F64), jnp.ones(3, F64)
    P = planes
    axes = jnp.stack([P.u[0], P.v[0], P.normal[0]])
    brute = float(
        geo.box_box_distance_brute(
            box_c, jnp.eye(3), box_h, P.center[0], axes, jnp.append(P.half_size[0], P.half_thickness[0])
        )
    )
    signed = float(geo.signed_box_planes_distance(box_c, box_h, P)[0])
    assert signed == pytest.approx(brute, abs=1e-9)
    assert float(geo.box_slabs_distance(box_c, box_h, P)[0]) == pytest.approx(brute, abs=1e-9)


def test_segment_parallel_to_a_face_cutting_its_corner():
    """A segment parallel to the top face, cutting its corner: the closest pair is the
    segment and the box's corner-adjacent edges, found by checking all 12 edges."""
    p, q = jnp.asarray([-0.5, 1.2, 1.1]), jnp.asarray([1.2, 0.3, 1.1])
    c, h = jnp.zeros(3), jnp.ones(3)
    assert float(geo.segment_box_distance(p, q, c, h)) == pytest.approx(0.1, abs=1e-9)
    p2, q2 = jnp.asarray([0.5, 1.6, 1.1]), jnp.asarray([1.6, 0.5, 1.1])  # 0.1 above, 0.1/sqrt 2 beside the corner edge
    assert float(geo.segment_box_distance(p2, q2, c, h)) == pytest.approx(np.sqrt(0.1**2 + 0.1**2 / 2), abs=1e-9)


def test_tie_prone_planes_equal_brute_force(rng):
    """1000 slabs whose axes make exact zeros in the edge-cross axes (axis-aligned, yawed
    by 45 degrees, tilted by 30, in-plane rotations of 0 or 45), near a box: exact."""
    s2 = np.sqrt(0.5)
    normals = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (s2, s2, 0), (s2, -s2, 0), (0.5 * s2 * 1.0, 0.5 * s2, np.sqrt(3) / 2)]
    made = []
    for i in range(1000):
        n = np.asarray(normals[rng.integers(len(normals))], float)
        n /= np.linalg.norm(n)
        a = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        u = a if rng.random() < 0.5 else (a + b) * s2  # exactly horizontal, or rotated 45 in-plane
        center = rng.uniform(-1.6, 1.6, 3)
        made.append(jv.Plane(f"t{i}", tuple(center), tuple(n), tuple(u), tuple(rng.uniform(0.2, 2.0, 2)), 0.02))
    planes = Planes.from_list(made, capacity=1000, dtype=F64)
    one = jax.tree.map(lambda x: x[:, None], planes)
    box_c, box_h = jnp.zeros(3, F64), jnp.asarray([0.5, 0.4, 0.3], F64)

    def both(p):
        axes = jnp.stack([p.u[0], p.v[0], p.normal[0]])
        brute = geo.box_box_distance_brute(
            box_c, jnp.eye(3), box_h, p.center[0], axes, jnp.append(p.half_size[0], p.half_thickness[0])
        )
        return geo.box_planes_separation(box_c, box_h, p)[0], geo.box_slabs_distance(box_c, box_h, p)[0], brute

    sat, fast, brute = (np.asarray(x) for x in jax.jit(jax.vmap(both))(one))
    apart = sat > 1e-9
    assert apart.sum() > 300
    np.testing.assert_allclose(fast[apart], brute[apart], rtol=1e-9, atol=1e-12)


def _refine_case(rng, n=12):
    bound = jnp.asarray(rng.uniform(0.0, 1.0, n))
    exact = bound * jnp.asarray(rng.uniform(1.0, 1.7, n))  # the SAT bound is within 1/sqrt(3)
    return bound, exact


@pytest.mark.parametrize("k", [1, 3, 5])
def test_refine_nearest_is_a_lower_bound_exact_below_the_cap(rng, k):
    for _ in range(50):
        bound, exact = _refine_case(rng)
        got = np.asarray(geo.refine_nearest(bound, lambda take, exact=exact: take(exact), k))
        b, e = np.asarray(bound), np.asarray(exact)
        cap = np.sort(b)[k]  # the (k+1)-th smallest bound
        assert np.all(got >= b - 1e-12) and np.all(got <= e + 1e-12)
        np.testing.assert_allclose(got[e <= cap], e[e <= cap], atol=1e-12)
        assert np.sum(got != b) <= k  # at most k exact evaluations were used


def test_refine_nearest_is_continuous_where_the_ranking_swaps(rng):
    """Item 0's bound slides past item 1's: the refined values move continuously."""
    bound, exact = _refine_case(rng, n=4)
    exact = exact.at[:2].set(jnp.asarray([0.9, 0.8]))
    k = 1

    def at(b0):
        b = bound.at[0].set(b0).at[1].set(0.5)
        return np.asarray(geo.refine_nearest(b, lambda take: jnp.maximum(take(exact), take(b)), k))

    bound = bound.at[2:].set(jnp.asarray([0.7, 0.75]))
    before, after = at(0.5 - 1e-7), at(0.5 + 1e-7)
    np.testing.assert_allclose(before, after, atol=1e-6)


def test_refine_nearest_skips_invalid_items_and_takes_all_when_k_covers_them(rng):
    bound, exact = _refine_case(rng, n=6)
    valid = jnp.asarray([False, True, True, True, True, True])
    bound = bound.at[0].set(-1.0)  # the nearest, but padding
    got = np.asarray(geo.refine_nearest(bound, lambda take: take(exact), 2, valid))
    assert got[0] == -1.0  # not refined: left at its bound
    np.testing.assert_allclose(geo.refine_nearest(bound, lambda take: exact if take is None else take(exact), 6), exact)


def test_nearest_plane_distances_match_every_plane_exact(rng, panel_scene):
    """On the bundled scene, the terms' nearest-4 distances equal the all-exact ones for
    every plane at most the 5th SAT bound away, and are lower bounds beyond."""
    planes = panel_scene.to_planes(dtype=jnp.float64)
    half = jnp.asarray([0.14, 0.14, 0.04])
    centers = jnp.asarray(rng.uniform([-1.5, -1.5, 0.2], [1.5, 1.5, 1.8], (500, 3)))

    @jax.jit
    @jax.vmap
    def distances(c):
        return (
            geo.signed_box_planes_distance(c, half, planes),
            geo.signed_box_planes_distance(c, half, planes, nearest=4),
            geo.box_planes_separation(c, half, planes),
        )

    n = planes.count
    for full, near, sat in zip(*(np.asarray(a)[:, :n] for a in distances(centers)), strict=True):
        cap = np.sort(sat)[4]
        assert np.all(near <= full + 1e-9) and np.all(near >= sat - 1e-9)
        np.testing.assert_allclose(near[full <= cap], full[full <= cap], atol=1e-9)


def test_nearest_refinement_takes_numpy_inputs(panel_scene):
    """Host arrays (numpy keypoints and planes, as scripts pass them) work under jit."""
    planes = jax.tree_util.tree_map(np.asarray, panel_scene.to_planes())
    pts = np.linspace([0.0, 0.0, 0.2], [0.4, 0.1, 1.0], 7).astype(np.float32)
    c, half = jnp.asarray([0.5, 0.5, 1.0]), jnp.asarray([0.14, 0.14, 0.04])
    d_pl = jax.jit(lambda c: geo.signed_box_planes_distance(c, half, planes, nearest=4))(c)
    d_seg = jax.jit(lambda c: geo.signed_polyline_box_distance(pts, c, half, nearest=3))(c)
    assert np.isfinite(d_pl).all() and np.isfinite(d_seg).all()


def test_refine_nearest_with_few_valid_items_k0_and_its_gradient(rng):
    bound, exact = _refine_case(rng, n=6)
    valid = jnp.asarray([True, True, False, False, False, False])
    got = np.asarray(geo.refine_nearest(bound, lambda take: take(exact), 4, valid))
    np.testing.assert_allclose(got[:2], np.asarray(exact)[:2])  # both valid items refined, exact
    np.testing.assert_array_equal(geo.refine_nearest(bound, lambda take: take(exact), 0), bound)  # k = 0: the bounds

    def f(scale):  # a smooth path through the refinement: its gradient against central differences
        b = bound * scale
        return jnp.sum(geo.refine_nearest(b, lambda take: take(b) * 1.3, 3))

    g = jax.grad(f)(1.0)
    fd = (f(1.0 + 1e-6) - f(1.0 - 1e-6)) / 2e-6
    np.testing.assert_allclose(g, fd, rtol=1e-5)


def test_interior_edges_distance_is_the_line_distance_only_inside_both_edges():
    """Crossing edges 0.3 apart: their line distance; the same lines with one edge moved
    past the crossing, or two parallel edges: FAR (the corners cover those cases)."""
    p1, d1 = jnp.asarray([0.0, 0.0, 0.0]), jnp.asarray([1.0, 0.0, 0.0])  # x in [-1, 1]
    p2, d2 = jnp.asarray([0.2, 0.1, 0.3]), jnp.asarray([0.0, 0.5, 0.0])  # y in [-0.4, 0.6], above
    assert float(geo.interior_edges_distance(p1, d1, p2, d2)) == pytest.approx(0.3, abs=1e-7)
    past = p2 + jnp.asarray([0.0, 0.8, 0.0])  # y in [0.4, 1.4]: the crossing y = 0 lies outside
    assert float(geo.interior_edges_distance(p1, d1, past, d2)) == geo.FAR
    assert float(geo.interior_edges_distance(p1, d1, p2, jnp.asarray([0.5, 0.0, 0.0]))) == geo.FAR
    # broadcasting over pairs, and a finite gradient in both branches
    grad = jax.grad(lambda p: jnp.sum(geo.interior_edges_distance(p1, d1, jnp.stack([p, p + 0.8 * d2 * 2]), d2)))(p2)
    assert np.isfinite(np.asarray(grad)).all() and float(grad[2]) == pytest.approx(1.0, abs=1e-6)


# --------------------------------------------------------------------------- blocked and one-hot forms
@pytest.mark.parametrize("drone_side", [False, True])
def test_blocked_ray_penetration_equals_one_block(rng, drone_side):
    """`rays_planes_penetration` in blocks of 8 rays x 16 planes (9 rays, 20 planes in a
    capacity of 32: two blocks each way) equals the one-block computation, value and gradient."""
    planes = Planes.from_list([random_plane(rng, f"p{i}", spread=0.6) for i in range(20)], capacity=32, dtype=F64)
    apex = jnp.asarray([0.1, 0.0, 0.05])

    def depth(c, fn):
        return fn(geo.viewing_ray_origins(c, jnp.asarray([0.05, 0.05, 0.02])), apex, planes, drone_side)

    blocked_depth = jax.jit(lambda c: depth(c, geo.rays_planes_penetration))
    whole_depth = jax.jit(lambda c: depth(c, geo.ray_block_penetration))
    blocked_grad = jax.jit(jax.grad(lambda c: depth(c, geo.rays_planes_penetration).sum()))
    whole_grad = jax.jit(jax.grad(lambda c: depth(c, geo.ray_block_penetration).sum()))
    cut = 0
    for _ in range(20):
        cam = jnp.asarray(rng.uniform(-1.0, 1.0, 3))

        blocked, whole = blocked_depth(cam), whole_depth(cam)
        np.testing.assert_array_equal(blocked, whole)
        cut += int(np.sum(np.asarray(whole) > 0.0))
        np.testing.assert_allclose(blocked_grad(cam), whole_grad(cam), atol=1e-12)
    assert cut >= 10  # planes do cut the hulls: the comparison is not of zeros alone


def test_nearest_ranks_are_a_stable_argsort(rng):
    for _ in range(50):
        key = jnp.asarray(rng.integers(0, 5, 12).astype(float))  # many ties
        key = key.at[rng.integers(0, 12)].set(jnp.inf)
        expected = np.empty(12, int)
        expected[np.argsort(np.asarray(key), kind="stable")] = np.arange(12)
        np.testing.assert_array_equal(geo.nearest_ranks(key), expected)


@pytest.mark.parametrize("k", [0, 1, 3, 5])
def test_refine_nearest_one_hot_equals_gather(rng, k):
    """The two picks refine the same items in the same order: equal values and gradients,
    with ties and invalid items, under jit and vmap."""
    bound = jnp.asarray(np.round(rng.uniform(0.0, 1.0, (64, 8)), 1))  # rounded: ties
    valid = jnp.asarray(rng.uniform(size=(64, 8)) > 0.2)

    def refined(b, v, pick):
        return geo.refine_nearest(b, lambda take: take(b) * 1.3 + 0.01 * take(jnp.arange(8.0)), k, v, pick)

    one_hot = jax.jit(jax.vmap(lambda b, v: refined(b, v, "one_hot")))(bound, valid)
    gather = jax.jit(jax.vmap(lambda b, v: refined(b, v, "gather")))(bound, valid)
    np.testing.assert_array_equal(one_hot, gather)
    g1 = jax.grad(lambda b: refined(b, valid[0], "one_hot").sum())(bound[0])
    g2 = jax.grad(lambda b: refined(b, valid[0], "gather").sum())(bound[0])
    np.testing.assert_array_equal(g1, g2)
    with pytest.raises(ValueError, match="pick"):
        geo.refine_nearest(bound[0], lambda take: take(bound[0]), 2, pick="sort")


def test_signed_distances_are_the_same_with_either_pick(rng, panel_scene):
    """c1's and c2's distances (the nearest 4 slabs, the nearest 3 segments) with one-hot picks
    equal the gathered ones on random drone positions of the bundled scene."""
    planes = panel_scene.to_planes(dtype=F64)
    half = jnp.asarray([0.14, 0.14, 0.04])
    pts = jnp.asarray(np.linspace([0.0, 0.0, 0.2], [0.4, 0.1, 1.0], 7))
    centers = jnp.asarray(rng.uniform([-1.5, -1.5, 0.2], [1.5, 1.5, 1.8], (300, 3)))

    def both(c, pick):
        return (
            geo.signed_box_planes_distance(c, half, planes, nearest=4, pick=pick),
            geo.signed_polyline_box_distance(pts, c, half, nearest=3, pick=pick),
        )

    a = jax.jit(jax.vmap(lambda c: both(c, "one_hot")))(centers)
    b = jax.jit(jax.vmap(lambda c: both(c, "gather")))(centers)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
