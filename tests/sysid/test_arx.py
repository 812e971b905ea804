import jax
import jax.numpy as jnp
import numpy as np

from jmpc.data import make_dataset
from jmpc.sysid import arx, linearize, rollout, rollout_rmse


def _lstsq_order(ds, j, k):
    """Reference: numpy lstsq of the order-j model on transitions with j states of history."""
    F, Y = [], []
    for i in range(ds.num_trajectories):
        for t in range(j - 1, int(ds.lengths[i])):
            xs = [ds.x[i, t - l] for l in range(j)]
            us = [ds.u[i, t - l] for l in range(j)]
            F.append(np.concatenate(xs + us + [[1.0]]))
            Y.append(ds.x[i, t + 1])
    return np.linalg.lstsq(np.array(F), np.array(Y), rcond=None)[0].T


def test_matches_numpy_lstsq_each_order(pendulum_data):
    _, ds = pendulum_data
    ds = ds.take(np.arange(10))
    k = 3
    p = arx(history=k).fit(ds, jax.random.key(0))
    n, m = ds.n, ds.m
    for j in range(1, k + 1):
        ref = _lstsq_order(ds, j, k)
        got = np.asarray(p.coef[j - 1])
        # order-j columns of the padded layout: states 0..j-1, controls 0..j-1, bias
        cols = [l * n + d for l in range(j) for d in range(n)] + [k * n + l * m + d for l in range(j) for d in range(m)] + [k * n + k * m]
        np.testing.assert_allclose(got[:, cols], ref, rtol=1e-6, atol=1e-8)
        unused = np.setdiff1d(np.arange(got.shape[1]), cols)
        np.testing.assert_allclose(got[:, unused], 0.0, atol=1e-8)


def test_ragged_lengths_match_numpy():
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(6, 21, 2)), rng.normal(size=(6, 20, 1))
    ds = make_dataset(x, u, lengths=[20, 5, 12, 20, 3, 9])
    p = arx(history=2).fit(ds, jax.random.key(0))
    np.testing.assert_allclose(np.asarray(p.coef[1]), _lstsq_order(ds, 2, 2), rtol=1e-6, atol=1e-8)


def test_recovers_linear_system_and_uses_orders_1_to_k(linear_data):
    (A, B, c), ds = linear_data
    model = arx(history=3)
    p = model.fit(ds, jax.random.key(0))
    # every order is exact on a first-order linear system, so rollouts from the first step are exact
    xs = rollout(model, p, jnp.asarray(ds.x[0, 0]), jnp.asarray(ds.u[0]))
    np.testing.assert_allclose(np.asarray(xs), ds.x[0], atol=1e-8)
    z = model.init(p, jnp.asarray(ds.x[0, 0]))
    assert int(z.count) == 1
    for t in range(4):
        z = model.step(p, z, jnp.asarray(ds.u[0, t]))
    assert int(z.count) == 3
    assert float(rollout_rmse(model, p, ds, 10)) < 1e-8


def test_float32_and_vmap(linear_data):
    _, ds = linear_data
    model = arx(history=2)
    p = jax.tree.map(lambda a: a.astype(jnp.float32), model.fit(ds, jax.random.key(0)))
    x0 = jnp.asarray(ds.x[:5, 0], jnp.float32)
    z = jax.vmap(model.init, (None, 0))(p, x0)
    z = jax.jit(jax.vmap(model.step, (None, 0, 0)))(p, z, jnp.asarray(ds.u[:5, 0], jnp.float32))
    assert z.xs.shape == (5, 2, 3) and z.xs.dtype == jnp.float32
    assert model.observe(p, jax.tree.map(lambda a: a[0], z)).dtype == jnp.float32


def test_linearize_is_the_order_k_coefficients(linear_data):
    _, ds = linear_data
    model = arx(history=2)
    p = model.fit(ds, jax.random.key(0))
    z = model.update(p, model.init(p, jnp.asarray(ds.x[0, 0])), jnp.asarray(ds.u[0, 0]), jnp.asarray(ds.x[0, 1]))
    A, B = linearize(model, p, z, jnp.asarray(ds.u[0, 1]))
    # flattened state order: xs (k n), us (k m), count; the new x is rows 0..n-1
    assert A.shape == (2 * 3 + 2 * 2 + 1,) * 2 and B.shape == (11, 2)
    np.testing.assert_allclose(np.asarray(A[:3, :6]), np.asarray(p.coef[1][:, :6]), atol=1e-10)
    np.testing.assert_allclose(np.asarray(A[:3, 6:8]), np.asarray(p.coef[1][:, 8:10]), atol=1e-10)  # u_{t-1}
    np.testing.assert_allclose(np.asarray(B[:3]), np.asarray(p.coef[1][:, 6:8]), atol=1e-10)
    np.testing.assert_allclose(np.asarray(A[3:6, :3]), np.eye(3))  # window shift


def test_same_functions_for_same_history():
    a, b = arx(history=3), arx(history=3)
    assert a.step is b.step and a.init is b.init and a.update is b.update and a.observe is b.observe
    assert arx(history=2).step is not a.step
