"""``benchmarks/needle.py --smoke`` runs every stage of the chapter-3 report (data, accuracy grids,
cross-simulation, the "ex vivo" comparison with its t-tests, plan tracking, plots) at toy sizes
and writes the report where ``--out`` says, never into docs/results (issue 13: the benchmark in
the default suite; the full and ``--quick`` runs take minutes)."""
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_needle_benchmark_smoke_writes_every_section(tmp_path):
    docs = os.path.join(ROOT, "docs", "results", "needle.md")
    before = os.stat(docs).st_mtime if os.path.exists(docs) else None
    out = tmp_path / "needle.md"
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "needle.py"), "--smoke", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    text = out.read_text()
    for section in ("## Model accuracy", "## Cross-simulation controller selection", "## The MPC's settings by cross-simulation",
                    '## "Ex vivo" analogue',
                    "## Plan-tracking error", "## The chapter's findings"):
        assert section in text, section
    assert "smoke run" in text and "--smoke" in text
    for png in ("needle_accuracy.png", "needle_heatmaps.png", "needle_plan_tracking.png"):
        assert (tmp_path / png).stat().st_size > 1000, png
    assert (os.stat(docs).st_mtime if os.path.exists(docs) else None) == before


@pytest.mark.slow   # about 6 min on one core of the 2-core box (docs/results/needle.md, quick mode: 349 s)
def test_needle_benchmark_quick_writes_every_row(tmp_path):
    """``--quick`` (issue 13's mode for the suite; the default suite runs ``--smoke``, which skips
    the MLP's SMAC tuning): every section, the tuned MLP's accuracy row, the findings with a
    verdict each, into ``--out`` only."""
    out = tmp_path / "needle.md"
    env = dict(os.environ, PYTHONHASHSEED="0")
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "needle.py"), "--quick", "--out", str(out)],
                       capture_output=True, text=True, timeout=1100, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    text = out.read_text()
    assert "(quick mode)" in text and "PYTHONHASHSEED=0 python benchmarks/needle.py --quick" in text
    for row in ("| rigid |", "| ARX4-NDA |", "| ARX4-NDAS |", "| MLP |", "| ARX4-NDA-MPC |", "| ARX4-NA-MPC |",
                "| MPC |", "| Baseline |"):
        assert row in text, row
    findings = text.split("## The chapter's findings", 1)[1]
    assert findings.count("**holds**") + findings.count("**does not hold**") == 4
    settings = text.split("## The MPC's settings by cross-simulation", 1)[1].split("\n## ", 1)[0]
    assert settings.count("**chosen**") == 1 and settings.count("| stop_dist ") == 3
