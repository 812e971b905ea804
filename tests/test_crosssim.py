"""Cross-simulation: reproducible for a key, each trial equal to the bootstrap-fit-simulate it
describes (recomputed here by hand), and its interval equal to scipy's t interval."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jmpc.crosssim import cross_simulation, mean_ci
from jmpc.data import make_dataset
from jmpc.sim import closed_loop, linear_feedback
from jmpc.sysid import arx


def data(seed=0, N=7, T=20):
    rng = np.random.default_rng(seed)
    A = np.array([[0.95, 0.1], [0.0, 0.9]])
    u = rng.uniform(-1, 1, (N, T, 1))
    x = np.zeros((N, T + 1, 2))
    x[:, 0] = rng.normal(size=(N, 2))
    for t in range(T):
        x[:, t + 1] = x[:, t] @ A.T + u[:, t] @ np.array([[0.0, 1.0]]) + rng.normal(0, 0.05, (N, 2))
    return make_dataset(x, u)


PARAMS = {"K": jnp.asarray([[0.3, 0.5]]), "goal": jnp.zeros(2), "u_min": -jnp.ones(1), "u_max": jnp.ones(1)}


def score(ro):
    return {"final": jnp.linalg.norm(ro.xs[-1]), "peak_u": jnp.max(jnp.abs(ro.us))}


@pytest.mark.slow     # ~25 s on the shared 2-core CPU (three compiles)
def test_reproducible_for_a_key_and_equal_to_its_recipe():
    ds = data()
    ctrl, model = linear_feedback(), arx(2)
    a = cross_simulation(model, ds, ctrl, PARAMS, ds.x[:, 0], 15, jax.random.key(3), 8, score)
    b = cross_simulation(model, ds, ctrl, PARAMS, ds.x[:, 0], 15, jax.random.key(3), 8, score)
    c = cross_simulation(model, ds, ctrl, PARAMS, ds.x[:, 0], 15, jax.random.key(4), 8, score)
    for k in a.metrics:
        np.testing.assert_array_equal(a.metrics[k], b.metrics[k])
    assert not np.allclose(a.metrics["final"], c.metrics["final"])
    assert len(set(np.asarray(a.boot).ravel())) > 1 and np.asarray(a.boot).max() < ds.num_trajectories
    loop = jax.jit(lambda p, x0, k: closed_loop(model, p, ctrl, PARAMS, x0, 15, k).xs[-1])
    for i in (0, 5):                                              # trial i by hand
        kb, kx, kr = jax.random.split(jax.random.split(jax.random.key(3), 8)[i], 3)
        idx = np.asarray(jax.random.randint(kb, (ds.num_trajectories,), 0, ds.num_trajectories))
        np.testing.assert_array_equal(a.boot[i], idx)
        p = model.fit(ds.take(idx), kb)
        j = int(jax.random.randint(kx, (), 0, ds.num_trajectories))
        assert int(a.x0_index[i]) == j
        np.testing.assert_allclose(a.metrics["final"][i], jnp.linalg.norm(loop(p, jnp.asarray(ds.x[j, 0]), kr)), rtol=1e-8)


def test_mean_ci_is_the_t_interval():
    v = np.random.default_rng(0).normal(3.0, 2.0, 40)
    mean, half, sd = mean_ci(v)
    lo, hi = stats.t.interval(0.95, len(v) - 1, loc=v.mean(), scale=stats.sem(v))
    np.testing.assert_allclose([mean - half, mean + half], [lo, hi], rtol=1e-12)
    np.testing.assert_allclose(sd, v.std(ddof=1))
