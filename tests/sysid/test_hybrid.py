"""The hybrid combinator against its parts: each output dim is its part's prediction (computed
here with NumPy from the fitted ARX coefficients, eq. 3.1) with the combined history."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc.data import make_dataset
from jmpc.errors import JmpcError
from jmpc.sysid import arx, markov_model, rollout
from jmpc.sysid.base import ModelTraits
from jmpc.sysid.hybrid import Part, hybrid


def data(seed=0, N=10, T=25):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (N, T, 2))
    x = np.zeros((N, T + 1, 4))
    x[:, 0] = rng.normal(size=(N, 4))
    for t in range(T):
        xt = x[:, t]
        x[:, t + 1] = np.c_[0.9 * xt[:, 0] + 0.2 * np.sin(xt[:, 1]) + u[:, t, 0], 0.8 * xt[:, 1] + 0.3 * u[:, t, 1],
                            xt[:, 2] + 0.1 * xt[:, 0] * u[:, t, 1], 0.7 * xt[:, 3] + 0.05 * xt[:, 2]]
    return make_dataset(x, u)


def shift(params, x, u):
    return x + params["B"] @ u


SHIFT = markov_model("shift", lambda ds, key: {"B": jnp.asarray([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0], [0.0, 0.0]])},
                     shift, ModelTraits(linear=True, jittable_fit=True))


def np_arx_predict(coef, hist_x, hist_u, u, k):
    """Eq. 3.1 of order j = min(len(history), k): x' = A_j [x_t..x_{t-j+1}, u_t..u_{t-j+1}, 1], zero padded."""
    j = min(len(hist_x), k)
    n, m = hist_x[0].shape[0], u.shape[0]
    xs = np.zeros((k, n))
    us = np.zeros((k, m))
    for i in range(j):
        xs[i] = hist_x[-1 - i]
        us[i] = u if i == 0 else hist_u[-i]
    return np.asarray(coef[j - 1]) @ np.r_[xs.ravel(), us.ravel(), 1.0]


def test_hybrid_equals_its_parts_on_their_dims():
    ds = data()
    k = 3
    model = hybrid([Part(arx(k), (0, 1, 2, 3), (2, 3)), Part(SHIFT, (0, 1, 2, 3), (0, 1))], 4)
    params = model.fit(ds, jax.random.key(0))
    coef = np.asarray(arx(k).fit(ds, jax.random.key(0)).coef)
    np.testing.assert_allclose(params[0].coef, coef)                 # the ARX part is the plain ARX fit
    x0 = ds.x[0, 0]
    us = ds.u[0, :8]
    got = np.asarray(rollout(model, params, jnp.asarray(x0), jnp.asarray(us)))
    hx, hu = [x0], []
    for u in us:
        a = np_arx_predict(coef, hx, hu, u, k)
        x = np.r_[hx[-1][:2] + u, a[2:]]                             # shift on (0, 1), ARX on (2, 3)
        hx.append(x)
        hu.append(u)
    np.testing.assert_allclose(got, np.array(hx), rtol=1e-9, atol=1e-9)


def test_sub_input_part_and_held_dims():
    ds = data(1)
    model = hybrid([Part(arx(2), (0, 1), (0, 1))], 4)               # dims 2, 3 not modelled: held
    params = model.fit(ds, jax.random.key(0))
    sub = ds._replace(x=ds.x[..., :2])
    np.testing.assert_allclose(params[0].coef, arx(2).fit(sub, jax.random.key(0)).coef)
    got = np.asarray(rollout(model, params, jnp.asarray(ds.x[2, 0]), jnp.asarray(ds.u[2, :6])))
    ref = np.asarray(rollout(arx(2), params[0], jnp.asarray(ds.x[2, 0, :2]), jnp.asarray(ds.u[2, :6])))
    np.testing.assert_allclose(got[:, :2], ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(got[:, 2:], np.broadcast_to(ds.x[2, 0, 2:], (7, 2)))


def test_one_part_with_every_output_is_that_model():
    ds = data(2)
    model = hybrid([Part(arx(4), (0, 1, 2, 3), (0, 1, 2, 3))], 4)
    params = model.fit(ds, jax.random.key(0))
    a = rollout(model, params, jnp.asarray(ds.x[3, 0]), jnp.asarray(ds.u[3]))
    b = rollout(arx(4), params[0], jnp.asarray(ds.x[3, 0]), jnp.asarray(ds.u[3]))
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert model.traits.linear and not model.traits.markov


def test_update_feeds_measurements_to_every_part():
    ds = data(3)
    model = hybrid([Part(arx(2), (0, 1, 2, 3), (2, 3)), Part(SHIFT, (0, 1, 2, 3), (0, 1))], 4)
    params = model.fit(ds, jax.random.key(0))
    z = model.init(params, jnp.asarray(ds.x[0, 0]))
    z = model.update(params, z, jnp.asarray(ds.u[0, 0]), jnp.asarray(ds.x[0, 1]))
    np.testing.assert_allclose(z.parts[0].xs[:2], ds.x[0, 1::-1])    # the ARX window holds the measurements
    np.testing.assert_allclose(model.observe(params, z), ds.x[0, 1])


def test_bad_parts_raise():
    with pytest.raises(JmpcError, match="output by two parts"):
        hybrid([Part(SHIFT, (0, 1, 2, 3), (0, 1)), Part(SHIFT, (0, 1, 2, 3), (1, 2))], 4)
    with pytest.raises(JmpcError, match="among its inputs"):
        hybrid([Part(arx(2), (0, 1), (2,))], 4)
    with pytest.raises(JmpcError, match="outside"):
        hybrid([Part(arx(2), (0, 7), (0,))], 4)
