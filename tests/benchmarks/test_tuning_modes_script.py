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


def _part(seeds, wall, iters=3):
    runs = [{"procedure": p, "seed": s, "true_score": 20.0 + s, "curve": [None, 30.0, 20.0 + s]}
            for s in seeds for p in ("baseline", "sysid-accuracy", "sysid-surrogate", "decoupled", "end-to-end")]
    return {"mode": "full", "iters": iters, "trajectories": 40, "seeds": list(seeds), "runs": runs, "wall_s": wall,
            "command": f"python benchmarks/tuning_modes.py --seeds {' '.join(map(str, seeds))}", "notes": [],
            "machine": "test"}


def test_render_merges_seeds_run_by_separate_invocations(tmp_path):
    """Seeds tuned by two invocations (two cores at once) render as one page: seeds and runs in
    seed order, commands joined, walls summed; a seed in both files or a different budget is refused."""
    for i, part in enumerate((_part([2, 3], 50.0), _part([0, 1], 70.0))):
        (tmp_path / f"p{i}.json").write_text(json.dumps(part))
    run = lambda *files: subprocess.run(   # noqa: E731
        [sys.executable, os.path.join(ROOT, "benchmarks", "tuning_modes.py"), "--out", str(tmp_path), "--render",
         *[str(tmp_path / f) for f in files]], capture_output=True, text=True, timeout=300, cwd=ROOT)
    p = run("p0.json", "p1.json")
    assert p.returncode == 0, p.stderr[-2000:]
    page = (tmp_path / "tuning_modes.md").read_text()
    assert "seeds [0, 1, 2, 3]" in page and "--seeds 2 3; python benchmarks/tuning_modes.py --seeds 0 1" in page
    assert "| end-to-end | 20, 21, 22, 23 | 22 |" in page and "Wall time 2.0 min" in page
    (tmp_path / "dup.json").write_text(json.dumps(_part([1], 5.0)))
    (tmp_path / "other.json").write_text(json.dumps(_part([4], 5.0, iters=100)))
    for bad, says in (("dup.json", "a seed appears in two files"), ("other.json", "cannot merge")):
        p = run("p0.json", "p1.json", bad)
        assert p.returncode != 0 and says in p.stderr and "Traceback" not in p.stderr
