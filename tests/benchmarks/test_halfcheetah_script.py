"""``benchmarks/halfcheetah.py --smoke``: the half-cheetah runs end to end from the CLI (``jmpc tune
--benchmark halfcheetah``: C MuJoCo data, MLP SysID, iLQR on the thesis's ``cheetah`` objective, an
MLP surrogate, true scores on the MJX plant) and the script writes its report and plot; with a
surrogate ensemble (here 2 members, p80) also thesis Fig. 6.1's band section and plot."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.mark.slow   # two trials and the MJX closed loop's compile (about 2-4 min on 2 cores)
def test_halfcheetah_smoke_tunes_from_the_cli_and_reports(tmp_path):
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "halfcheetah.py"), "--smoke",
                        "--ensemble", "2", "--aggregate", "p80", "--starts", "2", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=1200,
                       env=dict(os.environ, PYTHONHASHSEED="0"), cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    (run,) = summary["runs"]
    # one program, compiled, or loaded from the persistent compilation cache of an earlier run
    assert run["iterations"] == 2 and run["failed"] == 0 and run["programs_compiled"] + run["programs_loaded"] >= 1
    cfg = run["best_config"]
    assert (cfg["model"], cfg["objective"], cfg["optimizer"]) == ("mlp", "cheetah", "ilqr")
    assert 0.0 <= cfg["cheetah:target_v_rootx"] <= 10.0
    # the true score is the MJX plant's J of the saved controller: finite, and each trial has one
    assert np.isfinite(run["true_score"]) and all(np.isfinite(t["true"]) for t in run["trials"])
    assert run["true_score"] in [t["true"] for t in run["trials"]]
    # the deployed controller also runs on MJX and on C MuJoCo (a NumPy loop), from perturbed starts too
    assert np.isfinite(run["J_mjx_deployed"]) and np.isfinite(run["J_c_mujoco"])
    assert len(run["J_c_perturbed"]) == 10 and np.all(np.isfinite(run["J_c_perturbed"]))
    text = (tmp_path / "halfcheetah.md").read_text()
    assert "| best tuned controller, true J |" in text and "-29.5" in text
    assert (tmp_path / "halfcheetah_tuning.png").stat().st_size > 10_000
    # Fig. 6.1: per iteration the incumbent's band and true score; the p80 incumbent is its band's top
    b = run["band"]
    assert b["iterations"] == 2 and 0 <= b["inside"] <= 2 and summary["aggregate"] == "p80"
    assert all(lo <= s == hi for lo, s, hi in zip(b["p20"], b["score"], b["p80"]))
    assert "## Fig. 6.1: surrogate ensemble of 2, aggregate p80" in text
    assert (tmp_path / "halfcheetah_fig61.png").stat().st_size > 10_000
    # --starts 2: the tuned (and saved) task holds the benchmark's start and one perturbed by at most 0.01
    from jmpc.benchmarks import get
    saved = json.loads((tmp_path / "seed0" / "controller" / "controller.json").read_text())["tasks"][0]
    x = np.asarray(saved["init_states"])
    x0 = np.asarray(get("halfcheetah").task.init_states[0])
    assert summary["starts"] == run["starts"] == 2 and x.shape == (2, 18)
    np.testing.assert_allclose(x[0], x0)
    assert x[1, 0] == x0[0] and 0 < np.abs(x[1] - x0).max() <= 0.01
    assert "over members x 2 initial states" in text


def test_perturbed_starts_keep_root_x_and_the_evaluations_draws():
    """The tuning starts and the evaluation's perturbed starts come from one helper; the evaluation's
    draws are the ones it made before the helper (x0 + U(-noise, noise), root x kept), seed for seed."""
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    import halfcheetah as hc

    x0 = np.linspace(-0.5, 0.5, 18)
    got = hc.perturbed_starts(x0, 11, 0.01, np.random.default_rng(0))
    rng = np.random.default_rng(0)
    want = []
    for _ in range(10):
        dx = rng.uniform(-0.01, 0.01, x0.shape)
        dx[0] = 0.0
        want.append(x0 + dx)
    np.testing.assert_array_equal(got[0], x0)
    np.testing.assert_array_equal(got[1:], np.stack(want))
    assert np.all(got[:, 0] == x0[0]) and np.abs(got - x0).max() <= 0.01


def _summary(perturbed, trues):
    runs = []
    for i, (p, t) in enumerate(zip(perturbed, trues)):
        trials = [{"index": k, "status": "success", "surrogate": 100.0 - 10 * k, "true": t + 5.0 * (3 - k)}
                  for k in range(4)]
        runs.append({"seed": i, "true_score": t, "surrogate_score": 70.0, "iterations": 4, "failed": 0,
                     "programs_compiled": 1, "programs_loaded": 0, "trial_seconds": 40.0, "wall_s": 50.0,
                     "oracle_true": t - 1.0, "oracle_index": 2, "J_c_mujoco": t + 1.0, "J_mjx_deployed": t + 2.0,
                     "distance_c_mujoco": 10.0, "J_c_perturbed": list(p), "perturb_noise": 0.01, "trials": trials})
    return {"mode": "full", "seeds": list(range(len(runs))), "iters": 4, "trajectories": 10, "ensemble": 1,
            "aggregate": "median", "starts": 1, "free_structure": False, "wall_s": 60.0, "runs": runs,
            "notes": ["a note"], "machine": "test box"}


def test_render_rewrites_the_page_with_numpys_medians(tmp_path):
    """``--render DIR`` re-writes a run's page and plot from its summary.json alone; the perturbed
    starts' median (ten values: the mean of the two middle ones) and the seeds' median are NumPy's;
    the command comes from the summary or, for an older one, from the page it replaces."""
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    import halfcheetah as hc

    rng = np.random.default_rng(3)
    pert = [rng.normal(-50, 80, 10) for _ in range(2)]
    summary = _summary(pert, [-100.0, 20.0])
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    (tmp_path / "halfcheetah.md").write_text("# old\n\nCommand: `python benchmarks/halfcheetah.py --seeds 0 1`  \n")
    assert hc.main(["--render", str(tmp_path)]) == 0
    text = (tmp_path / "halfcheetah.md").read_text()
    assert "Command: `python benchmarks/halfcheetah.py --seeds 0 1`" in text and "a note" in text
    for seed, p in enumerate(pert):
        row = next(ln for ln in text.splitlines() if ln.startswith(f"| {seed} |"))
        cell = row.split("|")[5].strip()
        assert cell == f"{np.median(p):.1f} [{p.min():.1f}, {p.max():.1f}]", cell
        assert cell.split()[0] != f"{np.sort(p)[5]:.1f}"   # not the upper middle value
    assert f"| median over 2 seed(s), true J | {np.median([-100.0, 20.0]):.1f} |" in text
    assert (tmp_path / "halfcheetah_tuning.png").stat().st_size > 10_000
    summary["command"] = "python benchmarks/halfcheetah.py --seeds 7"
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    hc.main(["--render", str(tmp_path)])
    assert "Command: `python benchmarks/halfcheetah.py --seeds 7`" in (tmp_path / "halfcheetah.md").read_text()


def test_render_refuses_a_file_that_is_not_a_run_summary(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps({"seed": 2, "true_score": 1.0}))
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "halfcheetah.py"), "--render", str(tmp_path)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode != 0 and "not a run summary" in p.stderr and "Traceback" not in p.stderr
