"""``benchmarks/scaling.py --smoke`` (thesis Table 6.1): the same 2-trial workload in-process and on
1 and 2 local Dask workers gives the same trials, each row compiling cold."""
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.mark.slow   # three cold jmpc tune processes (about 3-5 min on 2 cores)
def test_scaling_smoke(tmp_path):
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "scaling.py"), "--smoke", "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=1500, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads((tmp_path / "scaling.json").read_text())
    assert [r["label"] for r in s["rows"]][0].startswith("in-process") and len(s["rows"]) == 3
    for r in s["rows"]:
        assert len(r["trial_seconds"]) == 2 and r["programs_loaded"] == 0 and r["programs_compiled"] >= 1
    # the backend changes where a trial runs, not what it scores
    assert s["rows"][0]["surrogate_scores"] == s["rows"][1]["surrogate_scores"]
    assert sorted(s["rows"][0]["surrogate_scores"]) == sorted(s["rows"][2]["surrogate_scores"])
    assert "| Dask, 2 local workers, batch 2 |" in (tmp_path / "scaling.md").read_text()
