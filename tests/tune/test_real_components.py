"""Short tuning runs with the real components on cart-pole (the toys elsewhere isolate faults):
MLP + iLQR, ARX + LQR, and an auto space whose first configuration is a sparse GP."""
import jax
import numpy as np
import pytest

from jmpc import benchmarks
from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace


@pytest.fixture(scope="module")
def cartpole():
    bm = benchmarks.get("cartpole")
    return bm, bm.generate(jax.random.key(0), 16, 60)


def _run(bm, data, space, iters=2, scoring=Scoring(surrogate_config={"numhiddenlayers": 1, "hiddensize1": 32,
                                                                       "activation": "tanh", "learnrate": 1e-2})):
    res = AutoMPC(bm.system, bm.task, data, space=space, scoring=scoring, plant=bm.plant,
                  execution=Execution("inprocess"), seed=0).tune(iters)
    assert res.iterations == iters
    assert all(r["status"] in ("success", "nonfinite") for r in res.history), [r["message"] for r in res.history]
    assert any(r["status"] == "success" for r in res.history)
    assert res.model_params is not None and np.isfinite(res.true_score)
    return res


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_mlp_ilqr(cartpole):
    bm, data = cartpole
    res = _run(bm, data, SearchSpace(["mlp"], ["quad"], ["ilqr"], fixed={
        "mlp:numhiddenlayers": 1, "mlp:hiddensize1": 16, "ilqr:horizon": 8}))
    assert 0 <= res.true_score <= 201 and res.best_config["optimizer"] == "ilqr"


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_arx_lqr(cartpole):
    bm, data = cartpole
    res = _run(bm, data, SearchSpace(["arx"], ["quad"], ["lqr"]))
    assert res.best_config["model"] == "arx" and res.model_params.coef.shape[0] == res.best_config["arx:history"]


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_auto_space_with_a_gp_first(cartpole):
    bm, data = cartpole
    gp_first = {"model": "gp", "gp:inducingcount": 16, "objective": "quad", "optimizer": "mppi",
                "mppi:horizon": 8, "mppi:numtrajs": 50, "mppi:maxiter": 1, "mppi:noisemagn": 0.2,
                "mppi:costscale": 1.0, "mppi:noisecorr": 0.0, "mppi:noisedecay": 1.0,
                **{f"quad:{p}{i}": 1.0 for p, k in (("qdiagvals", 4), ("fdiagvals", 4), ("rdiagvals", 1))
                   for i in range(1, k + 1)}}
    # the padded MPPI maxima follow the fixed sizes (else 1000 samples would be rolled out for 50)
    res = _run(bm, data, SearchSpace(objectives=["quad"], fixed={"mppi:horizon": 8, "mppi:numtrajs": 50},
                                     initial=[gp_first]), iters=1)
    assert res.history[0]["config"]["model"] == "gp" and res.history[0]["status"] == "success"
