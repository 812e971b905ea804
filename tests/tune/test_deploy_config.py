"""A deployed controller (``jmpc.load_controller``, ``jmpc control``) is built at its tuned sizes:
the objective's and optimizer's padded maxima are dropped, the model's kept (its fitted
parameters have the padded shapes)."""
import jax
import pytest

from jmpc import benchmarks
from jmpc.optim import lqr, mppi
from jmpc.tune import AutoMPC, SearchSpace
from jmpc.tune._pipeline import build_pipeline, deploy_config
from jmpc.tune._portfolio import AUTO_MAXIMA
from jmpc.tune._space import plain


def test_deploy_config_builds_the_tuned_sizes():
    bm = benchmarks.get("pendulum")
    data = bm.generate(jax.random.key(0), 10, 50)
    cs = AutoMPC(bm.system, bm.task, data, space=SearchSpace(objectives=["quad"], optimizers=["mppi", "lqr"])).space()
    seen = set()
    for c in map(plain, cs.sample_configuration(400)):
        if c["model"] != "mlp" or c["optimizer"] in seen:
            continue
        seen.add(c["optimizer"])
        d = deploy_config(c)
        assert {k for k in c if k.endswith("_max") and k.startswith("mlp:")} <= set(d)   # the model's stay
        assert not [k for k in d if k.endswith("_max") and k.split(":")[0] in (c["optimizer"], "quad")]
        assert c["quad:gaussreg_max"] == 1 and "quad:gaussreg_max" not in d
        solver = build_pipeline(d, bm.system).solver
        if c["optimizer"] == "mppi":
            assert c["mppi:numtrajs_max"] == AUTO_MAXIMA["mppi:numtrajs_max"] and c["mppi:maxiter_max"] == 3
            assert solver is mppi(horizon=c["mppi:horizon"], numtrajs=c["mppi:numtrajs"], maxiter=c["mppi:maxiter"])
        else:
            fin = c["lqr:ishorizonfinite"] == "true"
            assert solver is lqr(horizon=c["lqr:horizon"] if fin else 20, ishorizonfinite=fin)
        assert build_pipeline(c, bm.system).solver is not solver    # tuning runs the padded program
    assert seen == {"mppi", "lqr"}


@pytest.mark.slow   # about 9 s in one process (the default tier's ~10 minutes, issue 15)
def test_fixed_structure_config_fits_the_padded_mlp_and_plans_the_padded_horizon():
    """The focus phase's configuration (``fixed_structure_config``): the solver's and objective's
    maxima dropped as in ``deploy_config``, and the padded MLP replaced by the unpadded one that
    trains to the same network (``init_width``): the same predictions, to rounding, from a
    smaller program."""
    import numpy as np

    from jmpc.tune._pipeline import fixed_structure_config, structure_key

    bm = benchmarks.get("pendulum")
    data = bm.generate(jax.random.key(0), 6, 30)
    cs = AutoMPC(bm.system, bm.task, data, space=SearchSpace(objectives=["quad"], optimizers=["ilqr"])).space()
    c = next(c for c in map(plain, cs.sample_configuration(400))
             if c["model"] == "mlp" and c["mlp:numhiddenlayers"] < c["mlp:numhiddenlayers_max"])
    f = fixed_structure_config(c)
    assert not [k for k in f if k.endswith("_max")]
    assert f["mlp:init_width"] == c["mlp:hiddensize_max"] and f["ilqr:horizon"] == c["ilqr:horizon"]
    assert structure_key(f) != structure_key(c)
    assert fixed_structure_config(f) == f                     # already at its own sizes
    padded, own = build_pipeline(c, bm.system).model, build_pipeline(f, bm.system).model
    assert own.name.startswith("mlp(") and "padded" in padded.name
    key = jax.random.key(1)
    pp, po = padded.fit(data, key), own.fit(data, key)
    x, u = data.x[:, :-1].reshape(-1, bm.system.n)[:50], data.u.reshape(-1, bm.system.m)[:50]
    step_p, step_o = jax.vmap(padded.step, (None, 0, 0)), jax.vmap(own.step, (None, 0, 0))
    np.testing.assert_allclose(step_o(po, x, u), step_p(pp, x, u), rtol=1e-7, atol=1e-9)
    d = deploy_config(f)
    assert d == f   # a deployed controller of the focus configuration is that configuration
