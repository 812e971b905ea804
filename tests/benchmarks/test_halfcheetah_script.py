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
