"""Helpers shared by the horizon solvers: a flat (array-state) view of a Problem and rollouts."""
from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from jmpc.costs.base import Cost
from jmpc.optim.base import Problem, ProblemParams


class FlatProblem(NamedTuple):
    """A Problem with the model state flattened to a vector z (nz,) and parameters bound.

    f(z, u) -> z'; stage(z, u, t) -> (); terminal(z) -> (); unravel(z) -> model-state pytree.
    """

    f: Callable
    stage: Callable
    terminal: Callable
    unravel: Callable


def flatten(problem: Problem, params: ProblemParams, z0) -> tuple[jax.Array, FlatProblem]:
    """(z0 flat (nz,), FlatProblem) for ``problem`` at ``params``."""
    zf, unravel = ravel_pytree(z0)
    mp, cp, cost = params.model, params.cost, problem.cost

    def f(z, u):
        return ravel_pytree(problem.dynamics(mp, unravel(z), u))[0]

    def stage(z, u, t):
        return cost.stage(cp, problem.observe(mp, unravel(z)), u, t)

    def terminal(z):
        return cost.terminal(cp, problem.observe(mp, unravel(z)))

    return zf, FlatProblem(f, stage, terminal, unravel)


def clip_u(U, params: ProblemParams):
    """Clip controls (..., m) to [u_min, u_max]."""
    return jnp.clip(U, params.u_min.astype(U.dtype), params.u_max.astype(U.dtype))


def rollout_cost(fp: FlatProblem, z0, U, unroll=1):
    """Open-loop states Z (H+1, nz) and total cost J () under plan U (H, m); one scan."""
    H = U.shape[0]

    def body(z, tu):
        t, u = tu
        zn = fp.f(z, u)
        return zn, (zn, fp.stage(z, u, t))

    zH, (Z, c) = jax.lax.scan(body, z0, (jnp.arange(H), U), unroll=unroll)
    return jnp.concatenate([z0[None], Z]), jnp.sum(c) + fp.terminal(zH)


def mask_horizon(fp: FlatProblem, h, H: int) -> FlatProblem:
    """``fp`` over a padded horizon: the first ``h`` (traced) of ``H`` (static) steps are the problem.

    Stage t < h is the original stage cost; the terminal cost moves to step h (it is the cost of
    z_h); steps after it cost nothing, so their controls leave the cost of the first h steps
    untouched and a solver's plan for those steps equals the unpadded one (``h == H``: ``fp``
    itself, up to the order of a sum). One compiled program then serves every horizon up to H.
    """
    h = jnp.asarray(h)

    def stage(z, u, t):
        return jnp.where(t < h, fp.stage(z, u, t), jnp.where(t == h, fp.terminal(z), 0.0))

    def terminal(z):
        return jnp.where(h >= H, fp.terminal(z), 0.0)

    return FlatProblem(fp.f, stage, terminal, fp.unravel)


def mask_cost(cost: Cost, h, H: int) -> Cost:
    """:func:`mask_horizon` for a :class:`~jmpc.costs.base.Cost` (of observed states), for the
    solvers that read ``problem.cost`` (direct transcription, QP-MPC): stage t < h as is, the
    terminal cost at step h, nothing after; the terminal term only when ``h >= H``."""
    h = jnp.asarray(h)

    def stage(p, x, u, t):
        return jnp.where(t < h, cost.stage(p, x, u, t), jnp.where(t == h, cost.terminal(p, x), 0.0))

    def terminal(p, x):
        return jnp.where(h >= H, cost.terminal(p, x), 0.0)

    return Cost(stage, terminal, cost.traits)


def traced_horizon(params: ProblemParams, H: int):
    """The traced horizon ``params.solver["horizon"]`` clipped to [1, H], or None when not given
    (the solver then plans over its static H with no masking)."""
    s = params.solver
    if isinstance(s, dict) and "horizon" in s:
        return jnp.clip(jnp.asarray(s["horizon"], jnp.int32), 1, H)
    return None


def full_precision(fn: Callable) -> Callable:
    """``fn`` traced with every matrix product at full precision (``jax.default_matmul_precision
    ("highest")``): on a GPU the default float32 product is TF32 (10-bit mantissa), too coarse for
    the KKT systems of direct transcription and QP-MPC; on a CPU it changes nothing."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision("highest"):
            return fn(*args, **kwargs)

    return wrapped


def hold_after(U, h):
    """U (H, m) with the rows from ``h`` on replaced by row h - 1: what a plan of horizon h
    shifted by :func:`jmpc.optim.base.shift_plan` would repeat."""
    t = jnp.arange(U.shape[0])[:, None]
    return jnp.where(t < h, U, U[jnp.clip(h - 1, 0, U.shape[0] - 1)])


def finite_or_inf(J):
    """J where finite, +inf elsewhere (NaN costs lose every comparison)."""
    return jnp.where(jnp.isfinite(J), J, jnp.inf)


def horizon_space(low: int, high: int, default: int, padded: bool = False):
    """A ConfigSpace with the one Table 4.1 hyperparameter ``horizon`` (iLQR, DT, QP).

    ``padded``: the solver plans over a static ``horizon_max`` (a Constant, ``high`` unless fixed
    otherwise) with ``horizon`` as traced data (:func:`mask_horizon`), so every horizon shares one
    compiled program; ``horizon > horizon_max`` is forbidden.
    """
    import ConfigSpace as CS

    cs = CS.ConfigurationSpace()
    hor = CS.Integer("horizon", (low, high), default=default)
    cs.add([hor])
    if padded:
        top = CS.Constant("horizon_max", high)
        cs.add([top, CS.ForbiddenGreaterThanRelation(hor, top)])
    return cs


def padded_horizon(config) -> tuple[int, dict]:
    """(static planning length, traced solver params) of a solver configuration: ``horizon_max``
    and ``{"horizon": h}`` when the configuration is padded, else ``horizon`` and ``{}``."""
    import numpy as np

    h = int(config["horizon"])
    if config.get("horizon_max") is None:
        return h, {}
    top = int(config["horizon_max"])
    if h > top:
        raise ValueError(f"horizon {h} exceeds horizon_max {top}")
    return top, {"horizon": np.asarray(h, np.int32)}
