"""`ViewpointPlanner`: the paper's local step, global search, cost and cost map.

The shell (this class) validates inputs, holds the scene's padded planes and
the jitted kernels; the kernels are pure functions of (state, arm, planes,
parameters). The arm enters as an `ArmState`: joint angles, turned into the
keypoint polyline by forward kinematics inside the kernel, or precomputed
keypoints. Kernels receive only the config sections they read: `CostParams`
(the objectives) and `SearchParams` (boxes, workspace, budgets).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from functools import partial
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np

from jaxview import batched, xla_flags
from jaxview import geometry as geo
from jaxview import objectives as ob
from jaxview.alternates import distinct_best
from jaxview.arm import Arm
from jaxview.config import Config, CostParams, SearchParams
from jaxview.frames import wrap_angle
from jaxview.scene import Scene
from jaxview.solvers import minimize_box
from jaxview.types import Alternates, ArmState, Planes, SolveInfo, Status, StepResult, next_pow2
from jaxview.validate import MAX_MAP_RESOLUTION, MAX_RESTARTS, MAX_VOLUME_RESOLUTION

__all__ = ["Alternates", "ViewpointPlanner", "arm_points", "global_candidates", "local_step", "view_cost_points"]

ArmFn = Callable[[jax.Array], jax.Array]


def arm_points(arm: ArmFn, state: ArmState) -> jax.Array:
    """Keypoints (K, 3) of an `ArmState`: its keypoints, or FK of its joint angles."""
    return state.keypoints if state.keypoints is not None else arm(state.joints)


def arm_context(arm: ArmFn, state: ArmState, planes: Planes, current) -> ob.Context:
    """The objectives' `Context` of an `ArmState`: its keypoints, and the hand's axis
    across the fingers (`Arm.hand_axis`) when the arm is given as joint angles and
    ``arm`` has ``site_poses`` (as `jaxview.Arm` does)."""
    if state.keypoints is not None:
        return ob.Context(planes, state.keypoints, current)
    if not hasattr(arm, "site_poses"):  # a plain keypoint function
        return ob.Context(planes, arm(state.joints), current)
    pos, rot = arm.site_poses(state.joints)  # one forward kinematics for both
    return ob.Context(planes, pos, current, rot[-1][:, 1])  # the EE site's y axis: across the fingers


def _workspace_bounds(search: SearchParams, dtype):
    """(lo, hi) (4,) of [x, y, z, yaw]: the workspace box, yaw unbounded."""
    lo = jnp.asarray(list(search.workspace_min) + [-jnp.inf], dtype)
    hi = jnp.asarray(list(search.workspace_max) + [jnp.inf], dtype)
    return lo, hi


# --------------------------------------------------------------------------- pure kernels
def local_step(
    drone, last_command, arm_state: ArmState, planes: Planes, cost: CostParams, search: SearchParams, arm: ArmFn
):
    """One warm-started local step (terms c1..c8, fov) in the box around the last command.

    Box: +-local_box_xyz per axis and +-local_box_yaw around ``last_command``,
    clamped to the workspace; c8 is measured from the drone's current pose.
    Returns (command (4,), SolveInfo)."""
    ctx = arm_context(arm, arm_state, planes, drone)
    return solve_in_local_box(lambda x: ob.total_cost(x, ctx, cost, ob.LOCAL_TERMS), last_command, search)


def solve_in_local_box(fun, last_command, search: SearchParams):
    """Minimise ``fun(x)`` over the box +-local_box_xyz / +-local_box_yaw around
    ``last_command``, clamped to the workspace; returns (x (4,), yaw wrapped; SolveInfo)."""
    scale = jnp.asarray([search.local_box_xyz] * 3 + [search.local_box_yaw], last_command.dtype)
    ws_lo, ws_hi = _workspace_bounds(search, last_command.dtype)
    center = jnp.clip(last_command, ws_lo, ws_hi)
    lo = jnp.maximum(-1.0, (ws_lo - center) / scale)
    hi = jnp.minimum(1.0, (ws_hi - center) / scale)
    z, info = minimize_box(
        lambda z: fun(center + scale * z), jnp.zeros(4, last_command.dtype), lo, hi, search.local_iters
    )
    x = center + scale * z
    return x.at[3].set(wrap_angle(x[3])), info


def shard_batch(x: jax.Array, mesh) -> jax.Array:
    """``x`` with its leading (restart) axis split over the ``mesh``'s ``batch`` axis; as is
    without a mesh. The vmapped solves then run on every device of the mesh in parallel."""
    if mesh is None:
        return x
    spec = jax.sharding.PartitionSpec("batch", *([None] * (x.ndim - 1)))
    return jax.lax.with_sharding_constraint(x, jax.sharding.NamedSharding(mesh, spec))


def restart_mesh(devices) -> jax.sharding.Mesh | None:
    """A one-axis (``batch``) mesh over ``devices`` for `global_candidates`, or None for one device."""
    devices = [] if devices is None else list(devices)
    return jax.sharding.Mesh(np.array(devices), ("batch",)) if len(devices) > 1 else None


def optimised_count(n: int, search: SearchParams) -> int:
    """How many of ``n`` screened starts the global search optimises: n // global_screen,
    at least 1, at most ``global_optimised``."""
    return max(1, min(n // search.global_screen, search.global_optimised))


def global_candidates(
    key,
    drone,
    arm_state: ArmState,
    planes: Planes,
    cost: CostParams,
    search: SearchParams,
    arm: ArmFn,
    n: int,
    mesh=None,
    seeds=None,
):
    """``n`` random starts over the workspace, screened, then optimised in one vmapped batch
    (terms c1..c7, fov and c9).

    Each start faces the EE (yaw is otherwise a free guess that c3 punishes); the
    cheapest n // global_screen of them are optimised for ``global_iters``
    iterations, at most ``global_optimised`` of them (screening is a forward pass only,
    so it costs a fraction of an iteration). ``seeds`` (S, 4) poses (metres, rad), rows of
    NaN for none: warm starts (the alternates already in the bank) that take S of the
    optimised slots, so a stored alternate is re-optimised against the arm as it is now
    instead of being left to a random start to find again (a departure from the paper,
    whose bank only re-scores). ``mesh`` (`restart_mesh`): split the restarts
    over its devices. Returns (poses (m, 4), view+collision costs (m,) without c9),
    m = `optimised_count` (n)."""
    ctx = arm_context(arm, arm_state, planes, drone)
    pts = ctx.arm_points
    lo_x = jnp.asarray(search.workspace_min, drone.dtype)
    hi_x = jnp.asarray(search.workspace_max, drone.dtype)
    center = jnp.concatenate([(lo_x + hi_x) / 2, jnp.zeros(1, drone.dtype)])
    scale = jnp.concatenate([(hi_x - lo_x) / 2, jnp.full(1, jnp.pi, drone.dtype)])
    lo = jnp.asarray([-1.0, -1.0, -1.0, -jnp.inf], drone.dtype)
    hi = -lo
    z_pos = shard_batch(jax.random.uniform(key, (n, 3), drone.dtype, -1.0, 1.0), mesh)
    p0 = center[:3] + scale[:3] * z_pos
    yaw0 = jnp.arctan2(pts[-1, 1] - p0[:, 1], pts[-1, 0] - p0[:, 0]) / jnp.pi
    z0 = jnp.concatenate([z_pos, yaw0[:, None]], axis=1)

    def fun(z):
        return ob.total_cost(center + scale * z, ctx, cost, ob.GLOBAL_TERMS)

    m = optimised_count(n, search)
    screened = jax.vmap(fun)(z0)
    if seeds is not None:
        z_seed, seeded = seed_starts(seeds, center, scale)
        z0 = jnp.concatenate([z0, z_seed])
        # a warm start always wins its slot; an empty one never does
        screened = jnp.concatenate([screened, jnp.where(seeded, -jnp.inf, jnp.inf)])
    if m < z0.shape[0]:
        _, best = jax.lax.top_k(-screened, m)
        z0 = shard_batch(z0[best], mesh)
    z, _ = jax.vmap(lambda z: minimize_box(fun, z, lo, hi, search.global_iters, first_step=0.05))(z0)
    x = center + scale * z
    x = x.at[:, 3].set(wrap_angle(x[:, 3]))
    view_cost = jax.vmap(lambda x: ob.total_cost(x, ctx, cost, ob.VIEW_COLLISION_TERMS))(x)
    return x, view_cost


def seed_starts(seeds, center, scale):
    """Warm-start poses (S, 4) (m, rad; NaN rows: none) in the search's box units, clipped
    to the workspace, and which rows hold a pose (S,)."""
    seeds = jnp.asarray(seeds, center.dtype)
    seeded = jnp.all(jnp.isfinite(seeds), axis=1)
    z = (jnp.where(seeded[:, None], seeds, center) - center) / scale
    z = z.at[:, 3].set(wrap_angle(z[:, 3] * jnp.pi) / jnp.pi)
    return jnp.clip(z, -1.0, 1.0), seeded


CLEARANCE_MIN_BATCH = 256  # poses: `clearance` pads every call to at least this many (a power of two)
GOAL_WEIGHT = 10.0  # pull of a transition waypoint (per m^2), against c1 + c2 (weighted as configured)
MOVE_TERMS = ("c1", "c2")


def track_step(
    drone,
    last_command,
    waypoint,
    arm_state: ArmState,
    planes: Planes,
    cost: CostParams,
    search: SearchParams,
    arm: ArmFn,
):
    """One step of a move to an alternate: toward ``waypoint`` [x, y, z, yaw] in the local
    box around the last command, pushed off planes and the arm by c1 + c2 (no view
    terms: the arm is frozen and the operator is flying to a new view). Returns
    (command (4,), SolveInfo)."""
    ctx = arm_context(arm, arm_state, planes, drone)

    def fun(x):
        pull = jnp.sum((x[:3] - waypoint[:3]) ** 2) + 0.1 * wrap_angle(x[3] - waypoint[3]) ** 2
        return ob.total_cost(x, ctx, cost, MOVE_TERMS) + GOAL_WEIGHT * pull

    return solve_in_local_box(fun, last_command, search)


def clearance_points(arm_state: ArmState, planes: Planes, cost: CostParams, poses, *, arm: ArmFn):
    """(N,) clearance (m) of the drone's collision hull at each pose (N, 4) from the nearest
    plane or arm capsule (negative inside): the SAT lower bound of the distance, which is
    conservative for the move planner's path checks and several times cheaper than the
    exact distance on its grid of thousands of poses (the plan thread must not stall)."""
    ctx = arm_context(arm, arm_state, planes, jnp.zeros(4, poses.dtype))
    half = ob.collision_half_extents(cost, poses.dtype)

    def one(x):
        sat = geo.box_planes_separation(x[:3], half, planes)
        d_planes = jnp.min(jnp.where(planes.mask, sat, jnp.inf))
        d_arm = geo.polyline_box_separation(ctx.collision_polyline, x[:3], half) - cost.robot_width
        return jnp.minimum(d_planes, d_arm)

    return jax.vmap(one)(poses)


def _view_costs(ctx: ob.Context, cost: CostParams, states: jax.Array) -> jax.Array:
    """(N,) view + collision cost (c1..c7, fov) of states (N, 4), vmapped in chunks of 4096."""
    return jax.lax.map(lambda x: ob.total_cost(x, ctx, cost, ob.VIEW_COLLISION_TERMS), states, batch_size=4096)


def view_cost_points(arm_state: ArmState, planes: Planes, cost: CostParams, positions, *, arm: ArmFn):
    """View + collision cost (c1..c7, fov) at positions (..., 3) (m), yaw facing the EE.

    Maps hold many thousands of positions, so they run through `jaxview.batched`: c1 and
    c2 in its pose-innermost layout with exact distances only where they can change the
    cost, c6 and c7 over only the planes and arm segments a tile's rays may reach, a grid
    tile by tile (`batched.grid_costs`), the same values to float32 rounding
    (the cost map 500^2 1.12 s vmapped per pose, 0.11-0.19 s now, with XLA's fusion
    emitters, which `compiled_kernels` turns on for this kernel alone with the analytic
    Panda; MJX's kinematics are slow under them). Forward values only: reverse-mode
    gradients do not go through the batched c1, c2, c6 and c7 (`view_cost_poses` has them). The
    flight's own costs (`view_cost_poses`, the local step, the search) stay on the per-pose
    path, so that they compare bit for bit."""
    ctx = arm_context(arm, arm_state, planes, jnp.zeros(4, positions.dtype))
    ee = ctx.arm_points[-1]
    yaw = jnp.arctan2(ee[1] - positions[..., 1], ee[0] - positions[..., 0])
    states = jnp.concatenate([positions, yaw[..., None]], axis=-1)
    return batched.grid_costs(states, ctx, cost, ob.VIEW_COLLISION_TERMS)


def view_cost_poses(arm_state: ArmState, planes: Planes, cost: CostParams, poses, *, arm: ArmFn):
    """(N,) view + collision cost (c1..c7, fov) of poses (N, 4) [x, y, z, yaw]."""
    return _view_costs(arm_context(arm, arm_state, planes, jnp.zeros(4, poses.dtype)), cost, poses)


def weighted_cost_kernel(x, arm_state: ArmState, current, planes: Planes, cost: CostParams, *, arm: ArmFn, terms):
    """Total and per-term weighted cost of one pose (``current`` for c8, c9)."""
    return ob.weighted_cost(x, arm_context(arm, arm_state, planes, current), cost, terms)


# --------------------------------------------------------------------------- the shell
def pad_rows(arr: np.ndarray, size: int) -> np.ndarray:
    """``arr`` (N, ...) padded to ``size`` rows with copies of its last row (batched kernels
    see a few shapes, so a varying N compiles a few times only)."""
    return np.concatenate([arr, np.repeat(arr[-1:], size - len(arr), axis=0)])


@functools.cache
def shared_arm(model=None) -> Arm:
    """One `Arm` per model (MJCF path, or None for the bundled Panda) in this process, so that
    planners of the same arm share their compiled kernels (`compiled_kernels`)."""
    return Arm(model)


def map_options(arm: ArmFn) -> dict:
    """Compiler options of the cost maps' kernel: `xla_flags.map_compiler_options` for the
    analytic Panda; none for an MJX arm, whose forward kinematics take ~15 ms a call under
    XLA's fusion emitters (once per map, but the recording logs a map a second)."""
    return xla_flags.map_compiler_options() if getattr(arm, "backend", None) == "analytic" else {}


@functools.lru_cache(maxsize=32)
def compiled_kernels(arm: ArmFn, mesh=None) -> SimpleNamespace:
    """The jitted kernels of one arm (and search mesh), shared by every planner that uses it:
    jit specialises on the arguments' shapes and the configs' static fields, so planners with
    other configs or plane capacities get their own executables from the same cache, and a
    new planner of a known arm compiles nothing it has compiled before."""
    return SimpleNamespace(
        step=jax.jit(partial(local_step, arm=arm)),
        search=jax.jit(partial(global_candidates, arm=arm, mesh=mesh), static_argnames=("n",)),
        distinct=jax.jit(distinct_best, static_argnames=("k",)),
        cost=jax.jit(partial(weighted_cost_kernel, arm=arm), static_argnames=("terms",)),
        points_cost=jax.jit(partial(view_cost_points, arm=arm), compiler_options=map_options(arm)),
        poses_cost=jax.jit(partial(view_cost_poses, arm=arm)),
        track=jax.jit(partial(track_step, arm=arm)),
        clearance=jax.jit(partial(clearance_points, arm=arm)),
        keypoints=jax.jit(partial(arm_points, arm)),
    )


class ViewpointPlanner:
    """Local-global drone viewpoint optimisation for one scene.

    >>> planner = ViewpointPlanner(scene)
    >>> cmd = planner.step(drone, last_command, q)      # local step, (4,)
    >>> res = planner.step_result(drone, last_command, q)  # StepResult(command, status, info)
    >>> alts = planner.search(key, drone, q)            # Alternates
    >>> cost, terms = planner.cost(drone, q)            # c1..c7, fov (+ c8, c9 with current=)
    >>> grid = planner.cost_map(q, resolution=500)

    The arm is given as joint angles ``q`` (n,) rad or, instead, as its keypoint
    polyline ``keypoints=`` (K, 3) m (base first, EE last). A (K, 3) array passed
    as ``q`` is still read as keypoints (the first release's call form).

    ``config`` defaults to `Config.for_scene(scene)`; one that keeps the default workspace
    searches the scene's workspace (`Config.resolve_for_scene`).
    """

    def __init__(
        self,
        scene: Scene,
        config: Config | None = None,
        arm: ArmFn | None = None,
        capacity: int | None = None,
        dtype=jnp.float32,
        search_devices=None,
    ):
        self.scene = scene
        self.config = Config.resolve_for_scene(scene, config)
        self.arm = arm if arm is not None else shared_arm(scene.arm_model)
        if isinstance(self.arm, Arm):
            self.arm.check_joints(scene.q0, f"{scene.source}: arm")
        self.dtype = dtype
        # capacity: the scene's plane count rounded up to a power of two (>= 16) unless
        # given; pass a larger one to leave room for planes added at run time
        self.planes = scene.to_planes(capacity=capacity or max(16, next_pow2(len(scene.planes))), dtype=dtype)
        self.last_result: StepResult | None = None
        self._params_src: Config | None = None
        self._params_dev: tuple[CostParams, SearchParams] | None = None
        # search_devices: shard the global search's restarts over these XLA devices (None: one device)
        self.mesh = restart_mesh(search_devices)
        k = compiled_kernels(self.arm, self.mesh)
        self._step, self._search, self._distinct, self._cost = k.step, k.search, k.distinct, k.cost
        self._points_cost, self._poses_cost, self._track = k.points_cost, k.poses_cost, k.track
        self._clearance, self._keypoints = k.clearance, k.keypoints

    # ------------------------------------------------------------ planes at run time
    def set_planes(self, planes: Planes | Scene) -> None:
        """Replace the planes without recompiling (same capacity and dtype)."""
        new = planes.to_planes(capacity=self.planes.capacity, dtype=self.dtype) if isinstance(planes, Scene) else planes
        new.check()
        if new.capacity != self.planes.capacity:
            raise ValueError(f"plane capacity {new.capacity} differs from the planner's {self.planes.capacity}")
        self.planes = new

    # ------------------------------------------------------------ validation (one place)
    @property
    def n_joints(self) -> int | None:
        """Joint count of the arm (None for a plain keypoint function)."""
        return getattr(self.arm, "n_joints", None)

    def _pose(self, value, name: str) -> np.ndarray:
        """A (4,) [x, y, z, yaw] in the planner's dtype; a wrong shape is a ValueError."""
        arr = np.asarray(value, dtype=np.dtype(self.dtype))
        if arr.shape != (4,):
            raise ValueError(f"{name} must be [x, y, z, yaw], got shape {arr.shape}")
        return arr

    def arm_state(self, q=None, keypoints=None) -> ArmState:
        """Validate the arm input: joint angles ``q`` (n,) rad, or ``keypoints`` (K, 3) m."""
        if (q is None) == (keypoints is None):
            raise ValueError("give the arm as joint angles q or as keypoints=, exactly one")
        if q is not None:
            arr = np.asarray(q, dtype=np.dtype(self.dtype))
            if arr.ndim == 2 and arr.shape[1] == 3:  # the first release's call form: keypoints as q
                keypoints = arr
            else:
                n = self.n_joints
                if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
                    raise ValueError(f"q must be {n or 'n'} joint angles, got shape {arr.shape}")
                return ArmState(joints=arr)
        arr = np.asarray(keypoints, dtype=np.dtype(self.dtype))
        if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 2:
            raise ValueError(f"keypoints must be a (K, 3) polyline with K >= 2, got shape {arr.shape}")
        return ArmState(keypoints=arr)

    def _check_link_radii(self, radii) -> None:
        """One ``cost.link_radii`` entry per capsule of this arm's polyline (keypoints - 1): the
        objectives give every link ``robot_width`` when the count differs (an arm given as
        keypoints of another length), which for a known arm would silently drop the radii."""
        sites = getattr(self.arm, "site_ids", None)
        if sites is not None and len(radii) != len(sites) - 1:
            raise ValueError(
                f"cost.link_radii has {len(radii)} radii; this arm's polyline has {len(sites) - 1} links "
                f"(base .. joint 7 .. flange), one radius (m) each"
            )

    def _finite_arm(self, q, keypoints, what: str) -> ArmState:
        """`arm_state`, and a ValueError naming ``what`` when it is not finite (the analysis
        calls raise; the flight calls hold their input instead, see `step_result`)."""
        arm = self.arm_state(q, keypoints)
        if not self._finite(arm):
            raise ValueError(f"{what} needs a finite arm state (joint angles or keypoints)")
        return arm

    @staticmethod
    def _finite(*arrays) -> bool:
        return all(np.isfinite(np.asarray(a)).all() for a in jax.tree.leaves(arrays))

    def _params(self) -> tuple[CostParams, SearchParams]:
        """The cost and search sections with their float leaves on the device, converted
        once per config (passing Python floats on every call costs more than the solve)."""
        if self._params_src is not self.config:
            self._check_link_radii(self.config.cost.link_radii)

            def put(section):
                return jax.tree.map(lambda v: jnp.asarray(v, self.dtype), section)

            self._params_dev = (put(self.config.cost), put(self.config.search))
            self._params_src = self.config
        return self._params_dev

    # ------------------------------------------------------------ API
    def step_result(self, drone, last_command, q=None, *, keypoints=None) -> StepResult:
        """Local step with its status: `Status.OK` with the solver's `SolveInfo`, or a
        held ``last_command`` (non-finite ``drone`` or arm input, or a non-finite
        solution). A non-finite ``last_command`` is an error (nothing safe to hold)."""
        held = np.array(last_command, dtype=np.float64)
        if held.shape != (4,) or not np.isfinite(held).all():
            raise ValueError(f"last_command must be 4 finite numbers, got {last_command!r}")
        drone_a = self._pose(drone, "drone")
        arm = self.arm_state(q, keypoints)
        if not self._finite(drone_a, arm):
            result = StepResult(held, Status.HELD_INPUT)
        else:
            cmd, info = self._step(drone_a, held.astype(np.dtype(self.dtype)), arm, self.planes, *self._params())
            cmd = np.asarray(cmd, dtype=np.float64)
            ok = np.isfinite(cmd).all()
            result = StepResult(cmd if ok else held, Status.OK if ok else Status.HELD_SOLUTION, info)
        self.last_result = result
        return result

    def step(self, drone, last_command, q=None, *, keypoints=None) -> np.ndarray:
        """Local step: the next (4,) command [x, y, z, yaw] (m, rad); see `step_result`."""
        return self.step_result(drone, last_command, q, keypoints=keypoints).command

    @property
    def last_status(self) -> str:
        """The last step's status as text (``"ok"`` or ``"held: ..."``)."""
        return Status.OK.value if self.last_result is None else self.last_result.status.value

    @property
    def last_info(self) -> SolveInfo | None:
        return None if self.last_result is None else self.last_result.info

    def search(
        self, key, drone, q=None, n: int | None = None, k: int | None = None, *, keypoints=None, seeds=None
    ) -> Alternates:
        """Global search: ``n`` restarts (default config.search.global_restarts), the
        ``k`` best distinct viewpoints (default config.bank.keep). ``seeds``: warm starts
        (S, 4) (m, rad), e.g. the bank's alternates (`global_candidates`)."""
        k = self.config.bank.keep if k is None else _positive_int(k, "k")
        poses, costs = self.search_candidates(key, drone, q, n, keypoints=keypoints, seeds=seeds)
        return self._distinct(poses, costs, k, self.config.bank.merge_radius)

    def search_candidates(self, key, drone, q=None, n: int | None = None, *, keypoints=None, seeds=None):
        """All optimised restarts: poses (m, 4) and view + collision costs (m,). ``seeds``
        (S, 4) warm starts take S of the m slots; all-NaN rows are no start, and S is padded
        to ``config.bank.keep`` rows (NaN) so that a search with any number of seeds, or none,
        runs one compiled kernel."""
        n = self.config.search.global_restarts if n is None else _positive_int(n, "n", MAX_RESTARTS)
        drone_a, arm = self._pose(drone, "drone"), self.arm_state(q, keypoints)
        if not self._finite(drone_a, arm):
            raise ValueError("search needs a finite drone pose and arm state")
        seeds = self._seed_rows(np.empty((0, 4)) if seeds is None else seeds)
        return self._search(key, drone_a, arm, self.planes, *self._params(), n=n, seeds=seeds)

    def _seed_rows(self, seeds) -> np.ndarray:
        """Warm starts (S, 4) as (max(keep, S), 4), padded with NaN rows (no start). A row is
        a pose or all NaN; anything else (another shape, inf, a partly NaN row) is an error."""
        seeds = np.asarray(seeds, float)
        if seeds.size == 0:
            seeds = seeds.reshape(0, 4)
        if seeds.ndim != 2 or seeds.shape[1] != 4:
            raise ValueError(f"seeds must be poses (S, 4) (x, y, z m, yaw rad), got shape {seeds.shape}")
        empty = np.isnan(seeds).all(axis=1)
        if not (np.isfinite(seeds[~empty]).all()):
            raise ValueError("seeds: every row must be a finite pose or all NaN (no start)")
        rows = np.full((max(self.config.bank.keep, len(seeds)), 4), np.nan)
        rows[: len(seeds)] = seeds
        return rows.astype(self.dtype)

    def cost(self, drone, q=None, current=None, *, keypoints=None) -> tuple[float, dict[str, float]]:
        """View + collision cost (c1..c7, fov) of a pose; with ``current`` also c8 and c9."""
        terms = ob.VIEW_COLLISION_TERMS if current is None else ob.TERMS
        x = self._pose(drone, "drone")
        cur = self._pose(np.zeros(4) if current is None else current, "current")
        arm = self.arm_state(q, keypoints)
        if not self._finite(x, cur, arm):
            raise ValueError("cost needs a finite drone pose, current pose and arm state")
        # one transfer for the total and the terms (a float() per array is a device sync each)
        total, br = jax.device_get(self._cost(x, arm, cur, self.planes, self._params()[0], terms=terms))
        return float(total), {k: float(v) for k, v in br.items()}

    def costs(self, poses, q=None, *, keypoints=None, pad_to: int = 1) -> np.ndarray:
        """(N,) view + collision cost (c1..c7, fov) of each pose (N, 4), in one batched call
        (padded to a power of two, at least ``pad_to``, so that a varying N compiles a few
        shapes only)."""
        arr = np.asarray(poses, dtype=np.dtype(self.dtype))
        if arr.ndim != 2 or arr.shape[1] != 4:
            raise ValueError(f"poses must be (N, 4) [x, y, z, yaw], got shape {arr.shape}")
        arm = self.arm_state(q, keypoints)
        n = len(arr)
        if n == 0:
            return np.zeros(0)
        if not self._finite(arr, arm):
            raise ValueError("costs needs finite poses and a finite arm state")
        padded = pad_rows(arr, max(next_pow2(n), next_pow2(pad_to)))
        out = self._poses_cost(arm, self.planes, self._params()[0], padded)
        return np.asarray(out, dtype=np.float64)[:n]

    def _axis(self, i: int, res: int) -> np.ndarray:
        return np.linspace(self.config.search.workspace_min[i], self.config.search.workspace_max[i], res)

    def _resolution(self, resolution: int | None) -> int:
        return (
            self.config.cost_map_resolution
            if resolution is None
            else _positive_int(resolution, "resolution", MAX_MAP_RESOLUTION)
        )

    def track(self, drone, last_command, waypoint, q=None, *, keypoints=None) -> StepResult:
        """One step of a move to an alternate (`track_step`): `Status.MOVING` with the
        solver's info, or the waypoint itself held when the input or the solution is
        not finite (the move's path was checked clear)."""
        wp = np.asarray(waypoint, np.float64)
        held = np.array(last_command, dtype=np.float64)
        if wp.shape != (4,) or not np.isfinite(wp).all() or held.shape != (4,) or not np.isfinite(held).all():
            raise ValueError("track needs a finite waypoint and last command, 4 numbers each")
        drone_a, arm = self._pose(drone, "drone"), self.arm_state(q, keypoints)
        if not self._finite(drone_a, arm):
            return StepResult(held, Status.HELD_INPUT)
        dt = np.dtype(self.dtype)
        cmd, info = self._track(drone_a, held.astype(dt), wp.astype(dt), arm, self.planes, *self._params())
        cmd = np.asarray(cmd, np.float64)
        return (
            StepResult(cmd, Status.MOVING, info) if np.isfinite(cmd).all() else StepResult(held, Status.HELD_SOLUTION)
        )

    def clearance(self, poses, q=None, *, keypoints=None) -> np.ndarray:
        """(N,) distance (m) from the drone's collision hull (box + Delta-p) at poses (N, 4)
        to the nearest plane or arm capsule; negative inside."""
        arr = np.asarray(poses, np.dtype(self.dtype))
        if arr.shape == (4,):
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != 4:
            raise ValueError(f"clearance needs poses (N, 4) [x, y, z, yaw] or one (4,), got shape {arr.shape}")
        if len(arr) == 0 or not np.isfinite(arr).all():
            raise ValueError("clearance needs one or more finite poses")
        arm = self._finite_arm(q, keypoints, "clearance")
        n = len(arr)
        padded = pad_rows(arr, max(CLEARANCE_MIN_BATCH, next_pow2(n)))  # few shapes, each warmed up
        d = self._clearance(arm, self.planes, self._params()[0], padded)
        return np.asarray(d)[:n]

    def cost_at(self, q, positions, *, keypoints=None) -> np.ndarray:
        """View + collision cost at positions (..., 3) m, yaw facing the EE."""
        pts = np.asarray(positions, np.dtype(self.dtype))
        if pts.ndim < 1 or pts.shape[-1] != 3:
            raise ValueError(f"cost_at needs positions (..., 3) [x, y, z], got shape {pts.shape}")
        if not np.isfinite(pts).all():
            raise ValueError("cost_at needs finite positions")
        arm = self._finite_arm(q, keypoints, "cost_at")
        return np.asarray(self._points_cost(arm, self.planes, self._params()[0], jnp.asarray(pts)))

    def cost_map(self, q, resolution: int | None = None, z: float | None = None) -> np.ndarray:
        """(res, res) view + collision cost over the workspace's x, y range at EE
        height (or ``z``), yaw facing the EE; rows are y, columns x."""
        res = self._resolution(resolution)
        height = self.keypoints(q)[-1, 2] if z is None else _finite_float(z, "z")
        X, Y = np.meshgrid(self._axis(0, res), self._axis(1, res))
        return self.cost_at(q, np.stack([X, Y, np.full_like(X, height)], axis=-1))

    def cost_slice(self, q, resolution: int | None = None, y: float | None = None) -> np.ndarray:
        """(res_z, res_x) vertical slice through the EE (or at ``y``): rows z, columns x."""
        res = self._resolution(resolution)
        at = self.keypoints(q)[-1, 1] if y is None else _finite_float(y, "y")
        X, Z = np.meshgrid(self._axis(0, res), self._axis(2, res))
        return self.cost_at(q, np.stack([X, np.full_like(X, at), Z], axis=-1))

    def cost_volume(self, q, resolution: int = 64) -> np.ndarray:
        """(res_x, res_y, res_z) view + collision cost over the whole workspace."""
        res = _positive_int(resolution, "resolution", MAX_VOLUME_RESOLUTION)
        X, Y, Z = np.meshgrid(self._axis(0, res), self._axis(1, res), self._axis(2, res), indexing="ij")
        return self.cost_at(q, np.stack([X, Y, Z], axis=-1))

    def keypoints(self, q=None, *, keypoints=None) -> np.ndarray:
        """(K, 3) arm polyline (m) for joint angles (or the keypoints themselves)."""
        return np.asarray(self._keypoints(self._finite_arm(q, keypoints, "keypoints")))


def _finite_float(value, name: str) -> float:
    """``value`` as a finite float (m), or a ValueError naming it."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number (m), got {value!r}") from None
    if not np.isfinite(out):
        raise ValueError(f"{name} must be finite (m), got {value!r}")
    return out


def _positive_int(value, name: str, hi: int | None = None) -> int:
    """``value`` as an int in [1, hi], or a ValueError naming it (the caps keep memory bounded)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if hi is not None and value > hi:
        raise ValueError(f"{name} must be at most {hi}, got {value}")
    return int(value)
