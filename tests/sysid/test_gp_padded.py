"""A padded GP (``gp(M, pad=M_max)``: M_max inducing points, the count M traced and masked) fits
what the unpadded ``gp(M)`` fits from the same key (the live block of the parameters, float64
rounding), predicts the same states, rollouts and Jacobians, and one compiled fit serves every
count up to M_max; the count drops out of the tuner's structure key once a maximum is declared."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc import benchmarks
from jmpc._configspace import restrict
from jmpc.sysid import gp
from jmpc.sysid.base import fit_population, rollout
from jmpc.sysid.gp import COMPONENT, _build, config_space
from jmpc.tune._pipeline import structure_key

M_MAX = 12   # above jmpc._linalg.UNROLL_MAX: rolled scans, the cheaper compile
KW = dict(steps=15, batch_size=64)


@pytest.fixture(scope="module")
def data():
    return benchmarks.get("pendulum").generate(jax.random.key(0), 6, 30)


def _assert_padded_equals_unpadded(data, M):
    ref, pad = gp(M, **KW), gp(M, **KW, pad=M_MAX)
    key = jax.random.key(3)
    pr, pp = ref.fit(data, key), pad.fit(data, key)
    # the live block: the same initial draw and the same Adam trajectory
    np.testing.assert_allclose(pp.Z[:M], pr.Z, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(pp.log_ls, pr.log_ls, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(pp.log_sf, pr.log_sf, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(pp.alpha[:, :M], pr.alpha, rtol=1e-9, atol=1e-10)
    for a, b in zip(pp[4:8], pr[4:]):    # the normalisation
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pp.alpha[:, M:], 0.0)          # masked points: no weight
    Vn = (np.concatenate([data.x[:, :-1], data.u], -1).reshape(-1, 3) - pp.v_mean) / pp.v_std
    moved = np.abs(pp.Z[M:, None] - Vn[None]).max(-1).min(-1)       # masked points: still training inputs
    assert moved.size == 0 or moved.max() < 1e-12, moved
    np.testing.assert_array_equal(pp.live, (np.arange(M_MAX) < M).astype(float))
    x, u = jnp.asarray(data.x[1, 3]), jnp.asarray(data.u[1, 3])
    np.testing.assert_allclose(pad.step(pp, x, u), ref.step(pr, x, u), rtol=1e-10, atol=1e-12)
    x0, us = jnp.asarray(data.x[2, 0]), jnp.asarray(data.u[2, :20])
    np.testing.assert_allclose(rollout(pad, pp, x0, us), rollout(ref, pr, x0, us), rtol=1e-9, atol=1e-11)
    jac = lambda m, p: jax.jacfwd(lambda xu: m.step(p, xu[:2], xu[2:]))(jnp.concatenate([x, u]))  # noqa: E731
    np.testing.assert_allclose(jac(pad, pp), jac(ref, pr), rtol=1e-9, atol=1e-11)


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_padded_fit_and_step_equal_the_unpadded_gp(data):
    _assert_padded_equals_unpadded(data, 9)


@pytest.mark.slow
@pytest.mark.parametrize("M", [4, M_MAX])   # 4: the unpadded factorisations unrolled
def test_padded_fit_and_step_equal_the_unpadded_gp_other_counts(data, M):
    _assert_padded_equals_unpadded(data, M)


def test_one_compiled_fit_serves_every_count(data):
    step, train = _build(M_MAX, KW["steps"], KW["batch_size"], 3e-2, True)
    models = [gp(M, **KW, pad=M_MAX) for M in (4, 9, M_MAX)]
    assert all(m.step is step and m.step is gp(16).step for m in models)
    assert len({m._replace(fit=None, hyper=None) for m in models}) == 1   # the pipeline's compile key
    before = train._cache_size()
    for m in models:
        p = jax.block_until_ready(m.fit(data, jax.random.key(0)))
        assert p.Z.shape == (M_MAX, 3) and p.alpha.shape == (2, M_MAX)
    assert train._cache_size() - before <= 1


def test_count_drops_out_of_the_structure_key():
    keys = {structure_key({"model": "gp", "gp:inducingcount": M, "gp:inducingcount_max": 64}) for M in (16, 40, 64)}
    assert len(keys) == 1
    assert structure_key({"model": "gp", "gp:inducingcount": 16}) != structure_key({"model": "gp", "gp:inducingcount": 40})
    a, b = (COMPONENT.build({"inducingcount": M, "inducingcount_max": 64}) for M in (16, 40))
    assert a.name == b.name == "gp-padded64" and a.fit_with is b.fit_with and a.step is b.step
    assert COMPONENT.build({"inducingcount": 16, "inducingcount_max": 0}).name == "gp16"


def test_count_beyond_the_maximum_is_refused_and_bounded_in_the_space():
    with pytest.raises(ValueError, match="does not fit the padded maximum"):
        gp(M_MAX + 1, pad=M_MAX)
    with pytest.raises(ValueError, match="does not fit the padded maximum"):
        COMPONENT.build({"inducingcount": 65, "inducingcount_max": 64})
    cs = restrict(config_space(), "gp", {"gp:inducingcount_max": 32}, {})
    assert cs["inducingcount"].upper == 32 and cs["inducingcount_max"].value == 32
    assert "inducingcount_max" not in restrict(config_space(), "gp", {}, {})   # 0 = off: not in the joint space


@pytest.mark.slow
def test_population_fit_over_counts_equals_one_fit_each(data):
    models = [gp(M, **KW, pad=M_MAX) for M in (4, 9)]
    together = fit_population(models, data, jax.random.key(4))
    for m, p in zip(models, together):
        for a, b in zip(p, m.fit(data, jax.random.key(4))):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
