"""Thesis 6.3: a native crash (os.abort, segfault), a NaN rollout and a timeout each become a failed
trial with a finite crash cost, in an isolated worker process, and tuning goes on."""
import jax
import numpy as np
import pytest

import tune_toys as T
from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace

BASE = {"model": "toylin", "objective": "toyfault", "optimizer": "toygreedy", "toylin:ridge": 1e-3,
        "toyfault:q1": 10.0, "toyfault:q2": 1.0, "toyfault:r": 0.1, "toygreedy:candidates": 7,
        "toygreedy:scale": 1.0}


TIMEOUT = 30.0  # generous: the first trial in a fresh worker compiles on a shared 2-core machine


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_crash_nan_timeout_are_failed_trials(tmp_path):
    faults = ("abort", "nan", "sleep", "segv", "none")
    initial = [dict(BASE, **{"toyfault:fault": f}) for f in faults]
    tu = AutoMPC(T.SYSTEM, T.TASK, T.dataset(jax.random.key(0)),
                 space=SearchSpace(["toylin"], ["toyfault"], ["toygreedy"], initial=initial),
                 scoring=Scoring("toylin"), plant=T.PLANT, out=str(tmp_path),
                 execution=Execution("process", workers=1, trial_timeout=TIMEOUT, imports=["tune_toys"]))
    res = tu.tune(5)
    hist = {r["config"]["toyfault:fault"]: r for r in res.history[:5]}
    assert [r["config"]["toyfault:fault"] for r in res.history] == list(faults)  # given configs go first
    assert hist["abort"]["status"] == "crashed" and "exit code" in hist["abort"]["message"]
    assert hist["segv"]["status"] == "crashed"
    assert hist["nan"]["status"] == "nonfinite"
    assert hist["sleep"]["status"] == "timeout" and hist["sleep"]["seconds"] >= TIMEOUT
    assert hist["none"]["status"] == "success"
    crash = T.TASK.steps + 2
    for f in ("abort", "segv", "nan", "sleep"):
        assert hist[f]["cost"] == crash and np.isfinite(hist[f]["cost"])
    assert res.iterations == 5 and [r["index"] for r in res.history] == list(range(5))
    assert res.best_config["toyfault:fault"] == "none"   # tuning went on past the crashes
    assert res.surrogate_score <= hist["none"]["score"]
