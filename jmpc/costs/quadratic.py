"""Quadratic objective (thesis eq. 4.6-4.7) with diagonal Q, F, R and the task's goal."""
from __future__ import annotations

import functools

import jax.numpy as jnp

from jmpc.costs.base import Cost, CostTraits


@functools.lru_cache(maxsize=None)
def quadratic(key: str = "quad") -> Cost:
    """L_Q = (x_H - g)^T F (x_H - g) + sum_{t<H} (x_t - g)^T Q (x_t - g) + u_t^T R u_t.

    Reads ``p["goal"]`` (n,) and ``p[key] = {"Q": (n,), "F": (n,), "R": (m,)}`` (diagonals).
    Memoized: the same ``key`` returns the same :class:`Cost` object (jit caches hit).

    Example::

        cost = quadratic()
        p = quadratic_params(Q=[10, 1, 1, 1], F=[10, 1, 1, 1], R=[0.01], goal=jnp.zeros(4))

    Reference: thesis Sec. 4.2.2, eq. (4.6)-(4.7).
    """

    def stage(p, x, u, t):
        w, e = p[key], x - p["goal"]
        return jnp.sum(w["Q"] * e * e) + jnp.sum(w["R"] * u * u)

    def terminal(p, x):
        e = x - p["goal"]
        return jnp.sum(p[key]["F"] * e * e)

    return Cost(stage, terminal, CostTraits(quadratic=True, twice_differentiable=True))


def quadratic_params(Q, F, R, goal, key: str = "quad") -> dict:
    """Parameters of :func:`quadratic`: diagonals Q (n,), F (n,), R (m,) and goal (n,)."""
    return {"goal": jnp.asarray(goal), key: {"Q": jnp.asarray(Q), "F": jnp.asarray(F), "R": jnp.asarray(R)}}
