"""Cart-pole plant vs an independent NumPy implementation of the BENCHMARKS.md equations."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc import benchmarks
from jmpc.benchmarks import cartpole as cp


def np_step(x, u, g=9.8, m=1.0, L=1.0, b=1.0, dt=0.05):
    th, om, _, dx = x
    f = np.array([om, g * np.sin(th) / L - b * om / (m * L * L) + u * np.cos(th) / L, dx, u])
    return x + dt * f


def test_step_and_rollout_match_numpy():
    rng = np.random.default_rng(0)
    step = jax.jit(cp.step)
    x = rng.uniform([-1, -10, -1, -10], [1, 10, 1, 10])
    xj = jnp.asarray(x)
    for _ in range(100):
        u = rng.uniform(-20, 20)
        x = np_step(x, u)
        xj = step(cp.DEFAULT_PARAMS, xj, jnp.asarray([u]))
        np.testing.assert_allclose(np.asarray(xj), x, rtol=1e-12, atol=1e-12)


def test_params_are_used():
    x, u = np.array([0.3, 0.1, 0.0, 0.2]), 1.5
    p = cp.DEFAULT_PARAMS._replace(g=jnp.asarray(3.0), b=jnp.asarray(0.3), L=jnp.asarray(2.0))
    np.testing.assert_allclose(cp.step(p, jnp.asarray(x), jnp.asarray([u])), np_step(x, u, g=3.0, b=0.3, L=2.0),
                               rtol=1e-12)


def test_task_metric_matches_numpy():
    t = benchmarks.get("cartpole").task
    xs = np.random.default_rng(1).normal(scale=0.2, size=(201, 4))
    ref = np.sum((np.abs(xs[:, 0]) > 0.2) | (np.abs(xs[:, 1]) > 0.2))
    assert float(t.score(jnp.asarray(xs), jnp.zeros((200, 1)))) == ref
    assert t.steps == 200 and t.u_max.tolist() == [20.0]
    np.testing.assert_array_equal(t.init_states, [[3.1, 0, 0, 0]])


def test_multitask_five_goals():
    bm = benchmarks.get("cartpole-multitask")
    assert len(bm.tasks) == 5
    assert [t.goal[2] for t in bm.tasks] == [-6.0, -3.0, 0.0, 3.0, 6.0]
    assert bm.task is bm.tasks[2]
    rng = np.random.default_rng(2)
    xs = rng.normal(scale=0.2, size=(201, 4)) + np.array([0, 0, 3.0, 0])
    xs[:, 3] = 100.0  # dx is not measured
    for t in bm.tasks:
        ref = np.sum(np.max(np.abs(xs[:, :3] - t.goal[:3]), axis=1) > 0.2)
        assert float(t.score(jnp.asarray(xs), jnp.zeros((200, 1)))) == ref
    assert float(bm.tasks[3].score(jnp.asarray(xs), jnp.zeros((200, 1)))) < 201  # near x = 3 goal
    assert float(bm.tasks[0].score(jnp.asarray(xs), jnp.zeros((200, 1)))) == 201


def test_generator_bounds_determinism():
    bm = benchmarks.get("cartpole")
    ds = bm.generate(jax.random.key(5), 40, 25)
    assert ds.x.shape == (40, 26, 4) and ds.u.shape == (40, 25, 1)
    hi = np.array([1.0, 10.0, 1.0, 10.0])
    assert np.all(np.abs(ds.x[:, 0]) <= hi)
    assert np.all(np.abs(ds.u) <= 20) and ds.u.max() > 15 and ds.u.min() < -15
    np.testing.assert_array_equal(bm.generate(jax.random.key(5), 40, 25).u, ds.u)
    np.testing.assert_allclose(ds.x[3, 8], np_step(ds.x[3, 7], ds.u[3, 7, 0]), rtol=1e-12)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_dtype_vmap(dtype):
    out = jax.vmap(cp.step, in_axes=(None, 0, 0))(cp.DEFAULT_PARAMS, jnp.ones((3, 4), dtype), jnp.ones((3, 1), dtype))
    assert out.shape == (3, 4) and out.dtype == dtype


def test_unknown_benchmark():
    from jmpc.errors import JmpcError
    with pytest.raises(JmpcError, match="unknown benchmark 'nope'"):
        benchmarks.get("nope")
