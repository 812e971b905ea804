"""The synthetic soft arm (``softarm``) against the NumPy reference of its documented equations
(numpy_softarm.py), its measurement noise and dropped markers, vmapping, and its data."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_softarm as ref
from jmpc import benchmarks
from jmpc.benchmarks import softarm as sa
from jmpc.errors import JmpcError

P = sa.DEFAULT_PARAMS
C = {k: np.asarray(v) for k, v in P._asdict().items() if k != "noise_key"}
QUIET = P._replace(sigma_marker=jnp.asarray(0.0), sigma_pressure=jnp.asarray(0.0), p_drop=jnp.asarray(0.0))


def test_pressure_map_matches_reference():
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = rng.uniform(0, 100, 4)
        v = rng.integers(0, 2, 8).astype(float)
        np.testing.assert_allclose(sa.pressure_step(P, jnp.asarray(p), jnp.asarray(v)), ref.pressure_step(C, p, v),
                                   rtol=1e-12)


def test_intake_raises_outtake_lowers_and_saturates():
    p = jnp.full(4, 50.0)
    up = sa.pressure_step(P, p, jnp.asarray([1, 0] * 4, float))
    down = sa.pressure_step(P, p, jnp.asarray([0, 1] * 4, float))
    hold = sa.pressure_step(P, p, jnp.zeros(8))
    assert np.all(up > hold) and np.all(down < hold) and np.all(hold < p)   # leakage
    x = p
    for _ in range(300):
        x = sa.pressure_step(P, x, jnp.asarray([1, 0] * 4, float))
    assert np.all(x <= float(P.p_supply)) and np.all(x > 0.9 * float(P.p_supply))


def test_marker_map_matches_quadrature_reference():
    rng = np.random.default_rng(1)
    for _ in range(10):
        p = rng.uniform(0, 100, 4)
        k, l = sa.shape_target(P, jnp.asarray(p))
        kr, lr = ref.shape_target(C, p)
        np.testing.assert_allclose(k, kr, rtol=1e-12)
        np.testing.assert_allclose(l, lr, rtol=1e-12)
        np.testing.assert_allclose(sa.markers(k, l), ref.markers(kr, lr), atol=1e-5)
    straight = sa.markers(jnp.zeros(2), jnp.asarray([12.0, 12.0]))
    np.testing.assert_allclose(straight[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(straight[:, 1], np.linspace(0, 24, 11), atol=1e-12)


def test_noise_free_trajectory_matches_reference_with_dead_time_and_lag():
    us = np.asarray(sa.random_valve_sequence(jax.random.key(2), 60))
    p0 = np.array([20.0, 60.0, 40.0, 10.0])
    x0 = sa.rest_observation(QUIET, jnp.asarray(p0))
    xs = np.asarray(sa.rollout(QUIET, x0, jnp.asarray(us)))
    k0, l0 = ref.shape_target(C, p0)
    expect = ref.simulate(C, p0, k0, l0, us)
    np.testing.assert_allclose(xs[1:], expect, atol=1e-5)
    # the first command acts one period later: the first step is the same as with valves closed
    one = sa.rollout(QUIET, x0, jnp.asarray(us[:1]))[1]
    np.testing.assert_allclose(one, ref.simulate(C, p0, k0, l0, np.zeros((1, 8)))[0], atol=1e-5)


def test_init_recovers_the_shape_from_markers():
    p = jnp.asarray([90.0, 5.0, 10.0, 70.0])
    s = sa.init(P, sa.rest_observation(P, p))
    k, l = sa.shape_target(P, p)
    np.testing.assert_allclose(s.kappa, k, rtol=1e-9)
    np.testing.assert_allclose(s.length, l, rtol=1e-9)
    np.testing.assert_allclose(s.p, p)


def test_measurement_noise_and_dropped_markers():
    noisy = P._replace(p_drop=jnp.asarray(0.3))
    us = sa.random_valve_sequence(jax.random.key(3), 400)
    x0 = sa.rest_observation(P)
    y = np.asarray(sa.rollout(noisy, x0, us))
    clean = np.asarray(sa.rollout(QUIET, x0, us))
    mk = (y - clean)[1:, :22].reshape(-1, 11, 2)
    prev = y[:-1, :22].reshape(-1, 11, 2)
    dropped = np.all(y[1:, :22].reshape(-1, 11, 2) == prev, axis=-1)
    assert abs(dropped.mean() - 0.3) < 0.03
    kept = mk[~dropped]
    assert abs(kept.std() - float(P.sigma_marker)) < 0.1 * float(P.sigma_marker)
    assert abs((y - clean)[1:, 22:].std() - float(P.sigma_pressure)) < 0.1 * float(P.sigma_pressure)


def test_vmap_over_noise_keys_equals_single_rollouts():
    us = sa.random_valve_sequence(jax.random.key(4), 30)
    x0 = sa.rest_observation(P)
    pars = jax.vmap(lambda k: sa.with_noise_key(P, k))(jax.random.split(jax.random.key(5), 3))
    batched = jax.jit(jax.vmap(sa.rollout, in_axes=(0, None, None)))(pars, x0, us)
    for i in range(3):
        single = sa.rollout(jax.tree_util.tree_map(lambda a: a[i], pars), x0, us)
        np.testing.assert_allclose(batched[i], single, rtol=1e-12)
    assert not np.allclose(batched[0], batched[1])


def test_registered_benchmark_runs_in_a_closed_loop():
    from jmpc.sim import closed_loop, zero_policy

    bm = benchmarks.get("softarm")
    assert bm.system.n == 26 and bm.system.m == 8 and bm.system.dt == sa.DT
    assert len(bm.tasks) == 10
    ro = closed_loop(bm.plant.step, bm.plant.params, zero_policy(8), None, jnp.asarray(bm.task.init_states[0]), 5,
                     jax.random.key(0))
    assert ro.xs.shape == (6, 26) and np.all(np.isfinite(ro.xs))


def test_data_are_held_valid_valve_patterns():
    d = sa.generate(jax.random.key(0), 4, 80)
    assert d.x.shape == (4, 81, 26) and d.u.shape == (4, 80, 8)
    assert set(np.unique(d.u)) <= {0.0, 1.0}
    assert not np.any((d.u[..., 0::2] == 1) & (d.u[..., 1::2] == 1))
    changes = np.mean(np.any(d.u[:, 1:] != d.u[:, :-1], axis=-1))
    assert changes < 0.6          # held for several steps, not redrawn every step
    with pytest.raises(JmpcError):
        sa.generate(jax.random.key(0), 0, 10)
