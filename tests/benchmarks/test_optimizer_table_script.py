"""``benchmarks/optimizer_table.py --smoke``: the Table 5.2 script tunes a row with the fixed SINDy
model (decoupled mode, one SysID trial) and writes its table with the thesis column."""
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.mark.slow   # a tiny tune of 3 trials in its own process, resumed to 4 (about 90-140 s on 2 cores)
def test_smoke_row(tmp_path):
    env = dict(os.environ, PYTHONHASHSEED="0")
    tune = lambda *extra: subprocess.run(   # noqa: E731
        [sys.executable, os.path.join(ROOT, "benchmarks", "optimizer_table.py"), "--smoke", "--benchmarks", "pendulum",
         "--rows", "iLQR", "--jobs", "1", "--runs", str(tmp_path / "runs"), *extra],
        capture_output=True, text=True, timeout=900, env=env, cwd=ROOT)
    p = tune("--out", str(tmp_path))
    assert p.returncode == 0, p.stderr[-3000:]
    history = tmp_path / "runs" / "pendulum_iLQR_0" / "history.jsonl"
    assert len(history.read_text().splitlines()) == 3            # the SysID fit and 2 control trials
    # --runs keeps the run directory: a second call with a larger budget resumes it (a stopped
    # device call's tune goes on where it stopped) instead of starting again
    p2 = tune("--out", str(tmp_path / "resumed"), "--iters", "4")
    assert p2.returncode == 0, p2.stderr[-3000:]
    lines = [json.loads(ln) for ln in history.read_text().splitlines()]
    assert len(lines) == 4 and len({json.dumps(ln["config"], sort_keys=True) for ln in lines[1:]}) == 3
    (r2,) = json.loads((tmp_path / "resumed" / "optimizer_table.json").read_text())["results"]
    assert r2["trials"] == 3
    rep = json.loads((tmp_path / "optimizer_table.json").read_text())
    (r,) = rep["results"]
    assert (r["benchmark"], r["row"], r["seed"]) == ("pendulum", "iLQR", 0), r
    assert r["trials"] == 2 and r["best_config"]["model"] == "sindy" and r["best_config"]["optimizer"] == "ilqr"
    assert r["best_config"]["sindy:threshold"] == 1e-3 and 0 <= r["true_score"] <= 201
    text = (tmp_path / "optimizer_table.md").read_text()
    assert "| iLQR | " in text and "| 35 |" in text


@pytest.mark.slow   # one tiny half-cheetah tune of 3 trials (about 80 s on one core)
def test_smoke_halfcheetah_regularised_row_tunes_the_cheetah_objective_with_gaussreg(tmp_path):
    """The half-cheetah's rows: the hand-chosen MLP, the thesis's ``cheetah`` objective, and for
    the regularised row ``cheetah+gaussreg`` with its two tuned regularisation weights."""
    env = dict(os.environ, PYTHONHASHSEED="0")
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "optimizer_table.py"), "--smoke",
                        "--benchmarks", "halfcheetah", "--rows", "iLQR + Gaussian reg.", "--jobs", "1",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=900, env=env, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    (r,) = json.loads((tmp_path / "optimizer_table.json").read_text())["results"]
    c = r["best_config"]
    assert (c["model"], c["objective"], c["optimizer"]) == ("mlp", "cheetah+gaussreg", "ilqr"), c
    assert c["mlp:hiddensize1"] == 200 and c["mlp:learnrate"] == 1e-2 and c["cheetah+gaussreg:stateregweight"] > 0, c
    assert r["trials"] == 2 and r["true_score"] is not None
    assert "| iLQR + Gaussian reg. | " in (tmp_path / "optimizer_table.md").read_text()


def _saved(bench, mode, iters, tunes, scores):
    rows = ["LQR", "iLQR"]
    return {"mode": mode, "config": {"iters": iters, "tunes": tunes, "trajectories": 500}, "wall_s": 1.0,
            "machine": "test", "command": f"python benchmarks/optimizer_table.py --benchmarks {bench}",
            "results": [{"benchmark": bench, "row": row, "seed": s, "true_score": scores[i][s], "surrogate_score": 1.0,
                         "wall_s": 1.0, "failed": 0, "trials": iters - 1, "start": "portfolio", "first_true": 201.0}
                        for i, row in enumerate(rows) for s in range(tunes)]}


def test_render_puts_saved_runs_on_one_page_and_refuses_a_tune_twice_or_mixed_protocols(tmp_path):
    """``--render A.json B.json ...``: each cell is the best of its tunes over the runs, each run's
    protocol is stated; a tune in two runs, or one benchmark under two protocols, is refused with a
    one-line error."""
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_saved("cartpole", "full", 100, 3, [[201, 37, 90], [25, 21, 22]])))
    b.write_text(json.dumps(_saved("pendulum", "full", 100, 1, [[31], [30]])))
    h = tmp_path / "h.json"   # the half-cheetah: its own thesis column (LQR 261.5, iLQR -29.5)
    h.write_text(json.dumps(_saved("halfcheetah", "full", 100, 1, [[250.5], [-12.0]])))
    script = os.path.join(ROOT, "benchmarks", "optimizer_table.py")
    p = subprocess.run([sys.executable, script, "--render", str(a), str(b), str(h), "--out", str(tmp_path / "page")],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    text = (tmp_path / "page" / "optimizer_table.md").read_text()
    assert "| LQR | 31 | 31 | met | 37 | 201 | met | 250.5 | 261.5 | met |" in text
    assert "| iLQR | 30 | 35 | met | 21 | 21 | met | -12 | -29.5 | not met |" in text
    assert "--benchmarks cartpole" in text and "--benchmarks pendulum" in text
    assert "pendulum: 100 trials and 1 tune(s) per cell" in text and "cartpole: 100 trials" not in text
    p = subprocess.run([sys.executable, script, "--render", str(a), str(a), "--out", str(tmp_path / "twice")],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode != 0 and "cartpole LQR seed 0 is in more than one" in p.stderr and "Traceback" not in p.stderr
    # a later run adding seeds 1 and 2 to the pendulum's cells: one page, best of the three tunes
    more = _saved("pendulum", "full", 100, 3, [[0, 29, 33], [0, 35, 28]])
    more["results"] = [r for r in more["results"] if r["seed"] > 0]
    c = tmp_path / "c.json"
    c.write_text(json.dumps(more))
    p = subprocess.run([sys.executable, script, "--render", str(a), str(b), str(c), "--out", str(tmp_path / "three")],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    text = (tmp_path / "three" / "optimizer_table.md").read_text()
    assert "| LQR | 29 | 31 | met |" in text and "| iLQR | 28 | 35 | met |" in text and "**pendulum:" not in text
    assert "seeds 1, 2" in text
    more["config"]["iters"] = 20
    c.write_text(json.dumps(more))
    p = subprocess.run([sys.executable, script, "--render", str(b), str(c), "--out", str(tmp_path / "mixed")],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode != 0 and "different protocols" in p.stderr


def test_render_states_the_budget_of_a_row_tuned_on_a_smaller_one(tmp_path):
    """One benchmark's rows may come from runs of different budgets (a GPU-bound row stopped after
    17 trials beside 100-trial rows): the page renders, and that cell's verdict names its budget."""
    full = _saved("halfcheetah", "full", 100, 3, [[250.5, 270.0, 280.0], [-40.0, -12.0, 3.0]])
    small = _saved("halfcheetah", "full", 17, 1, [[0.0], [-111.8]])
    small["results"] = [dict(r, row="Direct transcription") for r in small["results"] if r["row"] == "iLQR"]
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(full))
    b.write_text(json.dumps(small))
    script = os.path.join(ROOT, "benchmarks", "optimizer_table.py")
    p = subprocess.run([sys.executable, script, "--render", str(a), str(b), "--out", str(tmp_path / "page")],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    text = (tmp_path / "page" / "optimizer_table.md").read_text()
    assert "| LQR | 250.5 | 261.5 | met |" in text and "| iLQR | -40 | -29.5 | met |" in text
    assert "| Direct transcription | -111.8 | 221.8 | met (17 trials, 1 tune) |" in text
    assert "below the thesis's 100 trials and best of 3 in Direct transcription (17 trials, 1 tune(s))" in text
