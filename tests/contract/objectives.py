"""The one list of objective terms every objective contract test runs over.

To add one: append ``ObjectiveCase(name, cost, params)`` with ``params(n, m, dtype) -> p``.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax.numpy as jnp
import numpy as np

from jmpc import costs
from jmpc.benchmarks import cartpole
from jmpc.tune import get


class ObjectiveCase(NamedTuple):
    name: str
    cost: costs.Cost
    params: Callable  # params(n, m, dtype) -> p


def _quad(n, m, dt):
    return costs.quadratic_params(jnp.linspace(1, 2, n, dtype=dt), jnp.full(n, 3.0, dt), jnp.full(m, 0.1, dt),
                                  jnp.linspace(-0.5, 0.5, n, dtype=dt))


def _stats(n, m, dt):
    rng = np.random.default_rng(0)
    X, U = rng.normal(size=(200, n)), rng.normal(size=(200, m))
    return X.mean(0), np.cov(X.T), U.mean(0), np.atleast_2d(np.cov(U.T))


def _reg(n, m, dt):
    p = costs.gaussian_reg_params(_stats(n, m, dt), 0.3, 0.2)
    return {"gaussreg": {k: jnp.asarray(v, dt) for k, v in p["gaussreg"].items()}}


def _bounds(n, m, dt, sharp=None):
    d = {"weight": jnp.asarray(2.0, dt), "x_min": jnp.full(n, -1.0, dt).at[0].set(-jnp.inf),
         "x_max": jnp.full(n, 1.0, dt), "u_min": jnp.full(m, -0.5, dt), "u_max": jnp.full(m, 0.5, dt)}
    if sharp is not None:
        d["sharpness"] = jnp.asarray(sharp, dt)
    return d


def _registered(name, comp=None):
    comp = comp or get("objective", name)
    system = cartpole.SYSTEM
    tt = comp.build(dict(comp.space(system).get_default_configuration()), system)

    def params(n, m, dt):
        p = tt.params(cartpole.TASK, _stats(n, m, dt))
        import jax
        return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dt), p)

    return ObjectiveCase(f"component:{name}", tt.cost, params)


OBJECTIVES = [
    ObjectiveCase("quadratic", costs.quadratic(), _quad),
    ObjectiveCase("gaussian_reg", costs.gaussian_reg(), _reg),
    ObjectiveCase("bound_penalty", costs.bound_penalty(), lambda n, m, dt: {"bounds": _bounds(n, m, dt)}),
    ObjectiveCase("log_barrier", costs.log_barrier(), lambda n, m, dt: {"barrier": _bounds(n, m, dt, 10.0)}),
    ObjectiveCase("quad+reg", costs.add(costs.quadratic(), costs.gaussian_reg()),
                  lambda n, m, dt: {**_quad(n, m, dt), **_reg(n, m, dt)}),
    ObjectiveCase("scaled-quad", costs.scale(costs.quadratic(), "s"),
                  lambda n, m, dt: {**_quad(n, m, dt), "s": jnp.asarray(0.5, dt)}),
    _registered("quad"),
    _registered("quad+gaussreg"),
    # a selected-dims objective with the data regularisation (the half-cheetah's cheetah+gaussreg, on a 4-state system)
    _registered("selected+gaussreg", costs.selected_quad_component(
        "selected+gaussreg", cartpole.SYSTEM, ("theta", "x"), {"x": (-1.0, 1.0, 0.5)}, gaussreg=True)),
]
