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

from typing import Callable, NamedTuple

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
    """The sum of cost terms (each reads the same ``p``)."""
    return Cost(
        lambda p, x, u, t: sum(c.stage(p, x, u, t) for c in costs),
        lambda p, x: sum(c.terminal(p, x) for c in costs),
        CostTraits(all(c.traits.quadratic for c in costs), all(c.traits.twice_differentiable for c in costs)),
    )


def scale(cost: Cost, key: str) -> Cost:
    """``p[key] * cost``: a traced scaling of a term."""
    return Cost(lambda p, x, u, t: p[key] * cost.stage(p, x, u, t), lambda p, x: p[key] * cost.terminal(p, x), cost.traits)


def horizon_cost(cost: Cost, p: Params, xs: Array, us: Array) -> Array:
    """L over a plan: xs (H+1, n), us (H, m)."""
    t = jnp.arange(us.shape[0])
    import jax

    stage = jax.vmap(cost.stage, in_axes=(None, 0, 0, 0))(p, xs[:-1], us, t)
    return jnp.sum(stage) + cost.terminal(p, xs[-1])
