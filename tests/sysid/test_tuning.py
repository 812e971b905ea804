import numpy as np
import pytest

from jmpc import components
from jmpc.errors import JmpcError
from jmpc.sysid.tuning import _safe_cost, tune_model


@pytest.mark.slow  # ~30-50 s on 2 shared cores (SMAC start-up + one compile per history)
def test_smac_tunes_arx_and_crashing_configs_cost_not_the_run(pendulum_data):
    bm, ds = pendulum_data
    comp = components.get("model", "arx")

    def flaky(config, system):  # even history fails: an exception inside fit
        m = comp.build(config, system)
        if config["history"] % 2 == 0:
            return m._replace(fit=lambda d, k: (_ for _ in ()).throw(RuntimeError("boom")))
        return m

    res = tune_model("arx", ds.take(np.arange(12)), bm.system, iters=4, seed=1,
                     component=comp._replace(build=flaky), crash_cost=123.0)
    costs = {c["history"]: v for c, v in res.history}
    assert len(res.history) == 4 and any(h % 2 == 0 for h in costs)  # SMAC proposed failing ones too
    assert all(v == 123.0 for h, v in costs.items() if h % 2 == 0)
    assert all(v < 123.0 for h, v in costs.items() if h % 2 == 1)
    assert res.config["history"] % 2 == 1 and res.val_rmse == min(costs.values())
    assert np.isfinite(res.test_rmse) and np.isfinite(res.test_rmse_1step)


def test_registry_has_all_models():
    assert {"arx", "koopman", "sindy", "gp", "mlp"} <= set(components.names("model"))
    for name in ("arx", "koopman", "sindy", "gp", "mlp"):
        comp = components.get("model", name)
        cs = comp.space(None)
        m1 = comp.build(dict(cs.get_default_configuration()), None)
        m2 = comp.build(dict(cs.get_default_configuration()), None)
        assert m1.step is m2.step and m1.init is m2.init and m1.update is m2.update and m1.observe is m2.observe
        assert comp.meta == m1.traits


def test_unknown_model_is_jmpc_error():
    try:
        components.get("model", "nope")
    except JmpcError as e:
        assert "nope" in str(e)
    else:
        raise AssertionError


def test_failing_or_nan_fit_costs_crash_cost(pendulum_data):
    bm, ds = pendulum_data
    comp = components.get("model", "koopman")
    small = ds.take(np.arange(3))
    boom = comp._replace(build=lambda c, s: comp.build(c, s)._replace(fit=lambda d, k: 1 / 0))
    assert _safe_cost("koopman", {}, bm.system, small, small, None, 5, boom, 77.0) == 77.0
    import jax.numpy as jnp
    nan = comp._replace(build=lambda c, s: comp.build(c, s)._replace(
        fit=lambda d, k: jax_tree_nan(comp.build(c, s).fit(d, k))))
    assert _safe_cost("koopman", {}, bm.system, small, small, None, 5, nan, 77.0) == 77.0
    ok = _safe_cost("koopman", {}, bm.system, small, small, None, 5, comp, 77.0)
    assert 0 < ok < 77.0


def jax_tree_nan(p):
    import jax
    return jax.tree.map(lambda a: a * float("nan"), p)
