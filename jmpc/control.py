"""Model predictive control: ``mpc(model, cost, solver) -> Controller``, and differentiable MPC.

Per step: measurement update of the model state (``model.update``; skipped on the first step),
a warm-started bounded solve of the horizon problem, apply ``U[0]``, shift the plan.
All numbers a tuning trial changes (model parameters, cost weights, goal, bounds, solver
temperatures) are in the traced :class:`~jmpc.optim.base.ProblemParams`, so one compiled
closed loop serves every trial of the same static structure.

Example::

    model = jmpc.sysid.base.known(bm.plant.step, bm.plant.params)
    tt = jmpc.costs.quad_transformer([10, 1, 1, 1], [10, 1, 1, 1], [0.01])
    ctrl = mpc(model, tt.cost, jmpc.optim.ilqr(horizon=20, maxiter=3))
    params = mpc_params(bm.plant.params, tt.params(bm.task, None), bm.task)
    ro = jmpc.sim.closed_loop(bm.plant.step, bm.plant.params, ctrl, params, x0, 200, key)
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jmpc.costs.base import Cost, horizon_cost
from jmpc.optim.base import Problem, ProblemParams, Solver, shift_plan
from jmpc.sysid.base import Model
from jmpc.types import Array, Controller, Params, PRNGKey


class MPCState(NamedTuple):
    z: Any          # model state pytree (model.init / model.update)
    solver: Any     # the solver's ...State (U (H, m) warm start, key, ...)
    u: Array        # (m,) control applied at the previous step
    t: Array        # () int32 steps taken


def problem_of(model: Model, cost: Cost, solver_horizon: int) -> Problem:
    """The static horizon :class:`Problem` of ``model`` and ``cost``."""
    return Problem(model.step, model.observe, cost, int(solver_horizon), model.init)


def mpc(model: Model, cost: Cost, solver: Solver, horizon: int | None = None) -> Controller:
    """A receding-horizon controller (pure ``Controller(init, step)``).

    Args:
      model: SysID :class:`~jmpc.sysid.base.Model` (static structure).
      cost: objective :class:`~jmpc.costs.base.Cost` (static structure).
      solver: :class:`~jmpc.optim.base.Solver` from ``ilqr(...)``, ``mppi(...)``, ``lqr(...)``, ...
      horizon: recorded in the Problem (solvers close over their own horizon; informational).
    Returns:
      Controller with ``init(x0 (n,), params: ProblemParams, key) -> MPCState`` and
      ``step(state, x (n,), params) -> (u (m,), state, info)``; info is the solver's info.
    Reference: thesis Sec. 4.1 (the controller = SysID model + objective + optimizer).
    """
    problem = problem_of(model, cost, horizon or 0)

    def init(x0, params: ProblemParams, key: PRNGKey) -> MPCState:
        z = model.init(params.model, x0)
        ss = solver.init(problem, params, z, key)
        m = params.u_min.shape[0]
        return MPCState(z, ss, jnp.zeros((m,), ss.U.dtype), jnp.zeros((), jnp.int32))

    def step(state: MPCState, x, params: ProblemParams):
        z_upd = model.update(params.model, state.z, state.u, x)
        first = state.t == 0
        z = jax.tree_util.tree_map(lambda a, b: jnp.where(first, a, b), state.z, z_upd)
        U, ss, info = solver.solve(problem, params, state.solver, z)
        u = U[0]
        ss = ss._replace(U=shift_plan(U))
        return u, MPCState(z, ss, u, state.t + 1), info

    return Controller(init, step)


def mpc_params(model_params: Params, cost_params: Params, task, solver_params: Params = None) -> ProblemParams:
    """The traced :class:`ProblemParams` of one task: bounds from ``task``, numbers as arrays.

    Args:
      model_params: the model's fitted parameters.
      cost_params: ``TaskTransformer.params(task, stats)``.
      task: a :class:`~jmpc.types.Task` (u_min, u_max, x_min, x_max are read).
      solver_params: traced solver numbers (e.g. MPPI ``{"noisemagn", "costscale"}``) or None.
    """
    a = jnp.asarray
    return ProblemParams(model_params, cost_params, a(task.u_min), a(task.u_max), a(task.x_min), a(task.x_max),
                         solver_params if solver_params is not None else {})


def closed_loop_cost(cost: Cost, cost_params: Params, xs: Array, us: Array) -> Array:
    """A smooth score of a closed-loop trajectory: the objective summed over it (xs (T+1, n), us (T, m))."""
    return horizon_cost(cost, cost_params, xs, us)


def closed_loop_loss(plant_step, controller: Controller, cost: Cost, steps: int) -> Callable:
    """``loss(plant_params, params, eval_cost_params, x0, key) -> ()``: objective of the closed loop.

    Differentiable w.r.t. the controller's cost weights and model parameters (both in ``params``),
    the plant parameters and x0, by unrolling the closed loop and the solver's fixed iterations
    (gradients are never silently zero: every path is differentiated, no stop_gradient).
    """
    from jmpc.sim import closed_loop

    def loss(plant_params, params, eval_cost_params, x0, key):
        ro = closed_loop(plant_step, plant_params, controller, params, x0, steps, key)
        return closed_loop_cost(cost, eval_cost_params, ro.xs, ro.us)

    return loss


def refine_weights(loss: Callable[[Params], Array], weights: Params, steps: int = 20,
                   learning_rate: float = 0.05, keep_best: bool = False) -> tuple[Params, Array]:
    """Gradient-based refinement of positive weights: Adam on log-weights, differentiating ``loss``.

    Args:
      loss: ``loss(weights) -> ()``, e.g. a closed-loop cost built with :func:`closed_loop_loss`.
      weights: pytree of positive arrays (cost weights).
      steps: Adam steps (static; one ``lax.scan``).
      learning_rate: step size on log-weights.
      keep_best: return the iterate of the lowest finite loss (the start included) instead of
        the last one (a closed-loop loss is rough: Adam's steps are not always descents).
    Returns:
      (refined weights, losses (steps + 1,)): ``losses[i]`` is the loss of iterate i (0 = the
      given weights, ``steps`` = the last one).
    Example::

        w, hist = refine_weights(lambda w: L(pp, params_with(w), p_eval, x0, key), w0, 30)
    """
    import optax

    opt = optax.adam(learning_rate)
    logw = jax.tree_util.tree_map(jnp.log, weights)
    f = lambda lw: loss(jax.tree_util.tree_map(jnp.exp, lw))
    vg = jax.value_and_grad(f)

    def body(carry, _):
        lw, os, best = carry
        val, g = vg(lw)
        better = jnp.isfinite(val) & (val < best[1])
        best = jax.tree_util.tree_map(lambda a, b: jnp.where(better, a, b), (lw, val), best)
        g = jax.tree_util.tree_map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
        upd, os = opt.update(g, os, lw)
        return (optax.apply_updates(lw, upd), os, best), val

    start = (logw, jnp.asarray(jnp.inf, jax.tree_util.tree_leaves(logw)[0].dtype))
    (lw, _, best), hist = jax.lax.scan(body, (logw, opt.init(logw), start), None, length=steps)
    last = f(lw)
    if keep_best:
        lw = jax.tree_util.tree_map(lambda a, b: jnp.where(jnp.isfinite(last) & (last < best[1]), a, b), lw, best[0])
    return jax.tree_util.tree_map(jnp.exp, lw), jnp.concatenate([hist, last[None]])
