import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc.sysid import gp, linearize, one_step_rmse
from jmpc.sysid.gp import config_space


@pytest.mark.slow   # about 10 s in one process (the default tier's ~10 minutes, issue 15)
def test_beats_trivial_predictor_and_linearizes(pendulum_data):
    _, ds = pendulum_data
    train, test = ds.take(np.arange(20)), ds.take(np.arange(30, 40))
    m = gp(inducingcount=32, steps=400, batch_size=128)
    p = m.fit(train, jax.random.key(0))
    X, _, Xn = test.transitions()
    trivial = float(np.sqrt(np.mean((Xn - X) ** 2)))
    r = float(one_step_rmse(m, p, test))
    assert r < 0.2 * trivial, (r, trivial)  # ~0.03 vs 0.30
    A, B = linearize(m, p, jnp.array([0.1, 0.2]), jnp.array([0.3]))
    eps = 1e-6
    fd = (m.step(p, jnp.array([0.1, 0.2]), jnp.array([0.3 + eps])) - m.step(p, jnp.array([0.1, 0.2]), jnp.array([0.3 - eps]))) / (2 * eps)
    np.testing.assert_allclose(np.asarray(B[:, 0]), np.asarray(fd), rtol=1e-5, atol=1e-7)


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
def test_shapes_dtype_and_shared_step(pendulum_data):
    _, ds = pendulum_data
    m = gp(inducingcount=8, steps=5)
    p = m.fit(ds.take(np.arange(3)), jax.random.key(0))
    assert p.Z.shape == (8, 3) and p.alpha.shape == (2, 8)
    p32 = jax.tree.map(lambda a: a.astype(jnp.float32), p)
    out = jax.vmap(m.step, (None, 0, 0))(p32, jnp.ones((4, 2), jnp.float32), jnp.ones((4, 1), jnp.float32))
    assert out.dtype == jnp.float32 and out.shape == (4, 2)
    assert gp(inducingcount=16, steps=5).step is m.step
    assert m.traits.jittable_fit


def test_config_space():
    cs = config_space()
    assert set(cs) == {"inducingcount", "inducingcount_max"}
    assert cs["inducingcount_max"].value == 0    # padding off by default
