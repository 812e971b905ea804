"""``benchmarks/ensemble_tasks.py --smoke``: thesis Fig. 6.1 / 6.2 files, per-iteration curves, per-goal rows."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCRIPT = os.path.join(ROOT, "benchmarks", "ensemble_tasks.py")


@pytest.mark.slow   # five tiny SMAC runs of 3 trials (about 130 s on a loaded 2-core machine)
def test_smoke_writes_both_figures(tmp_path):
    env = dict(os.environ, PYTHONHASHSEED="0", JMPC_COMPILE_CACHE=str(tmp_path / "xla"))
    p = subprocess.run([sys.executable, SCRIPT, "--smoke", "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=900, env=env, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    for name in ("ensemble_tasks.md", "ensemble_tasks.json", "ensemble_fig61.png", "ensemble_fig62.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    rep = json.loads((tmp_path / "ensemble_tasks.json").read_text())
    iters = rep["iters"]
    assert rep["mode"] == "smoke" and "--smoke" in rep["command"]

    f61 = rep["fig61"]
    assert f61["ensemble"] == 2 and f61["aggregate"] == "p80"
    for k in ("iteration", "score", "band_p20", "band_p80", "true_score", "in_band"):
        assert len(f61["curve"][k]) == iters, k
    frac = f61["band_fraction"]
    assert isinstance(frac, float) and 0.0 <= frac <= 1.0
    assert f61["inside_iterations"] <= f61["band_iterations"] <= iters

    f62 = rep["fig62"]
    goals = rep["settings"]["goals"]
    assert f62["goals"] == goals == [-6.0, 6.0]
    for k in ("iteration", "score", "true_median", "true_min", "true_max", "true_per_goal"):
        assert len(f62["curve"][k]) == iters, k
    assert [p["goal_x"] for p in f62["per_goal"]] == goals
    assert sorted(f62["single"]) == sorted(f"{g:+g}" for g in goals)
    for row in f62["per_goal"]:
        assert row["multitask_true"] is not None and row["single_true"] is not None
        assert row["within_2"] == (row["multitask_true"] - row["single_true"] <= 2)
    ok, total = f62["rescore_agrees"]   # per-goal refits reproduce the tuner's recorded true medians
    assert total >= 1 and ok == total
    # the final controller re-run on the saved surrogate ensemble gives the tuner's recorded surrogate score
    assert f62["final_surrogate_recomputed"] == pytest.approx(f62["final_surrogate"], rel=1e-5)
    assert all(row["multitask_surrogate"] is not None for row in f62["per_goal"])

    text = (tmp_path / "ensemble_tasks.md").read_text()
    assert "Fig. 6.1" in text and "Fig. 6.2" in text and ("| met" in text or "| not met" in text)
    assert "{r[" not in text and "{_fmt(" not in text      # every placeholder filled in

    # the multi-task run again with the mean over members x goals, its single-task runs read from the report
    mean = tmp_path / "mean"
    p = subprocess.run([sys.executable, SCRIPT, "--smoke", "--only", "fig62", "--aggregate", "mean", "--singles",
                        str(tmp_path / "ensemble_tasks.json"), "--out", str(mean), "--runs", str(tmp_path / "runs")],
                       capture_output=True, text=True, timeout=900, env=env, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    m62 = json.loads((mean / "ensemble_tasks.json").read_text())["fig62"]
    assert m62["aggregate"] == "mean" and m62["single"] == f62["single"]
    assert m62["run_dir"] != f62["run_dir"] and m62["run_dir"].endswith("multitask-mean")
    ok, total = m62["rescore_agrees"]   # the recorded true score is the mean over the goals' refitted scores
    assert total >= 1 and ok == total
    page = (mean / "ensemble_tasks.md").read_text()
    assert "not re-run here" in page and "aggregate mean over members x goals" in page
    assert "final surrogate mean" in page and "{r[" not in page
    (mean / "ensemble_tasks.md").unlink()   # --render rewrites the page from the JSON alone
    p = subprocess.run([sys.executable, SCRIPT, "--render", str(mean / "ensemble_tasks.json")],
                       capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    again = (mean / "ensemble_tasks.md").read_text().splitlines(keepends=True)
    told = [line for line in again if line.startswith("This page, from the run's JSON: ")]
    assert len(told) == 1 and "--render" in told[0]
    assert "".join(line for line in again if line not in told) == page


def _load_script():
    import importlib.util
    spec = importlib.util.spec_from_file_location("ensemble_tasks_script", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_free_horizon_leaves_the_ilqr_horizon_to_smac():
    from jmpc.benchmarks.cartpole import SYSTEM
    from jmpc.tune import config_space

    mod = _load_script()
    space = lambda s: config_space(SYSTEM, s.models, s.objectives, s.optimizers, fixed=s.fixed)   # noqa: E731
    fixed, free = space(mod.protocol()[0]), space(mod.protocol(horizon=None)[0])
    assert fixed["ilqr:horizon"].value == 20                 # a Constant in the fixed protocol
    h = free["ilqr:horizon"]
    assert (h.lower, h.upper) == (5, 40)
    assert free["ilqr:horizon_max"].value == 40              # one padded program for every horizon
    assert mod.parse(["--horizon", "free"]).horizon is None and mod.parse([]).horizon == 20
    with pytest.raises(SystemExit):
        mod.parse(["--horizon", "3"])


def test_singles_are_reused_only_from_a_report_of_the_same_settings(tmp_path):
    from jmpc.errors import JmpcError

    mod = _load_script()
    args = mod.parse(["--only", "fig62", "--horizon", "free", "--start", "portfolio", "--seed", "1",
                      "--aggregate", "mean"])
    cfg = dict(mod.MODES["full"])
    single = {f"{g:+g}": {"true_score": 30.0 + g} for g in cfg["goals"]}
    report = {"seed": 1, "start": "portfolio", "horizon": None, "iters": cfg["iters"],
              "trajectories": cfg["trajectories"], "fig62": {"goals": list(cfg["goals"]), "single": single}}
    good = tmp_path / "good.json"
    good.write_text(json.dumps(report))
    assert mod._singles(str(good), args, cfg)["fig62"]["single"] == single
    for key, value in (("seed", 0), ("start", "sobol"), ("horizon", 20), ("iters", 20)):
        bad = tmp_path / f"bad_{key}.json"
        bad.write_text(json.dumps({**report, key: value}))
        with pytest.raises(JmpcError, match=f"{key} {value!r}"):
            mod._singles(str(bad), args, cfg)
    fewer = tmp_path / "fewer_goals.json"
    fewer.write_text(json.dumps({**report, "fig62": {"goals": [-6.0, 6.0], "single": single}}))
    with pytest.raises(JmpcError, match="goals"):
        mod._singles(str(fewer), args, cfg)
    with pytest.raises(JmpcError, match="cannot read"):
        mod._singles(str(tmp_path / "missing.json"), args, cfg)


def test_a_bad_aggregate_or_singles_file_is_one_line_and_a_nonzero_exit(tmp_path):
    for extra in (["--aggregate", "bogus"], ["--singles", str(tmp_path / "missing.json")]):
        p = subprocess.run([sys.executable, SCRIPT, "--only", "fig62", "--out", str(tmp_path), *extra],
                           capture_output=True, text=True, timeout=300, cwd=ROOT,
                           env=dict(os.environ, PYTHONHASHSEED="0"))
        assert p.returncode != 0
        assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert ("aggregate" if extra[0] == "--aggregate" else "--singles") in p.stderr


def _saved_padded_controller(directory):
    """(benchmark, its first two tasks, padded pipeline, model params, stats): an ARX + iLQR controller
    tuned at horizon 7 of a padded 12, saved to ``directory`` as the tuner saves its incumbent."""
    import jax

    from jmpc import benchmarks
    from jmpc.tasks import task_to_dict
    from jmpc.tune import build_pipeline, config_space, key_schedule
    from jmpc.tune._store import save_controller, save_pytree

    bm = benchmarks.get("cartpole-multitask")
    tasks = list(bm.tasks)[:2]
    config = dict(config_space(bm.system, ["arx"], ["quad"], ["ilqr"]).get_default_configuration())
    config.update({"ilqr:horizon": 7, "ilqr:horizon_max": 12, "quad:qdiagvals1": 50.0, "quad:qdiagvals3": 5.0})
    data = bm.generate(jax.random.key(3), 20, 60)
    pipe = build_pipeline(config, bm.system)
    mp = pipe.model.fit(data, key_schedule(0).fit)
    stats = data.statistics()
    d = save_controller(str(directory), config, bm.system, [task_to_dict(t) for t in tasks], mp, 0)
    save_pytree(os.path.join(d, "stats.npz"), list(stats))
    return bm, tasks, pipe, mp, stats


@pytest.mark.slow   # 25 s on a loaded 2-core box (issue 15: the default tier's ~10 minutes; CI runs it)
def test_the_saved_controller_is_scored_at_its_tuned_horizon_not_the_padded_maximum(tmp_path):
    """Fig. 6.2's per-goal table scores the saved controller. Its params are the deployed
    (unpadded) controller's: they hold no traced horizon, so the padded pipeline's controller
    would plan over ``horizon_max`` with them (the bug before session 31)."""
    import jax
    import jax.numpy as jnp

    mod = _load_script()
    bm, tasks, pipe, mp, stats = _saved_padded_controller(tmp_path)
    deployed, saved = mod.saved_params(str(tmp_path), tasks)
    assert "horizon" not in saved.solver                  # the deployed controller's own, unpadded params
    tuned = jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]),
                                   *[pipe.params(mp, t, stats) for t in tasks])
    x0 = jnp.asarray(tasks[0].init_states[0])

    def first(ctrl, cps):   # the first MPC control from x0, task 0's params
        cp = jax.tree_util.tree_map(lambda a: a[0], cps)
        return np.asarray(ctrl.step(ctrl.init(x0, cp, jax.random.key(0)), x0, cp)[0])

    u_tuned, u_deployed = first(pipe.controller, tuned), first(deployed.controller, saved)
    u_padded_max = first(pipe.controller, saved)          # what the old code ran: horizon 12, not 7
    np.testing.assert_allclose(u_deployed, u_tuned, rtol=1e-4, atol=1e-4)
    assert np.max(np.abs(u_padded_max - u_tuned)) > 1e-3


@pytest.mark.slow   # three closed-loop programs and a float64 child process (about 20 s)
def test_rounding_script_scores_a_saved_controller_four_ways(tmp_path):
    _saved_padded_controller(tmp_path / "run")
    out = tmp_path / "rounding.md"
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "closed_loop_rounding.py"), str(tmp_path / "run"),
                        "--draws", "2", "--out", str(out)], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    rep = json.loads(out.with_suffix(".json").read_text())
    (d,) = rep["dirs"]
    assert len(d["tasks"]) == 2
    for k in ("per_task", "batched", "float64"):
        assert len(d[k]) == 2 and all(0 <= v <= 201 for v in d[k]), k
    assert [len(v) for v in d["perturbed"]] == [2, 2]
    # the batched call and the one-task call run one controller on one plant: the same J here
    # (a short, non-chaotic ARX tracking loop), and the page tabulates every variant
    assert d["batched"] == d["per_task"]
    assert "| range of all |" in out.read_text()
