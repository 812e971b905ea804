"""The synthetic DALK plant against an independent NumPy implementation of the equations written
in docs/needle.md (noise off), its noise levels, vmap over corneas and perforation detection."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc import benchmarks
from jmpc.benchmarks import needle as nd

QUIET = dict(sigma_act=0.0, sigma_act_pitch=0.0, sigma_needle=0.0, sigma_pitch=0.0, p_outlier=0.0,
             sigma_apex=0.0, sigma_depth=0.0)


def np_params(p):
    return {k: np.asarray(v, float) for k, v in p._asdict().items()}


def np_depth(P, n, a):
    ya = P["apex0"][1] + P["thickness"] - P["kappa_ant"] * (n[0] - P["apex0"][0]) ** 2
    yp = a[1] - P["kappa_post"] * (n[0] - a[0]) ** 2
    return (ya - n[1]) / (ya - yp)


def np_rollout(P, r, calib, x_entry, us):
    """docs/needle.md, noise off: r' = r + u; dl' = dl + lam (dl* - dl); da' = da + lam_a (da* - da)."""
    dl, da, perf = np.zeros(3), np.zeros(2), False
    out = []
    for u in us:
        n = r + np.r_[calib, 0.0] + dl
        a = P["apex0"] + da
        d = np_depth(P, n, a)
        s_eff = P["stiffness"] * (1 + P["depth_stiffening"] * min(max(d, 0.0), 1.0))
        target = -s_eff * np.array([P["c_axial"] * u[0], P["b_adv"] * u[0] + P["c_lat"] * u[1], P["c_pitch"] * u[2]])
        L = max(n[0] - x_entry, 0.0) / 1000.0
        da_t = np.array([P["apex_shift"] * L, -P["apex_sink"] * P["stiffness"] * L])
        r, dl, da = r + u, dl + P["lag"] * (target - dl), da + P["apex_lag"] * (da_t - da)
        n, a = r + np.r_[calib, 0.0] + dl, P["apex0"] + da
        d = np_depth(P, n, a)
        perf = perf or d >= 1.0
        out.append(np.r_[n, a, d, float(perf)])
    return np.array(out)


def jax_rollout(p, s, us):
    def body(s, u):
        s = nd.step(p, s, u)
        return s, jnp.concatenate([nd.true_state(p, s), s.perforated[None].astype(s.rigid.dtype)])
    return jax.jit(lambda s, us: jax.lax.scan(body, s, us)[1])(s, us)


def test_registry_and_synthetic_label():
    bm = benchmarks.get("needle")
    assert bm.system.state_names == ("n_x", "n_y", "n_p", "a_x", "a_y", "d")
    assert bm.task.props["synthetic"] is True
    assert "SYNTHETIC" in nd.__doc__


def test_physics_matches_numpy_reference():
    p = nd.draw_cornea(jax.random.key(3))._replace(**QUIET)
    s0 = nd.initial_state(p, jax.random.key(4))
    rng = np.random.default_rng(0)
    us = np.c_[rng.uniform(40, 120, 30), rng.uniform(-30, 30, 30), rng.uniform(-1, 1, 30)]
    us[-5:] = 0.0                                              # the robot stops: the tip keeps moving
    got = np.asarray(jax_rollout(p, s0, jnp.asarray(us)))
    ref = np_rollout(np_params(p), np.asarray(s0.rigid), np.asarray(s0.calib), float(s0.x_entry), us)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-8)
    assert np.abs(np.diff(got[-5:, 1])).max() > 0.5            # lag: motion continues after stopping
    obs = nd.observe(p, s0)                                     # perception with the noise off = truth
    np.testing.assert_allclose(obs, nd.true_state(p, s0), atol=1e-12)


def test_initial_state_is_at_the_drawn_depth_and_entry():
    p = nd.draw_cornea(jax.random.key(5))
    s0s = jax.vmap(nd.initial_state, in_axes=(None, 0))(p, jax.random.split(jax.random.key(6), 200))
    xs = jax.vmap(nd.true_state, in_axes=(None, 0))(p, s0s)
    assert np.all((xs[:, 5] >= 0.4 - 1e-9) & (xs[:, 5] <= 0.6 + 1e-9))
    dist = np.asarray(p.apex0[0] - xs[:, 0])
    assert dist.min() >= 2300 - 1e-6 and dist.max() <= 3000 + 1e-6
    calib = np.asarray(s0s.calib)
    np.testing.assert_allclose(np.sqrt((calib ** 2).sum(1).mean()), 25.4, rtol=0.15)   # 25.4 µm repeatability


def test_perception_noise_levels():
    p = nd.DEFAULT_PARAMS
    s0 = nd.initial_state(p, jax.random.key(0))
    keys = jax.random.split(jax.random.key(1), 20000)
    obs = jax.jit(jax.vmap(lambda k: nd.observe(p, s0._replace(key=k))))(keys)
    err = np.asarray(obs - nd.true_state(p, s0))
    big = np.abs(err[:, :2]).max(1) > 60.0                        # > 7 sigma of the normal tracking noise
    np.testing.assert_allclose(big.mean(), 0.03 * 0.69, atol=0.005)   # P(|N(0,150)| > 60 on x or y)
    ok = err[~big]
    np.testing.assert_allclose(np.sqrt((ok[:, :2] ** 2).sum(1).mean()), 12.0, rtol=0.03)   # 12 µm RMS
    np.testing.assert_allclose(ok[:, 2].std(), 0.5, rtol=0.03)
    np.testing.assert_allclose(ok[:, 3:5].std(0), [5.0, 5.0], rtol=0.03)


def test_actuation_jitter_level():
    p = nd.DEFAULT_PARAMS
    s0 = nd.initial_state(p, jax.random.key(0))
    u = jnp.asarray([80.0, 5.0, 0.2])
    nxt = jax.jit(jax.vmap(lambda k: nd.step(p, s0._replace(key=k), u)))(jax.random.split(jax.random.key(2), 5000))
    e = np.asarray(nxt.rigid - s0.rigid - u)
    np.testing.assert_allclose(e.std(0), [2.0, 2.0, 0.05], rtol=0.05)
    assert np.abs(e.mean(0)).max() < 0.1


def test_vmap_over_corneas_equals_one_at_a_time():
    ps = jax.vmap(nd.draw_cornea)(jax.random.split(jax.random.key(7), 3))
    s0 = jax.vmap(nd.initial_state)(ps, jax.random.split(jax.random.key(8), 3))
    u = jnp.asarray([90.0, -10.0, 0.5])
    one = jax.jit(lambda p, s: nd.observe(p, nd.step(p, s, u)))
    batched = jax.jit(jax.vmap(one))(ps, s0)
    for i in range(3):
        pi = jax.tree_util.tree_map(lambda a: a[i], ps)
        si = jax.tree_util.tree_map(lambda a: a[i], s0)
        np.testing.assert_allclose(batched[i], one(pi, si), rtol=1e-12)
    assert len(set(np.asarray(ps.thickness).round(6))) == 3     # corneas differ


def test_perforation_detected_when_the_tip_crosses_the_posterior_surface():
    p = nd.draw_cornea(jax.random.key(9))._replace(**QUIET)
    s0 = nd.initial_state(p, jax.random.key(10))
    us = np.tile([60.0, -40.0, 0.0], (25, 1))                   # dive
    got = np.asarray(jax_rollout(p, s0, jnp.asarray(us)))
    ref = np_rollout(np_params(p), np.asarray(s0.rigid), np.asarray(s0.calib), float(s0.x_entry), us)
    first = int(np.argmax(ref[:, 5] >= 1.0))
    assert ref[:, 5].max() >= 1.0 and ref[first - 1, 5] < 1.0
    np.testing.assert_array_equal(got[:, 6] > 0.5, np.maximum.accumulate(ref[:, 5] >= 1.0))
    assert not got[:first, 6].any() and got[first:, 6].all()   # sticky once perforated


def test_draw_cornea_ranges():
    ps = jax.vmap(nd.draw_cornea)(jax.random.split(jax.random.key(11), 2000))
    T = np.asarray(ps.thickness)
    assert T.min() >= 500 and T.max() <= 650
    np.testing.assert_allclose(np.log(np.asarray(ps.stiffness)).std(), 0.3, rtol=0.08)
    assert np.abs(np.asarray(ps.apex0)).max(0).tolist() <= [500.0, 300.0]
