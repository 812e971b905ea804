import jax
import jax.numpy as jnp
import numpy as np

from jmpc.sysid import koopman, linearize, rollout, rollout_rmse
from jmpc.sysid.koopman import config_space


def test_recovers_linear_system(linear_data):
    (A, B, c), ds = linear_data
    model = koopman()
    p = model.fit(ds, jax.random.key(0))
    np.testing.assert_allclose(np.asarray(p.A), A, atol=1e-8)
    np.testing.assert_allclose(np.asarray(p.B), B, atol=1e-8)
    np.testing.assert_allclose(np.asarray(p.c), c, atol=1e-8)


def test_lifted_rows_match_numpy_lstsq(linear_data):
    _, ds = linear_data
    model = koopman(usepolybasis=True, polydegree=3, usetrigbasis=True, trigfreq=2)
    p = model.fit(ds, jax.random.key(0))
    X, U, Xn = ds.transitions()
    lift = lambda x: np.concatenate([x, x ** 2, x ** 3] + [f(w * x) for w in (1, 2) for f in ()] )
    def lift(x):
        trig = np.stack([np.stack([np.sin(w * x), np.cos(w * x)], -1) for w in (1, 2)], 1)  # (M, F, n, 2)
        return np.concatenate([x, x ** 2, x ** 3, trig.reshape(len(x), -1)], 1)
    F = np.concatenate([lift(X), U, np.ones((len(X), 1))], 1)
    W = np.linalg.lstsq(F, lift(Xn), rcond=None)[0].T
    s = F.shape[1] - 3
    np.testing.assert_allclose(np.asarray(p.A), W[:, :s], atol=1e-6)
    # observe returns the first n components and the true state dynamics are still exact
    xs = rollout(model, p, jnp.asarray(ds.x[0, 0]), jnp.asarray(ds.u[0]))
    np.testing.assert_allclose(np.asarray(xs), ds.x[0], atol=1e-6)


def test_linearize_and_float32(linear_data):
    _, ds = linear_data
    model = koopman(usetrigbasis=True, trigfreq=1)
    p = model.fit(ds, jax.random.key(0))
    z = model.init(p, jnp.asarray(ds.x[0, 0]))
    A, B = linearize(model, p, z, jnp.zeros(2))
    np.testing.assert_allclose(np.asarray(A), np.asarray(p.A))
    p32 = jax.tree.map(lambda a: a.astype(jnp.float32), p)
    zs = jax.vmap(model.init, (None, 0))(p32, jnp.asarray(ds.x[:4, 0], jnp.float32))
    zn = jax.vmap(model.step, (None, 0, 0))(p32, zs, jnp.zeros((4, 2), jnp.float32))
    assert zn.dtype == jnp.float32 and zn.shape == (4, 9)


def test_config_space_conditionals():
    cs = config_space()
    assert set(cs) == {"usepolybasis", "polydegree", "usetrigbasis", "trigfreq", "polydegree_max", "trigfreq_max"}
    assert cs["polydegree_max"].value == cs["trigfreq_max"].value == 0    # padding off by default
    assert (cs["polydegree"].lower, cs["polydegree"].upper) == (2, 8)
    assert (cs["trigfreq"].lower, cs["trigfreq"].upper) == (1, 8)
    parents = {c.child.name: c.parent.name for c in cs.conditions}
    assert parents == {"polydegree": "usepolybasis", "trigfreq": "usetrigbasis"}
