"""The focus phase of auto mode (``SearchSpace(focus=...)``): the last part of the budget goes to
the first phase's incumbent (model, optimizer) pair, on the same workers, so no program is
compiled twice; a killed run resumes into the same history."""
import json
import os

import jax
import numpy as np
import pytest

import tune_toys as T
from jmpc.errors import JmpcError
from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace
from jmpc.tune._tuner import focus_narrowing

CLASSES = dict(models=["toylin", "toystep"], objectives=["toyquad"], optimizers=["toygreedy", "toylinonly"])


def _tune(iters, backend="inprocess", out=None, resume=False, **space):
    data = T.dataset(jax.random.key(0))
    return AutoMPC(T.SYSTEM, T.TASK, data, space=SearchSpace(**CLASSES, **space), scoring=Scoring("toylin"),
                   execution=Execution(backend, imports=["tune_toys"]), plant=T.PLANT, seed=0,
                   out=out).tune(iters, resume=resume)


def _pair(config):
    return config["model"], config["optimizer"]


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
def test_focus_spends_the_last_trials_on_the_incumbent_pair_without_recompiling():
    res = _tune(10, backend="process", focus=0.4)
    first = [r for r in res.history if r["phase"] == "end-to-end"]
    focus = [r for r in res.history if r["phase"] == "focus"]
    assert [r["index"] for r in res.history] == list(range(10))
    assert len(first) == 6 and len(focus) == 4
    best_first = min((r for r in first if r["status"] == "success"), key=lambda r: (r["cost"], r["index"]))
    assert {_pair(r["config"]) for r in focus} == {_pair(best_first["config"])}
    discrete = {k: v for k, v in best_first["config"].items() if not isinstance(v, float)}
    assert all({k: r["config"].get(k) for k in discrete} == discrete for r in focus)
    # the focus phase's configurations are new ones (SMAC was told the pair's earlier trials)
    assert not {json.dumps(r["config"], sort_keys=True) for r in focus} & {
        json.dumps(r["config"], sort_keys=True) for r in first}
    # one worker for both phases: the pair's program, compiled in the first phase, is not compiled again
    assert sum(r["compiles"] for r in first if _pair(r["config"]) == _pair(best_first["config"])) >= 1
    assert sum(r["compiles"] for r in focus) == 0
    best = min((r for r in res.history if r["status"] == "success"), key=lambda r: (r["cost"], r["index"]))
    assert res.best_config == best["config"] and res.surrogate_score == best["score"]


@pytest.mark.slow   # 28 s; the focus phase itself is checked in the default tier by the test above
def test_focus_off_and_fixed_classes_run_one_phase():
    assert {r["phase"] for r in _tune(5, focus=0.0).history} == {"end-to-end"}
    one = dict(CLASSES, models=["toylin"], optimizers=["toygreedy"])
    data = T.dataset(jax.random.key(0))
    res = AutoMPC(T.SYSTEM, T.TASK, data, space=SearchSpace(**one), scoring=Scoring("toylin"),
                  execution=Execution("inprocess", imports=["tune_toys"]), seed=0).tune(5)
    assert {r["phase"] for r in res.history} == {"end-to-end"}   # default: on only when both classes are free
    with pytest.raises(JmpcError, match="focus"):
        _tune(5, focus=1.0)


@pytest.mark.slow   # about 60 s on 2 cores; kill/resume of a one-phase run is in test_tune_resume.py
def test_a_run_killed_in_its_focus_phase_resumes_to_the_same_history(tmp_path):
    full = _tune(10, out=str(tmp_path / "full"), focus=0.4)
    cut = tmp_path / "cut"
    _tune(10, out=str(cut), focus=0.4)
    path = cut / "history.jsonl"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:8]) + "\n")          # killed after two focus trials
    for f in cut.iterdir():
        if f.name.startswith("focus_") and f.suffix == ".npz":
            os.remove(f)                                     # and before its incumbent file was kept
    res = _tune(10, out=str(cut), resume=True, focus=0.4)
    strip = lambda h: [(r["index"], r["phase"], r["config"], r["cost"]) for r in h]   # noqa: E731
    assert strip(res.history) == strip(full.history)
    assert res.best_config == full.best_config


def test_the_narrowed_auto_space_keeps_the_pair_structure():
    """The focus space of the built-in auto space: only the pair's classes, their padded maxima
    unchanged, so every configuration of the pair has the structure key it had in the first phase."""
    from jmpc.tune._pipeline import structure_key
    from jmpc.tune._space import plain

    from jmpc import benchmarks

    bm = benchmarks.get("cartpole")
    data = bm.generate(jax.random.key(0), 20, 100)
    tuner = AutoMPC(bm.system, bm.task, data, space=SearchSpace(objectives=["quad", "quad+gaussreg"],
                                                                 optimizers=["dt", "ilqr", "lqr", "mppi", "qp"]))
    full = tuner.space()
    for model, opt in (("mlp", "ilqr"), ("sindy", "mppi"), ("arx", "qp")):
        narrow = tuner.space(narrow={"model": model, "optimizer": opt})
        assert narrow["model"].choices == (model,) and narrow["optimizer"].choices == (opt,)
        consts = lambda cs, pre: {k: cs[k].value for k in cs if k.startswith(pre) and k.endswith("_max")}  # noqa: E731
        assert consts(narrow, model + ":") == consts(full, model + ":")
        assert consts(narrow, opt + ":") == consts(full, opt + ":")
        keys_full = {structure_key(c) for c in map(plain, full.sample_configuration(800))
                     if c["model"] == model and c["optimizer"] == opt}
        keys_narrow = {structure_key(c) for c in map(plain, narrow.sample_configuration(100))}
        assert keys_narrow <= keys_full and keys_narrow
        # the focus phase's own narrowing: the incumbent's discrete settings fixed, its floats free
        inc = next(c for c in map(plain, full.sample_configuration(2000))
                   if c["model"] == model and c["optimizer"] == opt)
        fixed = focus_narrowing(full, inc)
        assert fixed["model"] == model and fixed["objective"] == inc["objective"]
        assert not any(isinstance(v, float) for v in fixed.values())
        focus = tuner.space(narrow=fixed)
        samples = list(map(plain, focus.sample_configuration(50)))
        floats = [k for k, v in inc.items() if isinstance(v, float)]
        assert floats and all(len({c.get(k) for c in samples}) > 1 for k in floats)
        for c in samples:
            assert {k: c.get(k) for k in fixed} == fixed and structure_key(c) == structure_key(inc)


@pytest.mark.slow   # 28 s
def test_the_focus_phase_runs_the_incumbents_own_sizes_with_the_padded_scores():
    """``unpad_focus`` (the default): the focus trials run the optimizer with its padded maximum
    dropped (``fixed_structure_config``; one more program, compiled at the first focus trial),
    and score as the padded program does: the same history, to rounding, as a focus phase in the
    first phase's program."""
    classes = dict(CLASSES, optimizers=["toypadgreedy", "toypadlinonly"])   # both padded
    runs = {}
    for unpad in (True, False):
        data = T.dataset(jax.random.key(0))
        runs[unpad] = AutoMPC(T.SYSTEM, T.TASK, data, space=SearchSpace(**classes, focus=0.5, unpad_focus=unpad),
                              scoring=Scoring("toylin"), execution=Execution("inprocess", imports=["tune_toys"]),
                              plant=T.PLANT, seed=0).tune(8)
    for unpad, res in runs.items():
        focus = [r for r in res.history if r["phase"] == "focus"]
        assert len(focus) == 4 and len({_pair(r["config"]) for r in focus}) == 1
        opt = focus[0]["config"]["optimizer"]
        assert all(r["config"][f"{opt}:candidates_max"] == 9 for r in focus)   # SMAC's padded space
        # the record keeps SMAC's configuration; the one that ran has the maximum dropped
        ran = [r.get("run_config") for r in focus]
        assert ran == ([{k: v for k, v in r["config"].items() if k != f"{opt}:candidates_max"} for r in focus]
                       if unpad else [None] * 4)
        # the unpadded program is new: compiled once, at the first focus trial; padded: none
        assert [r["compiles"] > 0 for r in focus] == ([True, False, False, False] if unpad else [False] * 4)
        assert len({r["config"][f"{opt}:candidates"] for r in focus}) == 1   # the incumbent's size, fixed
    strip = lambda h: [(r["index"], r["config"]) for r in h]   # noqa: E731
    assert strip(runs[True].history) == strip(runs[False].history)
    np.testing.assert_allclose([r["cost"] for r in runs[True].history], [r["cost"] for r in runs[False].history],
                               rtol=1e-9)
