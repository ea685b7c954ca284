"""EE pose and geometric Jacobian for the IK's inner loop.

`Arm.ee_pose` builds every 4x4 DH transform from stacked scalars: fine for the
planner, a quarter of an IK tick's budget here. For the bundled Panda the
chain is written in rotation/translation form with the constant twists
folded in (the same modified-DH product, ~4x cheaper on CPU), and the
Jacobian is built from the joint axes: column i is [z_i x (p - o_i); z_i]
for joint axis z_i through o_i (Craig's convention: joint i turns about z of
frame i). Any other arm gets its FK differentiated by `jax.jacfwd`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxview.kinematics import PANDA_DH, PANDA_TCP_OFFSET

Kinematics = Callable[[jax.Array], tuple[jax.Array, jax.Array, jax.Array]]  # q -> (p (3,), R (3, 3), J (6, n))


def vee(S):
    """The vector of the skew part of a 3x3 matrix: [w]_x -> w."""
    return 0.5 * jnp.stack([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def jacfwd_kinematics(fk) -> Kinematics:
    """q -> (p, R, J) for any FK q -> (p, R): J's linear rows dp/dq, angular rows vee(dR/dq_i R^T)."""

    def kin(q):
        (Jp, JR), (p, R) = jax.jacfwd(lambda x: (fk(x),) * 2, has_aux=True)(q)
        Jw = jax.vmap(lambda dR: vee(dR @ R.T), in_axes=2, out_axes=1)(JR)
        return p, R, jnp.concatenate([Jp, Jw])

    return kin


def panda_axes(q):
    """Joint axes z_i (7, 3), their origins o_i (7, 3), the TCP position (3,) and rotation (3, 3)."""
    ct, st = jnp.cos(q), jnp.sin(q)
    R = jnp.eye(3, dtype=q.dtype)
    p = jnp.zeros(3, q.dtype)
    axes, origins = [], []
    for i in range(8):
        a, d, alpha = (float(v) for v in PANDA_DH[i])
        ca, sa = round(math.cos(alpha)), round(math.sin(alpha))  # alpha is 0 or +-pi/2
        p = p + R @ jnp.asarray([a, -d * sa, d * ca], q.dtype)
        # R <- R RotX(alpha): permute and sign the columns (exact for the Panda's alphas)
        R = jnp.stack([R[:, 0], ca * R[:, 1] + sa * R[:, 2], -sa * R[:, 1] + ca * R[:, 2]], axis=1)
        if i < 7:
            axes.append(R[:, 2])
            origins.append(p)
            c, s = ct[i], st[i]
            R = jnp.stack([c * R[:, 0] + s * R[:, 1], -s * R[:, 0] + c * R[:, 1], R[:, 2]], axis=1)
    c = s = math.sqrt(0.5)  # the TCP: RotZ(-pi/4), PANDA_TCP_OFFSET along z
    p = p + PANDA_TCP_OFFSET * R[:, 2]
    R = jnp.stack([c * R[:, 0] - s * R[:, 1], s * R[:, 0] + c * R[:, 1], R[:, 2]], axis=1)
    return jnp.stack(axes), jnp.stack(origins), p, R


def panda_pose(q):
    """The Panda's TCP position (m) and rotation: `Arm.ee_pose` of the analytic backend."""
    _, _, p, R = panda_axes(q)
    return p, R


def panda_kinematics(q):
    """The Panda's TCP pose and its geometric Jacobian (6, 7), closed form."""
    z, o, p, R = panda_axes(q)
    return p, R, jnp.concatenate([jnp.cross(z, p - o).T, z.T])


def kinematics_for(arm) -> tuple[Callable, Kinematics]:
    """(fk, kinematics) for an `Arm`: the closed forms for the analytic Panda, else jacfwd of its FK."""
    if arm.backend == "analytic" and arm.n_joints == 7:
        return panda_pose, panda_kinematics
    return arm.ee_pose, jacfwd_kinematics(arm.ee_pose)
