"""A tuning run over free horizons compiles one program per class triple: the horizon is traced
data under the declared ``horizon_max`` (issue 11), so trials with different horizons share the
compiled closed loop (counted from each trial's record of the XLA programs it compiled)."""
import jax
import pytest

from jmpc import benchmarks
from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace, default_config


@pytest.mark.parametrize("optimizer, sizes", [("ilqr", {"ilqr:horizon": [6, 9, 12]}),
                                              ("mppi", {"mppi:horizon": [6, 12, 9], "mppi:numtrajs": [50, 64, 80]})])
def test_free_horizons_compile_once(optimizer, sizes):
    bm = benchmarks.get("pendulum")
    data = bm.generate(jax.random.key(0), 12, 40)
    model = {"mlp:numhiddenlayers": 1, "mlp:hiddensize1": 16}
    top = {k + "_max": max(v) for k, v in sizes.items()}     # the padded maxima, declared once
    base = default_config(bm.system, ["mlp"], ["quad"], [optimizer], model)
    initial = [{**base, **top, **{k: v[i] for k, v in sizes.items()}} for i in range(3)]
    space = SearchSpace(["mlp"], ["quad"], [optimizer], fixed={**model, **top}, initial=initial)
    scoring = Scoring(surrogate_config={"numhiddenlayers": 1, "hiddensize1": 16, "activation": "tanh",
                                        "learnrate": 1e-2})
    res = AutoMPC(bm.system, bm.task, data, space=space, scoring=scoring, execution=Execution("inprocess"),
                  seed=0).tune(3)
    assert [{k: r["config"][k] for k in sizes} for r in res.history] == [{k: v[i] for k, v in sizes.items()}
                                                                          for i in range(3)]
    assert all(r["status"] == "success" for r in res.history), [r["message"] for r in res.history]
    assert sum(r["compiles"] for r in res.history) == 1


@pytest.mark.parametrize("batch", [1, pytest.param(3, marks=pytest.mark.slow)])   # batch 3: 20 s, slow tier
def test_free_mlp_sizes_compile_once(batch, monkeypatch):
    """Depth, widths and activation free under declared maxima: one compiled fit and one compiled
    closed loop for three different networks; the sizes' ranges shrink to the maxima. With ``batch=3`` the
    three are fitted in one vmapped call and scored in one closed-loop call. (Compile-ahead is off:
    its shape-only trace of the fit adds a dispatch entry to the fit's cache, though no program;
    tests/tune/test_compile_ahead.py counts its compiles.)"""
    monkeypatch.setenv("JMPC_COMPILE_AHEAD", "0")
    from jmpc.sysid.mlp import _build_padded
    from jmpc.tune import config_space

    bm = benchmarks.get("pendulum")
    data = bm.generate(jax.random.key(0), 12, 40)
    top = {"mlp:numhiddenlayers_max": 2, "mlp:hiddensize_max": 24}
    cs = config_space(bm.system, ["mlp"], ["quad"], ["ilqr"], fixed={**top, "ilqr:horizon": 6})
    assert (cs["mlp:numhiddenlayers"].upper, cs["mlp:hiddensize1"].upper, cs["mlp:hiddensize2"].upper) == (2, 24, 24)
    nets = [{"mlp:numhiddenlayers": 1, "mlp:hiddensize1": 16, "mlp:activation": "tanh"},
            {"mlp:numhiddenlayers": 2, "mlp:hiddensize1": 24, "mlp:hiddensize2": 17, "mlp:activation": "relu"},
            {"mlp:numhiddenlayers": 1, "mlp:hiddensize1": 20, "mlp:activation": "sigmoid"}]
    base = default_config(bm.system, ["mlp"], ["quad"], ["ilqr"], {"ilqr:horizon": 6})
    base = {k: v for k, v in base.items() if not k.startswith("mlp:hiddensize") and k != "mlp:numhiddenlayers"}
    initial = [{**base, **top, **n} for n in nets]
    space = SearchSpace(["mlp"], ["quad"], ["ilqr"], fixed={**top, "ilqr:horizon": 6}, initial=initial)
    scoring = Scoring(surrogate_config={"numhiddenlayers": 1, "hiddensize1": 16, "activation": "tanh",
                                        "learnrate": 1e-2})
    from jmpc.sysid.base import population_fit
    from jmpc.sysid.mlp import _fit_with

    train = _build_padded((24, 24), 30, 256, "cosine", False, 1)[1]
    fits = (train, population_fit(_fit_with(train)))
    before = [f._cache_size() for f in fits]
    res = AutoMPC(bm.system, bm.task, data, space=space, scoring=scoring,
                  execution=Execution("inprocess", batch=batch), seed=0).tune(3)
    assert [{k: v for k, v in r["config"].items() if k in nets[i]} for i, r in enumerate(res.history)] == nets
    assert all(r["status"] == "success" for r in res.history), [r["message"] for r in res.history]
    assert sum(r["compiles"] for r in res.history) == 1
    # one fit program: the single fit (batch 1) or the vmapped population fit (batch 3)
    assert [f._cache_size() - b for f, b in zip(fits, before)] == ([1, 0] if batch == 1 else [0, 1])


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
def test_free_arx_history_compiles_once():
    """ARX histories 1, 3, 2 under a declared history_max of 3: one compiled closed loop."""
    bm = benchmarks.get("pendulum")
    data = bm.generate(jax.random.key(0), 12, 40)
    top = {"arx:history_max": 3, "ilqr:horizon": 6}
    base = default_config(bm.system, ["arx"], ["quad"], ["ilqr"], {"ilqr:horizon": 6})
    initial = [{**base, **top, "arx:history": h} for h in (1, 3, 2)]
    space = SearchSpace(["arx"], ["quad"], ["ilqr"], fixed=top, initial=initial)
    scoring = Scoring(surrogate_config={"numhiddenlayers": 1, "hiddensize1": 16, "activation": "tanh",
                                        "learnrate": 1e-2})
    res = AutoMPC(bm.system, bm.task, data, space=space, scoring=scoring, execution=Execution("inprocess"),
                  seed=0).tune(3)
    assert [r["config"]["arx:history"] for r in res.history] == [1, 3, 2]
    assert all(r["status"] == "success" for r in res.history), [r["message"] for r in res.history]
    assert sum(r["compiles"] for r in res.history) == 1
