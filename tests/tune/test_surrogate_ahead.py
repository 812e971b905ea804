"""Surrogates trained in a background thread (``jmpc.tune._evaluate.PendingSurrogate``): in-process
tuning fits the first trials' models and compiles their scorers while the surrogate ensemble
trains. The run must be the one it is without it (same configurations, costs, scores, saved
surrogate), and a surrogate fit that fails must fail the run with its own error, not cost trials."""
import os

import jax
import numpy as np
import pytest

import tune_toys as T
import jmpc.tune._evaluate as ev_mod
from jmpc.errors import JmpcError
from jmpc.io import load_pytree
from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace
from jmpc.tune._evaluate import PendingSurrogate, fit_surrogates, resolved, start_surrogates

from test_compile_ahead import INITIAL


def _tune(monkeypatch, tmp_path, ahead: bool, backend: str = "inprocess", iters: int = 3, started=None):
    monkeypatch.setenv("JMPC_SURROGATE_AHEAD", "1" if ahead else "0")
    started = [] if started is None else started
    real = ev_mod.PendingSurrogate

    class Seen(real):                 # the real thing, noted when the tuner makes one
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            started.append(self)

    monkeypatch.setattr(ev_mod, "PendingSurrogate", Seen)
    out = str(tmp_path / f"run_{ahead}_{backend}")
    res = AutoMPC(T.SYSTEM, T.TASK, T.dataset(jax.random.key(0)),
                  space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"], initial=INITIAL),
                  scoring=Scoring("toylin", ensemble=3, true_scores="all"), plant=T.PLANT,
                  execution=Execution(backend, batch=3, progress=False), seed=0, out=out).tune(iters)
    return res, started, load_pytree(os.path.join(out, "surrogate.npz"))


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
def test_the_run_is_the_one_without_it(monkeypatch, tmp_path):
    on, started, saved_on = _tune(monkeypatch, tmp_path, True)
    off, none, saved_off = _tune(monkeypatch, tmp_path, False)
    assert len(started) == 1 and not none          # the switch decides, in-process
    assert started[0].done() and started[0].result() is not None
    assert [r["status"] for r in on.history] == ["success"] * 3
    for a, b in zip(off.history, on.history):
        assert a["config"] == b["config"]
        assert (b["cost"], b["score"], b["true_score"]) == (a["cost"], a["score"], a["true_score"])
    for a, b in zip(jax.tree_util.tree_leaves(saved_off), jax.tree_util.tree_leaves(saved_on)):
        np.testing.assert_array_equal(a, b)       # saved for a resumed run, the same members


@pytest.mark.slow   # a worker process starts: about 12 s on the 2-core box
def test_other_backends_train_first(monkeypatch, tmp_path):
    """The process backend's workers are sent params, never a thread's future."""
    res, started, _ = _tune(monkeypatch, tmp_path, True, backend="process")
    assert not started
    assert [r["status"] for r in res.history] == ["success"] * 3


def test_shapes_are_known_at_once_and_match_the_fit():
    data = T.dataset(jax.random.key(1))
    pending = start_surrogates("toylin", {"ridge": 1e-3}, T.SYSTEM, data, 3, jax.random.key(2))
    assert isinstance(pending, PendingSurrogate)
    want = fit_surrogates("toylin", {"ridge": 1e-3}, T.SYSTEM, data, 3, jax.random.key(2))
    got = resolved(pending)
    assert jax.tree_util.tree_structure(pending.shapes) == jax.tree_util.tree_structure(want)
    for s, a, b in zip(jax.tree_util.tree_leaves(pending.shapes), jax.tree_util.tree_leaves(got),
                       jax.tree_util.tree_leaves(want)):
        assert (s.shape, s.dtype) == (a.shape, a.dtype)
        np.testing.assert_array_equal(a, b)
    assert resolved(want) is want


def test_a_failing_surrogate_fails_the_run_with_its_error(monkeypatch, tmp_path):
    def broken(model, holdout, members, key):
        out = real(model, holdout, members, key)
        if not isinstance(jax.tree_util.tree_leaves(out)[0], jax.core.Tracer):   # the shapes pass, the fit fails
            raise JmpcError("surrogate fit broke")
        return out

    real = ev_mod._fit_members
    monkeypatch.setattr(ev_mod, "_fit_members", broken)
    started = []
    with pytest.raises(JmpcError, match="surrogate fit broke"):
        _tune(monkeypatch, tmp_path, True, started=started)
    assert len(started) == 1 and isinstance(started[0]._future.exception(), JmpcError)   # raised in the thread


def test_off_unless_asked_for(monkeypatch):
    from jmpc.tune._evaluate import surrogate_ahead_default

    monkeypatch.delenv("JMPC_SURROGATE_AHEAD", raising=False)
    assert not surrogate_ahead_default()
    for value, want in (("1", True), ("on", True), ("0", False), ("off", False)):
        monkeypatch.setenv("JMPC_SURROGATE_AHEAD", value)
        assert surrogate_ahead_default() is want
