"""Kill-and-resume: a CLI tuning run killed with SIGKILL mid-run and restarted with --resume ends
with exactly N unique trials, none repeated, and the same trials an uninterrupted run makes."""
import json
import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

import tune_toys as T
from jmpc.data import save_npz
from jmpc.tasks import task_to_dict

HERE = os.path.dirname(os.path.abspath(__file__))
N = 6


def _cli(args, env):
    return [sys.executable, "-m", "jmpc", "tune", *args], env


def _toy_run(tmp_path, iters):
    """A toy problem's data and task files, and ``jmpc tune`` arguments for it (in-process, seed 3,
    ``--out tmp_path/run``): (args, env, out)."""
    ds = T.dataset(jax.random.key(0))
    data, task = str(tmp_path / "d.npz"), str(tmp_path / "task.json")
    save_npz(data, ds)
    json.dump(task_to_dict(T.TASK), open(task, "w"))
    out = str(tmp_path / "run")
    env = dict(os.environ, PYTHONPATH=HERE + os.pathsep + os.environ.get("PYTHONPATH", ""), JAX_ENABLE_X64="1")
    args = ["--data", data, "--task", task, "--import", "tune_toys", "--model", "toylin", "--objective", "toyquad",
            "--optimizer", "toygreedy", "--surrogate", "toylin", "--inprocess", "--iters", str(iters), "--seed", "3",
            "--out", out]
    return args, env, out


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_sigkill_then_resume(tmp_path):
    args, env, out = _toy_run(tmp_path, N)
    args = args + ["--json"]
    p = subprocess.Popen([sys.executable, "-m", "jmpc", "tune", *args], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    hist = os.path.join(out, "history.jsonl")
    t0 = time.time()
    while time.time() - t0 < 120:
        if os.path.exists(hist) and sum(1 for _ in open(hist)) >= 3:
            break
        if p.poll() is not None:
            break
        time.sleep(0.05)
    assert p.poll() is None, "the run ended before it could be killed"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    n_before = sum(1 for _ in open(hist))
    assert 3 <= n_before < N
    r = subprocess.run([sys.executable, "-m", "jmpc", "tune", "--out", out, "--resume", "--json"], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    final = json.loads(r.stdout.strip().splitlines()[-1])
    assert final["iterations"] == N and final["true_score"] is None
    recs = [json.loads(l) for l in open(hist)]
    assert sorted(x["index"] for x in recs) == list(range(N))          # N unique trials, none repeated
    keys = {json.dumps(x["config"], sort_keys=True) for x in recs}
    assert len(keys) == N
    # the same trials as an uninterrupted run with the same seed
    ref_out = str(tmp_path / "ref")
    r2 = subprocess.run([sys.executable, "-m", "jmpc", "tune", *[ref_out if a == out else a for a in args]], env=env,
                        capture_output=True, text=True, timeout=300)
    assert r2.returncode == 0, r2.stderr[-2000:]
    ref = sorted((json.loads(l) for l in open(os.path.join(ref_out, "history.jsonl"))), key=lambda x: x["index"])
    got = sorted(recs, key=lambda x: x["index"])
    assert [x["config"] for x in got] == [x["config"] for x in ref]
    np.testing.assert_allclose([x["cost"] for x in got], [x["cost"] for x in ref], rtol=1e-9)
    assert final["best_config"] == json.loads(r2.stdout.strip().splitlines()[-1])["best_config"]


@pytest.mark.slow   # 38 s (two tuner subprocesses); CI's slow tier runs it
def test_resume_survives_a_truncated_incumbent_model(tmp_path):
    """A run killed while an older jmpc was writing ``end-to-end_incumbent_model.npz`` left a file cut
    short (CI, cartpole-multitask); the resume must warn, refit the incumbent and finish."""
    ds = T.dataset(jax.random.key(0))
    data, task = str(tmp_path / "d.npz"), str(tmp_path / "task.json")
    save_npz(data, ds)
    json.dump(task_to_dict(T.TASK), open(task, "w"))
    out = str(tmp_path / "run")
    env = dict(os.environ, PYTHONPATH=HERE + os.pathsep + os.environ.get("PYTHONPATH", ""), JAX_ENABLE_X64="1")
    args = ["--data", data, "--task", task, "--import", "tune_toys", "--model", "toylin", "--objective", "toyquad",
            "--optimizer", "toygreedy", "--surrogate", "toylin", "--inprocess", "--iters", "3", "--seed", "3",
            "--out", out, "--json"]
    r = subprocess.run([sys.executable, "-m", "jmpc", "tune", *args], env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    first = json.loads(r.stdout.strip().splitlines()[-1])
    model = [f for f in os.listdir(out) if f.endswith("incumbent_model.npz")]
    assert model, os.listdir(out)
    with open(os.path.join(out, model[0]), "r+b") as fh:
        fh.truncate(0)
    r = subprocess.run([sys.executable, "-m", "jmpc", "tune", "--out", out, "--resume", "--json"], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "unreadable" in r.stderr
    final = json.loads(r.stdout.strip().splitlines()[-1])
    assert final["iterations"] == 3 and final["best_config"] == first["best_config"]
    assert os.path.getsize(os.path.join(out, "controller", "model_params.npz")) > 0


@pytest.mark.slow   # two toy CLI runs (about 20 s)
def test_resume_with_a_larger_iters_extends_the_run(tmp_path):
    """``--resume --iters M`` on a finished N-trial run: M trials, the first N kept as they were, and
    run.json records the new budget (a later plain --resume keeps it)."""
    ds = T.dataset(jax.random.key(0))
    data, task = str(tmp_path / "d.npz"), str(tmp_path / "task.json")
    save_npz(data, ds)
    json.dump(task_to_dict(T.TASK), open(task, "w"))
    out = str(tmp_path / "run")
    env = dict(os.environ, PYTHONPATH=HERE + os.pathsep + os.environ.get("PYTHONPATH", ""), JAX_ENABLE_X64="1",
               PYTHONHASHSEED="0")
    args = ["--data", data, "--task", task, "--import", "tune_toys", "--model", "toylin", "--objective", "toyquad",
            "--optimizer", "toygreedy", "--surrogate", "toylin", "--inprocess", "--iters", "3", "--seed", "3",
            "--out", out, "--json"]
    r = subprocess.run([sys.executable, "-m", "jmpc", "tune", *args], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    first = [json.loads(l) for l in open(os.path.join(out, "history.jsonl"))]
    r = subprocess.run([sys.executable, "-m", "jmpc", "tune", "--out", out, "--resume", "--iters", "5", "--json"],
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1])["iterations"] == 5
    recs = [json.loads(l) for l in open(os.path.join(out, "history.jsonl"))]
    assert [x["index"] for x in recs] == list(range(5)) and recs[:3] == first
    assert json.load(open(os.path.join(out, "run.json")))["iters"] == 5


@pytest.mark.slow   # five toy tuning calls, about 30 s on one core
def test_walltime_stops_each_call_after_its_first_new_trial_and_resuming_continues_the_same_run(tmp_path):
    """``Execution(walltime=...)``: past it no new trial starts, but a call always evaluates one.
    With a walltime no trial fits in, each call adds exactly one trial and says it stopped; resuming
    without one finishes the run, and the trials are those of an uninterrupted run."""
    from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace

    ds = T.dataset(jax.random.key(0))
    kw = dict(space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"]), scoring=Scoring("toylin"), seed=3)
    out = str(tmp_path / "stopped")
    for n in (1, 2):
        res = AutoMPC(T.SYSTEM, T.TASK, ds, out=out, **kw,
                      execution=Execution("inprocess", imports=["tune_toys"], walltime=1e-9)).tune(4, resume=n > 1)
        assert res.stopped and res.iterations == n and res.best_config   # the incumbent so far, saved
        assert os.path.exists(os.path.join(out, "controller"))
    done = AutoMPC(T.SYSTEM, T.TASK, ds, out=out, **kw,
                   execution=Execution("inprocess", imports=["tune_toys"])).tune(4, resume=True)
    whole = AutoMPC(T.SYSTEM, T.TASK, ds, out=str(tmp_path / "whole"), **kw,
                    execution=Execution("inprocess", imports=["tune_toys"])).tune(4)
    assert not done.stopped and done.iterations == 4
    assert [(r["config"], r["cost"]) for r in done.history] == [(r["config"], r["cost"]) for r in whole.history]
    with pytest.raises(Exception, match="--walltime must be positive"):
        AutoMPC(T.SYSTEM, T.TASK, ds, **kw, execution=Execution("inprocess", imports=["tune_toys"], walltime=0))


@pytest.mark.slow   # two CLI toy runs, about 25 s on one core
def test_cli_walltime_reports_the_stop_and_a_resume_without_it_finishes(tmp_path):
    """``jmpc tune --walltime S``: exit 0 and a note that the walltime stopped it; the walltime
    belongs to that call, so ``--resume`` without one runs to ``--iters`` (``"stopped_by_walltime":
    false`` in its JSON)."""
    args, env, out = _toy_run(tmp_path, 3)
    r = subprocess.run([sys.executable, "-m", "jmpc", "tune", *args, "--walltime", "1e-9"], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "the walltime ended this call after 1 of 3 trials" in r.stdout and "--resume" in r.stdout
    r = subprocess.run([sys.executable, "-m", "jmpc", "tune", "--out", out, "--resume", "--json"], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    final = json.loads(r.stdout.strip().splitlines()[-1])
    assert final["iterations"] == 3 and final["stopped_by_walltime"] is False
