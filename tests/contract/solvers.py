"""The one list of optimizers every contract test runs over.

To add a solver: append ``SolverCase(name, make)`` where ``make(horizon) -> (Solver,
solver_params)``. The shared problem is a bounded, linear, stable-ish 2-state system with a
quadratic cost (every optimizer's requirements allow it); see :func:`problem`.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax.numpy as jnp

from jmpc import optim
from jmpc.costs import quad_transformer
from jmpc.sysid.base import ModelTraits, markov_model
from jmpc.tasks import make_task, quadratic_metric
from jmpc.types import System


class SolverCase(NamedTuple):
    name: str
    make: Callable            # make(horizon) -> (Solver, solver_params)
    grad_rtol: float = 1e-4   # finite-difference agreement of d(closed-loop cost)/d(weight)


SOLVERS = [
    SolverCase("lqr-finite", lambda H: (optim.lqr(horizon=H, ishorizonfinite=True), {})),
    SolverCase("lqr-infinite", lambda H: (optim.lqr(horizon=H, ishorizonfinite=False), {})),
    SolverCase("ilqr", lambda H: (optim.ilqr(horizon=H, maxiter=2), {})),
    SolverCase("mppi", lambda H: (optim.mppi(horizon=H, numtrajs=64, maxiter=2), optim.mppi_params(0.3, 1.0)),
               grad_rtol=1e-3),
    SolverCase("dt", lambda H: (optim.transcription(horizon=H, maxiter=3, qp_maxiter=50), {}), grad_rtol=1e-3),
    SolverCase("dt-rollout", lambda H: (optim.transcription(horizon=H, maxiter=3, qp_maxiter=50, rollout_search=True), {}),
               grad_rtol=1e-3),
    SolverCase("qp", lambda H: (optim.qp(horizon=H, maxiter=2000, tol=1e-8), {}), grad_rtol=1e-3),
]

SYSTEM = System(("p", "v"), ("a",), 0.1)


def linear_step(p, x, u):
    """x' = A x + B u with A, B in the params (so the model can be an ensemble)."""
    return p["A"] @ x + p["B"] @ u


MODEL = markov_model("linear", lambda ds, key: None, linear_step, ModelTraits(linear=True, jittable_fit=True))


def model_params(dtype=jnp.float64, scale=1.0):
    return {"A": jnp.array([[1.0, 0.1], [-0.05 * scale, 0.98]], dtype), "B": jnp.array([[0.005], [0.1]], dtype)}


TASK = make_task(SYSTEM, quadratic_metric([1.0, 0.1], [0.01]), u_min=[-1.0], u_max=[1.0],
                 init_states=[[2.0, 0.0]], steps=12, goal=[0.5, 0.0])
TRANSFORMER = quad_transformer(Q=[1.0, 0.1], F=[5.0, 0.5], R=[0.01])
HORIZON = 8


def problem(dtype=jnp.float64):
    """(model, cost, task, model params, cost params) of the contract problem."""
    cp = {k: (v.astype(dtype) if hasattr(v, "astype") else {kk: vv.astype(dtype) for kk, vv in v.items()})
          for k, v in TRANSFORMER.params(TASK).items()}
    return MODEL, TRANSFORMER.cost, TASK, model_params(dtype), cp
