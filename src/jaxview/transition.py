"""Collision-aware moves to an alternate viewpoint.

The paper flies a fixed path when the operator picks an alternate: ascend to
the maximum height, move above the alternate, descend. Flown as raw waypoints
at the tracking speed (0.2 m/s) that took 14-17 s per move, and a vertical
leg could cross a shelf or the frozen arm. Here (departures from the paper):

* **the path is chosen, not fixed** (`plan_move`): candidates are the direct
  line, horizontal-then-vertical, vertical-then-horizontal, and
  climb-move-descend at altitudes from ``climb_height`` (default 1.0 m, the
  authors' reference implementation's value, or the higher of start and goal)
  up to the ceiling, and detours sideways around the arm at those altitudes
  (when none is clear, a Dijkstra search over a 0.1 m grid of the workspace). Each
  is sampled every ``step`` m and kept only if the
  drone's collision hull (its box grown by Delta-p) clears every plane and the
  arm's collision capsules at every sample; the quickest clear one at the move
  speeds wins. When none is clear the paper's ceiling path is returned, flagged;
* **each waypoint is tracked by a drone-only solve** (`ViewpointPlanner.track`:
  c1 + c2 and a pull toward the waypoint, in the local box), so the wobbling
  drone is still pushed off obstacles it nears on the way;
* **the PD flies moves faster**: ``pd.move_v_h`` / ``pd.move_v_v`` (0.4 m/s,
  as in the reference implementation) instead of the tracking limits.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from jaxview.frames import wrap_angle


def leg_time(a: np.ndarray, b: np.ndarray, v_h: float, v_v: float) -> float:
    """Seconds to fly from ``a`` to ``b`` ([x, y, z, ...], m) at horizontal and vertical speeds (m/s)."""
    return max(float(np.linalg.norm(b[:2] - a[:2])) / v_h, abs(float(b[2] - a[2])) / v_v)


def path_time(path: np.ndarray, v_h: float, v_v: float) -> float:
    """Seconds to fly a waypoint path (M, 4) leg by leg."""
    return sum(leg_time(a, b, v_h, v_v) for a, b in zip(path[:-1], path[1:], strict=True))


def candidate_paths(start, goal, climb_height: float, ceiling: float, altitude_step: float = 0.25) -> list[np.ndarray]:
    """Waypoint paths (M, 4) from ``start`` to ``goal`` ([x, y, z, yaw], m, rad): direct,
    horizontal first, vertical first, and climb-move-descend at altitudes from
    max(start z, goal z, climb_height) to ``ceiling`` every ``altitude_step`` m.
    Yaw turns to the goal's during the first horizontal leg."""
    s, g = np.asarray(start, float), np.asarray(goal, float)
    paths = [
        np.stack([s, g]),
        np.stack([s, [g[0], g[1], s[2], g[3]], g]),
        np.stack([s, [s[0], s[1], g[2], s[3]], g]),
    ]
    low = min(max(s[2], g[2], climb_height), ceiling)
    for z in np.unique(np.r_[np.arange(low, ceiling, altitude_step), ceiling]):
        paths.append(np.stack([s, [s[0], s[1], z, s[3]], [g[0], g[1], z, g[3]], g]))
    return paths


def detour_paths(start, goal, altitudes, offsets=(-1.0, -0.5, 0.5, 1.0)) -> list[np.ndarray]:
    """Paths that leave the straight line sideways: at each altitude (m), through a point
    ``offset`` m (perpendicular, horizontal) from the midpoint of start and goal."""
    s, g = np.asarray(start, float), np.asarray(goal, float)
    d = g[:2] - s[:2]
    n = np.linalg.norm(d)
    if n < 1e-6:
        return []
    side = np.array([-d[1], d[0]]) / n
    mid = (s[:2] + g[:2]) / 2
    out = []
    for z in altitudes:
        for off in offsets:
            m = mid + off * side
            out.append(np.stack([s, [s[0], s[1], z, s[3]], [m[0], m[1], z, g[3]], [g[0], g[1], z, g[3]], g]))
    return out


def required_clearance(samples: np.ndarray, d: np.ndarray, margin: float) -> np.ndarray:
    """The clearance (m) each sample must keep: ``margin``, relaxed near the path's ends
    to the end's own clearance plus the distance to it (an alternate may sit closer
    to a plane than the margin, and the drone must be able to reach it or leave)."""
    to_start = np.linalg.norm(samples[:, :3] - samples[0, :3], axis=1)
    to_goal = np.linalg.norm(samples[:, :3] - samples[-1, :3], axis=1)
    return np.minimum(margin, np.minimum(max(d[0], 0.0) + to_start, max(d[-1], 0.0) + to_goal))


GRID_CELL = 0.1  # m


def grid_points(lo, hi, cell: float = GRID_CELL) -> np.ndarray:
    """(N, 3) cell centres every ``cell`` m over the box [lo, hi] (m), x slowest."""
    axes = [np.arange(lo[i], hi[i] + 1e-9, cell) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def grid_path(start, goal, clearance, lo, hi, margin: float, v_h: float, v_v: float, cell: float = GRID_CELL):
    """The quickest path through free cells of a grid over the box [lo, hi] (m), or None.

    Cells every ``cell`` m are free where the clearance keeps ``margin`` (relaxed near
    the ends, `required_clearance`); 26-connected, weighted by flight time at the
    move speeds; Dijkstra (scipy) from the start's cell to the goal's, then shortcut
    (a waypoint is dropped when the straight leg past it stays clear). Yaw turns to
    the goal's on the first leg."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    s, g = np.asarray(start, float), np.asarray(goal, float)
    shape = tuple(len(np.arange(lo[i], hi[i] + 1e-9, cell)) for i in range(3))
    pts = grid_points(lo, hi, cell)
    d_ends = np.asarray(clearance(np.stack([s, g])))
    d = np.asarray(clearance(np.c_[pts, np.zeros(len(pts))]))
    req = np.minimum(
        margin,
        np.minimum(
            max(d_ends[0], 0) + np.linalg.norm(pts - s[:3], axis=1),
            max(d_ends[1], 0) + np.linalg.norm(pts - g[:3], axis=1),
        ),
    )
    free = d >= 0.9 * req
    idx = np.arange(len(pts)).reshape(shape)
    rows, cols, w = [], [], []
    for step in np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij")).reshape(3, -1).T:
        if not step.any():
            continue
        src = idx[tuple(slice(max(0, -k), n - max(0, k)) for k, n in zip(step, shape, strict=True))]
        dst = idx[tuple(slice(max(0, k), n - max(0, -k)) for k, n in zip(step, shape, strict=True))]
        ok = free.ravel()[src.ravel()] & free.ravel()[dst.ravel()]
        t = max(float(np.hypot(step[0], step[1])) * cell / v_h, abs(step[2]) * cell / v_v)
        rows.append(src.ravel()[ok])
        cols.append(dst.ravel()[ok])
        w.append(np.full(ok.sum(), t))
    graph = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(len(pts),) * 2)
    a = int(np.argmin(np.where(free, np.linalg.norm(pts - s[:3], axis=1), np.inf)))
    b = int(np.argmin(np.where(free, np.linalg.norm(pts - g[:3], axis=1), np.inf)))
    if not (free[a] and free[b]):
        return None
    dist, pred = dijkstra(graph.tocsr(), indices=a, return_predecessors=True)
    if not np.isfinite(dist[b]):
        return None
    chain = [b]
    while chain[-1] != a:
        chain.append(int(pred[chain[-1]]))
    cells = pts[chain[::-1]]
    path = np.vstack([s, np.c_[cells, np.full(len(cells), g[3])], g])
    path[1:, 3] = g[3]
    return shortcut(path, clearance, margin)


def shortcut(path: np.ndarray, clearance, margin: float, step: float = 0.02) -> np.ndarray:
    """``path`` with every waypoint dropped whose neighbours see each other clear."""
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1:
            leg = sample_path(np.stack([path[i], path[j]]), step)
            d = np.asarray(clearance(leg))
            if np.all(d >= 0.9 * required_clearance(leg, d, margin)):
                break
            j -= 1
        out.append(path[j])
        i = j
    return np.stack(out)


def sample_path(path: np.ndarray, step: float = 0.02) -> np.ndarray:
    """Poses (N, 4) every ``step`` m along a waypoint path (yaw interpolated the short way)."""
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b[:3] - a[:3]) / step)))
        f = np.linspace(0.0, 1.0, n + 1)[1:, None]
        pts = a + f * (b - a)
        pts[:, 3] = a[3] + f[:, 0] * wrap_angle(b[3] - a[3])
        out.append(pts)
    return np.concatenate(out)


def plan_move(
    start,
    goal,
    clearance: Callable[[np.ndarray], np.ndarray],
    climb_height: float,
    ceiling: float,
    v_h: float,
    v_v: float,
    margin: float = 0.2,
    step: float = 0.02,
    workspace: tuple | None = None,
) -> tuple[np.ndarray, bool]:
    """The quickest clear path from ``start`` to ``goal`` and whether it is clear.

    ``clearance(poses (N, 4)) -> (N,)``: the collision hull's distance (m) to the
    nearest plane or arm capsule (negative inside). A path is clear when every
    sample keeps ``margin`` (m; 2 sigma of c1/c2, where their cost has fallen below
    1e-3, so the tracking solve is not held back by them), relaxed near the ends
    (`required_clearance`), within 10 %. Candidates: `candidate_paths` and their
    sideways `detour_paths`, then (given the ``workspace`` box) `grid_path`. With no
    clear path: the candidate that comes closest, flagged."""
    s, g = np.asarray(start, float), np.asarray(goal, float)
    paths = candidate_paths(s, g, climb_height, ceiling)
    paths += detour_paths(s, g, sorted({p[1, 2] for p in paths[3:]}))
    paths.sort(key=lambda p: path_time(p, v_h, v_v))
    worst = []
    for path in paths:
        samples = sample_path(path, step)
        d = np.asarray(clearance(samples))
        slack = d - 0.9 * required_clearance(samples, d, margin)
        if np.all(slack >= 0.0):
            return path, True
        worst.append(float(slack.min()))
    if workspace is not None:  # none of the simple paths: search a grid of the workspace
        path = grid_path(s, g, clearance, workspace[0], workspace[1], margin, v_h, v_v)
        if path is not None:
            return path, True
    return paths[int(np.argmax(worst))], False
