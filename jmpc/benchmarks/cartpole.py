"""Cart-pole swing-up, the simplified cart-pole of the paper (BENCHMARKS.md).

State [theta, omega, x, dx], theta = 0 upright; control [u] = cart acceleration; explicit Euler.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.benchmarks._datagen import generate_dataset
from jmpc.costs.objectives import quad_config
from jmpc.tasks import make_task, threshold_metric
from jmpc.types import Plant, System

SYSTEM = System(("theta", "omega", "x", "dx"), ("u",), 0.05)


class CartpoleParams(NamedTuple):
    g: jax.Array  # () gravity
    m: jax.Array  # () pole mass
    L: jax.Array  # () pole length
    b: jax.Array  # () damping
    dt: jax.Array  # () Euler step


DEFAULT_PARAMS = CartpoleParams(*(jnp.asarray(v) for v in (9.8, 1.0, 1.0, 1.0, 0.05)))


def _cast(p, x):
    """Parameters in the dtype of the state, so float32 in gives float32 out (also under x64)."""
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, x.dtype), p)


def dynamics(p: CartpoleParams, x, u):
    """Continuous time x_dot = [omega, g sin(theta)/L - b omega/(m L^2) + u cos(theta)/L, dx, u]."""
    p, u = _cast(p, x), u.astype(x.dtype)
    theta, omega, dx = x[0], x[1], x[3]
    domega = p.g * jnp.sin(theta) / p.L - p.b * omega / (p.m * p.L**2) + u[0] * jnp.cos(theta) / p.L
    return jnp.stack([omega, domega, dx, u[0]])


def step(p: CartpoleParams, x, u):
    """One explicit Euler step of length ``p.dt``."""
    return x + _cast(p, x).dt * dynamics(p, x, u)


PLANT = Plant(step, DEFAULT_PARAMS)

TASK = make_task(
    SYSTEM, threshold_metric(0.2, (0, 1), "inf"), u_min=[-20.0], u_max=[20.0],
    init_states=[[3.1, 0.0, 0.0, 0.0]], steps=200, goal=[0.0, 0.0, 0.0, 0.0], name="cartpole-swingup",
)

GOALS_X = (-6.0, -3.0, 0.0, 3.0, 6.0)


def multitask_tasks() -> tuple:
    """Thesis 6.2: five goals (pole upright, cart at x = -6, -3, 0, 3, 6).

    J counts visited states with ||(theta, omega, x) - goal||_inf > 0.2 (dims 0, 1, 2; dx excluded).
    """
    metric = threshold_metric(0.2, (0, 1, 2), "inf")
    return tuple(
        make_task(SYSTEM, metric, [-20.0], [20.0], [[3.1, 0.0, 0.0, 0.0]], 200, [0.0, 0.0, gx, 0.0],
                  name=f"cartpole-goal-x{gx:+g}")
        for gx in GOALS_X
    )


def generate(key, num_trajectories: int = 500, length: int = 200):
    """Random-control data: x0 ~ U([-1,1] x [-10,10] x [-1,1] x [-10,10]), u ~ U[-20, 20]."""
    return generate_dataset(step, DEFAULT_PARAMS, key, num_trajectories, length,
                            np.array([-1.0, -10.0, -1.0, -10.0]), np.array([1.0, 10.0, 1.0, 10.0]),
                            np.array([-20.0]), np.array([20.0]))


#: hand-set controller settings for ``jmpc control`` (flat tuner names; the ConfigSpace defaults elsewhere)
CONTROL_DEFAULTS = {**quad_config([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001]),
                    "mppi:numtrajs": 400, "mppi:noisemagn": 0.2, "mppi:costscale": 10.0}
MULTITASK_DEFAULTS = {**CONTROL_DEFAULTS, **quad_config([100, 1, 1, 0.01], [100, 10, 1.0, 0.01], [0.001])}
