"""``benchmarks/qp_free_rows.py`` at one cross-simulation trial: it records the needle MPC's host
QPs, whose free rows it counts, and both solvers reach the tight solve's objective."""
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.mark.slow   # a needle cross-simulation's compile (about 30 s on one core)
def test_qp_free_rows_script_times_both_solvers_on_the_needle_qps(tmp_path):
    out = tmp_path / "qp.json"
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "qp_free_rows.py"), "--trials", "1",
                        "--repeats", "1", "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    r = json.loads(out.read_text())
    assert r["qps"] > 0 and 0 < r["free_rows"] < r["rows"]
    assert r["nonzeros_of_G_in_bounded_rows"] < r["nonzeros_of_G"]
    assert set(r["total_s"]) == {"jmpc", "every_row"} and min(r["total_s"].values()) > 0
    assert max(r["max_relative_objective_above_tight"].values()) < 1e-5
