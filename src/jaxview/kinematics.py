"""Franka Panda forward kinematics from Franka's published modified-DH table.

The pure-JAX chain behind `jaxview.arm.Arm`'s "analytic" backend: the frames
whose origins give the polyline the objectives need (base, joint 1, joint 3,
joint 4, joint 6, joint 7, end effector), so the planner's kernels take joint
angles directly. Parameters: Franka Control
Interface documentation, "Robot and interface specifications" (Craig's
convention); the end effector is the Franka Hand's TCP, 0.1034 m beyond the
flange, rotated -pi/4 about the flange z axis.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

# (a, d, alpha) per joint 1..7, then the flange; metres and radians.
PANDA_DH = np.array(
    [
        [0.0, 0.333, 0.0],
        [0.0, 0.0, -math.pi / 2],
        [0.0, 0.316, math.pi / 2],
        [0.0825, 0.0, math.pi / 2],
        [-0.0825, 0.384, -math.pi / 2],
        [0.0, 0.0, math.pi / 2],
        [0.088, 0.0, math.pi / 2],
        [0.0, 0.107, 0.0],
    ]
)
PANDA_TCP_OFFSET = 0.1034
PANDA_Q_READY = np.array([0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4])


def _dh(a: float, d: float, alpha: float, theta: jax.Array) -> jax.Array:
    """Craig's modified DH transform RotX(alpha) TransX(a) RotZ(theta) TransZ(d)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    zero, one = jnp.zeros_like(theta), jnp.ones_like(theta)
    return jnp.stack(
        [
            jnp.stack([ct, -st, zero, a * one]),
            jnp.stack([st * ca, ct * ca, -sa * one, -d * sa * one]),
            jnp.stack([st * sa, ct * sa, ca * one, d * ca * one]),
            jnp.stack([zero, zero, zero, one]),
        ]
    )


def panda_frames(q: jax.Array) -> jax.Array:
    """(9, 4, 4) world transforms of frames 1..7, the flange and the TCP."""
    q = jnp.asarray(q)
    T = jnp.eye(4, dtype=q.dtype)
    frames = []
    for i in range(8):
        a, d, alpha = PANDA_DH[i]
        theta = q[i] if i < 7 else jnp.zeros((), q.dtype)
        T = T @ _dh(float(a), float(d), float(alpha), theta)
        frames.append(T)
    tcp = T @ _dh(0.0, PANDA_TCP_OFFSET, 0.0, jnp.asarray(-math.pi / 4, q.dtype))
    frames.append(tcp)
    return jnp.stack(frames)
