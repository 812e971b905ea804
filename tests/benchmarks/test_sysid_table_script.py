"""``benchmarks/sysid_table.py``: an invocation's ``--rows`` file and ``--merge`` of several into one table."""
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCRIPT = os.path.join(ROOT, "benchmarks", "sysid_table.py")


@pytest.mark.slow   # two tiny SMAC runs (about 40 s)
def test_two_invocations_merge_into_one_table(tmp_path):
    for m in ("arx", "sindy"):
        p = subprocess.run([sys.executable, SCRIPT, "--benchmarks", "pendulum", "--models", m, "--iters", "1",
                            "--trajectories", "12", "--rows", str(tmp_path / f"{m}.json"), "--out", str(tmp_path / f"{m}.md")],
                           capture_output=True, text=True, timeout=900)
        assert p.returncode == 0, p.stderr[-2000:]
    rows = {m: json.loads((tmp_path / f"{m}.json").read_text()) for m in ("arx", "sindy")}
    assert [r["model"] for r in rows["arx"]["rows"]] == ["arx"] and "--models arx" in rows["arx"]["command"]
    p = subprocess.run([sys.executable, SCRIPT, "--merge", str(tmp_path / "arx.json"), str(tmp_path / "sindy.json"),
                        "--out", str(tmp_path / "merged.md")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    text = (tmp_path / "merged.md").read_text()
    table = [ln for ln in text.splitlines() if ln.startswith("| pendulum |")]
    assert [ln.split("|")[2].strip() for ln in table] == ["arx", "sindy"]
    for m in ("arx", "sindy"):   # each row is the invocation's own figure, and its command is listed
        assert f"{rows[m]['rows'][0]['rmse_1s']:.4g}" in table[0 if m == "arx" else 1]
        assert rows[m]["command"] in text
