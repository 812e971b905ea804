"""benchmarks/auto_breakdown.py reads histories whose true scores are on new incumbents only (the
tuner's default since session 17) as well as those scored on every trial."""
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_breakdown_counts_only_the_trials_scored_on_the_plant():
    hists = [os.path.join(ROOT, "docs", "results", d, "cartpole_seed5.jsonl") for d in ("tuning_s16", "tuning_s17")]
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "auto_breakdown.py"), *hists,
                        "--by-phase", "--by-optimizer"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    phase_rows = [ln for ln in p.stdout.splitlines() if "| mlp + ilqr, trial" in ln]
    assert len(phase_rows) == 2
    every, leaders = phase_rows
    assert "| 80 | 32 of 80 |" in every                  # session 16: every focus trial has a true score
    n_scored = sum(1 for _ in open(hists[1]) if '"phase": "focus"' in _ and '"true_score": null' not in _)
    assert f" of {n_scored} |" in leaders and 0 < n_scored < 80
