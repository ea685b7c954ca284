"""The PyTree data types that flow through jaxview's kernels.

Each is a frozen dataclass registered with `jax.tree_util.register_dataclass`:
fields are PyTree leaves unless marked ``static`` in their metadata (static
fields set shapes or loop lengths; changing one recompiles). Shapes are given
per field, as jaxlie does: C plane capacity, K arm keypoints, n joints.

Units: metres, radians.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxview.errors import SceneError

DEFAULT_CAPACITY = 32


def pytree(cls):
    """Register a frozen dataclass as a PyTree (static fields from field metadata)."""
    return jax.tree_util.register_dataclass(cls)


def static(default: Any = dataclasses.MISSING):
    """A dataclass field that is PyTree metadata, not a leaf."""
    return dataclasses.field(default=default, metadata={"static": True})


def next_pow2(n: int) -> int:
    """The smallest power of two >= n (1 for n <= 1)."""
    return 1 << max(0, (n - 1).bit_length())


# --------------------------------------------------------------------------- planes
@pytree
@dataclasses.dataclass(frozen=True)
class Planes:
    """Planes as fixed-capacity padded arrays, so adding or removing planes at run
    time changes values, not shapes, and does not recompile. Padding rows are
    valid, far-away, tiny rectangles with ``mask`` False, so every formula stays
    finite on them.
    """

    center: jax.Array  # (C, 3) m, rectangle centre
    normal: jax.Array  # (C, 3) unit normal, towards free space
    u: jax.Array  # (C, 3) unit in-plane axis
    v: jax.Array  # (C, 3) normal x u
    half_size: jax.Array  # (C, 2) m, half extents along u and v
    half_thickness: jax.Array  # (C,) m, half the slab thickness
    mask: jax.Array  # (C,) bool, True for real planes

    @property
    def capacity(self) -> int:
        return int(self.mask.shape[0])

    @property
    def count(self) -> int:
        return int(np.asarray(self.mask).sum())

    def check(self) -> Planes:
        """``self`` if every row is finite and every real plane (``mask``) has unit ``normal``
        and ``u`` (within 1e-3; ``v`` within 3e-3), the three mutually perpendicular (within
        3e-3), and positive half sizes; else a SceneError naming the row
        (such a row gives NaN costs, or a plane the kernels silently ignore)."""
        arrays = {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self) if f.name != "mask"}
        mask = np.asarray(self.mask, bool).reshape(-1)
        for name, a in arrays.items():
            if a.shape[:1] != mask.shape:
                raise SceneError(f"planes: {name} has {a.shape[:1]} rows, the mask {mask.shape}")
            bad = ~np.isfinite(a.reshape(len(mask), -1)).all(axis=1)
            if bad.any():
                raise SceneError(f"planes: row {int(np.argmax(bad))}: {name} is NaN or infinite")
        # normal and u within 1e-3 of unit length (a Plane's tolerance), so v = normal x u within 3e-3
        for name, tol in (("normal", 1e-3), ("u", 1e-3), ("v", 3e-3)):
            off = mask & (np.abs(np.linalg.norm(arrays[name], axis=1) - 1.0) > tol)
            if off.any():
                raise SceneError(f"planes: row {int(np.argmax(off))}: {name} is not a unit vector")
        # and mutually perpendicular (u along the normal, or a v left over from another u, is no frame)
        for a, b in (("normal", "u"), ("normal", "v"), ("u", "v")):
            skew = mask & (np.abs(np.sum(arrays[a] * arrays[b], axis=1)) > 3e-3)
            if skew.any():
                raise SceneError(f"planes: row {int(np.argmax(skew))}: {a} and {b} are not perpendicular")
        small = mask & ~((arrays["half_size"] > 0).all(axis=1) & (arrays["half_thickness"] > 0))
        if small.any():
            raise SceneError(f"planes: row {int(np.argmax(small))}: half sizes must be positive")
        return self

    @staticmethod
    def from_list(planes, capacity: int | None = None, dtype: Any = None) -> Planes:
        """Pad a sequence of `jaxview.scene.Plane` to ``capacity`` (default: the
        next power of two, at least 32)."""
        n = len(planes)
        cap = capacity if capacity is not None else max(DEFAULT_CAPACITY, next_pow2(n))
        if n > cap:
            raise SceneError(f"{n} planes do not fit a capacity of {cap}")
        dtype = dtype or jnp.float32
        center = np.tile([0.0, 0.0, -100.0], (cap, 1))
        normal = np.tile([0.0, 0.0, 1.0], (cap, 1))
        u = np.tile([1.0, 0.0, 0.0], (cap, 1))
        half = np.full((cap, 2), 1e-3)
        half_t = np.full((cap,), 1e-3)
        mask = np.zeros((cap,), bool)
        for i, p in enumerate(planes):
            center[i], normal[i], u[i] = p.center, p.normal, p.u
            half[i] = np.asarray(p.size) / 2
            half_t[i] = p.thickness / 2
            mask[i] = True
        v = np.cross(normal, u)

        def arr(a):
            return jnp.asarray(a, dtype=dtype)

        return Planes(arr(center), arr(normal), arr(u), arr(v), arr(half), arr(half_t), jnp.asarray(mask))

    @staticmethod
    def empty(capacity: int = DEFAULT_CAPACITY, dtype: Any = None) -> Planes:
        return Planes.from_list([], capacity=capacity, dtype=dtype)


# --------------------------------------------------------------------------- objective context
@pytree
@dataclasses.dataclass(frozen=True)
class Context:
    """What the objectives know of the world at one instant."""

    planes: Planes  # padded planes
    arm_points: jax.Array  # (K, 3) m, arm polyline base .. EE; the last point is the end effector
    current: jax.Array  # (4,) the drone's current pose [x, y, z, yaw] (for c8 and c9)
    hand_axis: jax.Array | None = None  # (3,) unit, across the gripper's fingers; None when unknown

    @property
    def ee(self) -> jax.Array:
        return self.arm_points[-1]

    @property
    def collision_polyline(self) -> jax.Array:
        return self.arm_points

    @property
    def occlusion_polyline(self) -> jax.Array:
        """The collision polyline without its last segment (the EE must not occlude itself)."""
        return self.arm_points[:-1]


def make_context(planes: Planes, arm_points, current, hand_axis=None) -> Context:
    """A `Context` with the arrays cast to the planes' dtype."""
    dtype = planes.center.dtype
    hand = None if hand_axis is None else jnp.asarray(hand_axis, dtype)
    return Context(planes, jnp.asarray(arm_points, dtype), jnp.asarray(current, dtype), hand)


# --------------------------------------------------------------------------- arm input
@pytree
@dataclasses.dataclass(frozen=True)
class ArmState:
    """The arm as the planner's kernels take it: joint angles (turned into the
    keypoint polyline by forward kinematics inside the kernel) or the keypoints
    themselves. Exactly one is set; the other is None (an empty subtree)."""

    joints: jax.Array | None = None  # (n,) rad
    keypoints: jax.Array | None = None  # (K, 3) m, base .. EE


# --------------------------------------------------------------------------- solver output
@pytree
@dataclasses.dataclass(frozen=True)
class SolveInfo:
    """Diagnostics of one fixed-budget solve (`jaxview.solvers.minimize_box`)."""

    cost: jax.Array  # () final cost
    start_cost: jax.Array  # () cost at the start
    projected_gradient: jax.Array  # () |z - P(z - g)| at the solution, box-scaled units
    accepted: jax.Array  # () int32, accepted iterations


@pytree
@dataclasses.dataclass(frozen=True)
class Alternates:
    """Alternate viewpoints, best first, in a fixed number of slots (K, the search's ``k``, so
    that the kernels keep one shape): slots that could not be filled cost +inf and repeat a
    filled pose, and ``len`` counts them too; ``np.isfinite(alts.costs)`` marks the real ones
    (`AlternateBank.update` skips the rest)."""

    poses: jax.Array  # (K, 4) [x, y, z, yaw]
    costs: jax.Array  # (K,) view + collision cost (terms c1..c7 and fov), lower is better

    def __len__(self) -> int:
        return int(self.costs.shape[0])


@pytree
@dataclasses.dataclass(frozen=True)
class IKWeights:
    """Weights of the IK objective (`jaxview.ik.ik_cost`), its null-space task and its damping."""

    position: float = 100.0  # per m^2 of EE position error
    rotation: float = 10.0  # per rad^2 of EE rotation error (rotation vector of R* R^T)
    motion: float = 1.0  # per unit of ((q - q_prev) / joint range)^2: the Gauss-Newton damping
    barrier: float = 0.1  # rad/s per unit of the joint-limit barrier's gradient, in the null space (see jaxview.ik)
    posture: float = 1.0  # 1/s: null-space pull towards the comfortable configuration
    damping: float = 20.0  # extra damping at a singularity (weighted units, added to ``motion``)
    manipulability: float = 0.005  # sqrt(det J J^T) below which the singularity damping starts


# --------------------------------------------------------------------------- step results
class Status(enum.Enum):
    """What produced a command."""

    OK = "ok"  # the local step's solution
    HELD_INPUT = "held: non-finite drone pose or arm state"  # last command held
    HELD_SOLUTION = "held: solver produced a non-finite command"  # last command held
    MOVING = "moving to an alternate"  # a waypoint of the transition path

    @property
    def usable(self) -> bool:
        """True when the command may be flown (not a held fallback)."""
        return self in (Status.OK, Status.MOVING)


@dataclasses.dataclass(frozen=True)
class StepResult:
    """One tick's drone command and how it was obtained (host-side, numpy)."""

    command: np.ndarray  # (4,) [x, y, z, yaw] (m, rad)
    status: Status
    info: SolveInfo | None = None  # None when no solve ran (held input, transition)

    @property
    def ok(self) -> bool:
        return self.status.usable
