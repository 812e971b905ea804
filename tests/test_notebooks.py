"""The notebooks run headless end to end (small budget) and produce what their last cells promise."""
import json
import os
import pathlib
import sys
import time

import numpy as np
import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"


def _kernel_spec_dir(tmp_path):
    """A private ``python3`` kernelspec that launches *this* interpreter (the test's venv)."""
    d = tmp_path / "jupyter" / "kernels" / "python3"
    d.mkdir(parents=True)
    spec = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            "display_name": "Python 3 (test)", "language": "python"}
    (d / "kernel.json").write_text(json.dumps(spec))
    return tmp_path / "jupyter"


def _run(name, tmp_path, monkeypatch, timeout=300):
    out = tmp_path / "out"
    monkeypatch.setenv("JMPC_NB_SMALL", "1")
    monkeypatch.setenv("JMPC_NB_OUT", str(out))
    monkeypatch.setenv("JUPYTER_PATH", str(_kernel_spec_dir(tmp_path)))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    t0 = time.perf_counter()
    client.execute()      # raises CellExecutionError on the first failing cell
    return nb, out, time.perf_counter() - t0


def _stdout(cell):
    return "".join(o.get("text", "") for o in cell.get("outputs", []) if o.get("output_type") == "stream")


def _threshold_J(xs, goal, dims=(0, 1, 2), delta=0.2):
    """BENCHMARKS.md multi-task J: visited states with ||x[dims] - goal[dims]||_inf > delta (NumPy)."""
    d = np.abs(xs[..., list(dims)] - goal[list(dims)])
    return (d.max(-1) > delta).sum(-1)


@pytest.mark.slow   # ~40 s; CI runs it (.ci/run)
def test_ensemble_evaluation_notebook(tmp_path, monkeypatch):
    import jmpc.benchmarks

    nb, out, seconds = _run("ensemble_evaluation.ipynb", tmp_path, monkeypatch)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(o.get("output_type") != "error" for c in code for o in c.get("outputs", []))
    last = [ln for ln in _stdout(code[-1]).splitlines() if ln.startswith("{")]
    assert last, _stdout(code[-1])
    summary = json.loads(last[-1])

    K = len(jmpc.benchmarks.get("cartpole-multitask").tasks)
    M, S, T = summary["members"], summary["x0s"], summary["steps"]
    assert K == summary["tasks"] == 5 and M >= 2 and S >= 1
    assert summary["J_shape"] == [M, K, S]
    assert summary["J_true_shape"] == [1, K, S]
    assert summary["xs_shape"] == [M, K, S, T + 1, 4]

    png = pathlib.Path(summary["png"])
    assert png.parent == out and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image
    assert matplotlib.image.imread(png).shape[0] > 100

    # J recomputed from the saved trajectories with an independent NumPy count
    arr = np.load(summary["npz"])
    xs, goals = arr["xs"], arr["goals"]
    assert xs.shape == (M, K, S, T + 1, 4) and np.all(np.isfinite(xs))
    ref = np.stack([_threshold_J(xs[:, k], goals[k]) for k in range(K)], axis=1)
    np.testing.assert_array_equal(arr["J"], ref)
    ref_true = np.stack([_threshold_J(arr["xs_true"][:, k], goals[k]) for k in range(K)], axis=1)
    np.testing.assert_array_equal(arr["J_true"], ref_true)
    # swing-up J of the single cart-pole task: max(|theta|, |omega|) > 0.2, cart position ignored
    np.testing.assert_array_equal(arr["J_up"], _threshold_J(xs, np.zeros(4), dims=(0, 1)))
    np.testing.assert_array_equal(arr["J_up_true"], _threshold_J(arr["xs_true"], np.zeros(4), dims=(0, 1)))
    # every closed loop starts at its own initial state, the first one the task's
    np.testing.assert_allclose(xs[:, :, :, 0], np.broadcast_to(arr["x0s"], (M, K, S, 4)), rtol=1e-6)
    np.testing.assert_allclose(arr["x0s"][0], [3.1, 0.0, 0.0, 0.0], rtol=1e-6)
    # members differ (bootstrap resamples + keys), so the spread is not degenerate
    assert not np.allclose(xs[0], xs[1])
    print(f"notebook ran in {seconds:.1f} s wall, kernel CPU {summary['kernel_cpu_s']} s")


def _summary(nb):
    """The cells ran without an error output, and the last code cell's last JSON line."""
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(o.get("output_type") != "error" for c in code for o in c.get("outputs", []))
    last = [ln for ln in _stdout(code[-1]).splitlines() if ln.startswith("{")]
    assert last, _stdout(code[-1])
    return json.loads(last[-1])


def _is_png(path):
    import matplotlib.image

    p = pathlib.Path(path)
    return p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and matplotlib.image.imread(p).shape[0] > 100


def _cartpole_step(x, u, g=9.8, m=1.0, L=1.0, b=1.0, dt=0.05):
    """BENCHMARKS.md cart-pole, one explicit Euler step, in NumPy (x (..., 4), u (..., 1))."""
    th, om, dx = x[..., 0], x[..., 1], x[..., 3]
    dom = g * np.sin(th) / L - b * om / (m * L**2) + u[..., 0] * np.cos(th) / L
    return x + dt * np.stack([om, dom, dx, u[..., 0]], -1)


def _replays_on_cartpole(xs, us):
    np.testing.assert_allclose(xs[1:], _cartpole_step(xs[:-1].astype(float), us.astype(float)), rtol=1e-4, atol=1e-4)


def test_quickstart_notebook(tmp_path, monkeypatch):
    import csv

    nb, out, seconds = _run("quickstart.ipynb", tmp_path, monkeypatch)
    s = _summary(nb)
    run = pathlib.Path(s["run"])
    assert run.parent == out and (run / "controller" / "controller.json").is_file()
    assert all(_is_png(p) for p in s["pngs"])

    # the saved controller's closed loop really ran on the cart-pole (NumPy replay of the equations), in bounds
    arr = np.load(s["npz"])
    xs, us, T = arr["xs"], arr["us"], s["steps"]
    assert xs.shape == (T + 1, 4) and us.shape == (T, 1) and np.all(np.isfinite(xs))
    np.testing.assert_allclose(xs[0], [3.1, 0.0, 0.0, 0.0], rtol=1e-6)
    assert np.all(np.abs(us) <= 20.0 + 1e-5)
    _replays_on_cartpole(xs, us)
    # its swing-up J recounted in NumPy = the notebook's = the true score the tuner recorded for the incumbent
    J = int(_threshold_J(xs, np.zeros(4), dims=(0, 1)))
    assert J == s["J_loaded"] == s["true_score"]
    incumbent = json.loads((run / "incumbent.json").read_text())
    assert incumbent["true_score"] == J and incumbent["surrogate_score"] == s["surrogate_score"]

    # the plotted tuning curve is the best-so-far (by SMAC's cost) of history.csv, recomputed here
    rows = sorted(csv.DictReader((run / "history.csv").open()), key=lambda r: int(r["index"]))
    assert len(rows) == s["trials"] and all(r["status"] == "success" for r in rows)
    best, ref_score, ref_true = None, [], []
    for r in rows:
        if best is None or float(r["cost"]) < float(best["cost"]):
            best = r
        ref_score.append(float(best["score"]))
        ref_true.append(float(best["true_score"]))
    np.testing.assert_allclose(arr["curve_score"], ref_score)
    np.testing.assert_allclose(arr["curve_true"], ref_true)
    assert ref_score[-1] == s["surrogate_score"]
    assert json.loads(best["config"]) == incumbent["best_config"]
    print(f"quickstart notebook ran in {seconds:.1f} s wall (kernel CPU {s['kernel_cpu_s']} s) (tuning {s['tune_s']} s), true J {J} of {T + 1}")


def _contract_checks():
    """Names of the optimizer contract checks (tests/contract/test_solver_contract.py), read without importing it."""
    import ast

    src = (pathlib.Path(__file__).resolve().parent / "contract" / "test_solver_contract.py").read_text()
    return {n.name[5:] for n in ast.parse(src).body if isinstance(n, ast.FunctionDef) and n.name.startswith("test_")}


@pytest.mark.slow   # 75-110 s on the 2-core box (six contract checks ~50 s, two tuning compiles ~35 s)
def test_new_optimizer_notebook(tmp_path, monkeypatch):
    import csv

    nb, out, seconds = _run("new_optimizer.ipynb", tmp_path, monkeypatch, timeout=600)   # per cell: a loaded box
    s = _summary(nb)
    # every check of the optimizer contract ran on the notebook's CEM, and passed
    assert set(s["contract"]) == _contract_checks() and len(s["contract"]) >= 6
    assert all(v == "passed" for v in s["contract"].values()), s["contract"]
    assert _is_png(s["png"])

    # both closed loops ran on the cart-pole (NumPy replay), in bounds; J recounted in NumPy
    arr = np.load(s["npz"])
    T = s["steps"]
    for name in ("cem", "mppi"):
        xs, us = arr[f"xs_{name}"], arr[f"us_{name}"]
        assert xs.shape == (T + 1, 4) and us.shape == (T, 1) and np.all(np.isfinite(xs))
        np.testing.assert_allclose(xs[0], [3.1, 0.0, 0.0, 0.0], rtol=1e-6)
        assert np.all(np.abs(us) <= 20.0 + 1e-9)
        _replays_on_cartpole(xs, us)
        assert s["J"][name] == int(_threshold_J(xs, np.zeros(4), dims=(0, 1)))
    assert not np.allclose(arr["us_cem"], arr["us_mppi"])

    # the registered CEM was tuned beside MPPI; the incumbent is the trial of least cost in history.csv
    assert s["tuned_optimizers"][:2] == ["cem", "mppi"] and all(st == "success" for st in s["tuned_status"])
    rows = list(csv.DictReader((pathlib.Path(s["tune_dir"]) / "history.csv").open()))
    assert [json.loads(r["config"])["optimizer"] for r in rows] == s["tuned_optimizers"]
    best = min(rows, key=lambda r: float(r["cost"]))
    assert json.loads(best["config"])["optimizer"] == s["incumbent_optimizer"]
    assert float(best["true_score"]) == s["true_score"]
    print(f"new_optimizer notebook ran in {seconds:.1f} s wall (kernel CPU {s['kernel_cpu_s']} s) (tuning {s['tune_s']} s), J {s['J']}")


def _pendulum_step(x, u, g=9.8, m=1.0, L=1.0, b=0.1, dt=0.05, substeps=10):
    """BENCHMARKS.md pendulum (theta = 0 upright), classical RK4 with ``substeps`` substeps, in NumPy."""
    def f(x):
        om = x[..., 1]
        dom = (u[..., 0] - b * om) / (m * L**2) - g * np.sin(x[..., 0] + np.pi) / L
        return np.stack([om, dom], -1)

    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_own_data_notebook(tmp_path, monkeypatch):
    import csv

    nb, out, seconds = _run("own_data.ipynb", tmp_path, monkeypatch)
    s = _summary(nb)
    assert _is_png(s["png"])

    # the CSV parsed here with the csv module = the Dataset jmpc loaded from it (ragged lengths included)
    trajs = {}
    for r in csv.DictReader(open(s["csv"])):
        trajs.setdefault(r["traj"], []).append(r)
    loaded = np.load(s["loaded"])
    assert loaded["x"].shape[0] == len(trajs) and len(set(loaded["lengths"].tolist())) > 1
    for i, rows in enumerate(trajs.values()):
        x = np.array([[float(r["theta"]), float(r["omega"])] for r in rows])
        u = np.array([[float(r["torque"])] for r in rows[:-1]])
        assert rows[-1]["torque"] == "" and loaded["lengths"][i] == len(u)
        np.testing.assert_allclose(loaded["x"][i, : len(x)], x, rtol=1e-7)
        np.testing.assert_allclose(loaded["u"][i, : len(u)], u, rtol=1e-7)
        if i == 0:   # the stand-in log is the pendulum's (NumPy replay of its equations)
            np.testing.assert_allclose(x[1:], _pendulum_step(x[:-1], u), rtol=1e-5, atol=1e-5)
    task = json.loads(open(s["task"]).read())
    assert task["steps"] == s["steps"] and task["state_names"] == ["theta", "omega"]

    # the robot loop ran the saved controller against the pendulum: NumPy replay, bounds, J recounted
    arr = np.load(s["npz"])
    xs, us, T = arr["xs"], arr["us"], s["steps"]
    assert xs.shape == (T + 1, 2) and us.shape == (T, 1) and np.all(np.isfinite(xs))
    np.testing.assert_allclose(xs[0], [3.1, 0.0], rtol=1e-6)
    assert np.all(np.abs(us) <= 10.0 + 1e-5)
    np.testing.assert_allclose(xs[1:], _pendulum_step(xs[:-1].astype(float), us.astype(float)), rtol=1e-4, atol=1e-4)
    J = int((np.linalg.norm(xs - np.zeros(2), axis=-1) > 0.1).sum())
    assert J == s["J_loop"] <= T + 1
    # the Python loop and the jitted scan give the same controls (float32 rounding: exact early, small later)
    np.testing.assert_allclose(arr["us"][:10], arr["us_scan"][:10], atol=1e-5)
    assert np.max(np.abs(arr["us"] - arr["us_scan"])) < 0.5
    assert len(arr["latency"]) == T and s["step_ms_p50"] > 0

    # no plant was given: the history has surrogate scores only
    run = pathlib.Path(s["run"])
    incumbent = json.loads((run / "incumbent.json").read_text())
    assert incumbent["true_score"] is None and incumbent["surrogate_score"] == s["surrogate_score"]
    rows = list(csv.DictReader((run / "history.csv").open()))
    assert len(rows) == s["trials"] and all(r["true_score"] == "" for r in rows)
    assert min(float(r["score"]) for r in rows if r["status"] == "success") == s["surrogate_score"]
    print(f"own_data notebook ran in {seconds:.1f} s wall (kernel CPU {s['kernel_cpu_s']} s) (tuning {s['tune_s']} s), loop J {J} of {T + 1}, "
          f"step p50 {s['step_ms_p50']} ms")


def test_differentiable_mpc_notebook(tmp_path, monkeypatch):
    nb, out, seconds = _run("differentiable_mpc.ipynb", tmp_path, monkeypatch)
    s = _summary(nb)
    assert _is_png(s["png"])
    arr = np.load(s["npz"])
    Q, R, goal, T = np.array(s["Q_eval"]), np.array(s["R_eval"]), np.array(s["goal"]), s["steps"]

    def cost(xs, us):   # the evaluation objective in NumPy: sum_t e'Qe + u'Ru over the loop, e'Fe at the end (F = Q)
        e = xs - goal
        return (Q * e[..., :-1, :] ** 2).sum((-2, -1)) + (R * us**2).sum((-2, -1)) + (Q * e[..., -1, :] ** 2).sum(-1)

    # every closed loop ran on the true cart-pole (L = 1, b = 1), not on the controller's wrong model
    for xs, us in ((arr["xs0"], arr["us0"]), (arr["xs1"], arr["us1"]), *zip(arr["xs_fd"], arr["us_fd"])):
        assert xs.shape == (T + 1, 4) and xs.dtype == np.float64
        np.testing.assert_allclose(xs[0], [0.3, 0.0, 0.0, 0.0])
        np.testing.assert_allclose(xs[1:], _cartpole_step(xs[:-1], us), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cost(arr["xs0"], arr["us0"]), s["loss0"], rtol=1e-10)
    # a working regulator before and after the step (the pole never leaves |theta| <= 0.3), so the gradient
    # refines a controller that does the job rather than one that lets the pole fall
    assert np.abs(arr["xs0"][:, 0]).max() <= 0.3 + 1e-9 and np.abs(arr["xs1"][:, 0]).max() <= 0.3 + 1e-9

    # autodiff gradient = central differences recomputed here from the saved perturbed loops
    k = len(s["names"])
    c = cost(arr["xs_fd"], arr["us_fd"])
    fd = (c[:k] - c[k:]) / (2 * s["h"])
    g = np.array(s["grad"])
    assert np.all(np.abs(g) > 1e-6), "no gradient entry may be silently zero (weights and model parameters)"
    np.testing.assert_allclose(g, fd, rtol=1e-6)
    np.testing.assert_allclose(arr["grad"], g)

    # one normalised steepest-descent step improved the NumPy-recomputed score
    np.testing.assert_allclose(arr["theta1"], arr["theta0"] - s["alpha"] * g / np.linalg.norm(g), rtol=1e-12)
    L1 = cost(arr["xs1"], arr["us1"])
    np.testing.assert_allclose(L1, s["loss1"], rtol=1e-10)
    assert L1 < s["loss0"]
    print(f"differentiable_mpc notebook ran in {seconds:.1f} s wall (kernel CPU {s['kernel_cpu_s']} s); loss {s['loss0']:.4f} -> {L1:.4f}, "
          f"max rel. FD error {s['max_rel_err']:.1e}")
