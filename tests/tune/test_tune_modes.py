"""SysID-only and decoupled tuning, the one k-step RMSE (model state filtered from data) against a NumPy loop, plausibility rejection,
and multi-task scoring."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tune_toys as T
from jmpc.tasks import make_task
from jmpc.sysid import rollout_rmse
from jmpc.tune import AutoMPC, Evaluator, Execution, Scoring, SearchSpace


@pytest.fixture(scope="module")
def data():
    return T.dataset(jax.random.key(0), num=20, length=30)


def test_kstep_rmse_matches_numpy_loop(data):
    model = T._build_lin({"ridge": 1e-3}, T.SYSTEM)
    W = np.asarray(T._fit_linear(1e-3)(data, None)["W"]) * 1.05       # a deliberately wrong model
    p = {"W": jnp.asarray(W)}
    k = 5
    se, cnt = 0.0, 0
    for i in range(data.num_trajectories):
        for s in range(0, data.horizon - k + 1, k):
            x = data.x[i, s]
            for t in range(k):
                x = np.concatenate([x, data.u[i, s + t], [1.0]]) @ W
                se += np.sum((x - data.x[i, s + t + 1]) ** 2)
                cnt += data.n
    assert float(rollout_rmse(model, p, data, k)) == pytest.approx(np.sqrt(se / cnt), rel=1e-10)


def test_sysid_and_decoupled_modes(data):
    kw = dict(space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"]), plant=T.PLANT,
              execution=Execution("inprocess"), seed=0)
    s = AutoMPC(T.SYSTEM, T.TASK, data, mode="sysid", scoring=Scoring("toylin", kstep=3), **kw).tune(3)
    assert {r["phase"] for r in s.history} == {"sysid"} and s.true_score is None
    assert s.surrogate_score == min(r["score"] for r in s.history) and s.surrogate_score < 1e-3
    d = AutoMPC(T.SYSTEM, T.TASK, data, mode="decoupled", sysid_iters=2, scoring=Scoring("toylin"), **kw).tune(4)
    assert [r["phase"] for r in d.history] == ["sysid", "sysid", "control", "control"]
    best_sysid = min(d.history[:2], key=lambda r: r["cost"])
    for r in d.history[2:]:      # the SysID incumbent is fixed in phase 2
        assert r["config"]["toylin:ridge"] == best_sysid["config"]["toylin:ridge"]
    assert d.best_config["model"] == "toylin" and d.true_score is not None


def test_decoupled_mode_with_a_fixed_model(data):
    """A hand-set model (every SysID hyperparameter fixed; thesis Table 5.2's protocol): one SysID
    trial, then the control phase on that model, its fixed settings kept out of the control space."""
    space = SearchSpace(["toylin"], ["toyquad"], ["toygreedy"], fixed={"toylin:ridge": 0.01})
    d = AutoMPC(T.SYSTEM, T.TASK, data, mode="decoupled", sysid_iters=1, space=space, scoring=Scoring("toylin"),
                plant=T.PLANT, execution=Execution("inprocess"), seed=0).tune(3)
    assert [r["phase"] for r in d.history] == ["sysid", "control", "control"]
    assert all(r["config"]["toylin:ridge"] == 0.01 for r in d.history) and d.best_config["toylin:ridge"] == 0.01


def test_plausibility_and_multitask(data):
    goals = ([0.0, 0.0], [0.3, 0.0])
    tasks = [make_task(T.SYSTEM, T.TASK.metric, [-1.0], [1.0], T.TASK.init_states, T.TASK.steps, g, name=f"g{i}")
             for i, g in enumerate(goals)]
    base = dict(space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"]), plant=T.PLANT,
                execution=Execution("inprocess"), seed=0, scoring=Scoring(aggregate="worst"))
    tu = AutoMPC(T.SYSTEM, tasks, data, **base)
    sur = ("toylin", {"ridge": 1e-3})
    params = jax.tree_util.tree_map(lambda a: np.asarray(a)[None], T._fit_linear(1e-3)(data, None))
    cfg = {"model": "toylin", "objective": "toyquad", "optimizer": "toygreedy", "toylin:ridge": 1e-3,
           "toyquad:q1": 10.0, "toyquad:q2": 1.0, "toyquad:r": 0.1, "toygreedy:candidates": 7,
           "toygreedy:scale": 1.0}
    (r,) = Evaluator(tu._spec("end-to-end", data, data, (sur, params))).evaluate([cfg])
    # per-task scores by hand: one task at a time, worst over tasks x initial states
    singles = [Evaluator(AutoMPC(T.SYSTEM, [t], data, **base)._spec("end-to-end", data, data, (sur, params)))
               .evaluate([cfg])[0].score for t in tasks]
    assert r.status == "success" and r.score == max(singles)
    lo = r.score + 1
    spec = tu._spec("end-to-end", data, data, (sur, params))._replace(plausible=(lo, lo + 10))
    (bad,) = Evaluator(spec).evaluate([cfg])
    assert bad.status == "implausible" and bad.cost == tu.scoring.crash_cost


def test_a_nested_aggregate_takes_each_tasks_members_then_the_tasks(data):
    """``median/worst`` on an ensemble x two tasks: the evaluator's score is the worst task's median
    over the members, each task's median computed by a one-task evaluator on the same members (the
    tuner's member x task x x0 layout, checked against a flat aggregate that mixes them)."""
    goals = ([0.0, 0.0], [0.6, 0.0])
    tasks = [make_task(T.SYSTEM, T.TASK.metric, [-1.0], [1.0], T.TASK.init_states[:1], T.TASK.steps, g, name=f"g{i}")
             for i, g in enumerate(goals)]
    fits = [T._fit_linear(r)(data, None) for r in (1e-3, 3.0, 30.0)]
    members = jax.tree_util.tree_map(lambda *a: np.stack([np.asarray(x) for x in a]), *fits)
    sur = ("toylin", {"ridge": 1e-3})
    cfg = {"model": "toylin", "objective": "toyquad", "optimizer": "toygreedy", "toylin:ridge": 1e-3,
           "toyquad:q1": 10.0, "toyquad:q2": 1.0, "toyquad:r": 0.1, "toygreedy:candidates": 7,
           "toygreedy:scale": 1.0}

    def score(ts, how):
        base = dict(space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"]), execution=Execution("inprocess"),
                    seed=0, scoring=Scoring(aggregate=how))
        (r,) = Evaluator(AutoMPC(T.SYSTEM, ts, data, **base)._spec("end-to-end", data, data, (sur, members))).evaluate([cfg])
        assert r.status == "success"
        return r.score

    per_task = [score([t], "median") for t in tasks]
    assert per_task[0] != pytest.approx(per_task[1])          # the two goals score differently
    assert score(tasks, "median/worst") == pytest.approx(max(per_task), rel=1e-6)
    assert score(tasks, "median/mean") == pytest.approx(np.mean(per_task), rel=1e-6)
    assert score(tasks[::-1], "median/worst") == pytest.approx(max(per_task), rel=1e-6)
    assert score(tasks, "median") != pytest.approx(max(per_task))   # the flat median pools the tasks' lanes


@pytest.mark.slow   # about 8 s in one process (the default tier's ~10 minutes, issue 15)
def test_an_ensembles_band_uses_the_aggregates_percentiles(data):
    """A pXX aggregate and the recorded 20-80 % band read the same percentiles of the members'
    scores (nearest rank): a p80 incumbent sits on its band's upper edge, never above it (thesis
    Fig. 6.1 plots one inside the other). The members' scores are checked one member at a time
    (one initial state, so a member's score is its one closed loop's J)."""
    task = make_task(T.SYSTEM, T.TASK.metric, [-1.0], [1.0], T.TASK.init_states[:1], T.TASK.steps, T.TASK.goal)
    base = dict(space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"]), plant=T.PLANT,
                execution=Execution("inprocess"), seed=0, scoring=Scoring(aggregate="p80"))
    tu = AutoMPC(T.SYSTEM, task, data, **base)
    sur = ("toylin", {"ridge": 1e-3})
    fits = [T._fit_linear(r)(data, None) for r in (1e-3, 3.0, 10.0, 30.0, 100.0)]
    members = jax.tree_util.tree_map(lambda *a: np.stack([np.asarray(x) for x in a]), *fits)
    cfg = {"model": "toylin", "objective": "toyquad", "optimizer": "toygreedy", "toylin:ridge": 1e-3,
           "toyquad:q1": 10.0, "toyquad:q2": 1.0, "toyquad:r": 0.1, "toygreedy:candidates": 7,
           "toygreedy:scale": 1.0}
    (r,) = Evaluator(tu._spec("end-to-end", data, data, (sur, members))).evaluate([cfg])
    one = [Evaluator(tu._spec("end-to-end", data, data, (sur, jax.tree_util.tree_map(lambda a: np.asarray(a)[None], f))))
           .evaluate([cfg])[0].score for f in fits]
    assert len(set(np.round(one, 9))) > 2     # the members differ, or the check says nothing
    want = np.percentile(np.asarray(one), [20, 80], method="nearest")
    np.testing.assert_allclose(r.band, want, rtol=1e-9)
    assert r.score == pytest.approx(r.band[1], rel=1e-12)
