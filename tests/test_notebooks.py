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
