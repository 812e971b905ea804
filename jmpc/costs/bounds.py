"""Soft bound terms for optimizers that cannot take constraints (MPPI, unconstrained iLQR)."""
from __future__ import annotations

import functools

import jax.numpy as jnp

from jmpc.costs.base import Cost, CostTraits


def _excess2(v, lo, hi):
    """sum(max(v - hi, 0)^2 + max(lo - v, 0)^2); zero (with zero gradient) for infinite bounds."""
    up = jnp.where(jnp.isfinite(hi), jnp.maximum(v - jnp.where(jnp.isfinite(hi), hi, 0.0), 0.0), 0.0)
    dn = jnp.where(jnp.isfinite(lo), jnp.maximum(jnp.where(jnp.isfinite(lo), lo, 0.0) - v, 0.0), 0.0)
    return jnp.sum(up * up + dn * dn)


@functools.lru_cache(maxsize=None)
def bound_penalty(key: str = "bounds") -> Cost:
    """w * (||max(x - x_max, 0)||^2 + ||max(x_min - x, 0)||^2 + same for u): exterior penalty.

    C1 and piecewise quadratic (second derivative exists except on the bound itself), so iLQR
    can use it. Infinite bounds contribute nothing. Reads ``p[key] = {"weight" (), "x_min",
    "x_max" (n,), "u_min", "u_max" (m,)}`` (see :func:`bound_penalty_params`).
    """

    def stage(p, x, u, t):
        w = p[key]
        return w["weight"] * (_excess2(x, w["x_min"], w["x_max"]) + _excess2(u, w["u_min"], w["u_max"]))

    def terminal(p, x):
        w = p[key]
        return w["weight"] * _excess2(x, w["x_min"], w["x_max"])

    return Cost(stage, terminal, CostTraits(quadratic=False, twice_differentiable=True))


@functools.lru_cache(maxsize=None)
def log_barrier(key: str = "barrier") -> Cost:
    """-w * sum(log(softplus(s * (hi - v)) / s) + log(softplus(s * (v - lo)) / s)) over finite bounds.

    A smoothed interior barrier: finite (never NaN) outside the bounds, growing as v nears a bound;
    ``s`` () is the sharpness. Reads ``p[key] = {"weight", "sharpness", "x_min", "x_max", "u_min", "u_max"}``.
    """

    def side(v, lo, hi, s):
        def one(d, b):
            y = s * jnp.where(jnp.isfinite(b), d, 1.0)
            ys = jnp.maximum(y, -20.0)   # log(softplus(y)) = y + O(e^y) below -20: stay finite
            val = -(jnp.where(y < -20.0, y, jnp.log(jnp.logaddexp(0.0, ys))) - jnp.log(s))
            return jnp.where(jnp.isfinite(b), val, 0.0)
        return jnp.sum(one(hi - v, hi) + one(v - lo, lo))

    def stage(p, x, u, t):
        w = p[key]
        s = w["sharpness"]
        return w["weight"] * (side(x, w["x_min"], w["x_max"], s) + side(u, w["u_min"], w["u_max"], s))

    def terminal(p, x):
        w = p[key]
        return w["weight"] * side(x, w["x_min"], w["x_max"], w["sharpness"])

    return Cost(stage, terminal, CostTraits(quadratic=False, twice_differentiable=True))


def bound_params(task, weight, key: str = "bounds", sharpness=None) -> dict:
    """Parameters of :func:`bound_penalty` (or :func:`log_barrier` with ``sharpness``) from a Task's bounds."""
    d = {"weight": jnp.asarray(weight), "x_min": jnp.asarray(task.x_min), "x_max": jnp.asarray(task.x_max),
         "u_min": jnp.asarray(task.u_min), "u_max": jnp.asarray(task.u_max)}
    if sharpness is not None:
        d["sharpness"] = jnp.asarray(sharpness)
    return {key: d}
