"""Gradient refinement between SMAC rounds (issue 11): the incumbent's quadratic weights are moved
by Adam along the gradient of the surrogate's smooth closed-loop loss; the refined configuration
is scored and told to SMAC as an ordinary trial, counts against the budget, and a resumed run
replays it instead of recomputing it.

The task is a regulation near upright (x0 = (0.3, 0)), where the closed loop is a smooth function
of the weights: the loss's gradient matches finite differences there. (On the swing-up from
hanging it does not: measured, see docs/results/tuning.md.)"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from ConfigSpace import Configuration

from jmpc import benchmarks
from jmpc.tune import AutoMPC, Execution, Refinement, Scoring, SearchSpace, config_space
from jmpc.tune._refine import refinable, refine, surrogate_loss

SUR = {"numhiddenlayers": 1, "hiddensize1": 16, "activation": "tanh", "learnrate": 1e-2}
FIX = {"mlp:numhiddenlayers": 1, "mlp:hiddensize1": 16, "mlp:activation": "tanh", "ilqr:horizon": 6,
       "ilqr:horizon_max": 6}
OPTS = Refinement(every=2, steps=3, learning_rate=0.3, members=1, horizon=25)


@pytest.fixture(scope="module")
def setup():
    bm = benchmarks.get("pendulum")
    task = bm.task._replace(init_states=np.asarray([[0.3, 0.0], [-0.2, 0.5]]), steps=40)
    return bm._replace(task=task), bm.generate(jax.random.key(0), 12, 40)


def _tuner(bm, data, out=None, refine=OPTS):
    return AutoMPC(bm.system, bm.task, data, space=SearchSpace(["mlp"], ["quad"], ["ilqr"], fixed=FIX),
                   scoring=Scoring(surrogate_config=SUR, ensemble=2), execution=Execution("inprocess"),
                   plant=bm.plant, seed=0, out=out, refine=refine)


@pytest.mark.slow   # 30-110 s on 2 cores (docs/results/ci.md)
def test_refine_moves_only_the_weights_downhill_inside_the_space(setup):
    bm, data = setup
    tuner = _tuner(bm, data)
    res = tuner.tune(1)
    cfg = res.best_config
    from jmpc.tune._tuner import _Run
    from jmpc.tune._pipeline import key_schedule
    keys = key_schedule(0)
    d_i, d_h = data.split((0.5, 0.5), keys.split)
    spec = tuner._spec("end-to-end", d_i, d_h, tuner._surrogate(_Run(keys, d_i, d_h)))
    loss, w, _ = surrogate_loss(spec, cfg, res.model_params, OPTS)
    f = jax.jit(lambda lr: loss({**w, "R": jnp.exp(lr)}))                # d loss / d log R against differences
    lr0, e = jnp.log(w["R"]), 1e-5
    fd = (f(lr0 + e) - f(lr0 - e)) / (2 * e)
    np.testing.assert_allclose(jax.jit(jax.grad(lambda lr: f(lr)))(lr0), fd, rtol=1e-4, atol=1e-8)
    out = refine(spec, cfg, res.model_params, OPTS, tuner.space())
    assert out.config is not None, out.message
    assert out.losses[-1] < out.losses[0]
    changed = {k for k in cfg if out.config[k] != cfg[k]}
    assert changed and changed <= set(refinable(cfg))
    assert all(k.startswith("quad:") for k in changed)
    Configuration(tuner.space(), values=out.config)              # a legal configuration of the space
    from jmpc.tune._refine import _REFINERS
    (refiner,) = [f for k, f in _REFINERS.items() if k[1:] == (OPTS.steps, OPTS.learning_rate)]
    again = refine(spec, out.config, res.model_params, OPTS, tuner.space())   # new numbers: no new program
    assert refiner._cache_size() == 1 and again.losses


@pytest.mark.slow   # 30-110 s on 2 cores (docs/results/ci.md)
@pytest.mark.slow
def test_mppi_temperature_and_noise_are_refined_with_their_true_gradient(setup):
    bm, data = setup
    fix = {**{k: v for k, v in FIX.items() if k.startswith("mlp:")}, "mppi:horizon": 6, "mppi:numtrajs": 50,
           "mppi:maxiter": 1}
    tuner = AutoMPC(bm.system, bm.task, data, space=SearchSpace(["mlp"], ["quad"], ["mppi"], fixed=fix),
                    scoring=Scoring(surrogate_config=SUR, ensemble=2), execution=Execution("inprocess"),
                    plant=bm.plant, seed=0)
    res = tuner.tune(1)
    cfg = res.best_config
    assert {"mppi:costscale", "mppi:noisemagn"} <= set(refinable(cfg))
    from jmpc.tune._tuner import _Run
    from jmpc.tune._pipeline import key_schedule
    keys = key_schedule(0)
    d_i, d_h = data.split((0.5, 0.5), keys.split)
    spec = tuner._spec("end-to-end", d_i, d_h, tuner._surrogate(_Run(keys, d_i, d_h)))
    loss, w, _ = surrogate_loss(spec, cfg, res.model_params, OPTS)
    np.testing.assert_allclose(float(w["solver:costscale"]), cfg["mppi:costscale"], rtol=1e-6)
    for k in ("solver:costscale", "solver:noisemagn"):   # d loss / d log knob against central differences
        f = jax.jit(lambda lk, k=k: loss({**w, k: jnp.exp(lk)}))
        l0, e = jnp.log(w[k]), 1e-5
        fd = (f(l0 + e) - f(l0 - e)) / (2 * e)
        np.testing.assert_allclose(jax.jit(jax.grad(f))(l0), fd, rtol=1e-3, atol=1e-7)
    out = refine(spec, cfg, res.model_params, OPTS, tuner.space())
    if out.config is not None:
        changed = {k for k in cfg if out.config[k] != cfg[k]}
        assert changed <= set(refinable(cfg))
        Configuration(tuner.space(), values=out.config)
    else:
        assert "no step lowered" in out.message


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_refinement_trials_are_scored_told_and_replayed(setup, tmp_path):
    bm, data = setup
    out = str(tmp_path / "run")
    res = _tuner(bm, data, out).tune(5)
    origins = [r.get("origin") for r in res.history]
    assert len(res.history) == 5 and sorted(r["index"] for r in res.history) == list(range(5))
    assert origins[2] == "refine", [r["message"] for r in res.history]   # after the first two SMAC trials
    assert res.history[2]["refined_from"] in (0, 1) and res.history[2]["refine_seconds"] > 0
    ref = res.history[2]
    before = min((r for r in res.history[:2] if r["status"] == "success"), key=lambda r: r["cost"])
    # scored like any trial: on the plant too when it leads (Scoring.true_scores="incumbent")
    assert ref["status"] == "success" and (ref["true_score"] is not None) == (ref["cost"] < before["cost"])
    assert {k for k in ref["config"] if ref["config"][k] != before["config"][k]} <= set(refinable(ref["config"]))
    # resuming to 7 trials replays the 5 recorded ones (the refined one included) without re-evaluating
    res2 = _tuner(bm, data, out).tune(7, resume=True)
    assert [r["config"] for r in res2.history[:5]] == [r["config"] for r in res.history]
    assert [r["seconds"] for r in res2.history[:5]] == [r["seconds"] for r in res.history]
    assert len(res2.history) == 7


@pytest.mark.slow   # 30-110 s on 2 cores (docs/results/ci.md)
def test_refinement_off_changes_nothing(setup):
    bm, data = setup
    a = _tuner(bm, data, refine=Refinement()).tune(3)
    assert all(r.get("origin") is None for r in a.history)


def test_bad_refinement_settings_are_refused(setup):
    from jmpc.errors import JmpcError
    bm, data = setup
    with pytest.raises(JmpcError, match="refinement"):
        _tuner(bm, data, refine=Refinement(every=-1))
