"""Contract every objective term in ``objectives.OBJECTIVES`` passes."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from objectives import OBJECTIVES

from jmpc.costs import horizon_cost

IDS = [c.name for c in OBJECTIVES]
N, M, H = 4, 1, 6


def _plan(dt, scale=1.0, seed=0):
    k1, k2 = jax.random.split(jax.random.key(seed))
    return (scale * jax.random.normal(k1, (H + 1, N), dt), scale * jax.random.normal(k2, (H, M), dt))


@pytest.mark.parametrize("case", OBJECTIVES, ids=IDS)
def test_scalar_finite_and_differentiable(case):
    p = case.params(N, M, jnp.float64)
    value = jax.jit(lambda p, a, b: horizon_cost(case.cost, p, a, b))
    grads = jax.jit(jax.grad(lambda p, a, b: horizon_cost(case.cost, p, a, b), argnums=(1, 2)))
    hess = jax.jit(jax.hessian(lambda p, a, b: case.cost.stage(p, a, b, 0), argnums=1))
    for scale in (0.1, 1.0, 50.0):   # inside and far outside bounds / data region
        xs, us = _plan(jnp.float64, scale)
        L = value(p, xs, us)
        assert L.shape == () and np.isfinite(L)
        gx, gu = grads(p, xs, us)
        assert np.all(np.isfinite(gx)) and np.all(np.isfinite(gu))
        if case.cost.traits.twice_differentiable:
            hx = hess(p, xs[0], us[0])
            assert np.all(np.isfinite(hx)) and np.allclose(hx, hx.T)


@pytest.mark.parametrize("case", OBJECTIVES, ids=IDS)
def test_gradient_matches_finite_differences(case):
    p = case.params(N, M, jnp.float64)
    xs, us = _plan(jnp.float64, 0.7, seed=1)
    f = lambda xs: horizon_cost(case.cost, p, xs, us)
    g = jax.grad(f)(xs)
    d = jax.random.normal(jax.random.key(5), xs.shape, xs.dtype)
    h = 1e-6
    fd = (f(xs + h * d) - f(xs - h * d)) / (2 * h)
    np.testing.assert_allclose(jnp.vdot(g, d), fd, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("case", OBJECTIVES, ids=IDS)
def test_quadratic_trait_is_true(case):
    """A cost claiming ``quadratic`` has a constant Hessian (its second-order model is exact)."""
    if not case.cost.traits.quadratic:
        pytest.skip("not declared quadratic")
    p = case.params(N, M, jnp.float64)
    hess = jax.hessian(lambda x, u: case.cost.stage(p, x, u, 0), argnums=(0, 1))
    a = hess(jnp.zeros(N), jnp.zeros(M))
    b = hess(jnp.full(N, 3.0), jnp.full(M, -2.0))
    for la, lb in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(la, lb, atol=1e-12)


@pytest.mark.parametrize("case", OBJECTIVES, ids=IDS)
def test_no_recompile_vmap_and_dtype(case):
    f = jax.jit(lambda p, xs, us: horizon_cost(case.cost, p, xs, us))
    p = case.params(N, M, jnp.float64)
    xs, us = _plan(jnp.float64)
    a = f(p, xs, us)
    b = f(jax.tree_util.tree_map(lambda v: v * 1.5, p), xs, us)
    assert f._cache_size() == 1 and not np.isclose(a, b)
    xb = jnp.stack([xs, 2 * xs])
    vb = jax.vmap(f, in_axes=(None, 0, None))(p, xb, us)
    np.testing.assert_allclose(vb, [f(p, xs, us), f(p, 2 * xs, us)], rtol=1e-12)
    p32 = case.params(N, M, jnp.float32)
    xs32, us32 = _plan(jnp.float32)
    assert f(p32, xs32, us32).dtype == jnp.float32
