"""``benchmarks/optimizer_table.py --smoke``: the Table 5.2 script tunes a row with the fixed SINDy
model (decoupled mode, one SysID trial) and writes its table with the thesis column."""
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.mark.slow   # one tiny tune of 3 trials in its own process (about 60-110 s on 2 cores)
def test_smoke_row(tmp_path):
    env = dict(os.environ, PYTHONHASHSEED="0")
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "optimizer_table.py"), "--smoke",
                        "--benchmarks", "pendulum", "--rows", "iLQR", "--jobs", "1", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=900, env=env, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    rep = json.loads((tmp_path / "optimizer_table.json").read_text())
    (r,) = rep["results"]
    assert (r["benchmark"], r["row"], r["seed"]) == ("pendulum", "iLQR", 0), r
    assert r["trials"] == 2 and r["best_config"]["model"] == "sindy" and r["best_config"]["optimizer"] == "ilqr"
    assert r["best_config"]["sindy:threshold"] == 1e-3 and 0 <= r["true_score"] <= 201
    text = (tmp_path / "optimizer_table.md").read_text()
    assert "| iLQR | " in text and "| 35 |" in text
