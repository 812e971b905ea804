import jax
import jax.numpy as jnp
import numpy as np

from jmpc.data import bootstrap_indices
from jmpc.sysid import arx, ensemble_step, fit_ensemble, member, sindy


def test_vmapped_fit_equals_fits_on_the_bootstrap_resamples(pendulum_data):
    _, ds = pendulum_data
    ds = ds.take(np.arange(10))
    model = arx(history=2)
    key = jax.random.key(3)
    ps = fit_ensemble(model, ds, key, 4)
    assert ps.coef.shape == (4, 2, 2, 2 * 2 + 2 * 1 + 1)
    for i, k in enumerate(jax.random.split(key, 4)):
        kb, kf = jax.random.split(k)
        ref = model.fit(ds.take(np.asarray(bootstrap_indices(kb, 10))), kf)
        np.testing.assert_allclose(np.asarray(member(ps, i).coef), np.asarray(ref.coef), rtol=1e-6, atol=1e-9)
    assert not np.allclose(ps.coef[0], ps.coef[1])


def test_non_jittable_fit_loops_and_stacks(pendulum_data):
    _, ds = pendulum_data
    model = sindy(usetrigbasis=True, trigfreq=1)
    ps = fit_ensemble(model, ds.take(np.arange(6)), jax.random.key(0), 3)
    assert ps.coef.shape[0] == 3
    step = jax.jit(ensemble_step(model))
    x = jnp.zeros((3, 2))
    out = step(ps, x, jnp.ones(1))
    assert out.shape == (3, 2)
    np.testing.assert_allclose(np.asarray(out[2]), np.asarray(model.step(member(ps, 2), x[2], jnp.ones(1))))
    out2 = step(ps, x, jnp.ones((3, 1)))
    np.testing.assert_allclose(np.asarray(out2), np.asarray(out))
