"""The torque-limited pendulum (``pendulum-torque``): its observation step is the pendulum
benchmark's step seen through (cos, sin, omega), torques are clipped to 4 N m, and its data are
held random torques inside the limit on the unit circle."""
import jax
import jax.numpy as jnp
import numpy as np

from jmpc import benchmarks
from jmpc.benchmarks import pendulum, torque_pendulum as tp


def test_observation_step_is_the_pendulum_step_through_cos_sin():
    bm = benchmarks.get("pendulum-torque")
    rng = np.random.default_rng(0)
    for th, om, u in zip(rng.uniform(-np.pi, np.pi, 5), rng.uniform(-3, 3, 5), rng.uniform(-3.9, 3.9, 5)):
        x = jnp.asarray([np.cos(th), np.sin(th), om])
        nxt = bm.plant.step(bm.plant.params, x, jnp.asarray([u]))
        ref = pendulum.step(pendulum.DEFAULT_PARAMS, jnp.asarray([th, om]), jnp.asarray([u]))
        np.testing.assert_allclose(nxt, [np.cos(ref[0]), np.sin(ref[0]), ref[1]], rtol=1e-9, atol=1e-12)
    big = bm.plant.step(bm.plant.params, x, jnp.asarray([50.0]))
    lim = bm.plant.step(bm.plant.params, x, jnp.asarray([tp.U_MAX]))
    np.testing.assert_allclose(big, lim)                          # the motor saturates at 4 N m
    assert tp.U_MAX < float(pendulum.DEFAULT_PARAMS.m * pendulum.DEFAULT_PARAMS.g * pendulum.DEFAULT_PARAMS.L)


def test_data_are_held_torques_inside_the_limit():
    d = benchmarks.get("pendulum-torque").generate(jax.random.key(0), 6, 60)
    assert d.x.shape == (6, 61, 3) and d.u.shape == (6, 60, 1)
    np.testing.assert_allclose(d.x[..., 0] ** 2 + d.x[..., 1] ** 2, 1.0, atol=1e-6)
    assert np.all(np.abs(d.u) <= tp.U_MAX)
    changes = np.sum(np.diff(d.u[..., 0], axis=1) != 0, axis=1)
    assert np.all(changes < 59)                                   # torques are held for several steps
