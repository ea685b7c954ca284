"""Fixed-budget box-constrained minimisation for the viewpoint kernels.

Projected Barzilai-Borwein gradient descent with step rejection: every
iteration costs one value-and-gradient, a step is accepted only if it lowers
the cost (so the result never costs more than the start), a rejected step
quarters the step length, and the BB1 step s.s / s.y adapts it otherwise.
The budget is fixed, so a vmapped batch of problems runs in lock step without
a data-dependent `while_loop` (which runs until the slowest member ends).
Variables are scaled to the box (the caller maps x = centre + scale * z), so
one step length suits metres and radians alike.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxview.types import SolveInfo


def projected_gradient_norm(z: jax.Array, g: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """|z - P(z - g)|: zero exactly at a first-order stationary point of the box problem."""
    return jnp.linalg.norm(z - jnp.clip(z - g, lo, hi))


def minimize_box(
    fun: Callable[[jax.Array], jax.Array],
    z0: jax.Array,
    lo: jax.Array,
    hi: jax.Array,
    iters: int,
    first_step: float = 0.5,
) -> tuple[jax.Array, SolveInfo]:
    """Minimise ``fun`` over the box [lo, hi] from ``z0`` with ``iters`` evaluations.

    ``first_step`` is the largest coordinate change of the first trial step
    (box units). Returns the best point found and a `SolveInfo`.
    """
    value_and_grad = jax.value_and_grad(fun)
    z0 = jnp.clip(z0, lo, hi)
    tiny, huge = 1e-10, 1e10

    def body(i, state):
        """Iteration 0 evaluates the start (inside the loop: one compiled body for every
        evaluation; measured 4x cheaper than a separate evaluation before the loop while the
        step's kernels still went to XLA's thread pool, see `geometry.rays_planes_penetration`);
        then each iteration tries one projected BB step."""
        z, v, g, alpha, accepted, v0 = state
        first = i == 0
        z_try = jnp.where(first, z, jnp.clip(z - alpha * g, lo, hi))
        v_try, g_try = value_and_grad(z_try)
        better = first | (jnp.isfinite(v_try) & (v_try < v))
        s, y = z_try - z, g_try - g
        sy, ss = jnp.dot(s, y), jnp.dot(s, s)
        bb = jnp.where(sy > tiny * ss, ss / jnp.where(sy > tiny * ss, sy, 1.0), 2.0 * alpha)
        alpha_next = jnp.clip(jnp.where(better, bb, 0.25 * alpha), tiny, huge)
        alpha_next = jnp.where(first, first_step / jnp.maximum(jnp.max(jnp.abs(g_try)), 1e-12), alpha_next)

        def pick(new, old):
            return jnp.where(better, new, old)

        counted = better & ~first
        v0 = jnp.where(first, v_try, v0)
        return pick(z_try, z), pick(v_try, v), pick(g_try, g), alpha_next, accepted + counted.astype(jnp.int32), v0

    inf = jnp.full((), jnp.inf, z0.dtype)
    start = (z0, inf, jnp.zeros_like(z0), jnp.ones((), z0.dtype), jnp.zeros((), jnp.int32), inf)
    z, v, g, _, accepted, v0 = jax.lax.fori_loop(0, iters + 1, body, start)
    return z, SolveInfo(v, v0, projected_gradient_norm(z, g, lo, hi), accepted)
