"""Gaussian data-distribution regularisation (thesis eq. 4.8)."""
from __future__ import annotations

import functools

import jax.numpy as jnp

from jmpc.costs.base import Cost, CostTraits


@functools.lru_cache(maxsize=None)
def gaussian_reg(key: str = "gaussreg") -> Cost:
    """L_R = sum_t h1 (x_t - mu_x)^T Sx^-1 (x_t - mu_x) + h2 (u_t - mu_u)^T Su^-1 (u_t - mu_u).

    Penalises leaving the region the SysID data covered; the terminal term carries the state
    part (the sum of eq. 4.8 runs to t+H). Reads ``p[key] = {"mu_x" (n,), "Px" (n, n) = Sx^-1,
    "mu_u" (m,), "Pu" (m, m) = Su^-1, "wx" () = stateregweight, "wu" () = controlregweight}``.

    Example::

        p = {**quadratic_params(...), **gaussian_reg_params(ds.statistics(), 0.1, 0.1)}

    Reference: thesis Sec. 4.2.2, eq. (4.8).
    """

    def stage(p, x, u, t):
        w = p[key]
        ex, eu = x - w["mu_x"], u - w["mu_u"]
        return w["wx"] * ex @ (w["Px"] @ ex) + w["wu"] * eu @ (w["Pu"] @ eu)

    def terminal(p, x):
        w = p[key]
        ex = x - w["mu_x"]
        return w["wx"] * ex @ (w["Px"] @ ex)

    return Cost(stage, terminal, CostTraits(quadratic=True, twice_differentiable=True))


def gaussian_reg_params(stats, stateregweight, controlregweight, key: str = "gaussreg") -> dict:
    """Parameters of :func:`gaussian_reg` from ``Dataset.statistics()`` = (mu_x, Sx, mu_u, Su).

    Covariances are inverted with a pseudo-inverse (a constant state dimension gives a singular Sx).
    """
    mu_x, cx, mu_u, cu = (jnp.asarray(a) for a in stats)
    return {key: {"mu_x": mu_x, "Px": jnp.linalg.pinv(jnp.atleast_2d(cx)), "mu_u": mu_u,
                  "Pu": jnp.linalg.pinv(jnp.atleast_2d(cu)),
                  "wx": jnp.asarray(stateregweight, mu_x.dtype), "wu": jnp.asarray(controlregweight, mu_x.dtype)}}
