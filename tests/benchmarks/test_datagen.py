"""Random-control data generation: bounds, determinism per key, vmap over keys, plant rollouts."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc.benchmarks import cartpole as cp
from jmpc.benchmarks._datagen import random_inputs, random_rollouts

LO, HI = np.array([-1.0, -10.0, -1.0, -10.0]), np.array([1.0, 10.0, 1.0, 10.0])
ULO, UHI = np.array([-20.0]), np.array([20.0])


def test_rollouts_are_plant_rollouts_of_the_inputs():
    key = jax.random.key(0)
    xs, us = random_rollouts(cp.step, cp.DEFAULT_PARAMS, key, 5, 9, LO, HI, ULO, UHI)
    x0s, us2 = random_inputs(key, 5, 9, LO, HI, ULO, UHI)
    np.testing.assert_array_equal(us, us2)
    np.testing.assert_array_equal(xs[:, 0], x0s)
    for i in range(5):
        x = x0s[i]
        for t in range(9):
            x = cp.step(cp.DEFAULT_PARAMS, x, us[i, t])
            np.testing.assert_allclose(xs[i, t + 1], x, rtol=1e-12)


def test_uniform_bounds_and_spread():
    x0s, us = random_inputs(jax.random.key(1), 2000, 50, LO, HI, ULO, UHI)
    x0s, us = np.asarray(x0s), np.asarray(us)
    assert np.all((x0s >= LO) & (x0s <= HI)) and np.all((us >= -20) & (us <= 20))
    # uniform: mean ~ centre, std ~ width / sqrt(12)
    assert np.all(np.abs(x0s.mean(0)) < 0.05 * (HI - LO))  # ~8 standard errors
    np.testing.assert_allclose(x0s.std(0), (HI - LO) / np.sqrt(12), rtol=0.05)
    np.testing.assert_allclose(us.std(), 40 / np.sqrt(12), rtol=0.02)


def test_vmap_over_keys_matches_single_calls():
    keys = jax.random.split(jax.random.key(2), 3)
    f = lambda k: random_rollouts(cp.step, cp.DEFAULT_PARAMS, k, 4, 6, LO, HI, ULO, UHI)
    xs, us = jax.vmap(f)(keys)
    assert xs.shape == (3, 4, 7, 4) and us.shape == (3, 4, 6, 1)
    for j in range(3):
        xj, uj = f(keys[j])
        np.testing.assert_allclose(xs[j], xj, rtol=1e-12)
        np.testing.assert_array_equal(us[j], uj)
    assert not np.array_equal(us[0], us[1])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_dtype_follows_bounds(dtype):
    xs, us = random_rollouts(cp.step, cp.DEFAULT_PARAMS, jax.random.key(0), 2, 3,
                             LO.astype(dtype), HI.astype(dtype), ULO.astype(dtype), UHI.astype(dtype))
    assert xs.dtype == dtype and us.dtype == dtype


def test_no_recompile_for_new_plant_params_or_key():
    random_rollouts(cp.step, cp.DEFAULT_PARAMS, jax.random.key(0), 3, 4, LO, HI, ULO, UHI)
    n = random_rollouts._cache_size()
    p2 = cp.DEFAULT_PARAMS._replace(b=jnp.asarray(0.3))
    random_rollouts(cp.step, p2, jax.random.key(9), 3, 4, LO * 2, HI * 2, ULO, UHI)
    assert random_rollouts._cache_size() == n
