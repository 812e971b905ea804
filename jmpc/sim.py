"""Closed-loop simulation as one ``lax.scan``, and batched evaluation with ``vmap``."""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jmpc.types import Array, Controller, Params, PRNGKey, StepFn


class Rollout(NamedTuple):
    """A closed-loop trajectory.

    Attributes:
      xs: (T+1, n) visited states x_0..x_T.
      us: (T, m) applied controls.
      info: per-step controller info, each leaf with leading axis T.
    """

    xs: Array
    us: Array
    info: Any


def closed_loop(plant_step: StepFn, plant_params: Params, controller: Controller, params: Params,
                x0: Array, steps: int, key: PRNGKey) -> Rollout:
    """Run ``controller`` against ``plant_step`` for ``steps`` steps from ``x0``.

    One ``lax.scan``; vmappable over ``plant_params`` (a surrogate ensemble), ``params`` (tasks,
    configurations), ``x0`` and ``key``. ``steps`` is static.

    Example::

        ro = closed_loop(bm.plant.step, bm.plant.params, ctrl, params, x0, 200, key)
        J = task.score(ro.xs, ro.us)
    """
    state = controller.init(x0, params, key)

    def body(carry, _):
        x, s = carry
        u, s, info = controller.step(s, x, params)
        xn = plant_step(plant_params, x, u)
        return (xn, s), (xn, u, info)

    _, (xs, us, info) = jax.lax.scan(body, (x0, state), None, length=steps)
    return Rollout(jnp.concatenate([x0[None], xs]), us, info)


def batched_closed_loop(plant_step: StepFn, member_params: Params, controller: Controller,
                        task_params: Params, x0s: Array, steps: int, key: PRNGKey) -> Rollout:
    """Closed loops over every surrogate member x task x initial state in one call.

    Args:
      member_params: plant parameters stacked on axis 0 (M members).
      task_params: controller params stacked on axis 0 (K tasks or configurations).
      x0s: (S, n) initial states.
    Returns:
      Rollout with leading axes (M, K, S). Member i uses key ``split(key, M)[i]``; its initial
      state j uses ``split(that, S)[j]`` (the same for every task k).
    """
    M = jax.tree_util.tree_leaves(member_params)[0].shape[0]
    keys = jax.random.split(key, M)

    def per_state(pp, cp, x0, k):
        return closed_loop(plant_step, pp, controller, cp, x0, steps, k)

    over_states = jax.vmap(per_state, in_axes=(None, None, 0, 0))   # over initial states

    def per_task(pp, cp, k):
        return over_states(pp, cp, x0s, jax.random.split(k, x0s.shape[0]))

    over_tasks = jax.vmap(per_task, in_axes=(None, 0, None))          # over tasks / configurations
    over_members = jax.vmap(over_tasks, in_axes=(0, None, 0))         # over ensemble members
    return over_members(member_params, task_params, keys)


def zero_policy(m: int) -> Controller:
    """The controller that always applies u = 0 (m,)."""
    return Controller(lambda x0, p, k: jnp.zeros(()), lambda s, x, p: (jnp.zeros(m, x.dtype), s, {}))


def linear_feedback() -> Controller:
    """u = clip(-K (x - goal), u_min, u_max); params = {"K": (m, n), "goal": (n,), "u_min", "u_max"}."""

    def step(s, x, p):
        u = jnp.clip(-p["K"] @ (x - p["goal"]), p["u_min"], p["u_max"])
        return u, s, {}

    return Controller(lambda x0, p, k: jnp.zeros(()), step)
