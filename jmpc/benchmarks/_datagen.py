"""Random-control trajectory generation for JAX plants: one scan per trajectory, vmapped."""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.data import Dataset, make_dataset
from jmpc.types import PRNGKey, StepFn


@partial(jax.jit, static_argnames=("num_trajectories", "length"))
def random_inputs(key: PRNGKey, num_trajectories: int, length: int, x0_low, x0_high, u_low, u_high):
    """Uniform random initial states and controls, one key per trajectory.

    x0_i ~ U[x0_low, x0_high], u_{i,t} ~ U[u_low, u_high] (i.i.d. over i, t); dtype follows the bounds.

    Returns:
      x0s (N, n), us (N, T, m).
    """
    x0_low, x0_high = jnp.asarray(x0_low), jnp.asarray(x0_high)
    u_low, u_high = jnp.asarray(u_low), jnp.asarray(u_high)

    def one(k):
        k0, ku = jax.random.split(k)
        x0 = jax.random.uniform(k0, x0_low.shape, x0_low.dtype, x0_low, x0_high)
        us = jax.random.uniform(ku, (length,) + u_low.shape, u_low.dtype, u_low, u_high)
        return x0, us

    return jax.vmap(one)(jax.random.split(key, num_trajectories))


@partial(jax.jit, static_argnames=("step", "num_trajectories", "length"))
def random_rollouts(step: StepFn, params, key: PRNGKey, num_trajectories: int, length: int,
                    x0_low, x0_high, u_low, u_high):
    """Roll ``step`` under uniform random controls from uniform random initial states.

    The inputs are those of :func:`random_inputs` with the same key.

    Returns:
      xs (N, T+1, n), us (N, T, m).
    """
    x0s, uss = random_inputs(key, num_trajectories, length, x0_low, x0_high, u_low, u_high)

    def one(x0, us):
        def body(x, u):
            xn = step(params, x, u)
            return xn, xn

        _, xs = jax.lax.scan(body, x0, us)
        return jnp.concatenate([x0[None], xs]), us

    return jax.vmap(one)(x0s, uss)


def generate_dataset(step: StepFn, params, key: PRNGKey, num_trajectories: int, length: int,
                     x0_low, x0_high, u_low, u_high) -> Dataset:
    """:func:`random_rollouts` validated into a :class:`~jmpc.data.Dataset`."""
    xs, us = random_rollouts(step, params, key, int(num_trajectories), int(length),
                             x0_low, x0_high, u_low, u_high)
    return make_dataset(np.asarray(xs), np.asarray(us))
