"""``jmpc report``: the k-step prediction heatmap, hyperparameter importance and the command."""
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc.cli import main
from jmpc.data import Dataset
from jmpc.sysid import arx, known
from jmpc.sysid.metrics import kstep_rmse_grid


@pytest.fixture(autouse=True)
def _no_reexec(monkeypatch):
    monkeypatch.setenv("JMPC_NO_REEXEC", "1")


A_TRUE = np.array([[1.0, 0.05], [-0.4, 0.97]])
B_TRUE = np.array([[0.0], [0.05]])
A_MODEL = np.array([[1.0, 0.052], [-0.38, 0.95]])    # a slightly wrong linear model
B_MODEL = np.array([[0.001], [0.06]])


def _linear_data(N=5, T=12, seed=0, noise=0.0):
    """Trajectories of x' = A x + B u (+ noise) with varying lengths (padding as Dataset documents)."""
    rng = np.random.default_rng(seed)
    lengths = np.array([T, T - 3, 5, T - 1, 2][:N])
    x = np.zeros((N, T + 1, 2))
    u = np.zeros((N, T, 1))
    for i in range(N):
        x[i, 0] = rng.normal(size=2)
        for t in range(T):
            if t < lengths[i]:
                u[i, t] = rng.normal()
                x[i, t + 1] = A_TRUE @ x[i, t] + B_TRUE @ u[i, t] + noise * rng.normal(size=2)
            else:
                x[i, t + 1] = x[i, t]
    return Dataset(x, u, lengths)


def _reference_grid(predict, data, K):
    """Plain loops: cell (k-1, s) = RMSE over trajectories with s + k <= L of the k-th prediction from s."""
    N, T = data.u.shape[:2]
    out = np.full((K, T), np.nan)
    for k in range(1, K + 1):
        for s in range(T):
            errs = [predict(i, s, k) - data.x[i, s + k] for i in range(N) if s + k <= data.lengths[i]]
            if errs:
                out[k - 1, s] = np.sqrt(np.mean(np.square(errs)))
    return out


def test_kstep_grid_linear_model_equals_numpy_loop():
    data, K = _linear_data(), 4
    model = known(lambda p, x, u: p[0] @ x + p[1] @ u, None)
    params = (jnp.asarray(A_MODEL), jnp.asarray(B_MODEL))

    def predict(i, s, k):
        x = data.x[i, s]
        for j in range(k):
            x = A_MODEL @ x + B_MODEL @ data.u[i, s + j]
        return x

    E = np.asarray(kstep_rmse_grid(model, params, data, K))
    ref = _reference_grid(predict, data, K)
    assert E.shape == (K, data.horizon)
    np.testing.assert_array_equal(np.isnan(E), np.isnan(ref))
    np.testing.assert_allclose(E, ref, rtol=1e-12, atol=1e-14)
    # the longest trajectory has length 12: nothing starts at s with s + k > 12
    assert np.isnan(E[3, 9:]).all() and np.isfinite(E[3, :9]).all() and np.isfinite(E[0]).all()
    assert (E[:, :5] > 0).all()      # the model is wrong: nonzero errors, growing with k on average
    assert np.nanmean(E[3]) > np.nanmean(E[0])


def test_kstep_grid_exact_model_is_zero():
    data = _linear_data()
    model = known(lambda p, x, u: p[0] @ x + p[1] @ u, None)
    E = np.asarray(kstep_rmse_grid(model, (jnp.asarray(A_TRUE), jnp.asarray(B_TRUE)), data, 3))
    np.testing.assert_allclose(E[np.isfinite(E)], 0.0, atol=1e-12)


def test_kstep_grid_arx_equals_stepwise_loop():
    """A non-Markov model (ARX window): the grid equals the model's own functions called one step at a time."""
    data, K = _linear_data(noise=0.05), 3
    m = arx(history=2)
    p = m.fit(data, jax.random.key(0))

    def predict(i, s, k):
        z = m.init(p, jnp.asarray(data.x[i, 0]))
        for t in range(s):
            z = m.update(p, z, jnp.asarray(data.u[i, t]), jnp.asarray(data.x[i, t + 1]))
        for j in range(k):
            z = m.step(p, z, jnp.asarray(data.u[i, s + j]))
        return np.asarray(m.observe(p, z))

    E = np.asarray(kstep_rmse_grid(m, p, data, K))
    ref = _reference_grid(predict, data, K)
    np.testing.assert_array_equal(np.isnan(E), np.isnan(ref))
    np.testing.assert_allclose(E, ref, rtol=1e-9, atol=1e-12)
    assert np.nanmin(E) > 1e-3     # noisy data: the fitted ARX predicts with error


def _synthetic_history(n=60, seed=0):
    """Trials where only ``opt:lr`` matters (cost = (log10 lr + 2)^2 + small noise); the others are
    random: a float, a 10-level int, a 3-level categorical, a conditional float and a constant."""
    rng = np.random.default_rng(seed)
    recs = []
    for i in range(n):
        lr = 10 ** rng.uniform(-5, 1)
        cfg = {"opt:lr": lr, "opt:decay": rng.uniform(0, 1), "model:size": int(rng.integers(1, 11)),
               "model:act": str(rng.choice(["tanh", "relu", "elu"])), "opt:max": 100}
        if rng.uniform() < 0.5:
            cfg["opt:momentum"] = rng.uniform(0, 1)
        cost = (np.log10(lr) + 2) ** 2 + 0.3 * rng.normal()
        recs.append({"index": i, "status": "success", "cost": cost, "score": cost, "config": cfg})
    return recs


def test_importance_ranks_the_one_that_matters_first():
    from jmpc.plots import hyperparameter_importance

    for seed in range(3):
        imp = hyperparameter_importance(_synthetic_history(seed=seed))
        names = [n for n, _ in imp]
        assert names[0] == "opt:lr", imp
        assert "opt:max" not in names                      # constant: left out
        assert imp[0][1] > 0.5 and all(v < 0.15 for _, v in imp[1:]), imp
        assert all(0.0 <= v <= 1.0 for _, v in imp)


def test_importance_categorical_and_failed_trials():
    """A categorical that decides the cost ranks first; crash costs (failed trials) count by rank."""
    from jmpc.plots import hyperparameter_importance

    rng = np.random.default_rng(1)
    recs = []
    for i in range(40):
        cls = ["a", "b"][i % 2]
        cfg = {"model": cls, "x": rng.uniform(), f"{cls}:y": rng.uniform()}
        cost = 1e6 if cls == "b" else rng.uniform()
        recs.append({"index": i, "status": "crashed" if cls == "b" else "success", "cost": cost, "config": cfg})
    imp = dict(hyperparameter_importance(recs))
    assert max(imp, key=imp.get) in ("model", "a:y", "b:y")   # conditional ones carry the class effect
    assert imp["model"] > 0.8 and imp["x"] < imp["model"] / 3   # ranks: 20 tied crashes above 20 spread successes
    assert hyperparameter_importance(recs[:2]) == []           # too few trials


PNGS = ("tuning_curve.png", "importance.png", "trajectory.png", "kstep_heatmap.png")


@pytest.mark.slow
def test_report_on_a_tiny_tuning_run(tmp_path, capsys):   # absl vs SMAC logging: tests/conftest.py
    """`jmpc tune` (2 trials, ARX + LQR, ARX surrogate, 10 trajectories of 30 steps), then `jmpc report`
    into the run directory (data rebuilt from run.json) and into another one with --data FILE.
    28 s here on a quiet moment, 44 s under load: a tuner run, marked slow like the others."""
    from jmpc import benchmarks
    from jmpc.data import save_npz

    t0 = time.perf_counter()
    run = str(tmp_path / "run")
    assert main(["tune", "--benchmark", "pendulum", "--model", "arx", "--optimizer", "lqr", "--objective", "quad",
                 "--surrogate", "arx", "--fix", "arx:history=2", "--iters", "2", "--trajectories", "10",
                 "--length", "30", "--inprocess", "--json", "--out", run]) == 0
    capsys.readouterr()
    for p in PNGS:                       # the tuner's own plots go, so that report must write them
        if os.path.exists(os.path.join(run, p)):
            os.remove(os.path.join(run, p))
    assert main(["report", run]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 5 and all(line.startswith("wrote ") for line in lines), lines
    for p in PNGS:
        assert os.path.getsize(os.path.join(run, p)) > 1000, p
    assert "held-out split (5 trajectories)" in lines[-1]      # holdout 0.5 of the 10 regenerated
    imp = json.load(open(os.path.join(run, "importance.json")))
    assert imp["trials"] == 2 and isinstance(imp["importance"], dict)

    data = str(tmp_path / "d.npz")
    save_npz(data, benchmarks.get("pendulum").generate(jax.random.key(7), 3, 12))
    other = str(tmp_path / "elsewhere")
    assert main(["report", run, "--out", other, "--data", data, "--horizon", "5"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 5 and "horizons 1..5 x 12 start steps on d.npz" in lines[-1], lines
    for p in PNGS:
        assert os.path.getsize(os.path.join(other, p)) > 1000, p
    assert not os.path.exists(os.path.join(run, "controller", "trajectory.png"))
    assert time.perf_counter() - t0 < 120


def test_report_on_a_history_alone(tmp_path, capsys):
    """A run directory with a trial history only (no controller, model or data): the tuning curve and
    the importance are written, the other plots skipped with one warning each, exit 0."""
    d = tmp_path / "run"
    d.mkdir()
    with open(d / "history.jsonl", "w") as fh:
        for r in _synthetic_history(n=30):
            fh.write(json.dumps({**r, "phase": "sysid", "true_score": None, "band": None}) + "\n")
    assert main(["report", str(d), "--out", str(tmp_path / "o")]) == 0
    out, err = capsys.readouterr()
    assert [line.split(":")[0] for line in out.strip().splitlines()] == [
        f"wrote {tmp_path / 'o' / f}" for f in ("tuning_curve.png", "importance.json", "importance.png")]
    assert "most important: opt:lr" in out
    assert len(err.strip().splitlines()) == 2 and "trajectory plot skipped" in err and "heatmap skipped" in err
    for f in ("tuning_curve.png", "importance.png"):
        assert os.path.getsize(tmp_path / "o" / f) > 1000
    assert json.load(open(tmp_path / "o" / "importance.json"))["importance"]["opt:lr"] > 0.5


@pytest.mark.parametrize("make, extra, needle", [
    (None, [], "directory not found"),
    ("empty", [], "is not a tuning run"),
    ("garbage", [], "is not a tuning run"),
    ("run", ["--data", "nosuch.npz"], "data file not found"),
    ("run", ["--horizon", "0"], "--horizon must be positive"),
    ("run", ["--benchmark", "nosuch"], "unknown benchmark"),
])
def test_report_bad_input_is_one_line_exit_2(make, extra, needle, tmp_path, capsys):
    d = tmp_path / "d"
    if make is not None:
        d.mkdir()
    if make == "garbage":
        (d / "history.jsonl").write_text("not json\n")
    if make == "run":    # a history that parses, as a tuning run leaves it
        (d / "history.jsonl").write_text(json.dumps({"index": 0, "phase": "sysid", "status": "success", "cost": 1.0,
                                                    "score": 1.0, "config": {"model": "arx"}}) + "\n")
    rc = main(["report", str(d), *extra])
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.slow   # a 2-trial demo (one worker process, one MLP + iLQR compile), about 40-60 s
def test_report_on_the_demos_output_writes_every_plot(tmp_path, capsys, monkeypatch):
    """`jmpc demo` records its data recipe (data.json), so `jmpc report` on its output rebuilds the
    held-out split for the k-step heatmap and plots the trajectory on the true plant, with no flags
    (issue 15: `jmpc report` on the demo's output writes its PNGs)."""
    monkeypatch.setenv("JMPC_NO_REEXEC", "1")
    out = str(tmp_path / "demo")
    assert main(["demo", "--iters", "2", "--trajectories", "10", "--out", out]) == 0
    assert "jmpc report " + out in capsys.readouterr().out
    for p in PNGS:
        if os.path.exists(os.path.join(out, p)):
            os.remove(os.path.join(out, p))
    assert main(["report", out]) == 0
    out_lines, err = capsys.readouterr()
    lines = out_lines.strip().splitlines()
    assert len(lines) == 5 and all(line.startswith("wrote ") for line in lines), (lines, err)
    assert "on the true plant" in lines[3] and "held-out split (5 trajectories)" in lines[4], lines
    for p in PNGS:
        assert os.path.getsize(os.path.join(out, p)) > 1000, p
