"""``benchmarks/surrogate_fidelity.py --smoke`` (thesis Fig. 5.1): every configuration of a short
SMAC run is rescored on the true plant and on bootstrap surrogates of D_H; the true score it
recomputes equals the one the tuner recorded (the same fit key, data split and closed loop)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.mark.slow   # a 3-trial tune and 3 surrogates (about 40-70 s on 2 cores)
def test_surrogate_fidelity_smoke(tmp_path):
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "surrogate_fidelity.py"), "--smoke",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=900,
                       env=dict(os.environ, PYTHONHASHSEED="0"), cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads((tmp_path / "surrogate_fidelity.json").read_text())
    assert len(s["rows"]) == 3 and all(len(r["J_hat"]) == 3 for r in s["rows"])
    for r in s["rows"]:
        # the tuner's own true score, up to a few steps: its closed loop ran in another compiled program
        # (surrogate and true loops fused), and a swing-up amplifies float32 rounding
        assert r["J"] == pytest.approx(r["J_tuner"], abs=5)
        assert r["q25"] <= r["median"] <= r["q75"] and r["median"] == np.median(r["J_hat"])
    assert (tmp_path / "surrogate_fidelity.png").stat().st_size > 5_000
    assert "Spearman" in (tmp_path / "surrogate_fidelity.md").read_text()
