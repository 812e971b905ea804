"""Whole tuning runs on the toy problem: same seed -> same result, Dask LocalCluster == in-process,
a saved controller reloads and reproduces its score, numeric-only configurations never recompile,
and the tie-breaking secondary score never reorders the primary score J."""
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tune_toys as T
from jmpc.plots import incumbent_curve
from jmpc.tune import AutoMPC, Evaluator, Execution, Scoring, SearchSpace, aggregate, load_controller

HERE = os.path.dirname(os.path.abspath(__file__))
KW = dict(space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"]), scoring=Scoring("toylin", ensemble=3, aggregate="mean"),
          plant=T.PLANT, seed=1)


def _ex(backend, **kw):
    return Execution(backend, batch=2, imports=["tune_toys"], **kw)
ITERS = 4


@pytest.fixture(scope="module")
def data():
    return T.dataset(jax.random.key(0))


@pytest.fixture(scope="module")
def run_a(data, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("a"))
    return AutoMPC(T.SYSTEM, T.TASK, data, execution=_ex("inprocess"), out=out, **KW).tune(ITERS)


def _summary(res):
    return [(r["config"], r["status"], r["cost"], r["true_score"]) for r in res.history]


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_same_seed_same_result(run_a, data):
    b = AutoMPC(T.SYSTEM, T.TASK, data, execution=_ex("inprocess"), **KW).tune(ITERS)
    assert _summary(b) == _summary(run_a)
    assert b.best_config == run_a.best_config


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_dask_local_cluster_matches_inprocess(run_a, data):
    pytest.importorskip("distributed")
    d = AutoMPC(T.SYSTEM, T.TASK, data, execution=_ex("dask", workers=2), **KW).tune(ITERS)
    got, ref = _summary(d), _summary(run_a)
    assert [g[0] for g in got] == [r[0] for r in ref]
    np.testing.assert_allclose([g[2] for g in got], [r[2] for r in ref], rtol=1e-12)
    # each worker scores its own new leaders on the plant (Scoring.true_scores="incumbent"): every
    # trial that leads the whole run has the same true score, and a worker may score a few more
    assert all(g[3] == r[3] for g, r in zip(got, ref) if r[3] is not None)
    assert incumbent_curve(d.history)["true_score"].tolist() == incumbent_curve(run_a.history)["true_score"].tolist()


def test_saved_controller_reproduces_true_score(run_a, capsys):
    ctrl = load_controller(run_a.out)
    assert ctrl.config == run_a.best_config
    Js = []
    for x0 in T.TASK.init_states:         # a plain NumPy robot loop
        x, s = np.asarray(x0), ctrl.init(x0)
        xs, us = [x], []
        for _ in range(T.TASK.steps):
            u, s = ctrl.step(s, x)
            x = np.asarray(T.di_step(T.PLANT.params, jnp.asarray(x), jnp.asarray(u)))
            xs.append(x)
            us.append(u)
        Js.append(float(T.TASK.score(jnp.asarray(np.stack(xs)), jnp.asarray(np.stack(us)))))
    assert aggregate(np.array(Js), "mean") == run_a.true_score
    # and through the CLI
    env = dict(os.environ, PYTHONPATH=HERE + os.pathsep + os.environ.get("PYTHONPATH", ""), JAX_ENABLE_X64="1")
    r = subprocess.run([sys.executable, "-m", "jmpc", "evaluate", run_a.out, "--benchmark", "toy-di", "--json"],
                       env=env, capture_output=True, text=True, timeout=200)
    assert r.returncode == 0, r.stderr[-1500:]
    assert json.loads(r.stdout.strip().splitlines()[-1])["true_score"] == run_a.true_score
    # another aggregate, nested: the worst initial state of the one task (NumPy's max of the loop's J)
    from jmpc.cli import main
    assert main(["evaluate", run_a.out, "--benchmark", "toy-di", "--aggregate", "worst/mean", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert max(Js) > run_a.true_score      # the starts differ: the worst is not the mean
    assert out["aggregate"] == "worst/mean" and out["true_score"] == pytest.approx(max(Js), rel=1e-5)
    for f in ("history.csv", "history.json", "incumbent.json", "tuning_curve.png", "trajectory.png"):
        assert os.path.getsize(os.path.join(run_a.out, f)) > 0


def test_lexicographic_score_keeps_J_order(run_a):
    ok = [r for r in run_a.history if r["status"] == "success"]
    for a in ok:
        assert 0.0 <= a["shaped"] < 1.0
        for b in ok:
            if a["score"] < b["score"]:
                assert a["cost"] < b["cost"]


def test_numeric_only_configs_do_not_recompile(run_a, data):
    ev = Evaluator(AutoMPC(T.SYSTEM, T.TASK, data, execution=_ex("inprocess"), **KW)._spec(
        "end-to-end", data, data, (("toylin", {"ridge": 1e-3}),
                                   jax.tree_util.tree_map(lambda a: np.asarray(a)[None], T._fit_linear(1e-3)(data, None)))))
    cfg = dict(run_a.best_config)
    other = {k: (v * 1.5 if isinstance(v, float) and k != "toygreedy:scale" else v) for k, v in cfg.items()}
    r1 = ev.evaluate([cfg])
    r2 = ev.evaluate([other, cfg])     # two configurations of one structure: one vmapped call
    assert len(ev._programs) == 1      # one structure, one scorer
    assert ev.programs_compiled() == 2  # batch sizes 1 and 2; new numbers never retrace
    ev.evaluate([other])
    assert ev.programs_compiled() == 2
    assert r1[0].compiles == 1 and r2[0].compiles == 1 and r2[1].compiles == 0
    assert r2[1].cost == pytest.approx(r1[0].cost, rel=1e-12)


def test_trajectory_plot_without_a_plant_rebuilds_the_default_surrogate(tmp_path):
    """No true plant and the surrogate's default config: controller.json records the resolved config
    (it recorded {} and the surrogate-side trajectory plot failed with KeyError 'ridge')."""
    data = T.dataset(jax.random.key(0))
    AutoMPC(T.SYSTEM, T.TASK, data, space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"]), scoring=Scoring("toylin"),
            execution=Execution("inprocess", imports=["tune_toys"]), seed=0, out=str(tmp_path)).tune(2)
    with open(tmp_path / "controller" / "controller.json") as fh:
        name, cfg = json.load(fh)["surrogate"]
    assert name == "toylin" and "ridge" in cfg
    assert (tmp_path / "trajectory.png").stat().st_size > 1000
