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


def test_mlp_ensemble_split_over_devices_equals_member_fits(pendulum_data):
    # the suite runs on 2 forced host devices: 3 members are split (and padded) over them
    from jmpc.sysid import mlp

    assert jax.device_count() == 2
    _, ds = pendulum_data
    ds = ds.take(np.arange(8))
    model = mlp(1, 16, activation="tanh", epochs=2, batch_size=64)
    key = jax.random.key(5)
    ps = fit_ensemble(model, ds, key, 3)
    for i, k in enumerate(jax.random.split(key, 3)):
        kb, kf = jax.random.split(k)
        ref = model.fit(ds.take(np.asarray(bootstrap_indices(kb, 8))), kf)
        for a, b in zip(jax.tree.leaves(member(ps, i)), jax.tree.leaves(ref)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
