"""Gradient refinement of a configuration's continuous knobs between SMAC rounds (issue 11).

SMAC treats the closed loop as a black box. But the surrogate closed loop is a differentiable JAX
function of the objective's weights (:func:`jmpc.control.closed_loop_loss`: the solver's fixed
iterations are unrolled), so the incumbent can also be improved by gradient descent: Adam on the
log-weights of a smooth surrogate loss, mean_t log(1 + d_t) of the task's distance to the goal
(:func:`jmpc.tasks.goal_distance`, in the metric's units, so d_t > 1 is a counted step), averaged
over surrogate members x tasks x initial states. The weights of the lowest loss met along the
way are mapped back into the configuration, clipped to the space's ranges, and scored as an
ordinary trial, so SMAC learns from it like from any other and the refinement can never make the
incumbent worse: it only adds a candidate.

Refinable today: the quadratic weights (``qdiagvals``, ``fdiagvals``, ``rdiagvals``) of the
``quad`` family of objectives, and MPPI's temperature ``costscale`` and noise magnitude
``noisemagn`` (traced solver parameters; MPPI's output is a softmax-weighted mean of samples
drawn as ``noisemagn`` times fixed standard normals, so both are differentiable). Other
configurations are left alone (reported as not refined).
"""
from __future__ import annotations

import json
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.control import refine_weights
from jmpc.sim import batched_closed_loop
from jmpc.tasks import goal_distance, task_from_dict
from jmpc.tune._evaluate import resolved
from jmpc.tune._pipeline import build_model, build_pipeline, key_schedule
from jmpc.tune._space import split_config

#: config name prefix of a quadratic weight -> its array in the cost parameters' ``quad`` dict
WEIGHTS = {"qdiagvals": "Q", "fdiagvals": "F", "rdiagvals": "R"}
#: optimizer -> its positive traced solver parameters that refinement may change
SOLVER_KNOBS = {"mppi": ("costscale", "noisemagn")}


class Refinement(NamedTuple):
    """When and how the incumbent is refined (``AutoMPC(..., refine=Refinement(every=20))``).

    Attributes:
      every: after every ``every`` SMAC trials, refine the incumbent and score the result as the
        next trial (it counts against the budget); 0 = off.
      steps: Adam steps on the log-weights (each one a forward and reverse pass of the loss).
      learning_rate: Adam step size on log-weights.
      members: surrogate members in the loss (the first ones; 0 = all).
      horizon: closed-loop steps in the loss (0 = the task's steps).
    """

    every: int = 0
    steps: int = 5
    learning_rate: float = 0.1
    members: int = 0
    horizon: int = 0


class Refined(NamedTuple):
    config: dict | None     # the refined configuration, or None when nothing was refined
    message: str            # what happened (for the trial record and the log)
    losses: list            # the loss before each step and after the last


def refinable(config: dict) -> list[str]:
    """The configuration's names that :func:`refine` changes (empty: nothing to refine)."""
    parts = split_config(config)
    if "objective" not in parts:
        return []
    name = parts["objective"][0]
    out = [k for k in config if k.startswith(name + ":") and k.split(":", 1)[1].rstrip("0123456789") in WEIGHTS]
    if out and "optimizer" in parts:
        opt = parts["optimizer"][0]
        out += [f"{opt}:{p}" for p in SOLVER_KNOBS.get(opt, ()) if f"{opt}:{p}" in config]
    return out


def _space_bounds(space, name):
    hp = space[name] if name in space else None
    return (getattr(hp, "lower", None), getattr(hp, "upper", None)) if hp is not None else (None, None)


def surrogate_loss(spec, config: dict, model_params: Any, opts: Refinement):
    """``(loss(weights) -> (), weights, (loss(weights, data), data))`` of :func:`refine`, or a
    string saying why there is none.

    ``weights`` = ``{"Q", "F", "R"}`` of the configuration; ``loss`` = mean over surrogate members
    x tasks x initial states of mean_t log(1 + d_t) along the surrogate closed loop.
    """
    if not refinable(config):
        return "no quadratic weights to refine"
    if spec.surrogate is None:
        return "no surrogate to refine on"
    system = spec.system
    tasks = [task_from_dict(d) for d in spec.task_dicts]
    dist = goal_distance(tasks[0].metric.spec)
    if dist is None:
        return "the task metric has no distance to the goal to refine on"
    fixed = None
    if spec.fixed_model is not None:
        fname, fcfg, fparams = spec.fixed_model
        fixed, model_params = build_model(fname, fcfg, system), fparams
    if model_params is None:
        return "the configuration's fitted model was not kept"
    pipe = build_pipeline(config, system, fixed)
    mp = jax.tree_util.tree_map(jnp.asarray, model_params)
    stats = spec.train.statistics()
    cps = [pipe.params(mp, t, stats) for t in tasks]
    if not (isinstance(cps[0].cost, dict) and "quad" in cps[0].cost):
        return "the objective's parameters have no quadratic weights"
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *cps)
    surrogate = build_model(*spec.surrogate, system)
    members = jax.tree_util.tree_map(jnp.asarray, resolved(spec.surrogate_params))
    if opts.members:
        members = jax.tree_util.tree_map(lambda a: a[: opts.members], members)
    x0s = jnp.asarray(np.stack([t.init_states for t in tasks]))
    goals = jnp.asarray(np.stack([t.goal for t in tasks]))
    steps = int(opts.horizon or tasks[0].steps)
    key = key_schedule(spec.seed).rollout
    weights = {k: jnp.asarray(v) for k, v in cps[0].cost["quad"].items()}
    opt = split_config(config)["optimizer"][0]
    if isinstance(cps[0].solver, dict):
        weights.update({"solver:" + p: jnp.asarray(cps[0].solver[p]) for p in SOLVER_KNOBS.get(opt, ())
                        if p in cps[0].solver and f"{opt}:{p}" in config})

    data = (stacked, members, x0s, goals, key)
    static = (pipe.key, surrogate._replace(fit=None, hyper=None), json.dumps(tasks[0].metric.spec, sort_keys=True, default=str),
              steps)
    if static not in _LOSSES:
        _LOSSES[static] = _loss_of(surrogate, pipe.controller, dist, steps)
    loss = _LOSSES[static]
    return (lambda w: loss(w, data)), weights, (loss, data)


#: loss functions by static structure, so that the jitted refinement compiles once per structure
#: (the incumbent's numbers, the surrogate members and the tasks are arguments, not constants)
_LOSSES: dict = {}
_REFINERS: dict = {}


def _loss_of(surrogate, controller, dist, steps):
    def loss(w, data):
        stacked, members, x0s, goals, key = data
        quad = {k: v for k, v in w.items() if not k.startswith("solver:")}
        cost = {**stacked.cost, "quad": {k: jnp.broadcast_to(v, stacked.cost["quad"][k].shape) for k, v in quad.items()}}
        solver = stacked.solver
        knobs = {k.split(":", 1)[1]: v for k, v in w.items() if k.startswith("solver:")}
        if knobs:
            solver = {**solver, **{p: jnp.broadcast_to(v, jnp.shape(solver[p])).astype(jnp.asarray(solver[p]).dtype)
                                   for p, v in knobs.items()}}
        ro = batched_closed_loop(surrogate, members, controller, stacked._replace(cost=cost, solver=solver), x0s,
                                 steps, key)
        smooth = lambda xs, g: jnp.mean(jnp.log1p(dist(xs, g)))
        per = jax.vmap(jax.vmap(jax.vmap(smooth, in_axes=(0, None)), in_axes=(0, 0)), in_axes=(0, None))
        return jnp.mean(per(ro.xs, goals))
    return loss


def _refiner(loss, steps: int, learning_rate: float):
    """The jitted ``refine_weights`` of ``loss(w, data)``, one per (loss, budget)."""
    k = (loss, steps, learning_rate)
    if k not in _REFINERS:
        _REFINERS[k] = jax.jit(lambda w0, data: refine_weights(lambda w: loss(w, data), w0, steps, learning_rate,
                                                               keep_best=True))
    return _REFINERS[k]


def refine(spec, config: dict, model_params: Any, opts: Refinement, space=None) -> Refined:
    """Refine ``config``'s quadratic weights on the surrogate of ``spec`` (a
    :class:`~jmpc.tune._evaluate.ProblemSpec` of an end-to-end or control phase).

    ``model_params``: the configuration's fitted SysID model (kept from its trial; ignored when the
    spec fixes the model). ``space``: the phase's ConfigSpace (refined values are clipped to its
    ranges). Deterministic: the same inputs give the same refined configuration.
    """
    names = refinable(config)
    got = surrogate_loss(spec, config, model_params, opts)
    if isinstance(got, str):
        return Refined(None, got, [])
    _, weights, (loss, data) = got
    w, losses = _refiner(loss, int(opts.steps), float(opts.learning_rate))(weights, data)
    losses = [float(v) for v in np.asarray(losses)]
    fin = [v if np.isfinite(v) else np.inf for v in losses]
    best = int(np.argmin(fin))
    if best == 0:
        return Refined(None, f"no step lowered the surrogate loss {losses[0]:.4g} "
                             f"(steps: {', '.join(f'{v:.4g}' for v in losses[1:])})", losses)
    out = dict(config)
    objective = split_config(config)["objective"][0]
    for name in names:
        if not name.startswith(objective + ":"):      # a solver knob (``mppi:costscale``)
            if "solver:" + name.split(":", 1)[1] not in w:
                continue
            value = float(np.asarray(w["solver:" + name.split(":", 1)[1]]))
        else:
            stem = name.rstrip("0123456789")
            value = float(np.asarray(w[WEIGHTS[stem.split(":", 1)[1]]])[int(name[len(stem):]) - 1])
        if space is not None:
            lo, hi = _space_bounds(space, name)
            if lo is None:          # a fixed weight (a Constant) stays as it is
                continue
            value = float(np.clip(value, lo, hi))
        out[name] = value
    if out == config:
        return Refined(None, "refined weights equal the incumbent's (clipped to the space)", losses)
    return Refined(out, f"surrogate loss {losses[0]:.4g} -> {losses[best]:.4g} (step {best} of {opts.steps})", losses)

