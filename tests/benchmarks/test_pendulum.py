"""Pendulum plant vs scipy.integrate.solve_ivp (DOP853, tight tolerances) of the same ODE."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from jmpc import benchmarks
from jmpc.benchmarks import pendulum as pd

G, M, L, B, DT = 9.8, 1.0, 1.0, 0.1, 0.05


def ref_rhs(t, x, u):
    phi = x[0] + np.pi
    return [x[1], (u - B * x[1]) / (M * L**2) - G * np.sin(phi) / L]


def ref_step(x, u):
    return solve_ivp(ref_rhs, (0.0, DT), x, method="DOP853", rtol=1e-12, atol=1e-12, args=(u,)).y[:, -1]


def test_one_step_matches_solve_ivp():
    rng = np.random.default_rng(0)
    step = jax.jit(pd.step)
    for _ in range(20):
        x, u = rng.uniform([-np.pi, -8], [np.pi, 8]), rng.uniform(-10, 10)
        got = np.asarray(step(pd.DEFAULT_PARAMS, jnp.asarray(x), jnp.asarray([u])))
        np.testing.assert_allclose(got, ref_step(x, u), rtol=0, atol=1e-6)


def test_rollout_matches_solve_ivp():
    rng = np.random.default_rng(1)
    us = rng.uniform(-2, 2, 100)
    x = np.array([0.5, -1.0])
    step = jax.jit(pd.step)
    xj = jnp.asarray(x)
    for t, u in enumerate(us):
        x = ref_step(x, u)
        xj = step(pd.DEFAULT_PARAMS, xj, jnp.asarray([u]))
        np.testing.assert_allclose(np.asarray(xj), x, rtol=0, atol=1e-6, err_msg=f"step {t}")


def test_fewer_substeps_are_worse():
    # the default substep count is needed: 1 RK4 step misses the 1e-6 target somewhere
    rng = np.random.default_rng(2)
    one = jax.jit(pd.make_step(1))
    errs = [np.max(np.abs(np.asarray(one(pd.DEFAULT_PARAMS, jnp.asarray(x), jnp.asarray([u]))) - ref_step(x, u)))
            for x, u in ((rng.uniform([-3, -8], [3, 8]), rng.uniform(-10, 10)) for _ in range(10))]
    assert max(errs) > 1e-6


def test_task_and_registry():
    bm = benchmarks.get("pendulum")
    t = bm.task
    assert t.steps == 200 and t.u_min.tolist() == [-10.0] and t.u_max.tolist() == [10.0]
    np.testing.assert_array_equal(t.init_states, [[3.1, 0.0]])
    xs = np.random.default_rng(3).normal(scale=0.1, size=(201, 2))
    ref = np.sum(np.linalg.norm(xs, axis=1) > 0.1)
    assert float(t.score(jnp.asarray(xs), jnp.zeros((200, 1)))) == ref


def test_generator_bounds_determinism():
    bm = benchmarks.get("pendulum")
    ds = bm.generate(jax.random.key(0), 50, 30)
    assert ds.x.shape == (50, 31, 2) and ds.u.shape == (50, 30, 1)
    assert np.all(np.abs(ds.x[:, 0, 0]) <= 1) and np.all(np.abs(ds.x[:, 0, 1]) <= 3)
    assert np.all(np.abs(ds.u) <= 2) and ds.u.max() > 1.5 and ds.u.min() < -1.5
    np.testing.assert_array_equal(bm.generate(jax.random.key(0), 50, 30).x, ds.x)
    assert not np.array_equal(bm.generate(jax.random.key(1), 50, 30).x, ds.x)
    # each transition is a plant step
    i, t = 7, 12
    np.testing.assert_allclose(pd.step(pd.DEFAULT_PARAMS, jnp.asarray(ds.x[i, t]), jnp.asarray(ds.u[i, t])),
                               ds.x[i, t + 1], rtol=1e-12)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_dtype_and_vmap(dtype):
    xs = jnp.ones((5, 2), dtype)
    us = jnp.ones((5, 1), dtype)
    out = jax.jit(jax.vmap(pd.step, in_axes=(None, 0, 0)))(pd.DEFAULT_PARAMS, xs, us)
    assert out.shape == (5, 2) and out.dtype == dtype
    # vmap over perturbed plant parameters
    pp = pd.DEFAULT_PARAMS._replace(m=jnp.array([1.0, 2.0]))
    out2 = jax.vmap(pd.step, in_axes=(pd.PendulumParams(None, 0, None, None, None), None, None))(pp, xs[0], us[0])
    assert out2.shape == (2, 2) and not np.allclose(out2[0], out2[1])


def test_no_recompile_on_new_params():
    f = jax.jit(pd.step)
    x, u = jnp.array([0.1, 0.2]), jnp.array([0.3])
    f(pd.DEFAULT_PARAMS, x, u)
    n = f._cache_size()
    for b in (0.2, 0.5):
        f(pd.DEFAULT_PARAMS._replace(b=jnp.asarray(b)), x + b, u)
    assert f._cache_size() == n
