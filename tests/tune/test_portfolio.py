"""The portfolio initial design for class-free tuning (``--model auto --optimizer auto``): rate
detection against data whose kinematics are known by construction, the weight rule, and the
configurations it hands SMAC (legal in the space, the space's restrictions respected)."""
import jax
import numpy as np
import pytest
from ConfigSpace import Configuration

from jmpc import benchmarks
from jmpc.data import make_dataset
from jmpc.tasks import make_task, threshold_metric
from jmpc.tune import config_space
from jmpc.tune._portfolio import portfolio, rate_dims, task_weights
from jmpc.types import System

DT = 0.05


def _integrator_data(seed=0, trajectories=8, steps=60):
    """Trajectories of (p, v, w): p' = v (Euler, exact), w a random walk unrelated to p and v."""
    rng = np.random.default_rng(seed)
    x = np.zeros((trajectories, steps + 1, 3))
    u = rng.uniform(-1, 1, (trajectories, steps, 1))
    x[:, 0] = rng.normal(size=(trajectories, 3))
    for t in range(steps):
        p, v, w = x[:, t].T
        x[:, t + 1] = np.stack([p + DT * v, v + DT * u[:, t, 0], w + 0.1 * rng.normal(size=trajectories)], 1)
    return make_dataset(x, u)


def _angle_data(seed=0, trajectories=8, steps=60):
    """An angle logged as (cos, sin) with its rate omega: sin' = cos * omega, cos' = -sin * omega."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(-np.pi, np.pi, trajectories)
    om = rng.normal(size=trajectories)
    xs, us = [], []
    for t in range(steps + 1):
        xs.append(np.stack([np.cos(th), np.sin(th), om], 1))
        a = rng.uniform(-2, 2, trajectories)
        us.append(a)
        th, om = th + 1e-3 * om, om + 1e-3 * a     # a fine step: the finite differences are the derivatives
    return make_dataset(np.stack(xs, 1), np.stack(us[:-1], 1)[..., None]), 1e-3


def test_rate_dims_finds_the_integrated_rate_and_nothing_else():
    assert rate_dims(_integrator_data(), DT) == {1}
    rng = np.random.default_rng(1)
    noise = make_dataset(rng.normal(size=(6, 41, 3)), rng.normal(size=(6, 40, 1)))
    assert rate_dims(noise, DT) == set()


def test_rate_dims_of_an_angle_logged_as_cos_sin():
    data, dt = _angle_data()
    assert rate_dims(data, dt) == {2}


@pytest.mark.parametrize("name, rates", [("cartpole", {1, 3}), ("pendulum", {1}), ("pendulum-torque", {2})])
def test_rate_dims_of_the_builtin_plants(name, rates):
    bm = benchmarks.get(name)
    assert rate_dims(bm.generate(jax.random.key(0), 20, 100), bm.system.dt) == rates


def test_task_weights_follow_the_metric_and_the_rates():
    system = System(("p", "v", "w"), ("u",), DT)
    task = make_task(system, threshold_metric(0.1, (0, 1)), [-1.0], [1.0], [[1.0, 0.0, 0.0]], 50, [0.0, 0.0, 0.0])
    w = task_weights(task, _integrator_data(), goal_weight=50.0, rate_weight=2.0, other_rate_weight=0.5,
                     control_weight=0.03, terminal=3.0)
    # p scored, not a rate: goal weight; v scored rate: rate weight; w unscored non-rate: rate weight
    assert [w[f"quad:qdiagvals{i}"] for i in (1, 2, 3)] == [50.0, 2.0, 2.0]
    assert [w[f"quad:fdiagvals{i}"] for i in (1, 2, 3)] == [150.0, 6.0, 6.0]
    assert w["quad:rdiagvals1"] == 0.03


@pytest.fixture(scope="module")
def cartpole():
    bm = benchmarks.get("cartpole")
    return bm, bm.generate(jax.random.key(0), 20, 100)


def _hints(bm, data):
    return {**task_weights(bm.task, data), **task_weights(bm.task, data, name="quad+gaussreg")}


def test_portfolio_configurations_are_legal_and_distinct(cartpole):
    bm, data = cartpole
    cs = config_space(bm.system)
    configs = portfolio(cs, _hints(bm, data))
    assert len(configs) >= 5
    for c in configs:
        Configuration(cs, values=c).check_valid_configuration()
    assert len({tuple(sorted(c.items())) for c in configs}) == len(configs)
    pairs = [(c["model"], c["optimizer"]) for c in configs]
    assert pairs[0] == ("sindy", "ilqr") and ("mlp", "ilqr") in pairs and ("arx", "lqr") in pairs
    assert configs[0]["quad:qdiagvals1"] == 100.0 and configs[0]["quad:rdiagvals1"] == 1e-3


def test_portfolio_respects_the_space(cartpole):
    bm, data = cartpole
    only = portfolio(config_space(bm.system, models=["sindy", "arx"], optimizers=["ilqr", "lqr"]), _hints(bm, data))
    assert {(c["model"], c["optimizer"]) for c in only} == {("sindy", "ilqr"), ("arx", "lqr")}
    bounded = portfolio(config_space(bm.system, models=["mlp"], optimizers=["ilqr"],
                                     bounds={"ilqr:horizon": (5, 30)}), _hints(bm, data))
    assert [c["ilqr:horizon"] for c in bounded] == [20]   # the 40 variant is outside: it falls back and merges
    control = portfolio(config_space(bm.system, kinds=("objective", "optimizer")), _hints(bm, data))
    assert control and all("model" not in c for c in control)


def test_a_budget_smaller_than_the_portfolio_runs_its_head():
    """Two trials with seven portfolio configurations: SMAC evaluates the first two, in order."""
    import tune_toys as T
    from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace

    data = T.dataset(jax.random.key(0))
    from jmpc.tune._space import plain

    cs = config_space(T.SYSTEM, ["toylin"], ["toyquad"], ["toygreedy"], seed=3)
    initial = [plain(c) for c in cs.sample_configuration(7)]
    res = AutoMPC(T.SYSTEM, T.TASK, data, space=SearchSpace(["toylin"], ["toyquad"], ["toygreedy"], initial=initial),
                  scoring=Scoring("toylin"), execution=Execution("inprocess", imports=["tune_toys"]), plant=T.PLANT,
                  seed=0).tune(2)
    assert res.iterations == 2 and [r["config"] for r in res.history] == initial[:2]


def test_auto_mode_pads_model_sizes_to_one_structure_per_class(cartpole):
    """With the model class free, the auto space declares AUTO_MAXIMA: each class's sizes become
    traced data (configurations of one class pair differing only in sizes share a structure key),
    and the maxima bound the ranges SMAC samples. A user's own size or maximum, a fixed class, or
    ``pad=False`` keeps that component's structure static."""
    from jmpc.tune import AutoMPC, SearchSpace
    from jmpc.tune._pipeline import structure_key
    from jmpc.tune._portfolio import AUTO_MAXIMA
    from jmpc.tune._space import plain

    bm, data = cartpole
    auto = lambda **kw: AutoMPC(bm.system, bm.task, data, space=SearchSpace(**kw)).space()
    cs = auto()
    for name, top in AUTO_MAXIMA.items():
        assert cs[name].value == top, name
    assert (cs["mlp:numhiddenlayers"].upper, cs["mlp:hiddensize1"].upper, cs["arx:history"].upper) == (3, 64, 5)

    def model_structures(space):
        keys = {}
        for c in map(plain, space.sample_configuration(300)):
            keys.setdefault(c["model"], set()).add(structure_key(c)[0])   # the model's part
        return {m: len(k) for m, k in keys.items()}

    # only the MLP's controlaffine (a different network output) stays static
    builtin = {"arx": 1, "gp": 1, "koopman": 1, "sindy": 1, "mlp": 2}   # (other tests register toy classes)
    assert {m: k for m, k in model_structures(cs).items() if m in builtin} == builtin
    unpadded = model_structures(auto(pad=False))
    assert all(unpadded[m] > 2 for m in ("arx", "sindy", "koopman", "mlp")), unpadded
    assert "mlp:hiddensize_max" not in auto(pad=False)
    mine = auto(fixed={"mlp:hiddensize1": 32})
    assert "mlp:hiddensize_max" not in mine and mine["arx:history_max"].value == 5
    assert "arx:history_max" not in auto(fixed={"model": "arx"})
    assert "sindy:polydegree_max" not in auto(bounds={"sindy:polydegree": (2, 5)})


def test_auto_mode_gives_one_program_per_model_optimizer_pair(cartpole):
    """Beyond the model sizes: with AUTO_MAXIMA the objective class (quad compiles as
    quad+gaussreg at weight 0), LQR's finite/infinite choice and MPPI's iteration count are
    traced too, so every configuration of a (model, optimizer) pair (the MLP's controlaffine
    apart) has one structure key, and the built pipelines share their functions (one program)."""
    from jmpc.tune import AutoMPC, SearchSpace
    from jmpc.tune._pipeline import build_pipeline, structure_key
    from jmpc.tune._space import plain

    bm, data = cartpole
    builtin = {"arx", "gp", "koopman", "sindy", "mlp"}
    only = dict(objectives=["quad", "quad+gaussreg"], optimizers=["dt", "ilqr", "lqr", "mppi", "qp"])  # no toys
    cs = AutoMPC(bm.system, bm.task, data, space=SearchSpace(**only)).space()
    assert (cs["mppi:maxiter"].upper, cs["mppi:numtrajs"].upper) == (3, 200)
    groups: dict = {}
    for c in map(plain, cs.sample_configuration(1500)):
        if c["model"] in builtin:
            groups.setdefault((c["model"], c["optimizer"], c.get("mlp:controlaffine")), []).append(c)
    seen = {(c["objective"], c.get("lqr:ishorizonfinite"), c.get("mppi:maxiter"))
            for cfgs in groups.values() for c in cfgs}
    assert {o for o, _, _ in seen} >= {"quad", "quad+gaussreg"}
    assert {f for _, f, _ in seen} >= {"true", "false"} and {i for _, _, i in seen} >= {1, 2, 3}
    for pair, cfgs in groups.items():
        assert len({structure_key(c) for c in cfgs}) == 1, pair
    for opt in ("lqr", "mppi", "ilqr"):   # the same function objects: one compiled program
        cfgs = groups[("sindy", opt, None)]
        variants = {(c["objective"], c.get("lqr:ishorizonfinite"), c.get("mppi:maxiter")): c for c in cfgs}
        keys = {build_pipeline(c, bm.system).key for c in variants.values()}
        assert len(variants) > 1 and len(keys) == 1, opt
    # pad=False: the classes stay static parts of the structure
    off = AutoMPC(bm.system, bm.task, data, space=SearchSpace(pad=False, **only)).space()
    keys = {structure_key(c) for c in map(plain, off.sample_configuration(600))
            if c["model"] == "sindy" and c["optimizer"] == "lqr"}
    assert len(keys) > 1


def test_an_asked_for_portfolio_on_a_space_no_pair_fits_starts_from_the_task_weights(cartpole):
    """Direct transcription alone (no pair names it): the plain portfolio is empty, so SMAC would
    start from Sobol; with ``fallback`` (``SearchSpace(portfolio=True)``) it is one configuration,
    the space's defaults with the task's weights. A space some pair fits is unchanged by it."""
    bm, data = cartpole
    dt = config_space(bm.system, objectives=["quad"], optimizers=["dt"], kinds=("objective", "optimizer"))
    assert portfolio(dt, _hints(bm, data)) == []
    (only,) = portfolio(dt, _hints(bm, data), fallback=True)
    Configuration(dt, values=only).check_valid_configuration()
    weights = task_weights(bm.task, data)
    assert only["optimizer"] == "dt" and all(only[k] == v for k, v in weights.items())
    assert only["dt:horizon"] == dt["dt:horizon"].default_value
    ilqr = config_space(bm.system, objectives=["quad"], optimizers=["ilqr"], kinds=("objective", "optimizer"))
    assert portfolio(ilqr, _hints(bm, data), fallback=True) == portfolio(ilqr, _hints(bm, data))
