"""SysID tuning (thesis 5.2) through the one SMAC loop: a crashing or NaN fit costs that
configuration, never the run; the catalog's models build shared functions."""
import jax
import numpy as np
import pytest

from jmpc.errors import JmpcError
from jmpc.tune import AutoMPC, Evaluator, Scoring, SearchSpace, get, register, tune_model
from jmpc.types import Component


def _variant(name, base, fit=None, even_fails=False):
    comp = get("model", base)

    def build(config, system):
        m = comp.build(config, system)
        if even_fails and config["history"] % 2 == 0:
            return m._replace(fit=lambda d, k: (_ for _ in ()).throw(RuntimeError("boom")))
        return m._replace(fit=fit(m)) if fit else m

    return register(comp._replace(name=name, build=build))


@pytest.mark.slow  # ~30-50 s on 2 shared cores (SMAC start-up + one compile per history)
def test_smac_tunes_arx_and_crashing_configs_cost_not_the_run(pendulum_data):
    bm, ds = pendulum_data
    _variant("flakyarx", "arx", even_fails=True)   # even history fails: an exception inside fit
    res = tune_model("flakyarx", ds.take(np.arange(12)), bm.system, iters=4, seed=1, crash_cost=123.0)
    costs = {r["config"]["flakyarx:history"]: r["cost"] for r in res.history}
    assert len(res.history) == 4 and any(h % 2 == 0 for h in costs)  # SMAC proposed failing ones too
    assert all(v == 123.0 for h, v in costs.items() if h % 2 == 0)
    assert all(v < 123.0 for h, v in costs.items() if h % 2 == 1)
    assert res.best_config["flakyarx:history"] % 2 == 1 and res.surrogate_score == min(costs.values())
    assert np.isfinite(res.test["rmse"]) and np.isfinite(res.test["rmse_1step"])


@pytest.mark.slow  # ~20-45 s on 2 cores: up to ten ARX fits, one compile per history
def test_more_trials_than_the_space_has_configurations_ends_the_run_not_crashes_it(pendulum_data):
    """ARX's space has ten configurations (history 1-10); asked for 12 trials, SMAC stops proposing
    new ones after a few, the rest are drawn from the unseen ones, and the run ends once all ten
    were tried, each once. Before, SMAC's ConfigurationSpaceExhaustedException ended it with a
    traceback (`benchmarks/sysid_table.py --iters 100` for ARX and Koopman)."""
    bm, ds = pendulum_data
    res = tune_model("arx", ds.take(np.arange(12)), bm.system, iters=12, seed=0)
    hist = [r["config"]["arx:history"] for r in res.history]
    assert sorted(hist) == list(range(1, 11))
    assert all(r["status"] == "success" for r in res.history)
    assert res.surrogate_score == min(r["cost"] for r in res.history) and np.isfinite(res.test["rmse"])


@pytest.mark.slow  # ~20-40 s on 2 cores: five ARX fits, one compile per history
def test_a_sysid_run_kept_in_out_resumes_where_it_stopped(pendulum_data, tmp_path):
    """``tune_model(out=...)`` writes its trials as they finish; ``resume=True`` continues the run
    there: the first trials are the saved ones, and the run reaches the asked total."""
    bm, ds = pendulum_data
    small = ds.take(np.arange(12))
    first = tune_model("arx", small, bm.system, iters=3, seed=2, out=str(tmp_path))
    assert (tmp_path / "history.jsonl").exists() and len(first.history) == 3
    with pytest.raises(JmpcError, match="resume"):
        tune_model("arx", small, bm.system, iters=5, seed=2, out=str(tmp_path))
    more = tune_model("arx", small, bm.system, iters=5, seed=2, out=str(tmp_path), resume=True)
    assert len(more.history) == 5
    assert [(r["config"], r["cost"]) for r in more.history[:3]] == [(r["config"], r["cost"]) for r in first.history]
    assert len({r["config"]["arx:history"] for r in more.history}) == 5


def test_catalog_has_all_models():
    for name in ("arx", "koopman", "sindy", "gp", "mlp"):
        comp = get("model", name)
        assert isinstance(comp, Component) and comp.kind == "model"
        cs = comp.space(None)
        m1 = comp.build(dict(cs.get_default_configuration()), None)
        m2 = comp.build(dict(cs.get_default_configuration()), None)
        assert m1.step is m2.step and m1.init is m2.init and m1.update is m2.update and m1.observe is m2.observe
        assert comp.meta == m1.traits


def test_unknown_model_is_jmpc_error():
    with pytest.raises(JmpcError, match="nope"):
        get("model", "nope")


def test_failing_or_nan_fit_costs_crash_cost(pendulum_data):
    bm, ds = pendulum_data
    small = ds.take(np.arange(3))
    _variant("boomkoopman", "koopman", fit=lambda m: lambda d, k: 1 / 0)
    _variant("nankoopman", "koopman", fit=lambda m: lambda d, k: jax.tree.map(lambda a: a * np.nan, m.fit(d, k)))
    spec = AutoMPC(bm.system, [], (small, small), mode="sysid",
                   space=SearchSpace(models=["koopman"]), scoring=Scoring(kstep=5, crash_cost=77.0))._spec(
        "sysid", small, small)
    boom, nan, ok = Evaluator(spec).evaluate([{"model": m} for m in ("boomkoopman", "nankoopman", "koopman")])
    assert boom.status == "crashed" and "ZeroDivisionError" in boom.message and boom.cost == 77.0
    assert nan.status == "nonfinite" and nan.cost == 77.0
    assert ok.status == "success" and 0 < ok.cost < 77.0 and ok.model_params is not None


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
def test_sysid_tuning_evaluates_the_default_configuration_first(pendulum_data):
    """SMAC's Sobol design leaves the default out; tune_model puts it first (the hand-chosen SINDy
    library is the one that fits swing-up mechanics, so leaving it to chance lost Table 5.1 cells)."""
    bm, ds = pendulum_data
    res = tune_model("arx", ds.take(np.arange(12)), bm.system, iters=2, seed=3)
    default = get("model", "arx").space(bm.system).get_default_configuration()["history"]
    assert [r["config"]["arx:history"] for r in res.history][0] == default
    assert len(res.history) == 2
