"""``benchmarks/spd_inverse_speed.py`` at toy sizes: both factorisations agree, and the JSON has a
row per size with both timings and their ratio."""
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_spd_inverse_speed_script_times_both_versions(tmp_path):
    out = tmp_path / "spd.json"
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "spd_inverse_speed.py"), "--sizes", "6", "40",
                        "--batch", "2", "--repeats", "2", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = json.loads(out.read_text())["rows"]
    assert [r["M"] for r in rows] == [6, 40]
    for r in rows:
        assert r["plain_run_s"] > 0 and r["native_run_s"] > 0 and r["ratio"] == r["plain_run_s"] / r["native_run_s"]
        assert r["max_rel_diff"] < 1e-4   # float32: the same inverse
