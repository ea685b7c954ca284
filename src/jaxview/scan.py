"""Synthetic point-cloud scans of rectangles, for tests and demos.

Samples points on a scene's plane rectangles (and any extra rectangles, e.g.
the faces of boxes or the pieces of an L-shaped panel) with a given density
(points/m^2), Gaussian noise (m) and dropout, as seen from one or more scan
origins: a point is kept only if the segment from an origin to it crosses no
other rectangle first, so occluded surfaces are missing as in a real scan.
"""

from __future__ import annotations

import numpy as np

from jaxview.scene import Plane


def sample_rectangle(p: Plane, density: float, rng: np.random.Generator) -> np.ndarray:
    n = max(1, int(round(p.area * density)))
    a = rng.uniform(-p.size[0] / 2, p.size[0] / 2, n)
    b = rng.uniform(-p.size[1] / 2, p.size[1] / 2, n)
    return np.asarray(p.center) + a[:, None] * np.asarray(p.u) + b[:, None] * np.asarray(p.v)


def occluded(
    origin: np.ndarray, points: np.ndarray, planes: list[Plane], own: np.ndarray, eps: float = 1e-3
) -> np.ndarray:
    """(N,) True where the segment origin -> point crosses a rectangle other than the point's own."""
    hidden = np.zeros(len(points), bool)
    d = points - origin
    for k, p in enumerate(planes):
        c, n = np.asarray(p.center), np.asarray(p.normal)
        h0 = (origin - c) @ n
        h1 = (points - c) @ n
        cross = (h0 * h1 < 0) & (own != k)
        t = np.where(cross, h0 / np.where(cross, h0 - h1, 1.0), 0.0)
        hit = origin + t[:, None] * d
        inside = p.contains(hit, np.inf)  # over the rectangle (the hit lies on the plane)
        hidden |= cross & inside & (t > eps) & (t < 1 - eps)
    return hidden


def synthetic_scan(
    planes: list[Plane], origins, density: float = 3000.0, noise: float = 0.005, dropout: float = 0.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) and the index of the rectangle each came from (N,): ``density`` points
    per m² of each rectangle, seen from any of ``origins`` (M, 3) (m), with Gaussian ``noise``
    (m) and a ``dropout`` share lost. Bad arguments raise ValueError (a NaN origin had turned
    occlusion off, a negative density given one point per rectangle: a fault hunt)."""
    origins = np.atleast_2d(np.asarray(origins, float))
    if len(planes) == 0:
        raise ValueError("synthetic_scan: no planes to scan")
    if origins.ndim != 2 or origins.shape[1] != 3 or len(origins) == 0 or not np.all(np.isfinite(origins)):
        raise ValueError(f"synthetic_scan: origins must be one or more finite 3-D points (m), got {origins!r:.80}")
    if not (np.isfinite(density) and density > 0):
        raise ValueError(f"synthetic_scan: density must be a positive number of points per m², got {density!r}")
    if not (np.isfinite(noise) and noise >= 0) or not 0.0 <= dropout < 1.0:
        raise ValueError(f"synthetic_scan: noise must be >= 0 m and dropout in [0, 1), got {noise!r}, {dropout!r}")
    rng = np.random.default_rng(seed)
    pts, own = [], []
    for k, p in enumerate(planes):
        s = sample_rectangle(p, density, rng)
        pts.append(s)
        own.append(np.full(len(s), k))
    points, owner = np.concatenate(pts), np.concatenate(own)
    seen = np.zeros(len(points), bool)
    for o in origins:
        seen |= ~occluded(o, points, planes, owner)
    keep = seen & (rng.uniform(size=len(points)) >= dropout)
    points = points[keep] + rng.normal(0.0, noise, (keep.sum(), 3))
    return points, owner[keep]


def box_faces(name: str, center, half) -> list[Plane]:
    """The six faces of an axis-aligned box as rectangles (normals outwards)."""
    c, h = np.asarray(center, float), np.asarray(half, float)
    faces = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        for s in (-1.0, 1.0):
            n = np.zeros(3)
            n[k] = s
            u = np.zeros(3)
            u[i] = 1.0
            v = np.cross(n, u)
            size = (2 * h[i], 2 * h[int(np.argmax(np.abs(v)))])
            faces.append(
                Plane(f"{name}-{'xyz'[k]}{'+' if s > 0 else '-'}", tuple(c + h[k] * n), tuple(n), tuple(u), size)
            )
    return faces


def l_panel(name: str = "l-panel") -> tuple[list[Plane], float]:
    """An L-shaped vertical panel at y = -1.2 facing +y, as two rectangles, and its area (m^2)."""
    n, u = (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)
    a = Plane(f"{name}-a", (0.0, -1.2, 0.5), n, u, (1.2, 0.4))  # x in [-0.6, 0.6], z in [0.3, 0.7]
    b = Plane(f"{name}-b", (-0.4, -1.2, 1.1), n, u, (0.4, 0.8))  # x in [-0.6, -0.2], z in [0.7, 1.5]
    return [a, b], a.area + b.area
