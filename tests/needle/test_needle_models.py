"""The chapter's needle models: rigid forward kinematics and the Table 3.1 hybrids' dims."""
import jax
import jax.numpy as jnp
import numpy as np

from jmpc.data import make_dataset
from jmpc.needle import models as nm


def random_needle_data(seed=0, N=6, T=20):
    rng = np.random.default_rng(seed)
    u = np.c_[rng.uniform(50, 120, (N * T, 1)), rng.uniform(-20, 20, (N * T, 2))].reshape(N, T, 3)
    x = np.cumsum(np.concatenate([rng.normal(size=(N, 1, 6)), rng.normal(size=(N, T, 6))], 1), 1)
    return make_dataset(x, u)


def test_rigid_is_forward_kinematics():
    m = nm.rigid()
    p = m.fit(random_needle_data(), jax.random.key(0))
    x, u = np.arange(6.0), np.array([80.0, -5.0, 0.5])
    np.testing.assert_allclose(m.step(p, jnp.asarray(x), jnp.asarray(u)), x + np.r_[u, 0, 0, 0])


def test_table_3_1_hybrids_take_their_dims_from_their_parts():
    ds = random_needle_data(1)
    key = jax.random.key(0)
    a4 = nm.arx_nda(4)
    pa = a4.fit(ds, key)
    x0, u0 = jnp.asarray(ds.x[0, 0]), jnp.asarray(ds.u[0, 0])
    arx_pred = a4.observe(pa, a4.step(pa, a4.init(pa, x0), u0))
    rigid_pred = np.asarray(x0) + np.r_[np.asarray(u0), 0, 0, 0]
    for name, arx_dims in (("ARX4-DA-RN", (3, 4, 5)), ("ARX4-ND-RA", (0, 1, 2, 5))):
        m = nm.all_models()[name]
        p = m.fit(ds, key)
        got = np.asarray(m.observe(p, m.step(p, m.init(p, x0), u0)))
        rest = [i for i in range(6) if i not in arx_dims]
        np.testing.assert_allclose(got[list(arx_dims)], np.asarray(arx_pred)[list(arx_dims)], rtol=1e-10)
        np.testing.assert_allclose(got[rest], rigid_pred[rest], rtol=1e-12)
    m = nm.arx4_na()
    p = m.fit(ds, key)
    got = np.asarray(m.observe(p, m.step(p, m.init(p, x0), u0)))
    assert got[5] == ds.x[0, 0, 5]                                   # depth not modelled: held
    assert set(nm.all_models()) >= {"rigid", "ARX1-NDA", "ARX5-NDA", "ARX4-DA-RN", "ARX4-ND-RA", "ARX4-NA"}
