"""Near the kernel's cap on memory mappings the evaluator drops every compiled program between
trials (``jmpc._memo.relieve_mappings``), and the run goes on with the same results."""
import jax
import pytest

import tune_toys as T
import jmpc._memo as memo
from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace


def _tune(monkeypatch, held_fraction):
    clears = []
    real = jax.clear_caches
    monkeypatch.setattr(memo, "mappings", lambda: (int(held_fraction * 1000), 1000))
    monkeypatch.setattr(jax, "clear_caches", lambda: (clears.append(1), real())[1])
    res = AutoMPC(T.SYSTEM, T.TASK, T.dataset(jax.random.key(0)),
                  space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"]),
                  scoring=Scoring("toylin", ensemble=2), plant=T.PLANT,
                  execution=Execution("inprocess", batch=1, progress=False), seed=0).tune(3)
    return res.history, len(clears)


@pytest.mark.slow   # three in-process tunes, about 21-25 s
def test_programs_are_dropped_only_near_the_cap_and_the_run_is_unchanged(monkeypatch):
    calm, n_calm = _tune(monkeypatch, 0.5)
    tight, n_tight = _tune(monkeypatch, 0.9)
    assert n_calm == 0
    assert n_tight >= 3                      # before every trial
    assert [r["cost"] for r in tight] == [r["cost"] for r in calm]
    assert [r["config"] for r in tight] == [r["config"] for r in calm]
    assert sum(r["compiles"] for r in tight) > sum(r["compiles"] for r in calm)   # they compiled again


def test_mappings_reads_this_process():
    got = memo.mappings()
    if got is not None:                      # Linux
        held, cap = got
        assert 0 < held < cap
