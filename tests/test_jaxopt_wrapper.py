"""jmpc._jaxopt.box_qp against the OSQP C solver on random box/equality-constrained QPs."""
import jax
import jax.numpy as jnp
import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from jmpc._jaxopt import SOLVED, box_qp


def _random_qp(seed, N=6, M=5):
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(N, N))
    P = L @ L.T + 0.1 * np.eye(N)
    q = rng.normal(size=N)
    G = np.vstack([rng.normal(size=(2, N)), np.eye(N)[:M - 2]])
    l = np.concatenate([rng.normal(size=1) * np.ones(2), -0.3 * np.ones(M - 2)])
    h = np.concatenate([l[:2], 0.3 * np.ones(M - 2)])          # two equalities, box on the rest
    h[1] = l[1] + 1.0                                           # second row is a range
    return P, q, G, l, h


def _osqp(P, q, G, l, h):
    s = osqp.OSQP()
    s.setup(sp.triu(sp.csc_matrix(P), format="csc"), q, sp.csc_matrix(G), l, h, verbose=False,
            eps_abs=1e-10, eps_rel=1e-10, max_iter=100000, polishing=True)
    r = s.solve(raise_error=False)
    return r.x, r.y


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_box_qp_matches_osqp(seed):
    P, q, G, l, h = _random_qp(seed)
    x_ref, y_ref = _osqp(P, q, G, l, h)
    sol = jax.jit(lambda *a: box_qp(*a, maxiter=20000, tol=1e-9))(*map(jnp.asarray, (P, q, G, l, h)))
    assert int(sol.status) == SOLVED
    np.testing.assert_allclose(sol.w, x_ref, atol=1e-5)
    np.testing.assert_allclose(sol.y, y_ref, atol=1e-4)
    assert np.all(G @ np.asarray(sol.w) >= l - 1e-6) and np.all(G @ np.asarray(sol.w) <= h + 1e-6)


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
def test_box_qp_vmap_and_implicit_grad_match_finite_differences():
    P, q, G, l, h = map(jnp.asarray, _random_qp(3))
    f = lambda qq: box_qp(P, qq, G, l, h, maxiter=20000, tol=1e-10).w
    qs = q + 0.1 * jnp.arange(3.0)[:, None]
    fj = jax.jit(f)
    np.testing.assert_allclose(jax.jit(jax.vmap(f))(qs), np.stack([fj(qi) for qi in qs]), atol=1e-8)
    loss = jax.jit(lambda qq: jnp.sum(f(qq) ** 2))
    g = jax.jit(jax.grad(loss))(q)                                     # implicit differentiation (KKT)
    e = 1e-5
    fd = np.array([(loss(q.at[i].add(e)) - loss(q.at[i].add(-e))) / (2 * e) for i in range(q.shape[0])])
    np.testing.assert_allclose(g, fd, atol=1e-4, rtol=1e-3)


def test_box_qp_float32_dtype_and_infinite_bounds():
    P, q, G, l, h = (np.asarray(a, np.float32) for a in _random_qp(4))
    h = h.copy(); h[2:] = np.inf                               # one-sided rows
    sol = jax.jit(lambda *a: box_qp(*a, maxiter=4000, tol=1e-4))(*map(jnp.asarray, (P, q, G, l, h)))
    assert sol.w.dtype == jnp.float32 and sol.y.dtype == jnp.float32
    assert np.all(np.isfinite(sol.w)) and np.all(np.isfinite(sol.y))
    x_ref, _ = _osqp(P.astype(float), q.astype(float), G.astype(float), l.astype(float),
                     np.where(np.isinf(h), 1e30, h).astype(float))
    np.testing.assert_allclose(sol.w, x_ref, atol=5e-3)
