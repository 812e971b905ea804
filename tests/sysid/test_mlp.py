import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc.sysid import linearize, mlp, one_step_rmse, rollout_rmse
from jmpc.sysid.mlp import config_space


def _baseline_rmse(ds):
    """Trivial predictor x_{t+1} = x_t (1-step RMSE)."""
    X, _, Xn = ds.transitions()
    return float(np.sqrt(np.mean((Xn - X) ** 2)))


def test_beats_trivial_predictor(pendulum_data):
    _, ds = pendulum_data
    train, test = ds.take(np.arange(30)), ds.take(np.arange(30, 40))
    m = mlp(numhiddenlayers=2, hiddensize1=64, hiddensize2=64, learnrate=1e-2, epochs=40, batch_size=64,
            schedule="cosine")
    p = m.fit(train, jax.random.key(0))
    r = float(one_step_rmse(m, p, test))
    assert r < 0.3 * _baseline_rmse(test), r  # measured 0.016-0.020 over seeds vs 0.30


def test_vmapped_fit_is_an_ensemble_and_dtype(pendulum_data):
    _, ds = pendulum_data
    small = ds.take(np.arange(6))
    m = mlp(numhiddenlayers=1, hiddensize1=16, epochs=2, batch_size=64)
    ps = jax.vmap(m.fit, (None, 0))(small, jax.random.split(jax.random.key(0), 3))
    assert ps.layers[0][0].shape == (3, 3, 16)
    # members differ (different keys) and each equals the single fit with its key
    p1 = m.fit(small, jax.random.split(jax.random.key(0), 3)[1])
    np.testing.assert_allclose(np.asarray(ps.layers[1][0][1]), np.asarray(p1.layers[1][0]), rtol=1e-6, atol=1e-8)
    assert not np.allclose(ps.layers[0][0][0], ps.layers[0][0][1])
    p32 = jax.tree.map(lambda a: a.astype(jnp.float32), p1)
    out = jax.vmap(m.step, (None, 0, 0))(p32, jnp.ones((4, 2), jnp.float32), jnp.ones((4, 1), jnp.float32))
    assert out.dtype == jnp.float32 and out.shape == (4, 2)
    A, B = linearize(m, p1, jnp.zeros(2), jnp.zeros(1))
    assert A.shape == (2, 2) and B.shape == (2, 1) and np.all(np.isfinite(A))


def test_no_recompile_when_learnrate_changes(pendulum_data):
    _, ds = pendulum_data
    small = ds.take(np.arange(4))
    a = mlp(numhiddenlayers=1, hiddensize1=16, learnrate=1e-3, epochs=1)
    b = mlp(numhiddenlayers=1, hiddensize1=16, learnrate=1e-2, epochs=1)
    assert a.step is b.step
    from jmpc.sysid.mlp import _build
    train = _build((16,), "tanh", 1, 256)[1]
    a.fit(small, jax.random.key(0))
    n0 = train._cache_size()
    b.fit(small, jax.random.key(1))
    assert train._cache_size() == n0


def test_config_space_conditionals():
    cs = config_space()
    assert set(cs) == {"numhiddenlayers", "hiddensize1", "hiddensize2", "hiddensize3", "hiddensize4",
                       "learnrate", "activation", "controlaffine", "numhiddenlayers_max", "hiddensize_max"}
    assert cs["numhiddenlayers_max"].value == cs["hiddensize_max"].value == 0    # padding off by default
    assert set(cs["activation"].choices) == {"relu", "selu", "tanh", "sigmoid"}
    assert cs["learnrate"].log
    conds = {c.child.name: (c.parent.name, c.value) for c in cs.conditions}
    assert conds == {"hiddensize2": ("numhiddenlayers", 1), "hiddensize3": ("numhiddenlayers", 2),
                     "hiddensize4": ("numhiddenlayers", 3)}
    cfg = cs.sample_configuration()
    assert ("hiddensize4" in dict(cfg)) == (cfg["numhiddenlayers"] == 4)


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
def test_control_affine_mlp_is_affine_in_u_and_extrapolates_in_u():
    # pendulum data has torques in [-2, 2] (BENCHMARKS.md); the task allows [-10, 10]
    from jmpc import benchmarks

    bm = benchmarks.get("pendulum")
    ds = bm.generate(jax.random.key(0), 150, 200)
    rng = np.random.default_rng(0)
    X = jnp.asarray(np.c_[rng.uniform(-3, 3, 500), rng.uniform(-5, 5, 500)])
    U = jnp.asarray(rng.choice([-10.0, 10.0], (500, 1)))
    true = jax.vmap(lambda x, u: bm.plant.step(bm.plant.params, x, u))(X, U)
    err = {}
    for affine in (False, True):
        m = mlp(2, 64, 64, activation="tanh", learnrate=1e-2, epochs=30, batch_size=256, schedule="cosine",
                controlaffine=affine)
        p = m.fit(ds, jax.random.key(1))
        pred = jax.vmap(lambda x, u: m.step(p, x, u))(X, U)
        err[affine] = float(jnp.sqrt(jnp.mean((pred - true) ** 2)))
        if affine:   # exactly affine in u: the midpoint control gives the midpoint prediction
            x = X[0]
            y1, y2, y3 = (m.step(p, x, jnp.array([v])) for v in (-7.0, 1.5, 10.0))
            np.testing.assert_allclose(np.asarray(y2), np.asarray(y1 + (y3 - y1) * (8.5 / 17.0)), rtol=1e-9, atol=1e-9)
    # measured here: plain 0.127, control-affine 0.024 (2x128 on 250 trajectories: 0.19-0.33 vs 0.024-0.027)
    assert err[True] < 0.5 * err[False], err


def test_control_affine_is_in_the_config_space_and_builds():
    from jmpc.sysid.mlp import builder

    cs = config_space()
    assert cs["controlaffine"].default_value == "no"
    m = builder(epochs=1)({**dict(cs.get_default_configuration()), "controlaffine": "yes"})
    assert m.name.endswith("-affine")


def test_unrolled_training_loop_trains_the_same_network(pendulum_data):
    """``unroll`` only regroups the minibatch scan: same parameters to float rounding."""
    _, ds = pendulum_data
    kw = dict(numhiddenlayers=1, hiddensize1=16, epochs=2, batch_size=64)
    p1 = mlp(**kw, unroll=1).fit(ds, jax.random.key(3))
    p4 = mlp(**kw, unroll=4).fit(ds, jax.random.key(3))
    for a, b in zip(jax.tree.leaves(p1), jax.tree.leaves(p4)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-8)
