"""One contract for every SysID model: jit without recompiling on new numbers, vmap over x0,
float32 preserved, finite Jacobians through ``linearize`` matching finite differences."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc.sysid import arx, gp, koopman, linearize, mlp, sindy

MODELS = {
    "arx": lambda: arx(history=2),
    "koopman": lambda: koopman(usepolybasis=True, polydegree=2, usetrigbasis=True, trigfreq=1),
    "sindy": lambda: sindy(usetrigbasis=True, trigfreq=1, n=2, m=1),
    "gp": lambda: gp(inducingcount=8, steps=20),
    "mlp": lambda: mlp(numhiddenlayers=1, hiddensize1=16, epochs=1),
}


@pytest.fixture(scope="module")
def fitted(pendulum_data):
    _, ds = pendulum_data
    small = ds.take(np.arange(4))
    return {k: (f(), f().fit(small, jax.random.key(0))) for k, f in MODELS.items()}, small


@pytest.mark.parametrize("name", list(MODELS))
def test_contract(fitted, name):
    models, ds = fitted
    model, p = models[name]
    x0 = jnp.asarray(ds.x[:3, 0])
    u = jnp.asarray(ds.u[:3, 0])

    def predict(params, x0, u):
        return model.observe(params, model.step(params, model.init(params, x0), u))

    f = jax.jit(jax.vmap(predict, (None, 0, 0)))
    out = f(p, x0, u)
    assert out.shape == (3, 2) and np.all(np.isfinite(out))
    n0 = f._cache_size()
    f(jax.tree.map(lambda a: a * 1.01 if jnp.issubdtype(a.dtype, jnp.floating) else a, p), x0 + 0.1, u)
    assert f._cache_size() == n0  # new numbers, same compilation
    p32 = jax.tree.map(lambda a: a.astype(jnp.float32) if jnp.issubdtype(a.dtype, jnp.floating) else a, p)
    assert f(p32, x0.astype(jnp.float32), u.astype(jnp.float32)).dtype == jnp.float32
    # Jacobians: finite and equal to central differences of the observed next state
    z = model.init(p, x0[0])
    A, B = linearize(model, p, z, u[0])
    assert np.all(np.isfinite(A)) and np.all(np.isfinite(B))
    eps = 1e-6
    fd = (predict(p, x0[0], u[0] + eps) - predict(p, x0[0], u[0] - eps)) / (2 * eps)
    np.testing.assert_allclose(np.asarray(B)[:2, 0], np.asarray(fd), rtol=1e-5, atol=1e-6)
