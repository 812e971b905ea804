"""Padded SINDy and Koopman bases (issue 11: ``polydegree_max``, ``trigfreq_max``).

A padded SINDy (the maximal library evaluated, pysindy's coefficients of the chosen library
scattered into it by feature identity) predicts what the unpadded model and pysindy's own
``predict`` predict, with equal Jacobians; a padded Koopman model (the maximal lift with the
unchosen features masked) fits the unpadded A, B, c on the chosen block and zeros elsewhere. Both
give an MPC closed loop the same controls (iLQR on SINDy, DARE-LQR on Koopman; with cost-weight
gradients and iLQR on Koopman in the ``slow`` tests), float64 rounding, share one step function and
program per maxima, and leave the bases out of ``structure_key``.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc import benchmarks
from jmpc.optim import ilqr, lqr
from jmpc.sysid import koopman, rollout, sindy
from jmpc.sysid.base import fit_population
from jmpc.sysid.koopman import columns as koopman_columns
from jmpc.sysid.sindy import Library, build as build_sindy, columns as sindy_columns, feature_ids
from sindy_reference import pysindy_reference
from closed_loop_check import assert_same_closed_loop

jax.config.update("jax_enable_x64", True)

TOP = dict(polydegree_max=3, trigfreq_max=2)
SINDY_BASES = [
    dict(usepolybasis=True, polydegree=2),                                          # poly only
    dict(usetrigbasis=True, trigfreq=2, triginteraction=False),                     # trig only
    dict(usetrigbasis=True, trigfreq=1, triginteraction=True),                      # trig + interaction
    dict(usepolybasis=True, polydegree=3, usetrigbasis=True, trigfreq=2, triginteraction=True),   # both
]
KOOPMAN_BASES = [
    dict(),                                                                          # x only
    dict(usepolybasis=True, polydegree=3),
    dict(usetrigbasis=True, trigfreq=1),
    dict(usepolybasis=True, polydegree=2, usetrigbasis=True, trigfreq=2),
]


@pytest.fixture(scope="module")
def pendulum():
    bm = benchmarks.get("pendulum")
    return bm.generate(jax.random.key(0), 8, 60)


@pytest.fixture(scope="module")
def cartpole():
    return benchmarks.get("cartpole").generate(jax.random.key(0), 6, 50)




def _jac(model, params, x, u):
    """d x_next / d (x, u) of one step from a measured x (through init and observe)."""
    f = lambda x, u: model.observe(params, model.step(params, model.init(params, x), u))
    return jax.jacfwd(f, argnums=(0, 1))(x, u)


@pytest.mark.parametrize("cfg", SINDY_BASES)
def test_padded_sindy_predicts_like_the_unpadded_and_pysindy(pendulum, cfg):
    ref, pad = sindy(**cfg, threshold=1e-4), sindy(**cfg, threshold=1e-4, **TOP)
    pr, pp = ref.fit(pendulum, None), pad.fit(pendulum, None)
    top = Library(2, 1, 3, 2, True)
    assert pp.coef.shape == (2, len(feature_ids(top)))
    cols = sindy_columns(Library(2, 1, cfg.get("polydegree", 2) if cfg.get("usepolybasis") else 1,
                                        cfg.get("trigfreq", 1) if cfg.get("usetrigbasis") else 0,
                                        bool(cfg.get("triginteraction")) and bool(cfg.get("usetrigbasis"))), top)
    np.testing.assert_array_equal(np.asarray(pp.coef)[:, cols], np.asarray(pr.coef))
    assert np.count_nonzero(np.asarray(pp.coef)) == np.count_nonzero(np.asarray(pr.coef))
    rng = np.random.default_rng(0)
    X, U = rng.uniform(-2, 2, size=(40, 2)), rng.uniform(-2, 2, size=(40, 1))
    one = lambda m, p: np.asarray(jax.vmap(m.step, (None, 0, 0))(p, jnp.asarray(X), jnp.asarray(U)))
    np.testing.assert_allclose(one(pad, pp), one(ref, pr), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(one(pad, pp), pysindy_reference(pendulum, cfg, 1e-4).predict(X, u=U), rtol=1e-9, atol=1e-9)
    us = jnp.asarray(rng.uniform(-2, 2, size=(30, 1)))
    np.testing.assert_allclose(rollout(pad, pp, jnp.asarray(X[0]), us), rollout(ref, pr, jnp.asarray(X[0]), us),
                               rtol=1e-10, atol=1e-11)
    for a, b in zip(_jac(pad, pp, jnp.asarray(X[1]), jnp.asarray(U[1])), _jac(ref, pr, jnp.asarray(X[1]), jnp.asarray(U[1]))):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cfg", KOOPMAN_BASES)
def test_padded_koopman_fits_the_unpadded_operator_on_its_block(pendulum, cfg):
    ref, pad = koopman(**cfg), koopman(**cfg, **TOP)
    pr, pp = ref.fit(pendulum, None), pad.fit(pendulum, None)
    d = cfg.get("polydegree", 2) if cfg.get("usepolybasis") else 1
    f = cfg.get("trigfreq", 1) if cfg.get("usetrigbasis") else 0
    cols = koopman_columns(2, (d, f), (3, 2))
    S = 2 * (3 + 2 * 2)
    assert pp.A.shape == (S, S) and pp.B.shape == (S, 1)
    np.testing.assert_allclose(pp.A[np.ix_(cols, cols)], pr.A, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(pp.B[cols], pr.B, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(pp.c[cols], pr.c, rtol=1e-8, atol=1e-9)
    off = np.setdiff1d(np.arange(S), cols)
    assert not np.any(np.asarray(pp.A)[off]) and not np.any(np.asarray(pp.A)[:, off])
    assert not np.any(np.asarray(pp.B)[off]) and not np.any(np.asarray(pp.c)[off])
    np.testing.assert_array_equal(np.asarray(pp.mask)[cols], 1.0)
    np.testing.assert_array_equal(np.asarray(pp.mask)[off], 0.0)
    x0, us = jnp.asarray(pendulum.x[3, 0]), jnp.asarray(pendulum.u[3, :30])
    np.testing.assert_allclose(pad.observe(pp, pad.init(pp, x0)), x0)
    np.testing.assert_allclose(rollout(pad, pp, x0, us), rollout(ref, pr, x0, us), rtol=1e-8, atol=1e-9)
    for a, b in zip(_jac(pad, pp, x0, us[0]), _jac(ref, pr, x0, us[0])):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-9)


def test_padded_koopman_bases_fit_as_one_population(pendulum):
    models = [koopman(**cfg, **TOP) for cfg in KOOPMAN_BASES]
    assert len({m.fit_with for m in models}) == 1
    for got, m in zip(fit_population(models, pendulum, None), models):
        want = m.fit(pendulum, None)
        for a, b in zip(got, want):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)


def _controls(model, params, solver, x0, steps):
    """Closed-loop controls of an MPC on ``model`` driving the true cart-pole (no gradients: fast)."""
    from jmpc.control import mpc, mpc_params
    from jmpc.costs import quad_transformer
    from jmpc.sim import closed_loop

    bm = benchmarks.get("cartpole")
    tt = quad_transformer([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001])
    ctrl = mpc(model, tt.cost, solver)
    run = jax.jit(lambda mp: closed_loop(bm.plant.step, bm.plant.params, ctrl, mpc_params(mp, tt.params(bm.task), bm.task),
                                         jnp.asarray(x0), steps, jax.random.key(0)).us)
    return np.asarray(run(params))


SINDY_LOOP = dict(usetrigbasis=True, trigfreq=1, triginteraction=True, threshold=1e-3)


def test_padded_sindy_gives_ilqr_the_same_controls(cartpole):
    ref, pad = sindy(**SINDY_LOOP), sindy(**SINDY_LOOP, polydegree_max=2, trigfreq_max=2)
    solver = ilqr(horizon=5, maxiter=2)
    a = _controls(ref, ref.fit(cartpole, None), solver, [0.5, 0.0, 0.0, 0.0], 6)
    b = _controls(pad, pad.fit(cartpole, None), solver, [0.5, 0.0, 0.0, 0.0], 6)
    assert np.all(np.isfinite(a)) and np.any(a != 0)
    np.testing.assert_allclose(b, a, rtol=1e-8, atol=1e-10)


def test_padded_koopman_gives_dare_lqr_the_same_controls(cartpole):
    cfg = dict(usetrigbasis=True, trigfreq=1)
    ref, pad = koopman(**cfg), koopman(**cfg, **TOP)
    solver = lqr(horizon=8, ishorizonfinite=False)
    a = _controls(ref, ref.fit(cartpole, None), solver, [0.3, 0.0, 0.0, 0.0], 6)
    b = _controls(pad, pad.fit(cartpole, None), solver, [0.3, 0.0, 0.0, 0.0], 6)
    assert np.all(np.isfinite(a)) and np.any(a != 0)
    np.testing.assert_allclose(b, a, rtol=1e-8, atol=1e-10)


@pytest.mark.slow
def test_padded_sindy_gives_ilqr_the_same_controls_and_gradients(cartpole):
    ref, pad = sindy(**SINDY_LOOP), sindy(**SINDY_LOOP, polydegree_max=2, trigfreq_max=2)
    assert_same_closed_loop(ref, ref.fit(cartpole, None), pad, pad.fit(cartpole, None),
                            ilqr(horizon=8, maxiter=2), [0.5, 0.0, 0.0, 0.0], 10)


@pytest.mark.slow
@pytest.mark.parametrize("solver", [lqr(horizon=8, ishorizonfinite=False), ilqr(horizon=6, maxiter=2)],
                         ids=["lqr-dare", "ilqr"])
def test_padded_koopman_gives_the_same_controls_and_gradients(cartpole, solver):
    cfg = dict(usetrigbasis=True, trigfreq=1)
    ref, pad = koopman(**cfg), koopman(**cfg, **TOP)
    assert_same_closed_loop(ref, ref.fit(cartpole, None), pad, pad.fit(cartpole, None), solver,
                            [0.3, 0.0, 0.0, 0.0], 8)


def test_one_step_function_and_program_serve_every_basis(pendulum):
    sin = [sindy(**cfg, **TOP) for cfg in SINDY_BASES]
    koo = [koopman(**cfg, **TOP) for cfg in KOOPMAN_BASES]
    for models in (sin, koo):
        static = {m._replace(fit=None, hyper=None) for m in models}
        assert len(static) == 1, static
    # unpadded bases are separate structures, and unchanged
    assert len({sindy(**cfg).step for cfg in SINDY_BASES}) == len(SINDY_BASES)
    assert sindy(usetrigbasis=True).name == "sindy(p1,t1,i)" and koopman().name == "koopman(p1,t0)"
    # through the components' builders (n, m from the system), as the tuner builds them
    from jmpc.tune._pipeline import build_model

    system = benchmarks.get("pendulum").system
    tops = {"polydegree_max": 3, "trigfreq_max": 2}
    built = {build_model(name, {**cfg, **tops}, system)._replace(fit=None, hyper=None)
             for name, bases in (("sindy", SINDY_BASES), ("koopman", KOOPMAN_BASES))
             for cfg in ({k: str(v).lower() if isinstance(v, bool) else v for k, v in c.items()} for c in bases)}
    assert len(built) == 2
    step = jax.jit(lambda p, x, u: sin[0].step(p, x, u))
    x, u = jnp.asarray(pendulum.x[0, 0]), jnp.asarray(pendulum.u[0, 0])
    for m in sin:
        jax.block_until_ready(step(m.fit(pendulum, None), x, u))
    assert step._cache_size() == 1


def test_structure_key_drops_padded_bases():
    from jmpc.tune import structure_key

    base = {"model": "sindy", "sindy:threshold": 1e-3, "objective": "quad", "optimizer": "ilqr", "ilqr:horizon": 10}
    a = {**base, "sindy:usepolybasis": "true", "sindy:polydegree": 2, "sindy:usetrigbasis": "false"}
    b = {**base, "sindy:usepolybasis": "false", "sindy:usetrigbasis": "true", "sindy:trigfreq": 2,
         "sindy:triginteraction": "true"}
    tops = {"sindy:polydegree_max": 3, "sindy:trigfreq_max": 2}
    assert structure_key({**a, **tops}) == structure_key({**b, **tops})
    assert structure_key(a) != structure_key(b)
    assert structure_key({**a, **tops}) != structure_key({**a, **tops, "sindy:trigfreq_max": 3})
    # only the trigonometric part padded: the polynomial choice stays structure
    assert structure_key({**a, "sindy:trigfreq_max": 2}) != structure_key({**b, "sindy:trigfreq_max": 2})
    ka = {"model": "koopman", "koopman:usepolybasis": "true", "koopman:polydegree": 3, "koopman:usetrigbasis": "false"}
    kb = {"model": "koopman", "koopman:usepolybasis": "false", "koopman:usetrigbasis": "true", "koopman:trigfreq": 1}
    ktop = {"koopman:polydegree_max": 3, "koopman:trigfreq_max": 2}
    assert structure_key({**ka, **ktop}) == structure_key({**kb, **ktop}) and structure_key(ka) != structure_key(kb)


def test_declared_maxima_bound_the_tuning_space():
    from jmpc.tune import config_space

    system = benchmarks.get("pendulum").system
    cs = config_space(system, ["sindy", "koopman"], ["quad"], ["ilqr"],
                      fixed={"sindy:polydegree_max": 3, "sindy:trigfreq_max": 2, "koopman:trigfreq_max": 2})
    assert (cs["sindy:polydegree"].upper, cs["sindy:trigfreq"].upper) == (3, 2)
    assert cs["koopman:trigfreq"].upper == 2 and cs["koopman:polydegree"].upper == 8
    assert "koopman:polydegree_max" not in cs          # a maximum left at 0 is no part of the space
    plain = config_space(system, ["sindy"], ["quad"], ["ilqr"])
    assert "sindy:polydegree_max" not in plain and plain["sindy:polydegree"].upper == 8


def test_a_basis_beyond_its_maxima_is_refused():
    with pytest.raises(ValueError, match="polydegree 4 exceeds polydegree_max 3"):
        sindy(usepolybasis=True, polydegree=4, **TOP)
    with pytest.raises(ValueError, match="trigfreq 3 exceeds trigfreq_max 2"):
        koopman(usetrigbasis=True, trigfreq=3, **TOP)
    with pytest.raises(ValueError, match="trigfreq 3 exceeds trigfreq_max 2"):
        build_sindy({"usetrigbasis": "true", "trigfreq": 3, "trigfreq_max": 2})


@pytest.mark.slow
def test_free_koopman_bases_compile_once():
    """A tuning run over three Koopman bases under declared maxima compiles one closed loop (and
    fits the three in one vmapped call with ``batch=3``)."""
    from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace, default_config

    bm = benchmarks.get("pendulum")
    data = bm.generate(jax.random.key(0), 12, 40)
    top = {"koopman:polydegree_max": 3, "koopman:trigfreq_max": 2, "ilqr:horizon": 6}
    bases = [{"koopman:usepolybasis": "true", "koopman:polydegree": 3, "koopman:usetrigbasis": "false"},
             {"koopman:usepolybasis": "false", "koopman:usetrigbasis": "true", "koopman:trigfreq": 2},
             {"koopman:usepolybasis": "true", "koopman:polydegree": 2, "koopman:usetrigbasis": "true",
              "koopman:trigfreq": 1}]
    base = default_config(bm.system, ["koopman"], ["quad"], ["ilqr"], {"ilqr:horizon": 6})
    base = {k: v for k, v in base.items() if not k.startswith("koopman:")}
    initial = [{**base, **top, **b} for b in bases]
    space = SearchSpace(["koopman"], ["quad"], ["ilqr"], fixed=top, initial=initial)
    scoring = Scoring(surrogate_config={"numhiddenlayers": 1, "hiddensize1": 16, "activation": "tanh",
                                        "learnrate": 1e-2})
    res = AutoMPC(bm.system, bm.task, data, space=space, scoring=scoring,
                  execution=Execution("inprocess", batch=3), seed=0).tune(3)
    assert [{k: r["config"].get(k) for k in b} for r, b in zip(res.history, bases)] == bases
    assert all(r["status"] == "success" for r in res.history), [r["message"] for r in res.history]
    assert sum(r["compiles"] for r in res.history) == 1
