"""closed_loop vs a plain Python loop; batched_closed_loop shapes and equality with single calls."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc.benchmarks import cartpole as cp
from jmpc.benchmarks import pendulum as pd
from jmpc.sim import batched_closed_loop, closed_loop, linear_feedback, zero_policy
from jmpc.types import Controller


def noisy_feedback():
    """u = clip(-K x + noise, bounds) with a PRNG key and a step counter in the state."""

    def init(x0, p, key):
        return (key, jnp.zeros((), jnp.int32))

    def step(s, x, p):
        key, k = s
        key, sub = jax.random.split(key)
        u = jnp.clip(-p["K"] @ x + p["sigma"] * jax.random.normal(sub, (1,), x.dtype), -p["umax"], p["umax"])
        return u, (key, k + 1), {"k": k}

    return Controller(init, step)


def params(dtype=jnp.float64):
    return {"K": jnp.array([[20.0, 5.0, 0.5, 1.0]], dtype), "sigma": jnp.asarray(0.3, dtype),
            "umax": jnp.asarray(20.0, dtype)}


def python_loop(plant_step, pp, ctrl, cparams, x0, steps, key):
    s = ctrl.init(x0, cparams, key)
    xs, us, x = [x0], [], x0
    for _ in range(steps):
        u, s, _ = ctrl.step(s, x, cparams)
        x = plant_step(pp, x, u)
        xs.append(x)
        us.append(u)
    return np.stack(xs), np.stack(us)


def test_closed_loop_matches_python_loop():
    x0 = jnp.array([0.1, 0.0, 0.0, 0.0])
    key = jax.random.key(0)
    ro = jax.jit(closed_loop, static_argnums=(0, 2, 5))(cp.step, cp.DEFAULT_PARAMS, noisy_feedback(), params(), x0, 30, key)
    xs, us = python_loop(cp.step, cp.DEFAULT_PARAMS, noisy_feedback(), params(), x0, 30, key)
    assert ro.xs.shape == (31, 4) and ro.us.shape == (30, 1) and ro.info["k"].shape == (30,)
    np.testing.assert_allclose(ro.xs, xs, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ro.us, us, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(ro.info["k"], np.arange(30))


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_dtype_preserved(dtype):
    x0 = jnp.array([0.1, 0.0, 0.0, 0.0], dtype)
    ro = closed_loop(cp.step, cp.DEFAULT_PARAMS, noisy_feedback(), params(dtype), x0, 5, jax.random.key(1))
    assert ro.xs.dtype == dtype and ro.us.dtype == dtype
    ro = closed_loop(pd.step, pd.DEFAULT_PARAMS, zero_policy(1), None, jnp.array([3.1, 0.0], dtype), 5,
                     jax.random.key(1))
    assert ro.xs.dtype == dtype and ro.us.dtype == dtype


def test_no_recompile_for_new_numbers():
    f = jax.jit(closed_loop, static_argnums=(0, 2, 5))
    ctrl = noisy_feedback()
    x0 = jnp.array([0.1, 0.0, 0.0, 0.0])
    f(cp.step, cp.DEFAULT_PARAMS, ctrl, params(), x0, 10, jax.random.key(0))
    n = f._cache_size()
    p2 = {"K": params()["K"] * 2, "sigma": jnp.zeros((), jnp.float64), "umax": jnp.full((), 5.0, jnp.float64)}
    pp2 = cp.DEFAULT_PARAMS._replace(b=jnp.asarray(0.5), L=jnp.asarray(1.3))
    r = f(cp.step, pp2, ctrl, p2, x0 * 2, 10, jax.random.key(3))
    assert f._cache_size() == n
    assert float(jnp.max(jnp.abs(r.us))) <= 5.0


def test_batched_closed_loop_shapes_and_equality():
    M, K, S, T = 3, 2, 4, 12
    ctrl = noisy_feedback()
    members = cp.CartpoleParams(*(jnp.full((M,), v) for v in (9.8, 1.0, 1.0, 1.0, 0.05)))
    members = members._replace(b=jnp.array([0.5, 1.0, 2.0]))
    tasks = {"K": jnp.stack([params()["K"], 2 * params()["K"]]), "sigma": jnp.array([0.3, 0.1]),
             "umax": jnp.array([20.0, 10.0])}
    x0s = jnp.asarray(np.random.default_rng(0).uniform(-0.5, 0.5, (S, 4)))
    key = jax.random.key(7)
    ro = batched_closed_loop(cp.step, members, ctrl, tasks, x0s, T, key)
    assert ro.xs.shape == (M, K, S, T + 1, 4) and ro.us.shape == (M, K, S, T, 1)
    assert ro.info["k"].shape == (M, K, S, T)
    mkeys = jax.random.split(key, M)
    single = jax.jit(closed_loop, static_argnums=(0, 2, 5))
    for i in range(M):
        skeys = jax.random.split(mkeys[i], S)
        for k in range(K):
            for s in range(S):
                pp = jax.tree_util.tree_map(lambda a: a[i], members)
                cparams = jax.tree_util.tree_map(lambda a: a[k], tasks)
                one = single(cp.step, pp, ctrl, cparams, x0s[s], T, skeys[s])
                np.testing.assert_allclose(ro.xs[i, k, s], one.xs, rtol=1e-10, atol=1e-12)
                np.testing.assert_allclose(ro.us[i, k, s], one.us, rtol=1e-10, atol=1e-12)
    assert not np.allclose(ro.xs[0, 0], ro.xs[2, 0])  # members differ


def test_linear_feedback_clips():
    ctrl = linear_feedback()
    p = {"K": jnp.array([[100.0, 0.0]]), "goal": jnp.zeros(2), "u_min": jnp.array([-2.0]), "u_max": jnp.array([2.0])}
    ro = closed_loop(pd.step, pd.DEFAULT_PARAMS, ctrl, p, jnp.array([1.0, 0.0]), 3, jax.random.key(0))
    np.testing.assert_array_equal(ro.us[0], [-2.0])
