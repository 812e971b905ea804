"""ARX4-NDAS's extra features (thesis §3.4.2, Fig. 3.5b): the perceived surface points against a
NumPy reimplementation of the parabolas of docs/needle.md (noise off), their noise level and
frame, and the ARX4-NDAS fit against numpy.linalg.lstsq on the same 26-feature windows."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc.benchmarks import needle as nd
from jmpc.data import make_dataset
from jmpc.needle import models as nm

QUIET = dict(sigma_act=0.0, sigma_act_pitch=0.0, sigma_needle=0.0, sigma_pitch=0.0, p_outlier=0.0,
             sigma_apex=0.0, sigma_depth=0.0, sigma_surface=0.0)


def np_surfaces(P, apex, xq):
    """docs/needle.md: y_ant(x) = a0_y + T - ka (x - a0_x)^2, y_post(x) = a_y - kp (x - a_x)^2."""
    a0x, a0y = P["apex0"]
    ant = a0y + P["thickness"] - P["kappa_ant"] * (xq - a0x) ** 2
    post = apex[1] - P["kappa_post"] * (xq - apex[0]) ** 2
    return np.r_[ant, post]


def advanced_state(p, key, steps=12):
    """A state after ``steps`` advances (the apex has moved under the inserted shaft)."""
    s = nd.initial_state(p, key)
    for _ in range(steps):
        s = nd.step(p, s, jnp.asarray([90.0, -5.0, 0.1]))
    return s


def test_surface_points_are_the_parabolas_with_noise_off():
    p = nd.draw_cornea(jax.random.key(21))._replace(**QUIET)
    s = advanced_state(p, jax.random.key(22))
    apex = np.asarray(nd.apex(p, s))
    assert np.abs(apex - np.asarray(p.apex0)).max() > 1.0             # the posterior surface has moved
    P = {k: np.asarray(v, float) for k, v in p._asdict().items()}
    xq = float(apex[0]) + np.asarray(nd.SURFACE_OFFSETS)
    got = np.asarray(nd.observe_surfaces(p, s, jnp.asarray(xq)))
    assert got.shape == (20,)
    np.testing.assert_allclose(got, np_surfaces(P, apex, xq), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(np.diff(nd.SURFACE_OFFSETS), 400.0)    # 10 points at even x intervals
    assert len(nd.SURFACE_SYSTEM.state_names) == 26 and nd.SURFACE_SYSTEM.state_names[:6] == nd.SYSTEM.state_names


def test_surface_noise_level_and_independence_from_the_six_features():
    p = nd.DEFAULT_PARAMS
    s0 = nd.initial_state(p, jax.random.key(0))
    xq = jnp.asarray(nd.SURFACE_OFFSETS)
    keys = jax.random.split(jax.random.key(1), 5000)
    surf = jax.jit(jax.vmap(lambda k: nd.observe_surfaces(p, s0._replace(key=k), xq)))(keys)
    obs = jax.jit(jax.vmap(lambda k: nd.observe(p, s0._replace(key=k))))(keys)
    err = np.asarray(surf - nd.surface_points(p, s0, xq))
    np.testing.assert_allclose(err.std(0), 5.0, rtol=0.06)
    assert np.abs(err.mean(0)).max() < 0.4
    apex_err = np.asarray(obs[:, 4] - nd.true_state(p, s0)[4])
    assert abs(np.corrcoef(apex_err, err[:, 10])[0, 1]) < 0.05       # its own noise draw


def test_insertion_records_surfaces_in_the_translated_frame():
    p = nd.draw_cornea(jax.random.key(23))._replace(**QUIET)
    s0 = nd.initial_state(p, jax.random.key(24))
    ins = jax.jit(lambda p, s, k: nd.insert(p, s, nd.LINE_PLANNER, nd.line_params(), 12, k))(p, s0, jax.random.key(25))
    P = {k: np.asarray(v, float) for k, v in p._asdict().items()}
    origin = np.asarray(ins.origin)                                   # perceived = true initial apex (noise off)
    np.testing.assert_allclose(origin[3:5], np.asarray(p.apex0), atol=1e-9)
    assert ins.surfaces.shape == (13, 20)
    for t in (0, 6, 12):
        apex_abs = np.asarray(ins.true[t, 3:5]) + origin[3:5]
        ref = np_surfaces(P, apex_abs, origin[3] + np.asarray(nd.SURFACE_OFFSETS)) - origin[4]
        np.testing.assert_allclose(np.asarray(ins.surfaces[t]), ref, rtol=1e-12, atol=1e-8)


def windows(x, u, lengths, k):
    """NumPy: Theta_t = [x_t .. x_{t-k+1}, u_t .. u_{t-k+1}, 1] and x_{t+1} for k-1 <= t < length (eq. 3.1)."""
    F, Y = [], []
    for i in range(x.shape[0]):
        for t in range(k - 1, int(lengths[i])):
            F.append(np.r_[np.concatenate([x[i, t - j] for j in range(k)]), np.concatenate([u[i, t - j] for j in range(k)]), 1.0])
            Y.append(x[i, t + 1])
    return np.array(F), np.array(Y)


@pytest.mark.slow   # about 9 s in one process (the default tier's ~10 minutes, issue 15)
def test_arx4_ndas_equals_numpy_lstsq_on_the_26_features():
    rng = np.random.default_rng(3)
    N, T = 10, 30
    x = np.cumsum(rng.normal(size=(N, T + 1, 26)), 1)                 # noise-free, full-rank windows
    u = np.c_[rng.uniform(50, 120, (N * T, 1)), rng.uniform(-20, 20, (N * T, 2))].reshape(N, T, 3)
    lengths = rng.integers(20, T + 1, N)
    ds = make_dataset(x, u, lengths, nd.SURFACE_SYSTEM)
    m = nm.arx4_ndas()
    assert m.name == "ARX4-NDAS"
    p = m.fit(ds, jax.random.key(0))
    F, Y = windows(ds.x, ds.u, ds.lengths, 4)
    assert F.shape[1] == 4 * 26 + 4 * 3 + 1 and F.shape[0] > F.shape[1]
    A_ref = np.linalg.lstsq(F, Y, rcond=None)[0].T                    # (26, 117)
    np.testing.assert_allclose(np.asarray(p.coef[3]), A_ref, rtol=1e-6, atol=1e-6 * np.abs(A_ref).max())
    # a prediction from a full window: the six chapter dims come first
    i, t = 0, 10
    z = m.init(p, jnp.asarray(ds.x[i, t - 3]))
    for s in range(t - 3, t):
        z = m.update(p, z, jnp.asarray(ds.u[i, s]), jnp.asarray(ds.x[i, s + 1]))
    pred = np.asarray(m.observe(p, m.step(p, z, jnp.asarray(ds.u[i, t]))))
    theta = np.r_[np.concatenate([ds.x[i, t - j] for j in range(4)]), np.concatenate([ds.u[i, t - j] for j in range(4)]), 1.0]
    assert pred.shape == (26,) and pred[:6].shape == (6,)
    np.testing.assert_allclose(pred, A_ref @ theta, rtol=1e-7, atol=1e-6)
