"""Fault handling that holds on every backend: a trial past --trial-timeout (or hung at 0 % CPU)
costs that trial and every following healthy trial succeeds; Dask builds one evaluator per worker
(one compile per structure), joins an external scheduler, and counts deadlines from a job's start;
in-process evaluation refuses a time limit it cannot enforce."""
import json
import os
import subprocess
import sys
import time

import jax
import pytest

import tune_toys as T
from jmpc.cli import main
from jmpc.errors import JmpcError
from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace

HERE = os.path.dirname(os.path.abspath(__file__))
HEALTHY = {"model": "toylin", "objective": "toyfault", "optimizer": "toygreedy", "toylin:ridge": 1e-3,
           "toyfault:q1": 10.0, "toyfault:q2": 1.0, "toyfault:r": 0.1, "toygreedy:candidates": 7,
           "toygreedy:scale": 1.0, "toyfault:fault": "none"}


def _tuner(execution, initial, out=None):
    return AutoMPC(T.SYSTEM, T.TASK, T.dataset(jax.random.key(0)),
                   space=SearchSpace(["toylin"], ["toyfault"], ["toygreedy"], initial=initial),
                   scoring=Scoring("toylin"), plant=T.PLANT, execution=execution, out=out)


def _variants(n, **over):
    """n healthy configurations, all different from HEALTHY (SMAC drops a repeated initial
    configuration and samples one of its own instead, which may carry a fault)."""
    return [dict(HEALTHY, **{"toyfault:q1": 11.0 + i}, **over) for i in range(n)]


def test_inprocess_refuses_a_time_limit(tmp_path, capsys, monkeypatch):
    with pytest.raises(JmpcError, match="cannot honour --trial-timeout"):
        _tuner(Execution("inprocess", trial_timeout=5.0), [])
    monkeypatch.setenv("JMPC_NO_REEXEC", "1")
    rc = main(["tune", "--benchmark", "toy-di", "--import", "tune_toys", "--inprocess", "--trial-timeout", "5",
               "--iters", "2", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "cannot honour --trial-timeout" in err and len(err.strip().splitlines()) == 1


def test_a_benchmark_registered_by_an_imported_module_is_found_in_a_fresh_process(tmp_path):
    """--import runs before --benchmark is looked up (in-process above, tune_toys is already
    imported by this test module, so only a fresh interpreter catches the order)."""
    env = dict(os.environ, PYTHONPATH=HERE + os.pathsep + os.environ.get("PYTHONPATH", ""), JMPC_NO_REEXEC="1")
    r = subprocess.run([sys.executable, "-m", "jmpc", "tune", "--benchmark", "toy-di", "--import", "tune_toys",
                        "--inprocess", "--trial-timeout", "5", "--iters", "2", "--out", str(tmp_path / "o")],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "cannot honour --trial-timeout" in r.stderr, r.stderr[-2000:]


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_process_watchdog_turns_a_hang_into_a_failed_trial(tmp_path):
    """A trial stuck at 0 % CPU (the jaxlib LAPACK deadlock looks like this; here: a sleep) with no
    time limit set is killed by the stall watchdog; the run goes on."""
    initial = [HEALTHY, dict(HEALTHY, **{"toyfault:fault": "sleep"}), *_variants(1)]
    ex = Execution("process", imports=["tune_toys"], stall_timeout=6.0)
    hist = _tuner(ex, initial, str(tmp_path)).tune(3).history
    assert [r["config"] for r in hist] == initial
    assert [r["status"] for r in hist] == ["success", "hung", "success"]
    assert "no CPU progress" in hist[1]["message"] and hist[1]["cost"] == T.TASK.steps + 2


def _dask_timeout_run(workers, tmp_path, scheduler=None):
    timeout = 25.0        # above a fresh worker's first compile on 2 shared cores
    initial = [HEALTHY, dict(HEALTHY, **{"toyfault:fault": "sleep"}), *_variants(3)]
    ex = Execution("dask", workers=workers, scheduler=scheduler, trial_timeout=timeout, imports=["tune_toys"],
                   sys_path=[HERE])
    t0 = time.monotonic()
    hist = _tuner(ex, initial, str(tmp_path)).tune(5).history
    assert [r["config"] for r in hist] == initial
    assert [r["status"] for r in hist] == ["success", "timeout", "success", "success", "success"], \
        [(r["status"], r["message"]) for r in hist]
    assert timeout <= hist[1]["seconds"] < timeout + 15 and time.monotonic() - t0 < 240
    assert "time limit" in hist[1]["message"]
    return hist


@pytest.mark.slow   # ~1 min each: cluster start, a 25 s timeout, a worker restart
@pytest.mark.parametrize("workers", [1, 2])
def test_dask_timeout_then_healthy_trials_succeed(workers, tmp_path):
    pytest.importorskip("distributed")
    _dask_timeout_run(workers, tmp_path)


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_dask_compiles_once_per_structure_per_worker(tmp_path):
    pytest.importorskip("distributed")
    ex = Execution("dask", workers=2, imports=["tune_toys"], sys_path=[HERE])
    hist = _tuner(ex, _variants(6)).tune(6).history
    assert all(r["status"] == "success" for r in hist)
    # numbers differ, the structure does not: at most one compile on each of the two workers
    assert 1 <= sum(r["compiles"] for r in hist) <= 2, [r["compiles"] for r in hist]


@pytest.fixture
def external_cluster(tmp_path):
    """`dask scheduler` + one `dask worker`, started as a user would, joined with --scheduler."""
    sched_file = str(tmp_path / "scheduler.json")
    env = dict(os.environ, PYTHONPATH=HERE + os.pathsep + os.environ.get("PYTHONPATH", ""))
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    procs = [subprocess.Popen([dask, "scheduler", "--scheduler-file", sched_file, "--no-dashboard", "--port", "0"],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    t0 = time.monotonic()
    while not os.path.exists(sched_file) and time.monotonic() - t0 < 60:
        time.sleep(0.2)
    procs.append(subprocess.Popen([dask, "worker", "--scheduler-file", sched_file, "--nthreads", "1",
                                   "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    time.sleep(1.0)
    try:
        yield json.load(open(sched_file))["address"]
    finally:
        for p in procs[::-1]:
            p.terminate()
            p.wait(30)


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_external_scheduler_is_joined_from_the_cli(external_cluster, tmp_path):
    pytest.importorskip("distributed")
    env = dict(os.environ, PYTHONPATH=HERE + os.pathsep + os.environ.get("PYTHONPATH", ""), JAX_ENABLE_X64="1")
    out = str(tmp_path / "run")
    r = subprocess.run([sys.executable, "-m", "jmpc", "tune", "--benchmark", "toy-di", "--import", "tune_toys",
                        "--model", "toylin", "--objective", "toyquad", "--optimizer", "toygreedy", "--surrogate",
                        "toylin", "--trajectories", "20", "--length", "30", "--scheduler", external_cluster,
                        "--iters", "3", "--out", out, "--json"], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["iterations"] == 3 and 0 < summary["trials_per_second"] <= 3 / 0.1
    hist = [json.loads(l) for l in open(os.path.join(out, "history.jsonl"))]
    assert [h["status"] for h in hist] == ["success"] * 3
    # one worker: one compile per structure (the grid size is the toy optimizer's static hyperparameter)
    structures = len({h["config"]["toygreedy:candidates"] for h in hist})
    assert sum(h["compiles"] for h in hist) == structures == summary["programs_compiled"]


@pytest.mark.slow   # ~25 s each (two worker starts; session 10)
@pytest.mark.parametrize("cache", ["on", "off"])
def test_a_replaced_worker_loads_the_programs_its_predecessor_compiled(cache, tmp_path, monkeypatch):
    """A worker killed by a crash is replaced by a fresh process; with the pool's persistent
    compilation cache (the default) the replacement loads the structure instead of compiling it."""
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")   # the toy compiles in ms
    monkeypatch.setenv("JMPC_COMPILE_CACHE", "1" if cache == "on" else "0")
    initial = [HEALTHY, dict(HEALTHY, **{"toyfault:fault": "abort"}), *_variants(1)]
    hist = _tuner(Execution("process", imports=["tune_toys"], sys_path=[HERE]), initial, str(tmp_path)).tune(3).history
    assert [r["status"] for r in hist] == ["success", "crashed", "success"]
    assert (hist[0]["compiles"], hist[0]["loaded"]) == (1, 0)
    # the same structure in the replacement worker: loaded from the cache, or compiled again
    assert (hist[2]["compiles"], hist[2]["loaded"]) == ((0, 1) if cache == "on" else (1, 0))
    assert hist[2]["score"] is not None
