"""Pendulum swing-up (BENCHMARKS.md): state [theta, omega], theta = 0 upright; control [torque].

Integration: fixed-step classical RK4 with ``substeps`` substeps per dt (default 10, h = 5 ms), which
matches ``scipy.integrate.solve_ivp(method="DOP853", rtol=atol=1e-12)`` of the same ODE to 1e-6 per
step and over a 100-step rollout (tests/benchmarks/test_pendulum.py). Max one-step error over 50
random (x, u) with |omega| <= 8, |u| <= 10: 1 substep 1.2e-5, 2: 7.4e-7, 5: 2.0e-8, 10: 1.3e-9.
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

SYSTEM = System(("theta", "omega"), ("torque",), 0.05)


class PendulumParams(NamedTuple):
    g: jax.Array  # () gravity
    m: jax.Array  # () mass
    L: jax.Array  # () length
    b: jax.Array  # () damping
    dt: jax.Array  # () sample time


DEFAULT_PARAMS = PendulumParams(*(jnp.asarray(v) for v in (9.8, 1.0, 1.0, 0.1, 0.05)))


def _cast(p, x):
    """Parameters in the dtype of the state, so float32 in gives float32 out (also under x64)."""
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, x.dtype), p)


def dynamics(p: PendulumParams, x, u):
    """Continuous time x_dot; with phi = theta + pi: omega_dot = (u - b omega)/(m L^2) - g sin(phi)/L."""
    p, u = _cast(p, x), u.astype(x.dtype)
    theta, omega = x[0], x[1]
    phi = theta + jnp.pi
    domega = (u[0] - p.b * omega) / (p.m * p.L**2) - p.g * jnp.sin(phi) / p.L
    return jnp.stack([omega, domega])


def make_step(substeps: int = 10):
    """A plant step ``step(params, x, u)`` integrating over ``params.dt`` with RK4 substeps."""

    def step(p: PendulumParams, x, u):
        p, u = _cast(p, x), u.astype(x.dtype)
        h = p.dt / substeps

        def rk4(x, _):
            k1 = dynamics(p, x, u)
            k2 = dynamics(p, x + 0.5 * h * k1, u)
            k3 = dynamics(p, x + 0.5 * h * k2, u)
            k4 = dynamics(p, x + h * k3, u)
            return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), None

        return jax.lax.scan(rk4, x, None, length=substeps)[0]

    return step


step = make_step()
PLANT = Plant(step, DEFAULT_PARAMS)

TASK = make_task(
    SYSTEM, threshold_metric(0.1, (0, 1), "2"), u_min=[-10.0], u_max=[10.0],
    init_states=[[3.1, 0.0]], steps=200, goal=[0.0, 0.0], name="pendulum-swingup",
)


def generate(key, num_trajectories: int = 500, length: int = 200):
    """Random-control data: x0 ~ U([-1,1] x [-3,3]), u ~ U[-2, 2] each step."""
    return generate_dataset(step, DEFAULT_PARAMS, key, num_trajectories, length,
                            np.array([-1.0, -3.0]), np.array([1.0, 3.0]), np.array([-2.0]), np.array([2.0]))


#: hand-set controller settings for ``jmpc control`` (flat tuner names; the ConfigSpace defaults elsewhere)
CONTROL_DEFAULTS = {**quad_config([100, 1], [100, 1], [0.001]),
                    "mppi:numtrajs": 400, "mppi:maxiter": 3, "mppi:noisemagn": 0.2, "mppi:costscale": 0.1,
                    "mppi:noisecorr": 0.9, "mppi:noisedecay": 0.3}
