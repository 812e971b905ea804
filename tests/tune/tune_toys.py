"""Small real components for the tuner tests (importable by worker processes as ``tune_toys``).

A damped double integrator plant; a least-squares linear model (jittable fit); a one-step greedy
optimizer over a grid of candidate controls; and an objective with a ``fault`` switch that aborts
the process, segfaults, sleeps or produces NaN weights, to exercise fault isolation.
"""
from __future__ import annotations

import ctypes
import os
import time
from typing import NamedTuple

import ConfigSpace as CS
import jax
import jax.numpy as jnp
import numpy as np

from jmpc.costs.base import Cost, CostTraits, TaskTransformer
from jmpc.optim.base import Requirements, Solver
from jmpc.sysid.base import ModelTraits, markov_model
from jmpc.tasks import make_task, threshold_metric
from jmpc.tune import register
from jmpc.types import Component, Plant, System

SYSTEM = System(("pos", "vel"), ("u",), 0.1)


class DIParams(NamedTuple):
    dt: jax.Array
    damping: jax.Array


def di_step(p, x, u):
    """x+ = [pos + dt vel, vel + dt (u - damping vel)]."""
    return jnp.stack([x[0] + p.dt * x[1], x[1] + p.dt * (u[0] - p.damping * x[1])])


PLANT = Plant(di_step, DIParams(jnp.asarray(0.1), jnp.asarray(0.5)))
TASK = make_task(SYSTEM, threshold_metric(0.2, (0, 1), "inf"), [-1.0], [1.0], [[1.0, 0.0], [-0.5, 0.2]], 50,
                 [0.0, 0.0], name="di-regulate")


def dataset(key, num=30, length=40):
    from jmpc.data import make_dataset
    k1, k2 = jax.random.split(key)
    x0 = jax.random.uniform(k1, (num, 2), minval=-1.0, maxval=1.0)
    us = jax.random.uniform(k2, (num, length, 1), minval=-1.0, maxval=1.0)

    def roll(x0, u):
        def body(x, ui):
            xn = di_step(PLANT.params, x, ui)
            return xn, xn
        _, xs = jax.lax.scan(body, x0, u)
        return jnp.concatenate([x0[None], xs])

    xs = jax.vmap(roll)(x0, us)
    return make_dataset(np.asarray(xs), np.asarray(us))


# --- model: x+ = W^T [x, u, 1], ridge least squares ------------------------------------------------

def _fit_linear(ridge):
    def fit(ds, key):
        x, u, ln = jnp.asarray(ds.x), jnp.asarray(ds.u), jnp.asarray(ds.lengths)
        T = u.shape[1]
        mask = (jnp.arange(T)[None, :] < ln[:, None]).reshape(-1, 1).astype(x.dtype)
        X = jnp.concatenate([x[:, :-1].reshape(-1, x.shape[-1]), u.reshape(-1, u.shape[-1]),
                             jnp.ones((x.shape[0] * T, 1), x.dtype)], axis=1) * mask
        Y = x[:, 1:].reshape(-1, x.shape[-1]) * mask
        W = jnp.linalg.solve(X.T @ X + ridge * jnp.eye(X.shape[1], dtype=x.dtype), X.T @ Y)
        return {"W": W}
    return fit


def _lin_step(p, x, u):
    return jnp.concatenate([x, u, jnp.ones((1,), x.dtype)]) @ p["W"]


def _lin_space(system):
    cs = CS.ConfigurationSpace()
    cs.add(CS.Float("ridge", (1e-6, 1.0), default=1e-3, log=True))
    return cs


def _build_lin(config, system, differentiable=True):
    return markov_model("toylin" if differentiable else "toystep",
                        _fit_linear(float(config["ridge"])), _lin_step,
                        ModelTraits(linear=differentiable, differentiable=differentiable, jittable_fit=True))


register(Component("model", "toylin", _lin_space, _build_lin, ModelTraits(linear=True, jittable_fit=True)))
register(Component("model", "toystep", _lin_space, lambda c, s: _build_lin(c, s, False),
                   ModelTraits(linear=False, differentiable=False, jittable_fit=True)))


# --- objective: q ||x - goal||^2 + r ||u||^2 with a fault switch --------------------------------------

def _stage(p, x, u, t):
    e = x - p["goal"]
    return jnp.sum(p["q"] * e * e) + jnp.sum(p["r"] * u * u)


TOY_COST = Cost(_stage, lambda p, x: _stage(p, x, jnp.zeros(1, x.dtype), 0), CostTraits(True, True))


def _obj_space(system):
    cs = CS.ConfigurationSpace()
    cs.add([CS.Float("q1", (1e-2, 1e2), default=1.0, log=True), CS.Float("q2", (1e-2, 1e2), default=1.0, log=True),
            CS.Float("r", (1e-4, 1e1), default=0.1, log=True)])
    return cs


def _build_obj(config, system):
    q = np.array([config["q1"], config["q2"]])
    r = np.array([config["r"]])
    fault = config.get("fault", "none")
    if fault == "abort":
        os.abort()
    if fault == "segv":
        ctypes.string_at(0)
    if fault == "sleep":
        time.sleep(600)
    if fault == "nan":
        q = q * np.nan

    def params(task, stats=None):
        return {"goal": jnp.asarray(task.goal), "q": jnp.asarray(q), "r": jnp.asarray(r)}

    return TaskTransformer(TOY_COST, params)


def _fault_space(system):
    cs = _obj_space(system)
    cs.add(CS.Categorical("fault", ["none", "abort", "nan", "sleep", "segv"], default="none"))
    return cs


register(Component("objective", "toyquad", _obj_space, _build_obj, CostTraits(True, True)))
register(Component("objective", "toyfault", _fault_space, _build_obj, CostTraits(True, True)))


# --- optimizer: greedy one-step lookahead over G candidate controls ------------------------------------

LOOKAHEAD = 4


class GreedyState(NamedTuple):
    U: jax.Array      # (1, m) plan
    key: jax.Array    # PRNG key


def _lookahead_costs(problem, params, z0, us):
    """The stage cost of each candidate control ``us`` (G, m) held for LOOKAHEAD steps from z0."""

    def hold(u):
        z = z0
        for _ in range(LOOKAHEAD):
            z = problem.dynamics(params.model, z, u)
        return problem.observe(params.model, z)

    xn = jax.vmap(hold)(us)
    return jax.vmap(lambda x, u: problem.cost.stage(params.cost, x, u, 0))(xn, us)


def greedy(candidates: int) -> Solver:
    """u = argmin_{u in grid(G)} stage(p, f(z, u), u) with G = ``candidates`` grid points in the box."""

    def init(problem, params, z0, key):
        return GreedyState(jnp.zeros((1, params.u_min.shape[0]), z0.dtype), key)

    def solve(problem, params, state, z0):
        s = jnp.linspace(0.0, 1.0, candidates, dtype=z0.dtype)[:, None]
        us = params.u_min + s * (params.u_max - params.u_min) * params.solver["scale"]
        us = jnp.clip(us, params.u_min, params.u_max)
        c = _lookahead_costs(problem, params, z0, us)
        i = jnp.argmin(c)
        U = (us[i] + 0.0 * c[i])[None]   # a NaN cost propagates into the plan
        return U, state._replace(U=U), {"cost": c[i], "converged": jnp.array(True), "iterations": jnp.array(1),
                                        "result": jnp.array(0)}

    return Solver("greedy", init, solve, Requirements(differentiable_model=True))


_GREEDY = {}


def _greedy_space(system):
    cs = CS.ConfigurationSpace()
    cs.add([CS.Integer("candidates", (5, 9), default=7), CS.Float("scale", (0.5, 1.0), default=1.0)])
    return cs


def _build_greedy(config, system):
    G = int(config["candidates"])
    if G not in _GREEDY:
        _GREEDY[G] = greedy(G)
    return _GREEDY[G], {"scale": jnp.asarray(float(config["scale"]))}


register(Component("optimizer", "toygreedy", _greedy_space, _build_greedy, Requirements(differentiable_model=True),
                   static=("candidates",)))


def _build_linonly(config, system):
    return _build_greedy(config, system)[0]._replace(requirements=Requirements(linear_model=True)), \
        {"scale": jnp.asarray(float(config["scale"]))}


register(Component("optimizer", "toylinonly", _greedy_space, _build_linonly, Requirements(linear_model=True),
                   static=("candidates",)))


def padded_greedy(top: int) -> Solver:
    """``greedy`` over the first ``params.solver["candidates"]`` of ``top`` grid slots (a padded
    size, traced): the grid i / (G - 1), the slots past G masked out of the argmin."""

    def init(problem, params, z0, key):
        return GreedyState(jnp.zeros((1, params.u_min.shape[0]), z0.dtype), key)

    def solve(problem, params, state, z0):
        G = params.solver["candidates"]
        i = jnp.arange(top)
        s = (jnp.minimum(i, G - 1).astype(z0.dtype) / (G - 1).astype(z0.dtype))[:, None]
        us = jnp.clip(params.u_min + s * (params.u_max - params.u_min) * params.solver["scale"],
                      params.u_min, params.u_max)
        c = jnp.where(i < G, _lookahead_costs(problem, params, z0, us), jnp.inf)
        k = jnp.argmin(c)
        U = (us[k] + 0.0 * c[k])[None]
        return U, state._replace(U=U), {"cost": c[k], "converged": jnp.array(True), "iterations": jnp.array(1),
                                        "result": jnp.array(0)}

    return Solver("padded-greedy", init, solve, Requirements(differentiable_model=True))


def _padgreedy_space(system):
    cs = _greedy_space(system)
    cs.add(CS.Constant("candidates_max", 9))
    return cs


def _build_padgreedy(config, system):
    top = int(config.get("candidates_max") or 0)
    if not top:   # the maximum dropped (a deployed or unpadded configuration): plain greedy
        return _build_greedy(config, system)
    key = ("padded", top)
    if key not in _GREEDY:
        _GREEDY[key] = padded_greedy(top)
    return _GREEDY[key], {"scale": jnp.asarray(float(config["scale"])),
                          "candidates": jnp.asarray(int(config["candidates"]), jnp.int32)}


# toygreedy and toylinonly with their grid size padded to candidates_max (one program for every size)
register(Component("optimizer", "toypadgreedy", _padgreedy_space, _build_padgreedy,
                   Requirements(differentiable_model=True), static=("candidates", "candidates_max")))


def _build_padlinonly(config, system):
    solver, sp = _build_padgreedy(config, system)
    return solver._replace(requirements=Requirements(linear_model=True)), sp


register(Component("optimizer", "toypadlinonly", _padgreedy_space, _build_padlinonly,
                   Requirements(linear_model=True), static=("candidates", "candidates_max")))


def _benchmark():
    from jmpc.benchmarks import Benchmark
    return Benchmark("toy-di", SYSTEM, PLANT, TASK, (TASK,), lambda key, n, T: dataset(key, n, T))


def _benchmark_own():
    """toy-di naming its own objective (``Benchmark.objectives``), as the half-cheetah does."""
    from jmpc.benchmarks import Benchmark
    return Benchmark("toy-di-own", SYSTEM, PLANT, TASK, (TASK,), lambda key, n, T: dataset(key, n, T),
                     imports=("tune_toys",), objectives=("toyquad",))


from jmpc import benchmarks as _benchmarks  # noqa: E402

_benchmarks.register("toy-di", _benchmark)
_benchmarks.register("toy-di-own", _benchmark_own)
