"""Half-cheetah MJX plant vs C MuJoCo (the reference), task metric vs NumPy, data generators."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jmpc import benchmarks
from jmpc.benchmarks import halfcheetah as hc


@pytest.fixture(scope="module")
def bm():
    return benchmarks.get("halfcheetah")


@pytest.fixture(scope="module")
def jstep(bm):
    return jax.jit(bm.plant.step)


def _states(rng, k):
    lo, hi = hc._x0_box()
    return [rng.uniform(lo - 0.2, hi + 0.2) for _ in range(k)]


def test_model_structure(bm):
    m = hc.mj_model()
    assert (m.nq, m.nv, m.nu) == (9, 9, 6)
    assert m.opt.timestep == pytest.approx(0.01)
    assert hc.FRAME_SKIP * m.opt.timestep == pytest.approx(bm.system.dt) and bm.system.dt == 0.05
    assert float(np.sum(m.body_mass)) == pytest.approx(14.0)
    np.testing.assert_array_equal(m.actuator_gear[:, 0], [120, 90, 60, 120, 60, 30])
    np.testing.assert_array_equal(bm.task.u_min, -np.ones(6))
    np.testing.assert_array_equal(bm.task.u_max, np.ones(6))
    x0 = bm.task.init_states[0]
    assert x0.shape == (18,) and x0[0] == 0.0
    np.testing.assert_array_equal(x0[:9], np.r_[0.0, m.qpos0[1:]])
    assert bm.task.steps == 200


@pytest.mark.slow  # MJX compile on CPU: 25-35 s
def test_mjx_step_matches_c_mujoco(bm, jstep):
    m, d = hc.mj_model(), mujoco.MjData(hc.mj_model())
    rng = np.random.default_rng(0)
    for x in _states(rng, 4):
        u = rng.uniform(-1, 1, 6)
        ref = hc.c_step(m, d, x, u)
        got = np.asarray(jstep(bm.plant.params, jnp.asarray(x), jnp.asarray(u)))
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
    # from the task's initial state (feet touch the ground after a few steps: contacts matter)
    x = bm.task.init_states[0]
    for t in range(10):
        u = rng.uniform(-1, 1, 6)
        ref = hc.c_step(m, d, x, u)
        got = np.asarray(jstep(bm.plant.params, jnp.asarray(x), jnp.asarray(u)))
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5, err_msg=f"step {t}")
        x = ref


@pytest.mark.slow  # MJX compile on CPU: 25-35 s
def test_params_are_traced_no_recompile(bm, jstep):
    x, u = jnp.asarray(bm.task.init_states[0]), jnp.zeros(6)
    jstep(bm.plant.params, x, u).block_until_ready()
    heavier = hc.HalfCheetahParams(bm.plant.params.model.replace(
        body_mass=bm.plant.params.model.body_mass * 1.5))
    n0 = jstep._cache_size()
    a = jstep(heavier, x + 0.1, u + 0.5)
    assert jstep._cache_size() == n0
    b = jstep(bm.plant.params, x + 0.1, u + 0.5)
    assert not np.allclose(a, b)  # the traced mass changed the physics


@pytest.mark.slow  # MJX compile on CPU: 25-35 s
def test_float32_and_vmap(bm):
    xs = jnp.tile(jnp.asarray(bm.task.init_states[0], jnp.float32), (3, 1))
    us = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (3, 6)), jnp.float32)
    out = jax.jit(jax.vmap(bm.plant.step, in_axes=(None, 0, 0)))(bm.plant.params, xs, us)
    assert out.shape == (3, 18) and out.dtype == jnp.float32
    m, d = hc.mj_model(), mujoco.MjData(hc.mj_model())
    for i in range(3):
        np.testing.assert_allclose(out[i], hc.c_step(m, d, np.asarray(xs[i], float), np.asarray(us[i], float)),
                                   atol=1e-3)


def test_metric_matches_numpy(bm):
    rng = np.random.default_rng(1)
    xs, us = rng.normal(size=(201, 18)), rng.uniform(-1, 1, (200, 6))
    ref = 200.0 - sum(-0.1 * us[t] @ us[t] + (xs[t + 1, 0] - xs[t, 0]) / 0.05 for t in range(200))
    assert float(bm.task.score(jnp.asarray(xs), jnp.asarray(us))) == pytest.approx(ref, rel=1e-10)
    assert bm.task.metric.spec == {"kind": "halfcheetah", "dt": 0.05, "ctrl_weight": 0.1, "offset": 200.0}


@pytest.mark.slow  # MJX compile on CPU: 25-35 s
def test_generators_shapes_bounds_and_agree(bm):
    key = jax.random.key(3)
    ds = hc.generate(key, 3, 6)  # MJX
    assert ds.x.shape == (3, 7, 18) and ds.u.shape == (3, 6, 6)
    assert np.all(np.abs(ds.u) <= 1.0)
    lo, hi = hc._x0_box()
    assert np.all(ds.x[:, 0] >= lo) and np.all(ds.x[:, 0] <= hi) and np.all(ds.x[:, 0, 0] == 0.0)
    dc = hc.generate_c(key, 3, 6)
    np.testing.assert_array_equal(dc.u, ds.u)  # same random inputs from the same key
    np.testing.assert_allclose(dc.x, ds.x, rtol=1e-5, atol=1e-5)


def test_c_generator_shapes_and_bounds():
    ds = hc.generate_c(jax.random.key(0), 4, 50)
    assert ds.x.shape == (4, 51, 18) and ds.u.shape == (4, 50, 6)
    assert np.all(np.abs(ds.u) <= 1.0) and np.all(ds.x[:, 0, 0] == 0.0)
    assert np.all(np.abs(ds.x[:, 0, 1:] - hc.initial_state()[1:]) <= hc.RESET_NOISE)
    # rolled out by C MuJoCo: each transition is one c_step
    m = hc.mj_model()
    d = mujoco.MjData(m)
    np.testing.assert_array_equal(ds.x[2, 11], hc.c_step(m, d, ds.x[2, 10], ds.u[2, 10]))
