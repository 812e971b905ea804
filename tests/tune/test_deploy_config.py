"""A deployed controller (``jmpc.load_controller``, ``jmpc control``) is built at its tuned sizes:
the objective's and optimizer's padded maxima are dropped, the model's kept (its fitted
parameters have the padded shapes)."""
import jax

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
