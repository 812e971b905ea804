"""The optimizer interface shared by LQR, iLQR, MPPI, direct transcription and QP-MPC.

A horizon problem couples a model and a cost (static structure) with traced parameters:

- :class:`Problem` (static): ``dynamics(mp, z, u) -> z`` (= ``model.step``),
  ``observe(mp, z) -> x``, the :class:`~jmpc.costs.base.Cost`, ``horizon`` H.
- :class:`ProblemParams` (traced): model params, cost params, control/state bounds.

A solver is a :class:`Solver` NamedTuple made by a factory (``ilqr(horizon=20, maxiter=3)``):

- ``init(problem, params, z0, key) -> state``: a ``...State`` NamedTuple with at least the
  fields ``U`` (H, m) (the warm-start plan) and ``key``. It may also hold what depends on
  ``params`` alone (LQR: its gains, computed once per closed loop instead of once per step), so
  ``solve`` is called with the ``params`` that ``init`` was given (as the controller does).
- ``solve(problem, params, state, z0) -> (U (H, m), state, info)``: bounded iterations
  (fixed or masked budget, so vmapped lanes never wait for the slowest), warm-started from
  ``state.U``; ``info`` holds at least ``cost`` (), ``converged`` (bool), ``iterations`` (int),
  ``result`` (int, :class:`RESULT`).
- ``requirements``: :class:`Requirements`, which the tuner uses to forbid incompatible
  model/objective pairs.

The controller (:func:`jmpc.control.mpc`) applies ``U[0]`` and shifts ``state.U`` for the next
step with :func:`shift_plan`.
"""
from __future__ import annotations

import enum
from typing import Any, Callable, NamedTuple

import jax.numpy as jnp

from jmpc.costs.base import Cost
from jmpc.types import Array, Params


class RESULT(enum.IntEnum):
    SUCCESS = 0          # converged to tolerance
    MAX_ITERATIONS = 1   # budget spent (normal in MPC)
    NONFINITE = 2        # NaN/inf met; the returned plan is the last finite one
    INFEASIBLE = 3       # QP/NLP reported infeasibility


class Requirements(NamedTuple):
    """What a solver needs of its model and cost; the tuner forbids the pairs it refuses."""

    linear_model: bool = False            # LQR, QP
    differentiable_model: bool = False    # iLQR, DT
    quadratic_cost: bool = False          # LQR, QP
    twice_differentiable_cost: bool = False  # iLQR, DT

    def refusal(self, model: Any = None, cost: Any = None) -> str | None:
        """Why a model with traits ``model`` (``ModelTraits``) or a cost with traits ``cost``
        (``CostTraits``) cannot be used, e.g. ``"needs a linear model"``; None when they can
        (missing traits: no constraint)."""
        needs = [("linear model", self.linear_model, model, "linear", False),
                 ("differentiable model", self.differentiable_model, model, "differentiable", True),
                 ("quadratic objective", self.quadratic_cost, cost, "quadratic", True),
                 ("twice differentiable objective", self.twice_differentiable_cost, cost, "twice_differentiable", True)]
        for what, needed, traits, name, default in needs:
            if needed and traits is not None and not getattr(traits, name, default):
                return f"needs a {what}"
        return None


class Problem(NamedTuple):
    dynamics: Callable[[Params, Any, Array], Any]
    observe: Callable[[Params, Any], Array]
    cost: Cost
    horizon: int
    init: Callable[[Params, Array], Any] = None  # model.init(mp, x) -> z (LQR's operating point); None: z = x


class ProblemParams(NamedTuple):
    model: Params      # learned model parameters
    cost: Params       # cost weights, goal, ...
    u_min: Array       # (m,)
    u_max: Array       # (m,)
    x_min: Array       # (n,) (-inf where unbounded)
    x_max: Array       # (n,)
    solver: Params = None  # traced solver numbers (MPPI temperature, noise, ...)


class Solver(NamedTuple):
    name: str
    init: Callable
    solve: Callable
    requirements: Requirements


def shift_plan(U: Array) -> Array:
    """Warm start for the next MPC step: drop U[0], repeat the last control."""
    return jnp.concatenate([U[1:], U[-1:]], axis=0)
