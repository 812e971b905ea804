"""Torque-limited pendulum seen through (cos theta, sin theta, omega) observations (issue 11).

A plant for tuning "beyond the built-in benchmarks": the user has logs of observations, not the
angle, and a motor too weak to lift the pendulum straight up, so a swing-up must pump energy.

- Physics: the pendulum of ``jmpc.benchmarks.pendulum`` (g = 9.8, m = 1, L = 1, b = 0.1,
  dt = 0.05, RK4 with 10 substeps), theta = 0 upright.
- Torque limit ``U_MAX`` = 4 N m, below m g L = 9.8 N m: from hanging, full torque lifts the
  pendulum only to about 24 degrees from the bottom, so it has to swing.
- State (observation) x = (cos theta, sin theta, omega); the plant step maps it to the angle
  (atan2), integrates and maps back, so it is a Markov plant on the observation.
- Task: from nearly hanging at rest (theta0 = 3.1 as in the pendulum benchmark), 200 steps, torque in [-4, 4]; J = number of the
  201 visited states with ||x - (1, 0, 0)||_2 > 0.1 (about |theta|, |omega| < 0.1 near upright).
- Data (:func:`generate`): theta0 ~ U(-pi, pi), omega0 ~ U(-2, 2), torque ~ U(-4, 4) held for
  1..5 steps (random holds), as a user's logs of random actions would be.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.benchmarks import pendulum as _pendulum
from jmpc.data import Dataset, make_dataset
from jmpc.tasks import make_task, threshold_metric
from jmpc.types import Plant, System

U_MAX = 4.0
SYSTEM = System(("cos_theta", "sin_theta", "omega"), ("torque",), 0.05)
DEFAULT_PARAMS = _pendulum.DEFAULT_PARAMS
_angle_step = _pendulum.make_step(10)


def to_obs(s):
    """(theta, omega) -> (cos theta, sin theta, omega)."""
    return jnp.stack([jnp.cos(s[0]), jnp.sin(s[0]), s[1]])


def to_angle(x):
    """(cos theta, sin theta, omega) -> (theta, omega), theta in (-pi, pi]."""
    return jnp.stack([jnp.arctan2(x[1], x[0]), x[2]])


def step(p, x, u):
    """Plant step on the observation (the angle recovered by atan2, integrated, observed again)."""
    return to_obs(_angle_step(p, to_angle(x), jnp.clip(u, -U_MAX, U_MAX)))


PLANT = Plant(step, DEFAULT_PARAMS)

TASK = make_task(SYSTEM, threshold_metric(0.1, (0, 1, 2), "2"), u_min=[-U_MAX], u_max=[U_MAX],
                 init_states=[[float(np.cos(3.1)), float(np.sin(3.1)), 0.0]], steps=200, goal=[1.0, 0.0, 0.0], name="torque-pendulum-swingup")


def generate(key, num_trajectories: int = 300, length: int = 200) -> Dataset:
    """Random-action logs (module docstring): torques ~ U(-U_MAX, U_MAX) held for 1..5 steps."""
    k0, k1, ku, kh = jax.random.split(key, 4)
    th = jax.random.uniform(k0, (num_trajectories,), minval=-np.pi, maxval=np.pi)
    om = jax.random.uniform(k1, (num_trajectories,), minval=-2.0, maxval=2.0)
    levels = jax.random.uniform(ku, (num_trajectories, length, 1), minval=-U_MAX, maxval=U_MAX)
    holds = jax.random.randint(kh, (num_trajectories, length), 1, 6)
    change = jnp.cumsum(holds, axis=1)                  # steps where a new torque level starts
    t = jnp.arange(length)
    seg = jax.vmap(lambda c: jnp.searchsorted(c, t, side="right"))(change)
    us = jnp.take_along_axis(levels, jnp.clip(seg, 0, length - 1)[..., None], axis=1)
    x0 = jax.vmap(to_obs)(jnp.stack([th, om], -1))

    def roll(x0, u):
        def body(x, u_t):
            xn = step(DEFAULT_PARAMS, x, u_t)
            return xn, xn
        return jnp.concatenate([x0[None], jax.lax.scan(body, x0, u)[1]])

    xs = jax.jit(jax.vmap(roll))(x0, us)
    return make_dataset(np.asarray(xs), np.asarray(us))


#: hand-set settings for ``jmpc control`` on the true model (the ConfigSpace defaults elsewhere)
CONTROL_DEFAULTS = {"quad:qdiagvals1": 10.0, "quad:qdiagvals2": 10.0, "quad:qdiagvals3": 0.1,
                    "quad:fdiagvals1": 10.0, "quad:fdiagvals2": 10.0, "quad:fdiagvals3": 0.1,
                    "quad:rdiagvals1": 0.01, "ilqr:horizon": 40, "mppi:horizon": 40, "mppi:numtrajs": 400,
                    "mppi:noisemagn": 1.0, "mppi:costscale": 0.1}
