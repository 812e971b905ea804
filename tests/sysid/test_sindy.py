import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc.sysid import linearize, rollout, sindy
from jmpc.sysid.sindy import _build, config_space
from sindy_reference import pysindy_reference

CONFIGS = [
    dict(usepolybasis=True, polydegree=3),
    dict(usetrigbasis=True, trigfreq=2, triginteraction=False),
    dict(usepolybasis=True, polydegree=2, usetrigbasis=True, trigfreq=2, triginteraction=True),
    dict(),  # linear + bias only
]




@pytest.mark.parametrize("cfg", CONFIGS)
def test_jax_step_matches_pysindy_predict_and_simulate(pendulum_data, cfg):
    _, ds = pendulum_data
    ds = ds.take(np.arange(8))
    m = sindy(**cfg, threshold=1e-4)
    p = m.fit(ds, jax.random.key(0))
    ref = pysindy_reference(ds, cfg, 1e-4)
    np.testing.assert_allclose(np.asarray(p.coef), ref.coefficients(), rtol=1e-10, atol=1e-12)
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(50, 2))
    U = rng.uniform(-2, 2, size=(50, 1))
    got = jax.vmap(m.step, (None, 0, 0))(p, jnp.asarray(X), jnp.asarray(U))
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref.predict(X, u=U)), atol=1e-6)
    us = rng.uniform(-2, 2, size=(10, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = np.asarray(ref.simulate(X[0], 11, u=us))
    xs = rollout(m, p, jnp.asarray(X[0]), jnp.asarray(us))
    np.testing.assert_allclose(np.asarray(xs), sim, atol=1e-6)


def test_exact_on_cartpole():
    from jmpc import benchmarks
    bm = benchmarks.get("cartpole")
    ds = bm.generate(jax.random.key(0), 6, 50)
    m = sindy(usetrigbasis=True, trigfreq=1, triginteraction=True, threshold=1e-3)
    p = m.fit(ds, jax.random.key(0))
    xs = rollout(m, p, jnp.asarray(ds.x[0, 0]), jnp.asarray(ds.u[0]))
    np.testing.assert_allclose(np.asarray(xs), ds.x[0], atol=1e-6)


def test_linearize_matches_finite_differences(pendulum_data):
    _, ds = pendulum_data
    m = sindy(usepolybasis=True, polydegree=2, usetrigbasis=True, trigfreq=1)
    p = m.fit(ds.take(np.arange(5)), jax.random.key(0))
    x, u = jnp.array([0.3, -0.2]), jnp.array([0.5])
    A, B = linearize(m, p, x, u)
    eps = 1e-6
    fd = np.stack([(m.step(p, x + eps * e, u) - m.step(p, x - eps * e, u)) / (2 * eps) for e in jnp.eye(2)], 1)
    np.testing.assert_allclose(np.asarray(A), fd, atol=1e-6)
    assert B.shape == (2, 1)


def test_float32_preserved_and_same_functions(pendulum_data):
    _, ds = pendulum_data
    m = sindy(usetrigbasis=True, trigfreq=1, n=2, m=1)
    p = jax.tree.map(lambda a: a.astype(jnp.float32), m.fit(ds.take(np.arange(4)), jax.random.key(0)))
    out = jax.vmap(m.step, (None, 0, 0))(p, jnp.ones((3, 2), jnp.float32), jnp.ones((3, 1), jnp.float32))
    assert out.dtype == jnp.float32 and out.shape == (3, 2)
    assert sindy(usetrigbasis=True, trigfreq=1, threshold=0.5, n=2, m=1).step is m.step
    assert sindy(usetrigbasis=True, trigfreq=1, threshold=0.5).step is sindy(usetrigbasis=True, trigfreq=1).step
    assert m.traits.jittable_fit is False


def test_config_space():
    cs = config_space()
    assert {"usepolybasis", "polydegree", "usetrigbasis", "trigfreq"} <= set(cs)
    parents = {c.child.name: c.parent.name for c in cs.conditions}
    assert parents["polydegree"] == "usepolybasis" and parents["trigfreq"] == "usetrigbasis"


@pytest.mark.parametrize("D, F, inter", [(1, 0, False), (3, 0, False), (2, 2, True), (1, 3, True), (4, 1, False)])
def test_library_size_counts_pysindys_features(D, F, inter):
    """The closed-form count equals pysindy's own number of library features (the size guard's basis)."""
    import pysindy as ps
    from jmpc.sysid.sindy import Library, library_size, pysindy_library

    lib = Library(3, 2, D, F, inter)
    X = np.random.default_rng(0).normal(size=(7, 5))
    fl = pysindy_library(lib)
    fl.fit(X)
    assert library_size(lib) == np.asarray(fl.transform(X)).shape[1]   # the columns pysindy regresses on


def test_too_large_a_library_fails_the_fit_at_once():
    """A polynomial of degree 8 on 24 inputs (the half-cheetah) is 10.5 million features: one clear
    error before pysindy builds anything."""
    from jmpc.data import make_dataset
    from jmpc.errors import JmpcError
    from jmpc.sysid import sindy

    rng = np.random.default_rng(0)
    ds = make_dataset(rng.normal(size=(2, 6, 18)), rng.normal(size=(2, 5, 6)))
    with pytest.raises(JmpcError, match="SINDy library too large: 10518300 features"):
        sindy(usepolybasis=True, polydegree=8).fit(ds, None)
    # a small library on the same data fits
    assert np.all(np.isfinite(np.asarray(sindy(usepolybasis=True, polydegree=2).fit(ds, None).coef)))
