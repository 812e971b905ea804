"""``benchmarks/tuning_modes.py --smoke`` (thesis Fig. 5.2): the baseline and the four procedures
each run and report a true score; SysID-only phases score no controller until their last trial."""
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.mark.slow   # five tiny tuning runs (about 2-3 min on 2 cores)
def test_tuning_modes_smoke(tmp_path):
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "tuning_modes.py"), "--smoke", "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=1500,
                       env=dict(os.environ, PYTHONHASHSEED="0"), cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads((tmp_path / "tuning_modes.json").read_text())
    runs = {r["procedure"]: r for r in s["runs"]}
    assert set(runs) == {"baseline", "sysid-accuracy", "sysid-surrogate", "decoupled", "end-to-end"}
    assert all(0 <= r["true_score"] <= 201 for r in runs.values())
    # SysID for accuracy: trials 1-2 fit models only, the last scores the hand-tuned controller
    assert runs["sysid-accuracy"]["curve"][:2] == [None, None] and runs["sysid-accuracy"]["curve"][2] is not None
    base = runs["baseline"]["best_config"]
    for proc in ("sysid-accuracy", "sysid-surrogate"):   # objective and optimizer stay hand-tuned
        cfg = runs[proc]["best_config"]
        assert all(cfg[k] == v for k, v in base.items() if k.startswith("quad:"))
    assert "| end-to-end |" in (tmp_path / "tuning_modes.md").read_text()
