"""`ViewpointPlanner`: the paper's local step, global search, cost and cost map.

The shell (this class) validates inputs, holds the scene's padded planes and
the jitted kernels; the kernels are pure functions of (state, planes, arm
input, config). Arm input is either joint angles q (7,), turned into the
polyline by forward kinematics inside the kernel, or precomputed keypoints
(K, 3).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxview import objectives as ob
from jaxview.config import Config
from jaxview.arm import Arm
from jaxview.scene import Planes, Scene
from jaxview.solvers import SolveInfo, minimize_box

ArmFn = Callable[[jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class Alternates:
    """Alternate viewpoints: poses (K, 4) [x, y, z, yaw] and their view +
    collision costs (K,) (terms c1..c7 and fov, lower is better), best first."""

    poses: jax.Array
    costs: jax.Array

    def __len__(self) -> int:
        return int(self.costs.shape[0])


jax.tree_util.register_dataclass(Alternates, data_fields=["poses", "costs"], meta_fields=[])


def wrap_angle(a: jax.Array) -> jax.Array:
    """Wrap radians to [-pi, pi)."""
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def arm_points(arm: ArmFn, q_or_points: jax.Array) -> jax.Array:
    """Keypoints (K, 3) from joint angles (via ``arm``) or passed through."""
    return q_or_points if q_or_points.ndim == 2 else arm(q_or_points)


# --------------------------------------------------------------------------- pure kernels
def local_step(drone, last_command, q, planes: Planes, cfg: Config, arm: ArmFn):
    """One warm-started local step (terms c1..c8) in the box around the last command.

    Box: +-local_box_xyz per axis and +-local_box_yaw around ``last_command``,
    clamped to the workspace; c8 is measured from the drone's current pose.
    Returns (command (4,), SolveInfo)."""
    ctx = ob.Context(planes, arm_points(arm, q), drone)
    scale = jnp.asarray([cfg.local_box_xyz] * 3 + [cfg.local_box_yaw], drone.dtype)
    ws_lo = jnp.asarray(list(cfg.workspace_min) + [-jnp.inf], drone.dtype)
    ws_hi = jnp.asarray(list(cfg.workspace_max) + [jnp.inf], drone.dtype)
    center = jnp.clip(last_command, ws_lo, ws_hi)
    lo = jnp.maximum(-1.0, (ws_lo - center) / scale)
    hi = jnp.minimum(1.0, (ws_hi - center) / scale)
    fun = lambda z: ob.total_cost(center + scale * z, ctx, cfg, ob.LOCAL_TERMS)
    z, info = minimize_box(fun, jnp.zeros(4, drone.dtype), lo, hi, cfg.local_iters)
    x = center + scale * z
    return x.at[3].set(wrap_angle(x[3])), info


def global_candidates(key, drone, q, planes: Planes, cfg: Config, arm: ArmFn, n: int):
    """``n`` random starts over the workspace, screened, then optimised in one vmapped batch
    (terms c1..c7, fov and c9).

    Each start faces the EE (yaw is otherwise a free guess that c3 punishes); the
    cheapest n // global_screen of them are optimised for ``global_iters``
    iterations (screening is a forward pass only, so it costs a fraction of an
    iteration). Returns (poses (m, 4), view+collision costs (m,) without c9),
    m = n // global_screen."""
    pts = arm_points(arm, q)
    ctx = ob.Context(planes, pts, drone)
    lo_x = jnp.asarray(cfg.workspace_min, drone.dtype)
    hi_x = jnp.asarray(cfg.workspace_max, drone.dtype)
    center = jnp.concatenate([(lo_x + hi_x) / 2, jnp.zeros(1, drone.dtype)])
    scale = jnp.concatenate([(hi_x - lo_x) / 2, jnp.full(1, jnp.pi, drone.dtype)])
    lo = jnp.asarray([-1.0, -1.0, -1.0, -jnp.inf], drone.dtype)
    hi = -lo
    z_pos = jax.random.uniform(key, (n, 3), drone.dtype, -1.0, 1.0)
    p0 = center[:3] + scale[:3] * z_pos
    yaw0 = jnp.arctan2(pts[-1, 1] - p0[:, 1], pts[-1, 0] - p0[:, 0]) / jnp.pi
    z0 = jnp.concatenate([z_pos, yaw0[:, None]], axis=1)
    fun = lambda z: ob.total_cost(center + scale * z, ctx, cfg, ob.GLOBAL_TERMS)  # noqa: E731
    m = max(1, n // cfg.global_screen)
    if m < n:
        _, best = jax.lax.top_k(-jax.vmap(fun)(z0), m)
        z0 = z0[best]
    z, _ = jax.vmap(lambda z: minimize_box(fun, z, lo, hi, cfg.global_iters, first_step=0.05))(z0)
    x = center + scale * z
    x = x.at[:, 3].set(wrap_angle(x[:, 3]))
    view_cost = jax.vmap(lambda x: ob.total_cost(x, ctx, cfg, ob.VIEW_COLLISION_TERMS))(x)
    return x, view_cost


def distinct_best(poses, costs, k: int, radius: float) -> Alternates:
    """The ``k`` cheapest poses at least ``radius`` (m) apart (greedy suppression).

    Slots that cannot be filled hold cost +inf."""
    def pick(carry, _):
        remaining = carry
        i = jnp.argmin(remaining)
        best_cost = remaining[i]
        close = jnp.linalg.norm(poses[:, :3] - poses[i, :3], axis=1) < radius
        return jnp.where(close, jnp.inf, remaining), (poses[i], best_cost)

    masked = jnp.where(jnp.isfinite(costs), costs, jnp.inf)
    _, (best_poses, best_costs) = jax.lax.scan(pick, masked, None, length=k)
    return Alternates(best_poses, best_costs)


def view_cost_points(q, planes: Planes, cfg: Config, positions, *, arm: ArmFn):
    """View + collision cost (c1..c7, fov) at positions (..., 3) (m), yaw facing the EE."""
    pts = arm_points(arm, q)
    ctx = ob.Context(planes, pts, jnp.zeros(4, positions.dtype))
    ee = pts[-1]
    flat = positions.reshape(-1, 3)
    yaw = jnp.arctan2(ee[1] - flat[:, 1], ee[0] - flat[:, 0])
    states = jnp.concatenate([flat, yaw[:, None]], axis=1)
    cost = jax.lax.map(lambda x: ob.total_cost(x, ctx, cfg, ob.VIEW_COLLISION_TERMS), states, batch_size=4096)
    return cost.reshape(positions.shape[:-1])


# --------------------------------------------------------------------------- the shell
class ViewpointPlanner:
    """Local-global drone viewpoint optimisation for one scene.

    >>> planner = ViewpointPlanner(scene)
    >>> cmd = planner.step(drone, last_command, q)      # local step, (4,)
    >>> alts = planner.search(key, drone, q)            # Alternates
    >>> cost, terms = planner.cost(drone, q)            # c1..c7, fov (+ c8, c9 with current=)
    >>> grid = planner.cost_map(q, resolution=500)
    """

    def __init__(self, scene: Scene, config: Config | None = None, arm: ArmFn | None = None,
                 capacity: int | None = None, dtype=jnp.float32):
        self.scene = scene
        self.config = config or Config(workspace_min=scene.workspace_min, workspace_max=scene.workspace_max)
        self.arm = arm if arm is not None else Arm(scene.arm_model)
        self.dtype = dtype
        # capacity: the scene's plane count rounded up to a power of two (>= 16) unless
        # given; pass a larger one to leave room for planes added at run time
        self.planes = scene.to_planes(capacity=capacity or max(16, 1 << max(0, (len(scene.planes) - 1).bit_length())),
                                      dtype=dtype)
        self.last_info: SolveInfo | None = None
        self.last_status = "ok"
        self._cfg_src: Config | None = None
        self._cfg_dev: Config | None = None
        self._step = jax.jit(partial(local_step, arm=self.arm))
        self._search = jax.jit(partial(global_candidates, arm=self.arm), static_argnames=("n",))
        self._distinct = jax.jit(distinct_best, static_argnames=("k",))
        self._cost = jax.jit(partial(self._cost_kernel, arm=self.arm), static_argnames=("terms",))
        self._points_cost = jax.jit(partial(view_cost_points, arm=self.arm))
        self._keypoints = jax.jit(partial(arm_points, self.arm))

    # ------------------------------------------------------------ planes at run time
    def set_planes(self, planes: Planes | Scene) -> None:
        """Replace the planes without recompiling (same capacity and dtype)."""
        new = planes.to_planes(capacity=self.planes.capacity, dtype=self.dtype) if isinstance(planes, Scene) \
            else planes
        if new.capacity != self.planes.capacity:
            raise ValueError(f"plane capacity {new.capacity} differs from the planner's {self.planes.capacity}")
        self.planes = new

    # ------------------------------------------------------------ helpers
    def _arr(self, a, name: str, shape: tuple[int, ...] | None = None) -> jax.Array:
        arr = np.asarray(a, dtype=np.float64)
        if shape is not None and arr.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
        return jnp.asarray(arr, self.dtype)

    def _arm_input(self, q) -> jax.Array:
        arr = np.asarray(q, dtype=np.float64)
        if arr.ndim not in (1, 2) or (arr.ndim == 2 and arr.shape[1] != 3):
            raise ValueError(f"q must be joint angles (n,) or keypoints (K, 3), got shape {arr.shape}")
        return jnp.asarray(arr, self.dtype)

    @staticmethod
    def _cost_kernel(x, q, current, planes, cfg, arm, terms):
        ctx = ob.Context(planes, arm_points(arm, q), current)
        return ob.weighted_cost(x, ctx, cfg, terms)

    # ------------------------------------------------------------ API
    def _device_config(self) -> Config:
        """The config with its float leaves on the device, converted once per config
        (passing ~45 Python floats per call costs more than the solve)."""
        if self._cfg_src is not self.config:
            self._cfg_dev = jax.tree.map(lambda v: jnp.asarray(v, self.dtype), self.config)
            self._cfg_src = self.config
        return self._cfg_dev

    def step(self, drone, last_command, q) -> np.ndarray:
        """Local step: the next (4,) command [x, y, z, yaw] (m, rad).

        Non-finite ``drone`` or ``q`` holds ``last_command`` (``last_status``
        says why); a non-finite ``last_command`` is an error (nothing safe to hold)."""
        np_dtype = np.dtype(self.dtype)
        held = np.array(last_command, dtype=np.float64)
        last = held.astype(np_dtype)
        if last.shape != (4,) or not np.isfinite(last).all():
            raise ValueError(f"last_command must be 4 finite numbers, got {last_command!r}")
        drone_a, q_a = np.asarray(drone, dtype=np_dtype), np.asarray(q, dtype=np_dtype)
        if drone_a.shape != (4,):
            raise ValueError(f"drone must be [x, y, z, yaw], got shape {drone_a.shape}")
        if q_a.ndim not in (1, 2):
            raise ValueError(f"q must be joint angles (n,) or keypoints (K, 3), got shape {q_a.shape}")
        if not (np.isfinite(drone_a).all() and np.isfinite(q_a).all()):
            self.last_status = "held: non-finite drone pose or arm state"
            return held
        cmd, info = self._step(drone_a, last, q_a, self.planes, self._device_config())
        cmd = np.asarray(cmd, dtype=np.float64)
        self.last_info = info
        if not np.isfinite(cmd).all():
            self.last_status = "held: solver produced a non-finite command"
            return held
        self.last_status = "ok"
        return cmd

    def search(self, key, drone, q, n: int | None = None, k: int | None = None) -> Alternates:
        """Global search: ``n`` restarts (default config.global_restarts), the
        ``k`` best distinct viewpoints (default config.alternates_keep)."""
        drone_a = self._arr(drone, "drone", (4,))
        q_a = self._arm_input(q)
        if not (bool(jnp.all(jnp.isfinite(drone_a))) and bool(jnp.all(jnp.isfinite(q_a)))):
            raise ValueError("search needs a finite drone pose and arm state")
        poses, costs = self.search_candidates(key, drone_a, q_a, n)
        return self._distinct(poses, costs, k or self.config.alternates_keep, self.config.merge_radius)

    def search_candidates(self, key, drone, q, n: int | None = None):
        """All restart results: poses (n, 4) and view + collision costs (n,)."""
        return self._search(key, self._arr(drone, "drone", (4,)), self._arm_input(q), self.planes,
                            self._device_config(), n=n or self.config.global_restarts)

    def cost(self, drone, q, current=None) -> tuple[float, dict[str, float]]:
        """View + collision cost (c1..c7, fov) of a pose; with ``current`` also c8 and c9."""
        terms = ob.VIEW_COLLISION_TERMS if current is None else ob.TERMS
        cur = self._arr(current if current is not None else np.zeros(4), "current", (4,))
        total, br = self._cost(self._arr(drone, "drone", (4,)), self._arm_input(q), cur, self.planes,
                               self._device_config(),
                               terms=terms)
        return float(total), {k: float(v) for k, v in br.items()}

    def _axis(self, i: int, res: int) -> np.ndarray:
        return np.linspace(self.config.workspace_min[i], self.config.workspace_max[i], res)

    def cost_at(self, q, positions) -> np.ndarray:
        """View + collision cost at positions (..., 3), yaw facing the EE."""
        return np.asarray(self._points_cost(self._arm_input(q), self.planes, self._device_config(),
                                            jnp.asarray(positions, self.dtype)))

    def cost_map(self, q, resolution: int | None = None, z: float | None = None) -> np.ndarray:
        """(res, res) view + collision cost over the workspace's x, y range at EE
        height (or ``z``), yaw facing the EE; rows are y, columns x."""
        res = resolution or self.config.cost_map_resolution
        height = self.keypoints(q)[-1, 2] if z is None else z
        X, Y = np.meshgrid(self._axis(0, res), self._axis(1, res))
        return self.cost_at(q, np.stack([X, Y, np.full_like(X, height)], axis=-1))

    def cost_slice(self, q, resolution: int | None = None, y: float | None = None) -> np.ndarray:
        """(res_z, res_x) vertical slice through the EE (or at ``y``): rows z, columns x."""
        res = resolution or self.config.cost_map_resolution
        at = self.keypoints(q)[-1, 1] if y is None else y
        X, Z = np.meshgrid(self._axis(0, res), self._axis(2, res))
        return self.cost_at(q, np.stack([X, np.full_like(X, at), Z], axis=-1))

    def cost_volume(self, q, resolution: int = 64) -> np.ndarray:
        """(res_x, res_y, res_z) view + collision cost over the whole workspace."""
        X, Y, Z = np.meshgrid(self._axis(0, resolution), self._axis(1, resolution), self._axis(2, resolution),
                              indexing="ij")
        return self.cost_at(q, np.stack([X, Y, Z], axis=-1))

    def keypoints(self, q) -> np.ndarray:
        """(K, 3) arm polyline for joint angles (or the keypoints themselves)."""
        return np.asarray(self._keypoints(self._arm_input(q)))

