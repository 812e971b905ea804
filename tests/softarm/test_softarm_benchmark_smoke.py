"""``benchmarks/softarm.py --smoke`` runs every stage of the Sec. 6.4 report (data and coverage,
the model and surrogate fits, k-step accuracy, the three controllers' grids on the surrogate, the
test on the true plant, the accuracy PNG, the report) at toy sizes, into ``--out`` and never into
docs/results (issue 14: the benchmark in the default suite; ``--quick`` takes minutes)."""
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_softarm_benchmark_smoke_writes_the_report(tmp_path):
    docs = os.path.join(ROOT, "docs", "results", "softarm.md")
    before = os.stat(docs).st_mtime if os.path.exists(docs) else None
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "softarm.py"), "--smoke", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    text = (tmp_path / "softarm.md").read_text()
    assert "Smoke run" in text and "--smoke" in text
    for section in ("## Seconds outside", "## Summaries"):
        assert section in text, section
    for name in ("jmpc", "open-loop IK", "visual servo"):
        assert name in text, name
    for png in ("softarm_coverage.png", "softarm_accuracy.png"):
        assert (tmp_path / png).stat().st_size > 1000, png
    assert (os.stat(docs).st_mtime if os.path.exists(docs) else None) == before


@pytest.mark.slow   # 4-5 min on 2 cores: run by .ci/run's slow tier (the default suite runs --smoke above)
def test_softarm_quick_mode_writes_the_full_report(tmp_path):
    """``--quick`` (the issue's small-budget mode: real sizes of data, smaller fits and grids) runs
    end to end into ``--out``: every goal of the 10 + 18 in the table, the three summaries, both PNGs."""
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "softarm.py"), "--quick", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=1500)
    assert p.returncode == 0, p.stderr[-3000:]
    text = (tmp_path / "softarm.md").read_text()
    assert "--quick" in text and "Smoke run" not in text
    rows = [ln for ln in text.splitlines() if ln.startswith("| softarm-")]
    assert len(rows) == 28 and sum("| tune |" in r for r in rows) == 10 and sum("| ood |" in r for r in rows) == 6
    for split in ("| tuning | 10 |", "| test, in-distribution | 12 |", "| test, peripheral (OOD) | 6 |"):
        assert split in text, split
    for png in ("softarm_coverage.png", "softarm_accuracy.png"):
        assert (tmp_path / png).stat().st_size > 1000, png
