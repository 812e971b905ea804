"""benchmarks/fig62_noise.py: Fig. 6.2's one-sided within-2 criterion applied between reports."""
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

import fig62_noise  # noqa: E402


def _report(path, seed, single, multi, aggregate="median"):
    per_goal = [{"goal_x": g, "single_true": s, "multitask_true": m} for g, s, m in zip((-3.0, 0.0, 3.0), single, multi)]
    path.write_text(json.dumps({"seed": seed, "fig62": {"aggregate": aggregate, "per_goal": per_goal}}))
    return str(path)


def test_within_is_one_sided_and_counts_per_goal():
    a, b = {-3.0: 40.0, 0.0: 45.0, 3.0: 30.0}, {-3.0: 38.0, 0.0: 50.0, 3.0: 27.9}
    assert fig62_noise.within(a, b) == [True, True, False]     # +2 meets it, -5 meets it, +2.1 does not
    assert fig62_noise.within(b, a) == [True, False, True]


def test_the_page_lists_both_directions_and_each_multitask_controller(tmp_path):
    s0 = _report(tmp_path / "s0.json", 0, [40, 45, 30], [41, 50, 31])
    s1 = _report(tmp_path / "s1.json", 1, [38, 50, 27.9], [39, 44, 40], aggregate="median/worst")
    out = tmp_path / "noise.md"
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "fig62_noise.py"), s0, s1,
                        "--multi", s0, s1, "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    text = out.read_text()
    assert "| 3 | 30 | 27.9 | 2.1 |" in text
    assert "| single-task, seed 0 (each goal's own tune) | seed 1 | 2 of 3 |" in text
    assert "| single-task, seed 1 (each goal's own tune) | seed 0 | 2 of 3 |" in text
    # seed 0's multi-task J 41, 50, 31 against its own singles 40, 45, 30: +1, +5, +1
    assert "seed 0 (its own baselines) | 2 of 3 |" in text
    assert "multi-task `median/worst`, seed 1" in text


def test_a_report_without_fig62_is_one_line_and_nonzero(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"seed": 0}))
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "fig62_noise.py"), str(bad)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "holds no Fig. 6.2 report" in p.stderr and "Traceback" not in p.stderr
