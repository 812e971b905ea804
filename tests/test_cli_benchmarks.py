"""A new user's first tries on every built-in benchmark, through the command line.

``jmpc control --model true`` swings cart-pole and pendulum up with every optimizer that can
(J <= 40 of 201); ``jmpc tune`` runs on pendulum, cart-pole and its multi-task set through the default (process)
backend, is killed mid-run (SIGKILL) and resumed to the full count. The half-cheetah's first
tries are in ``test_cli_halfcheetah.py`` (a file of their own, so the two CI workers share the slow
tier's longest tests); its ``jmpc tune`` from the CLI is ``tests/benchmarks/test_halfcheetah_script.py``.
"""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from jmpc.cli import main


@pytest.fixture(autouse=True)
def _no_reexec(monkeypatch):
    monkeypatch.setenv("JMPC_NO_REEXEC", "1")


def _control(capsys, *argv):
    rc = main(["control", *argv, "--json"])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("optimizer,benchmark", [
    (o, b) for o in ("ilqr", "mppi") for b in ("cartpole", "pendulum")] + [
    # direct transcription's closed loop is execution-heavy: 46 s for cart-pole and 34 s for the
    # pendulum in the default tier's -O0 build (Makefile; the pendulum on a loaded box, 2026-12-25),
    # so both run in the slow tier (issue 15: the default tier's ~10 minutes; CI runs both tiers)
    pytest.param("dt", "cartpole", marks=pytest.mark.slow), pytest.param("dt", "pendulum", marks=pytest.mark.slow)])
def test_control_true_model_swings_up(benchmark, optimizer, capsys):
    rc, out, err = _control(capsys, "--benchmark", benchmark, "--optimizer", optimizer)
    assert rc == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    assert res["finite"] and res["score"] <= 40, res


@pytest.mark.parametrize("benchmark", ["cartpole", "pendulum"])
def test_control_lqr_runs_and_qp_refuses_a_nonlinear_model(benchmark, capsys):
    rc, out, err = _control(capsys, "--benchmark", benchmark, "--optimizer", "lqr")
    assert rc == 0, err
    assert json.loads(out.strip().splitlines()[-1])["finite"]
    rc, out, err = _control(capsys, "--benchmark", benchmark, "--optimizer", "qp")
    assert rc == 2 and "needs a linear model" in err and len(err.strip().splitlines()) == 1


def _toy_control(*argv):
    """``jmpc control`` in a fresh interpreter on a benchmark that a user's module registers."""
    here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "tune")
    env = dict(os.environ, PYTHONPATH=here + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "jmpc", "control", "--import", "tune_toys", "--optimizer",
                           "toygreedy", *argv, "--json"], env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
def test_control_uses_the_benchmarks_own_objective_and_names_a_wrong_one():
    """--objective auto takes ``Benchmark.objectives`` (half-cheetah: cheetah), else quad; the
    benchmark may come from an --import module; an unknown objective is a one-line error."""
    r = _toy_control("--benchmark", "toy-di-own")
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["objective"] == "toyquad" and res["finite"] and "toyquad:q1" in res["config"], res
    r = _toy_control("--benchmark", "toy-di")
    assert r.returncode == 0 and json.loads(r.stdout.strip().splitlines()[-1])["objective"] == "quad", r.stderr
    r = _toy_control("--benchmark", "toy-di-own", "--objective", "nope")
    assert r.returncode == 2 and "unknown objective 'nope'" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def _history(out):
    path = os.path.join(out, "history.jsonl")
    return [json.loads(l) for l in open(path)] if os.path.exists(path) else []


def kill_and_resume(benchmark, tmp_path, iters=3, extra=(), first_timeout=600):
    """Start ``jmpc tune``, SIGKILL it once a trial is recorded, resume it; returns the final JSON."""
    out = str(tmp_path / benchmark)
    env = {k: v for k, v in os.environ.items() if k not in ("JMPC_NO_REEXEC", "XLA_FLAGS")}
    args = [sys.executable, "-m", "jmpc", "tune", "--benchmark", benchmark, "--model", "mlp", "--objective", "quad",
            "--optimizer", "ilqr", "--fix", "mlp:hiddensize1=32", "--fix", "mlp:hiddensize2=32",
            "--fix", "mlp:numhiddenlayers=2", "--fix", "ilqr:horizon=10", "--iters", str(iters),
            "--out", out, "--json", *extra]
    p = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    while time.monotonic() - t0 < first_timeout and p.poll() is None and not _history(out):
        time.sleep(0.05)
    assert p.poll() is None, f"the run ended before it could be killed: {p.stderr.read().decode()[-2000:]}"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    before = len(_history(out))
    assert 1 <= before < iters
    r = subprocess.run([sys.executable, "-m", "jmpc", "tune", "--out", out, "--resume", "--json"], env=env,
                       capture_output=True, text=True, timeout=first_timeout)
    assert r.returncode == 0, r.stderr[-3000:]
    final = json.loads(r.stdout.strip().splitlines()[-1])
    hist = _history(out)
    assert final["iterations"] == iters and sorted(h["index"] for h in hist) == list(range(iters))
    assert all(h["status"] in ("success", "nonfinite") for h in hist), [(h["status"], h["message"]) for h in hist]
    assert final["true_score"] is not None
    for f in ("controller/controller.json", "tuning_curve.png", "trajectory.png"):
        assert os.path.getsize(os.path.join(out, f)) > 0
    return final


# all slow (CI runs them: .ci/run); the toy kill/resume of tests/tune/test_tune_resume.py stays in the default run
@pytest.mark.parametrize("benchmark", [pytest.param("cartpole", marks=pytest.mark.slow),
                                       pytest.param("pendulum", marks=pytest.mark.slow),
                                       pytest.param("cartpole-multitask", marks=pytest.mark.slow)])
def test_tune_every_benchmark_killed_and_resumed(benchmark, tmp_path):   # ~1 min each on 2 cores
    kill_and_resume(benchmark, tmp_path, extra=("--trajectories", "16", "--length", "60"))
