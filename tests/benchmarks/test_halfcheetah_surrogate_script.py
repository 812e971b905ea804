"""``benchmarks/halfcheetah_surrogate.py``: surrogate against true J over the half-cheetah histories
(read, nothing re-run). Its numbers are checked against SciPy's Spearman ρ and NumPy's medians on
histories written here, and on the committed runs it reads by default."""
import json
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import halfcheetah_surrogate as hs  # noqa: E402


def _history(path, costs, trues, statuses=None):
    with open(path, "w") as fh:
        for i, (c, t) in enumerate(zip(costs, trues)):
            st = statuses[i] if statuses else "success"
            fh.write(json.dumps({"index": i, "status": st, "cost": c, "true_score": t}) + "\n")


def test_bins_hold_numpys_medians_and_shares():
    s = np.array([-450.0, -401.0, -399.0, -10.0, 5.0, 199.0, 200.0])
    t = np.array([10.0, -40.0, -100.0, -30.0, 50.0, 60.0, 300.0])
    got = {b["lo"]: b for b in hs.binned(s, t)}
    assert sorted(got) == [-600.0, -400.0, -200.0, 0.0, 200.0]
    assert [got[b]["n"] for b in sorted(got)] == [2, 1, 1, 2, 1]
    assert got[-600.0]["true_median"] == np.median([10.0, -40.0]) and got[-400.0]["true_median"] == -100.0
    assert got[0.0]["true_median"] == np.median([50.0, 60.0]) and got[200.0]["true_median"] == 300.0
    assert got[-600.0]["below_thesis"] == 0.5 and got[-200.0]["below_thesis"] == 1.0 and got[0.0]["below_thesis"] == 0.0


def test_the_page_reads_each_run_against_scipy(tmp_path):
    from scipy import stats
    rng = np.random.default_rng(0)
    files = []
    for k in range(2):
        c = rng.normal(0, 300, 30)
        t = 0.5 * c + rng.normal(0, 100, 30)
        st = ["success"] * 29 + ["crashed"]
        f = tmp_path / f"history_seed{k}.jsonl"
        _history(f, c, t, st)
        files.append((str(f), c[:29], t[:29]))
    out = tmp_path / "page.md"
    assert hs.main([f for f, _, _ in files] + ["--out", str(out)]) == 0
    text = out.read_text()
    for f, c, t in files:
        row = next(ln for ln in text.splitlines() if ln.startswith("| `") and os.path.basename(f) in ln)
        cells = [x.strip() for x in row.split("|")]
        assert cells[2] == "29" and cells[3] == f"{stats.spearmanr(c, t)[0]:.2f}"
        i = int(np.argmin(c))
        assert cells[4] == f"{c[i]:.1f} / {t[i]:.1f}"
        top = np.argsort(c)[:3]
        assert cells[5].startswith(f"{np.median(t[top]):.1f} [")
    assert (tmp_path / "halfcheetah_surrogate.png").stat().st_size > 10_000


def test_a_history_without_true_scores_is_one_clear_error(tmp_path):
    f = tmp_path / "h.jsonl"
    _history(f, [1.0, 2.0], [None, None])
    with pytest.raises(SystemExit, match="no successful trial with a true score"):
        hs.main([str(f), "--out", str(tmp_path / "p.md")])


def test_the_committed_runs_are_read_by_default(tmp_path):
    paths = hs.default_histories()
    assert len(paths) >= 8 and all(p.endswith(".jsonl") for p in paths)
    assert hs.main(["--out", str(tmp_path / "p.md")]) == 0
    assert (tmp_path / "p.md").read_text().count("| `docs/results/") == len(paths)
