"""Compile-ahead: the evaluator compiles each new structure's scorer in a background thread while
its models fit (``Evaluator._compile_ahead``). The programs it compiles there are the ones the
trials run (no second compile), and the run is the one it is without it."""
import threading

import jax
import pytest

import tune_toys as T
import jmpc.tune._backends as backends
from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace
from jmpc.tune._evaluate import Evaluator

BASE = {"model": "toylin", "objective": "toyquad", "optimizer": "toygreedy", "toylin:ridge": 1e-3,
        "toyquad:q1": 10.0, "toyquad:q2": 1.0, "toyquad:r": 0.1, "toygreedy:candidates": 7,
        "toygreedy:scale": 1.0}
# one batch of two structures: 5 candidates (two configurations, scored in one call) and 7
INITIAL = [dict(BASE, **{"toygreedy:candidates": 5, "toyquad:r": 10.0}), BASE,
           dict(BASE, **{"toygreedy:candidates": 5, "toyquad:r": 1.0})]

_THREADS = []   # (thread name, seconds) of every XLA backend compile in this process


def _listen(event, duration, **kw):
    if event == "/jax/core/compile/backend_compile_duration":
        _THREADS.append((threading.current_thread().name, duration))


jax.monitoring.register_event_duration_secs_listener(_listen)


def _tune(monkeypatch, ahead: bool):
    monkeypatch.setenv("JMPC_COMPILE_AHEAD", "1" if ahead else "0")
    kept = []

    class Kept(Evaluator):          # the real evaluator, kept to look inside after the run
        def __init__(self, spec):
            super().__init__(spec)
            kept.append(self)

    monkeypatch.setattr(backends, "Evaluator", Kept)
    del _THREADS[:]
    res = AutoMPC(T.SYSTEM, T.TASK, T.dataset(jax.random.key(0)),
                  space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"], initial=INITIAL),
                  scoring=Scoring("toylin", ensemble=2, true_scores="all"), plant=T.PLANT,
                  execution=Execution("inprocess", batch=3, progress=False), seed=0).tune(3)
    return res.history, kept[0], list(_THREADS)


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
def test_scorers_compile_in_the_background_once_and_the_run_is_unchanged(monkeypatch):
    _tune(monkeypatch, False)           # the process's shared programs (data, plant) compile here
    on, ev, compiles = _tune(monkeypatch, True)
    off, ev_off, compiles_off = _tune(monkeypatch, False)
    assert len(compiles) == len(compiles_off)      # no program more: the background's are the trials'
    assert not ev_off._ahead
    assert [r["status"] for r in on] == ["success"] * 3
    for a, b in zip(off, on):        # the same programs: the same numbers
        assert (b["cost"], b["score"], b["true_score"]) == (a["cost"], a["score"], a["true_score"])
    assert sum(r["compiles"] for r in on) == sum(r["compiles"] for r in off) == 2   # one per structure
    # both structures were compiled ahead (5 candidates for a batch of two, 7 for one), without error ...
    assert sorted(C for _, C in ev._ahead) == [1, 2]
    assert all(f.done() and f.exception() is None for f in ev._ahead.values())
    # ... to the shapes the trials then called with: each scorer holds one program, not two
    assert [f._cache_size() for f in ev._programs.values()] == [1, 1]
    background = [s for name, s in compiles if name.startswith("jmpc-compile")]
    assert len(background) >= 2


def test_a_wrong_prediction_costs_a_compile_not_the_trial(monkeypatch):
    """A compile-ahead that fails (here: every one) leaves the trial to compile its own program."""
    def broken(self, *a):
        raise RuntimeError("shape prediction failed")

    monkeypatch.setattr(Evaluator, "_compile_one", broken)
    on, ev, _ = _tune(monkeypatch, True)
    assert [r["status"] for r in on] == ["success"] * 3
    assert all(isinstance(f.exception(), RuntimeError) for f in ev._ahead.values())
    assert sum(r["compiles"] for r in on) == 2


@pytest.mark.slow   # two padded-MLP tunes, about 40 s on 2 cores
def test_a_padded_mlp_population_compiles_ahead_to_the_shapes_it_runs(monkeypatch):
    """Two networks of one padded structure, fitted in one vmapped call (``fit_with``) and scored
    in one closed-loop call: the scorer compiled ahead is the one the batch runs, and the run
    compiles no more programs than without compile-ahead."""
    from jmpc import benchmarks
    from jmpc.tune import default_config

    bm = benchmarks.get("pendulum")
    data = bm.generate(jax.random.key(0), 12, 40)
    top = {"mlp:numhiddenlayers_max": 2, "mlp:hiddensize_max": 24, "ilqr:horizon": 6}
    base = default_config(bm.system, ["mlp"], ["quad"], ["ilqr"], {"ilqr:horizon": 6})
    base = {k: v for k, v in base.items() if not k.startswith("mlp:hiddensize") and k != "mlp:numhiddenlayers"}
    nets = [{"mlp:numhiddenlayers": 1, "mlp:hiddensize1": 16, "mlp:activation": "tanh"},
            {"mlp:numhiddenlayers": 2, "mlp:hiddensize1": 24, "mlp:hiddensize2": 17, "mlp:activation": "relu"}]

    def tune(ahead):
        monkeypatch.setenv("JMPC_COMPILE_AHEAD", "1" if ahead else "0")
        kept = []

        class Kept(Evaluator):
            def __init__(self, spec):
                super().__init__(spec)
                kept.append(self)

        monkeypatch.setattr(backends, "Evaluator", Kept)
        del _THREADS[:]
        res = AutoMPC(bm.system, bm.task, data,
                      space=SearchSpace(["mlp"], ["quad"], ["ilqr"], fixed=top,
                                        initial=[{**base, **top, **n} for n in nets]),
                      scoring=Scoring(surrogate_config={"numhiddenlayers": 1, "hiddensize1": 16,
                                                        "activation": "tanh", "learnrate": 1e-2}),
                      execution=Execution("inprocess", batch=2, progress=False), seed=0).tune(2)
        return res.history, kept[0], list(_THREADS)

    on, ev, compiles = tune(True)
    off, _, compiles_off = tune(False)
    assert [r["status"] for r in on] == ["success"] * 2
    assert [r["cost"] for r in on] == [r["cost"] for r in off]
    assert list(ev._ahead) and all(f.exception() is None for f in ev._ahead.values())
    assert [C for _, C in ev._ahead] == [2]
    assert [f._cache_size() for f in ev._programs.values()] == [1]
    assert sum(r["compiles"] for r in on) == 1
    # the off run found the surrogate's and the fit's programs compiled by the on run, so it can
    # only compile fewer; the on run compiled its scorer in the background
    assert len(compiles_off) <= len(compiles)
    assert any(name.startswith("jmpc-compile") for name, _ in compiles)


def test_it_is_on_by_default_except_on_one_cpu_core(monkeypatch):
    import jmpc.tune._evaluate as ev

    monkeypatch.delenv("JMPC_COMPILE_AHEAD", raising=False)
    monkeypatch.setattr(ev, "usable_cores", lambda: 1)
    assert ev.compile_ahead_default() is (jax.default_backend() != "cpu")
    monkeypatch.setattr(ev, "usable_cores", lambda: 2)
    assert ev.compile_ahead_default() is True
    for off in ("0", "off"):
        monkeypatch.setenv("JMPC_COMPILE_AHEAD", off)
        assert ev.compile_ahead_default() is False
    monkeypatch.setenv("JMPC_COMPILE_AHEAD", "1")
    monkeypatch.setattr(ev, "usable_cores", lambda: 1)
    assert ev.compile_ahead_default() is True


def test_process_workers_on_every_cpu_core_do_not_compile_ahead(monkeypatch):
    import jmpc.runtime

    monkeypatch.delenv("JMPC_COMPILE_AHEAD", raising=False)
    monkeypatch.setattr(jmpc.runtime, "usable_cores", lambda: 2)
    cpu = jax.default_backend() == "cpu"
    assert backends._compile_ahead_env(2) == ({"JMPC_COMPILE_AHEAD": "0"} if cpu else {})
    assert backends._compile_ahead_env(1) == {}
    monkeypatch.setenv("JMPC_COMPILE_AHEAD", "1")
    assert backends._compile_ahead_env(2) == {}
