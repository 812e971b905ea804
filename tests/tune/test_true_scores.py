"""``Scoring.true_scores``: with a known plant, scoring only each new incumbent on it (the default)
gives the run, the incumbent curve and the result that scoring every trial gives, and compiles the
plant's closed loops apart from the tuning's programs."""
import jax
import numpy as np
import pytest

import tune_toys as T
from jmpc.errors import JmpcError
from jmpc.plots import incumbent_curve
from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace
from jmpc.tune._pipeline import structure_key

ITERS = 8
SPACE = SearchSpace(["toylin"], ["toyquad"], ["toygreedy"])


def _run(true_scores, data, batch=1):
    return AutoMPC(T.SYSTEM, T.TASK, data, space=SPACE,
                   scoring=Scoring("toylin", ensemble=2, aggregate="mean", true_scores=true_scores),
                   execution=Execution("inprocess", batch=batch, imports=["tune_toys"], progress=False),
                   plant=T.PLANT, seed=3).tune(ITERS)


@pytest.fixture(scope="module")
def runs():
    data = T.dataset(jax.random.key(0))
    return {how: _run(how, data) for how in ("all", "incumbent")} | {"batch": _run("incumbent", data, batch=3)}


@pytest.mark.slow   # the module fixture runs two tunes (about 55 s on 2 cores)
def test_only_new_incumbents_get_a_true_score_and_it_is_the_one_every_trial_gets(runs):
    every, inc = runs["all"].history, runs["incumbent"].history
    assert [r["config"] for r in inc] == [r["config"] for r in every]
    assert [r["cost"] for r in inc] == [r["cost"] for r in every]      # the tuning never sees it
    best = np.inf
    leaders = 0
    for a, b in zip(every, inc):
        assert a["true_score"] is not None
        new_best = b["status"] == "success" and b["cost"] < best
        if new_best:
            leaders += 1
            assert b["true_score"] == pytest.approx(a["true_score"], rel=1e-6)
        else:
            assert b["true_score"] is None
        if b["status"] == "success":
            best = min(best, b["cost"])
    assert leaders >= 2     # the run improved at least once after its first trial: the test has teeth
    np.testing.assert_allclose(incumbent_curve(inc)["true_score"], incumbent_curve(every)["true_score"], rtol=1e-6)
    assert runs["incumbent"].true_score == pytest.approx(runs["all"].true_score, rel=1e-6)


@pytest.mark.slow   # the module fixture runs two tunes (about 55 s on 2 cores)
def test_the_plants_program_is_compiled_apart_and_once_per_leading_structure(runs):
    every, inc = runs["all"].history, runs["incumbent"].history
    assert sum(r.get("true_compiles", 0) for r in every) == 0
    assert sum(r["compiles"] for r in inc) == sum(r["compiles"] for r in every)
    leaders = [r for r in inc if r["true_score"] is not None]
    made = [r.get("true_compiles", 0) for r in leaders]
    assert sum(made) == len({structure_key(r["config"]) for r in leaders}) >= 1   # one per leading structure
    assert sum(r.get("true_compiles", 0) for r in inc) == sum(made)


@pytest.mark.slow   # the module fixture runs two tunes (about 55 s on 2 cores)
def test_a_batch_scores_its_leaders_in_trial_order(runs):
    """Three configurations per call: each that beats every earlier trial (those of its own batch
    before it too) gets its true score, the others none."""
    hist = runs["batch"].history
    best = np.inf
    for r in hist:
        lead = r["status"] == "success" and r["cost"] < best
        assert (r["true_score"] is not None) == lead, r["index"]
        if r["status"] == "success":
            best = min(best, r["cost"])
    assert runs["batch"].true_score is not None


def test_an_unknown_true_scores_setting_is_refused():
    with pytest.raises(JmpcError, match="true_scores must be one of incumbent, all, got 'some'"):
        AutoMPC(T.SYSTEM, T.TASK, T.dataset(jax.random.key(0)), space=SPACE,
                scoring=Scoring("toylin", true_scores="some"), plant=T.PLANT)


def test_a_batch_mixing_structures_scores_only_trials_that_beat_every_earlier_one():
    """In-process, a batch of two structures ([5 candidates, 7, 5]) runs as one job in trial
    order: the third trial, worse than the second but better than the first, gets no true score
    (the job grouped by structure, [0, 2, 1], had scored it)."""
    base = {"model": "toylin", "objective": "toyquad", "optimizer": "toygreedy", "toylin:ridge": 1e-3,
            "toyquad:q1": 10.0, "toyquad:q2": 1.0, "toyquad:r": 0.1, "toygreedy:candidates": 7,
            "toygreedy:scale": 1.0}
    initial = [dict(base, **{"toygreedy:candidates": 5, "toyquad:r": 10.0}), base,
               dict(base, **{"toygreedy:candidates": 5, "toyquad:r": 1.0})]
    hist = AutoMPC(T.SYSTEM, T.TASK, T.dataset(jax.random.key(0)),
                   space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"], initial=initial),
                   scoring=Scoring("toylin", true_scores="incumbent"), plant=T.PLANT,
                   execution=Execution("inprocess", batch=3, progress=False), seed=0).tune(3).history
    c = [r["cost"] for r in hist]
    assert [r["status"] for r in hist] == ["success"] * 3 and c[1] < c[2] < c[0]   # the case this test is for
    assert [r["true_score"] is not None for r in hist] == [True, True, False]


@pytest.mark.slow   # the module fixture's tunes plus four one-trial calls (about 40 s on one core)
def test_a_resumed_run_scores_on_the_plant_the_trials_an_uninterrupted_run_does(runs, tmp_path):
    """Each call of a run stopped by its walltime after one new trial (then resumed, four times)
    gives the true scores of the uninterrupted run: its fresh evaluator starts from the replayed
    trials' best, so its first trial is scored only if it is a new incumbent."""
    data = T.dataset(jax.random.key(0))
    n = 4
    for k in range(n):
        res = AutoMPC(T.SYSTEM, T.TASK, data, space=SPACE,
                      scoring=Scoring("toylin", ensemble=2, aggregate="mean", true_scores="incumbent"),
                      execution=Execution("inprocess", imports=["tune_toys"], progress=False, walltime=1e-9),
                      plant=T.PLANT, seed=3, out=str(tmp_path)).tune(ITERS, resume=k > 0)
        assert res.iterations == k + 1
    whole = runs["incumbent"].history[:n]
    assert [r["config"] for r in res.history] == [r["config"] for r in whole]
    assert [r["true_score"] is not None for r in res.history] == [r["true_score"] is not None for r in whole]
    assert sum(r["true_score"] is None for r in whole) >= 1   # some first trial of a call is no incumbent


@pytest.mark.slow   # seven calls of one new trial each (about 40 s on one core)
def test_a_resumed_decoupled_run_with_a_fixed_model_scores_only_new_leaders(tmp_path):
    """Table 5.2's protocol (one SysID trial, the control phase on that fixed model) stopped by its
    walltime after each new trial and resumed: a call's first trial gets a true score only when it
    beats every trial of the calls before (no incumbent model is saved in this phase, so the
    evaluator's start has to come from the replayed records)."""
    data = T.dataset(jax.random.key(0))
    space = SearchSpace(["toylin"], ["toyquad"], ["toygreedy"], fixed={"toylin:ridge": 0.01})
    for k in range(7):   # the first call's one new trial is the SysID one
        res = AutoMPC(T.SYSTEM, T.TASK, data, mode="decoupled", sysid_iters=1, space=space,
                      scoring=Scoring("toylin"), plant=T.PLANT, seed=0, out=str(tmp_path),
                      execution=Execution("inprocess", progress=False, walltime=1e-9)).tune(7, resume=k > 0)
    control = [r for r in res.history if r["phase"] == "control"]
    assert len(control) == 6
    best, skipped = np.inf, 0
    for r in control:
        lead = r["status"] == "success" and r["cost"] < best
        assert (r["true_score"] is not None) == lead, r["index"]
        skipped += not lead
        if r["status"] == "success":
            best = min(best, r["cost"])
    assert skipped >= 1   # some call's first trial is no new leader: the case this test is for
