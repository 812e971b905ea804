"""Closed-loop simulation as one ``lax.scan``, and batched evaluation with ``vmap``."""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jmpc.types import Array, Controller, Params, PRNGKey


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


def _markov_init(params, x0):
    return x0


def _markov_observe(params, z):
    return z


def dynamics_of(dynamics) -> tuple[Callable, Callable, Callable]:
    """``(init, step, observe)`` of a closed loop's dynamics.

    ``dynamics`` is a Markov step ``step(params, x, u) -> x_next`` (a benchmark plant: the state
    is the observation) or any object with ``init(params, x0) -> z``, ``step(params, z, u) -> z``
    and ``observe(params, z) -> x`` (a SysID :class:`~jmpc.sysid.base.Model`: ARX carries its
    history window, Koopman its lifted state).
    """
    if all(hasattr(dynamics, f) for f in ("init", "step", "observe")):
        return dynamics.init, dynamics.step, dynamics.observe
    if callable(dynamics):
        return _markov_init, dynamics, _markov_observe
    raise TypeError(f"closed-loop dynamics must be a step function or have init/step/observe, got {type(dynamics).__name__}")


def closed_loop(dynamics, dyn_params: Params, controller: Controller, params: Params,
                x0: Array, steps: int, key: PRNGKey) -> Rollout:
    """Run ``controller`` against ``dynamics`` for ``steps`` steps from ``x0``: the only closed loop.

    One ``lax.scan``; vmappable over ``dyn_params`` (a surrogate ensemble), ``params`` (tasks,
    configurations), ``x0`` and ``key``. ``dynamics`` (see :func:`dynamics_of`) and ``steps`` are
    static. The controller sees ``observe(z_t)``; ``xs`` are those observations, ``xs[0] = x0``.

    Example::

        ro = closed_loop(bm.plant.step, bm.plant.params, ctrl, params, x0, 200, key)   # true plant
        ro = closed_loop(surrogate, member_params, ctrl, params, x0, 200, key)         # a SysID model
        J = task.score(ro.xs, ro.us)
    """
    init, step, observe = dynamics_of(dynamics)
    z0 = init(dyn_params, x0)
    state = controller.init(x0, params, key)

    def body(carry, _):
        z, s = carry
        u, s, info = controller.step(s, observe(dyn_params, z), params)
        z = step(dyn_params, z, u)
        return (z, s), (observe(dyn_params, z), u, info)

    _, (xs, us, info) = jax.lax.scan(body, (z0, state), None, length=steps)
    return Rollout(jnp.concatenate([x0[None], xs]), us, info)


def batched_closed_loop(dynamics, member_params: Params, controller: Controller,
                        task_params: Params, x0s: Array, steps: int, key: PRNGKey,
                        member_map: Callable = jax.vmap) -> Rollout:
    """Closed loops over every surrogate member x task x initial state in one call.

    Args:
      dynamics: a Markov step or a model with init/step/observe (:func:`dynamics_of`).
      member_params: dynamics parameters stacked on axis 0 (M members).
      task_params: controller params stacked on axis 0 (K tasks or configurations).
      x0s: (S, n) initial states shared by every task, or (K, S, n) per task.
      member_map: how the member axis is mapped, ``jax.vmap`` or
        :func:`jmpc.parallel.sharded_vmap` (the same results, split over devices).
    Returns:
      Rollout with leading axes (M, K, S). Member i uses key ``split(key, M)[i]``; its initial
      state j uses ``split(that, S)[j]`` (the same for every task k).
    """
    M = jax.tree_util.tree_leaves(member_params)[0].shape[0]
    S = x0s.shape[-2]
    per_task_x0 = x0s.ndim == 3
    key_data = jax.random.key_data(jax.random.split(key, M))    # raw uint32: maps like any array

    def per_state(pp, cp, x0, k):
        return closed_loop(dynamics, pp, controller, cp, x0, steps, k)

    over_states = jax.vmap(per_state, in_axes=(None, None, 0, 0))   # over initial states

    def per_task(pp, cp, x0, ks):
        return over_states(pp, cp, x0, ks)

    over_tasks = jax.vmap(per_task, in_axes=(None, 0, 0 if per_task_x0 else None, None))   # tasks / configurations

    def per_member(pp, kd, tp, x0):   # everything explicit: sharded_vmap takes no closed-over arrays
        return over_tasks(pp, tp, x0, jax.random.split(jax.random.wrap_key_data(kd), S))

    return member_map(per_member, in_axes=(0, 0, None, None))(member_params, key_data, task_params, x0s)


def zero_policy(m: int) -> Controller:
    """The controller that always applies u = 0 (m,)."""
    return Controller(lambda x0, p, k: jnp.zeros(()), lambda s, x, p: (jnp.zeros(m, x.dtype), s, {}))


def linear_feedback() -> Controller:
    """u = clip(-K (x - goal), u_min, u_max); params = {"K": (m, n), "goal": (n,), "u_min", "u_max"}."""

    def step(s, x, p):
        u = jnp.clip(-p["K"] @ (x - p["goal"]), p["u_min"], p["u_max"])
        return u, s, {}

    return Controller(lambda x0, p, k: jnp.zeros(()), step)
