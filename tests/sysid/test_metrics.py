import jax
import jax.numpy as jnp
import numpy as np

from jmpc.data import make_dataset
from jmpc.sysid import arx, horizon_steps, known, one_step_rmse, rollout, rollout_rmse, sindy


def test_rollout_rmse_matches_a_python_loop(pendulum_data):
    bm, ds = pendulum_data
    ds = make_dataset(ds.x[:5], ds.u[:5], lengths=[100, 57, 20, 99, 33])
    model = arx(history=3)
    p = model.fit(ds, jax.random.key(0))
    k = 20
    se, cnt = 0.0, 0
    for i in range(5):
        L = int(ds.lengths[i])
        for s in range(0, 100 - k + 1, k):
            if s + k > L:
                continue
            z = model.init(p, jnp.asarray(ds.x[i, 0]))
            for t in range(s):  # filter the true data up to the window start
                z = model.update(p, z, jnp.asarray(ds.u[i, t]), jnp.asarray(ds.x[i, t + 1]))
            for j in range(k):
                z = model.step(p, z, jnp.asarray(ds.u[i, s + j]))
                se += float(((model.observe(p, z) - ds.x[i, s + j + 1]) ** 2).sum())
                cnt += 1
    ref = np.sqrt(se / (cnt * ds.n))
    np.testing.assert_allclose(float(rollout_rmse(model, p, ds, k)), ref, rtol=1e-8)
    X, U, Xn = ds.transitions()
    # 1-step with a Markov model = plain RMSE over transitions
    true = known(bm.plant.step, bm.plant.params)
    assert float(one_step_rmse(true, bm.plant.params, ds)) < 1e-6
    m = sindy(usetrigbasis=True, trigfreq=1)
    ps = m.fit(ds, jax.random.key(0))
    pred = jax.vmap(m.step, (None, 0, 0))(ps, jnp.asarray(X), jnp.asarray(U))
    np.testing.assert_allclose(float(one_step_rmse(m, ps, ds)), np.sqrt(np.mean((np.asarray(pred) - Xn) ** 2)), rtol=1e-8)
    assert horizon_steps(0.05) == 20


def test_no_recompile_across_configs_with_same_structure(pendulum_data):
    _, ds = pendulum_data
    from jmpc.sysid.metrics import _sq_errors
    a = sindy(usetrigbasis=True, trigfreq=1, threshold=1e-3, n=2, m=1)
    b = sindy(usetrigbasis=True, trigfreq=1, threshold=1e-2, n=2, m=1)
    small = ds.take(np.arange(4))
    rollout_rmse(a, a.fit(small, None), small, 20)
    n0 = _sq_errors._cache_size()
    rollout_rmse(b, b.fit(small, None), small, 20)
    assert _sq_errors._cache_size() == n0


def test_divergence_is_inf_not_nan():
    x = np.zeros((3, 11, 1)); u = np.zeros((3, 10, 1))
    x[:, 0] = 1.0
    for t in range(10):
        x[:, t + 1] = x[:, t] * 2.0
    ds = make_dataset(x, u)
    from jmpc.sysid.base import markov_model
    blow = markov_model("blow", lambda d, k: jnp.asarray(1e200), lambda p, x, u: x * p)
    assert float(rollout_rmse(blow, jnp.asarray(1e200), ds, 5)) == np.inf
