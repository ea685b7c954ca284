"""Pure geometry for the rerun views (numpy only): capsules along a polyline, the viewing
hull as a mesh, pinhole matrices, and the cost map's colours, pixels and textured quad.

Conventions as in the rest of jaxview: world frame z up, metres, radians; quaternions
here are rerun's ``x, y, z, w`` order (not MuJoCo's ``w, x, y, z``).
"""

from __future__ import annotations

import numpy as np

# Rotation taking the pinhole's RDF axes (x right, y down, z forward: rerun's default
# camera_xyz) to the drone body (x forward, y left, z up), as the MJCF camera is mounted.
BODY_FROM_RDF = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# A 9-stop approximation of matplotlib's ``magma_r`` (light = cheap), so logging needs no matplotlib.
MAGMA_R = np.array(
    [
        [252, 253, 191],
        [254, 194, 135],
        [251, 135, 97],
        [229, 80, 100],
        [181, 54, 122],
        [129, 37, 129],
        [79, 18, 123],
        [28, 16, 68],
        [0, 0, 4],
    ],
    float,
)

# The 6 faces of a cuboid as corner indices (corner k has x, y, z signs from bits 0, 1, 2 of k),
# counter-clockwise seen from outside; and each face's outward axis (0..2) and sign.
_FACES = np.array([[0, 4, 6, 2], [1, 3, 7, 5], [0, 1, 5, 4], [2, 6, 7, 3], [0, 2, 3, 1], [4, 5, 7, 6]])
_FACE_AXIS = np.array([0, 0, 1, 1, 2, 2])
_FACE_SIGN = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0])


def intrinsics(fx: float, fy: float, width: int, height: int) -> np.ndarray:
    """(3, 3) pinhole matrix (px), principal point at the image centre."""
    return np.array([[fx, 0.0, width / 2], [0.0, fy, height / 2], [0.0, 0.0, 1.0]])


def quat_z_to(directions) -> np.ndarray:
    """x, y, z, w quaternions (..., 4) turning +z onto each of ``directions`` (..., 3) (identity for a zero vector)."""
    d = np.asarray(directions, float)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    u = np.where(n > 1e-12, d / np.maximum(n, 1e-300), [0.0, 0.0, 1.0])
    q = np.stack([-u[..., 1], u[..., 0], np.zeros_like(u[..., 0]), 1.0 + u[..., 2]], axis=-1)  # (z x u, 1 + z.u)
    opposite = u[..., 2] < -1 + 1e-9  # half a turn about x
    q = np.where(opposite[..., None], [1.0, 0.0, 0.0, 0.0], q)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def polyline_capsules(points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capsules along a polyline (K, 3) (m): (lengths (K-1,), translations (K-1, 3), quaternions (K-1, 4)),
    each capsule's axis running from its translation along its rotated +z (rerun's `Capsules3D`)."""
    p = np.asarray(points, float)
    seg = p[1:] - p[:-1]
    return np.linalg.norm(seg, axis=1), p[:-1], quat_z_to(seg)


def occlusion_axis(points, reach: float) -> np.ndarray:
    """(..., K, 3) the occlusion hull's axis: the arm polyline with its last point moved ``reach``
    (0..1) of the way from the last joint to the EE (`jaxview.objectives.occlusion_polyline`)."""
    p = np.array(points, float)
    p[..., -1, :] = p[..., -2, :] + reach * (p[..., -1, :] - p[..., -2, :])
    return p


def cuboid_corners(center, half) -> np.ndarray:
    """(8, 3) corners of an axis-aligned cuboid; corner k takes the + side on axis j when bit j of k is set."""
    signs = np.array([[1 if k >> j & 1 else -1 for j in range(3)] for k in range(8)], float)
    return np.asarray(center, float) + signs * np.asarray(half, float)


def cuboid_apex_hull(center, half, apex) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull of an axis-aligned cuboid and a point: (vertices (9, 3), triangles (M, 3)),
    outward-facing. The viewing hull: the Delta-p cuboid at the camera and the EE as apex.

    The faces the apex sees are replaced by triangles from the apex to their outline;
    an apex inside the cuboid leaves the cuboid. Degenerate (flat) cuboids give flat triangles."""
    c, h, a = np.asarray(center, float), np.asarray(half, float), np.asarray(apex, float)
    verts = np.vstack([cuboid_corners(c, h), a])
    sees = _FACE_SIGN * (a - c)[_FACE_AXIS] > h[_FACE_AXIS] + 1e-12
    tris = [t for f in _FACES[~sees] for t in ([f[0], f[1], f[2]], [f[0], f[2], f[3]])]
    if sees.any():
        edges = [(int(f[i]), int(f[(i + 1) % 4])) for f in _FACES[sees] for i in range(4)]
        seen = set(edges)
        tris += [[u, v, 8] for u, v in edges if (v, u) not in seen]  # outline: the reverse edge is not seen
    tris = np.array(tris, np.uint32)
    # orient outwards: away from the hull's centroid
    centroid = verts.mean(axis=0)
    v0, v1, v2 = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(v1 - v0, v2 - v0), (v0 + v1 + v2) / 3 - centroid) < 0
    tris[flip] = tris[flip][:, ::-1]
    return verts, tris


def mesh_volume(verts: np.ndarray, tris: np.ndarray) -> float:
    """Volume (m^3) enclosed by a closed, outward-facing triangle mesh (divergence theorem)."""
    v0, v1, v2 = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    return float(np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6)


def log_scaled(grid, floor: float = 1e-6) -> np.ndarray:
    """log10 of a cost grid, rescaled to 0..1 over its own range (the paper's log colour scale)."""
    g = np.log10(np.maximum(np.asarray(grid, float), floor))
    return (g - g.min()) / max(float(g.max() - g.min()), 1e-9)


def colorize(values) -> np.ndarray:
    """(..., 3) uint8 colours of values in 0..1 (`MAGMA_R`: light is low)."""
    v = np.clip(np.asarray(values, float), 0.0, 1.0)
    stops = np.linspace(0.0, 1.0, len(MAGMA_R))
    rgb = np.stack([np.interp(v, stops, MAGMA_R[:, k]) for k in range(3)], axis=-1)
    return np.round(rgb).astype(np.uint8)


def cost_map_rgb(grid) -> np.ndarray:
    """(res_y, res_x, 3) uint8 image of a cost map (rows y, columns x), log colour scale,
    row 0 at the largest y (north up), lighter = cheaper, as in the paper's figure."""
    return colorize(log_scaled(grid))[::-1]


def map_pixels(xy, lo, hi, shape) -> np.ndarray:
    """(N, 2) pixel coordinates (u right, v down, pixel centres at +0.5) in `cost_map_rgb`'s image of
    world points ``xy`` (N, 2) (m), for a map over x, y in [lo, hi] (m) with ``shape`` (res_y, res_x)."""
    xy = np.atleast_2d(np.asarray(xy, float))[:, :2]
    lo, hi = np.asarray(lo, float)[:2], np.asarray(hi, float)[:2]
    res_y, res_x = shape
    col = (xy[:, 0] - lo[0]) / (hi[0] - lo[0]) * (res_x - 1)
    row = (hi[1] - xy[:, 1]) / (hi[1] - lo[1]) * (res_y - 1)
    return np.stack([col + 0.5, row + 0.5], axis=1)


def map_quad(lo, hi, z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A horizontal rectangle over x, y in [lo, hi] at height ``z`` (m), textured by `cost_map_rgb`'s image:
    (vertices (4, 3), triangles (2, 3), texture coordinates (4, 2))."""
    (x0, y0), (x1, y1) = np.asarray(lo, float)[:2], np.asarray(hi, float)[:2]
    verts = np.array([[x0, y1, z], [x1, y1, z], [x1, y0, z], [x0, y0, z]])
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])  # image row 0 = largest y
    return verts, np.array([[0, 2, 1], [0, 3, 2]], np.uint32), uv
