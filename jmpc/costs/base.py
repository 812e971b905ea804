"""The objective (cost) interface.

An objective L over a horizon is a :class:`Cost` of pure functions of traced parameters ``p``
(a dict of arrays: weights, goal, data statistics, ...):

    L(x_{0:H}, u_{0:H-1}; p) = sum_{t<H} stage(p, x_t, u_t, t) + terminal(p, x_H)

``x`` is the *observed* state (``model.observe(z)``), never the model's internal state.
Costs add (``cost_a + cost_b`` via :func:`add`) and scale (:func:`scale`); a term's parameters
live under its own key of ``p`` so sums never collide. ``traits`` tells optimizers what they may
assume (``quadratic``: LQR/QP-ready; ``twice_differentiable``: iLQR/DT-ready).
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jmpc.types import Array, Params


class CostTraits(NamedTuple):
    quadratic: bool = True
    twice_differentiable: bool = True


class Cost(NamedTuple):
    """stage(p, x (n,), u (m,), t ()) -> (); terminal(p, x (n,)) -> ()."""

    stage: Callable[[Params, Array, Array, Array], Array]
    terminal: Callable[[Params, Array], Array]
    traits: CostTraits = CostTraits()


def add(*costs: Cost) -> Cost:
    """The sum of cost terms (each reads the same ``p``; each term reads its own key of it)."""
    if not costs:
        raise ValueError("add() needs at least one cost term")

    def stage(p, x, u, t):
        out = costs[0].stage(p, x, u, t)
        for c in costs[1:]:
            out = out + c.stage(p, x, u, t)
        return out

    def terminal(p, x):
        out = costs[0].terminal(p, x)
        for c in costs[1:]:
            out = out + c.terminal(p, x)
        return out

    return Cost(stage, terminal,
                CostTraits(all(c.traits.quadratic for c in costs), all(c.traits.twice_differentiable for c in costs)))


def scale(cost: Cost, key: str) -> Cost:
    """``p[key] * cost``: a traced scaling of a term."""
    return Cost(lambda p, x, u, t: p[key] * cost.stage(p, x, u, t), lambda p, x: p[key] * cost.terminal(p, x), cost.traits)


def horizon_cost(cost: Cost, p: Params, xs: Array, us: Array) -> Array:
    """L over a plan: xs (H+1, n), us (H, m)."""
    t = jnp.arange(us.shape[0])
    stage = jax.vmap(cost.stage, in_axes=(None, 0, 0, 0))(p, xs[:-1], us, t)
    return jnp.sum(stage) + cost.terminal(p, xs[-1])


class TaskTransformer(NamedTuple):
    """Thesis 6.2: maps (task, configuration) to an objective.

    ``cost`` is the static :class:`Cost` (identical for every task, so one compiled controller
    serves all tasks); ``params(task, stats) -> p`` the traced parameters of one task, reading
    task properties such as ``task.goal``; ``stats`` = ``Dataset.statistics()`` (or None when
    the objective does not use data statistics). Stacking ``params`` of several tasks with
    :func:`stack_params` gives a batch to ``vmap`` over.
    """

    cost: Cost
    params: Callable[[Any, Any], Params]


def stack_params(ps) -> Params:
    """Stack a sequence of same-structure parameter pytrees on a new leading axis (for vmap)."""
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *ps)
