"""The joint configuration space: prefixes, conditions, forbidden pairs from declared traits, overrides."""
import pytest
from ConfigSpace import Configuration
from ConfigSpace.exceptions import ForbiddenValueError

import tune_toys as T
from jmpc.errors import JmpcError
from jmpc.optim.base import Requirements
from jmpc.sysid.base import ModelTraits
from jmpc.tune import compatible, config_space, names, split_config


def test_forbids_pairs_the_traits_exclude():
    cs = config_space(T.SYSTEM, models=["toylin", "toystep"], objectives=["toyquad"],
                      optimizers=["toygreedy", "toylinonly"], seed=0)
    # toystep is neither linear nor differentiable: no optimizer may take it
    for opt in ("toygreedy", "toylinonly"):
        vals = {"model": "toystep", "objective": "toyquad", "optimizer": opt, "toystep:ridge": 1e-3,
                "toyquad:q1": 1.0, "toyquad:q2": 1.0, "toyquad:r": 0.1,
                f"{opt}:candidates": 7, f"{opt}:scale": 1.0}
        with pytest.raises(ForbiddenValueError):
            Configuration(cs, values=vals)
    seen = set()
    for c in cs.sample_configuration(300):
        seen.add((c["model"], c["optimizer"]))
        assert c["model"] != "toystep"
        # only the chosen components' hyperparameters are active
        assert all(k.split(":")[0] in (c["model"], c["objective"], c["optimizer"]) for k in dict(c) if ":" in k)
    assert seen == {("toylin", "toygreedy"), ("toylin", "toylinonly")}


def test_compatibility_rules():
    lin, nonlin, nondiff = ModelTraits(linear=True), ModelTraits(linear=False), ModelTraits(differentiable=False)
    lqr_like, ilqr_like = Requirements(linear_model=True, quadratic_cost=True), Requirements(differentiable_model=True)
    assert compatible("model", lin, "optimizer", lqr_like)
    assert not compatible("model", nonlin, "optimizer", lqr_like)
    assert compatible("model", nonlin, "optimizer", ilqr_like)
    assert not compatible("model", nondiff, "optimizer", ilqr_like)


def test_catalog_qp_needs_linear_model_lqr_a_differentiable_one():
    assert {"lqr", "qp", "ilqr"} <= set(names("optimizer")) and {"arx", "mlp"} <= set(names("model"))
    cs = config_space(T.SYSTEM, models=["arx", "mlp"], objectives=["quad"], optimizers=["lqr", "qp", "ilqr"])
    pairs = {(c["model"], c["optimizer"]) for c in cs.sample_configuration(400)}
    assert ("mlp", "qp") not in pairs            # QP-MPC needs a model linear in (z, u)
    # LQR linearises at the goal: any differentiable model (thesis Table 5.2 pairs it with SINDy)
    assert {("arx", "qp"), ("arx", "lqr"), ("mlp", "lqr"), ("mlp", "ilqr")} <= pairs


def test_excluded_pairs_only_while_both_classes_are_free():
    # the first listed pair (toylin, toygreedy) is excluded: the default moves to a legal pair
    cs = config_space(T.SYSTEM, models=["toylin", "mlp"], objectives=["toyquad"],
                      optimizers=["toygreedy", "toylinonly"], exclude=[("toylin", "toygreedy")])
    pairs = {(c["model"], c["optimizer"]) for c in cs.sample_configuration(300)}
    assert ("toylin", "toygreedy") not in pairs and ("toylin", "toylinonly") in pairs and ("mlp", "toygreedy") in pairs
    d = cs.get_default_configuration()
    assert (d["model"], d["optimizer"]) != ("toylin", "toygreedy")
    # a fixed optimizer (or model) is the user's choice: the pair stays
    one = config_space(T.SYSTEM, models=["toylin", "mlp"], objectives=["toyquad"], optimizers=["toygreedy"],
                       exclude=[("toylin", "toygreedy")])
    assert "toylin" in {c["model"] for c in one.sample_configuration(100)}


def test_auto_space_leaves_out_dt_over_arx_and_koopman():
    import jax
    from jmpc import benchmarks
    from jmpc.tune import AutoMPC, SearchSpace
    from jmpc.tune._portfolio import AUTO_EXCLUDED

    bm = benchmarks.get("pendulum")
    data = bm.generate(jax.random.key(0), 4, 30)
    auto = AutoMPC(bm.system, bm.task, data, space=SearchSpace()).space()
    pairs = {(c["model"], c["optimizer"]) for c in auto.sample_configuration(2000)}
    assert set(AUTO_EXCLUDED) == {("arx", "dt"), ("koopman", "dt")} and not pairs & set(AUTO_EXCLUDED)
    assert {("arx", "qp"), ("koopman", "qp"), ("sindy", "dt"), ("mlp", "dt")} <= pairs
    named = AutoMPC(bm.system, bm.task, data, space=SearchSpace(optimizers=["dt"])).space()
    assert ("arx", "dt") in {(c["model"], c["optimizer"]) for c in named.sample_configuration(300)}


def test_fix_bound_freeze():
    cs = config_space(T.SYSTEM, models=["toylin"], objectives=["toyquad"], optimizers=["toygreedy"],
                      fixed={"toygreedy:candidates": 9}, bounds={"toyquad:r": (0.01, 0.02)},
                      freeze=["toyquad:q1"])
    for c in cs.sample_configuration(50):
        assert c["toygreedy:candidates"] == 9 and c["toyquad:q1"] == 1.0
        assert 0.01 <= c["toyquad:r"] <= 0.02
    parts = split_config(cs.sample_configuration())
    assert parts["optimizer"] == ("toygreedy", {"candidates": 9, "scale": parts["optimizer"][1]["scale"]})
    with pytest.raises(JmpcError, match="unknown hyperparameter"):
        config_space(T.SYSTEM, models=["toylin"], objectives=["toyquad"], optimizers=["toygreedy"],
                     fixed={"toygreedy:nosuch": 1})
    with pytest.raises(JmpcError, match="not legal"):
        config_space(T.SYSTEM, models=["toylin"], objectives=["toyquad"], optimizers=["toygreedy"],
                     fixed={"toygreedy:candidates": 100})


def test_fixing_a_parent_resolves_its_conditions():
    cs = config_space(T.SYSTEM, models=["mlp"], objectives=["toyquad"], optimizers=["toygreedy"],
                      fixed={"mlp:numhiddenlayers": 2})
    for c in cs.sample_configuration(30):
        d = dict(c)
        assert "mlp:hiddensize2" in d and "mlp:hiddensize3" not in d


def test_padded_mlp_maxima_bound_the_sizes_and_resolve_conditions():
    from jmpc import benchmarks

    system = benchmarks.get("cartpole").system
    cs = config_space(system, ["mlp"], ["quad"], ["ilqr"], fixed={"mlp:numhiddenlayers_max": 2, "mlp:hiddensize_max": 64})
    assert (cs["mlp:numhiddenlayers"].lower, cs["mlp:numhiddenlayers"].upper) == (1, 2)
    assert all(cs[f"mlp:hiddensize{i}"].upper == 64 for i in (1, 2))
    assert "mlp:hiddensize3" not in cs and "mlp:hiddensize4" not in cs   # conditions that can no longer hold
    off = config_space(system, ["mlp"], ["quad"], ["ilqr"], fixed={"mlp:numhiddenlayers": 2, "mlp:hiddensize1": 32})
    # padding stays off, and an off maximum is no dimension of the space SMAC models
    assert "mlp:numhiddenlayers_max" not in off and "mlp:hiddensize_max" not in off
    assert "arx:history_max" not in config_space(system, ["arx"], ["quad"], ["lqr"])
    assert config_space(system, ["arx"], ["quad"], ["lqr"], fixed={"arx:history_max": 6})["arx:history"].upper == 6
