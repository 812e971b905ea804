"""Objective values against NumPy formulas; task transformers over many tasks; ConfigSpaces."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc import benchmarks, costs
from jmpc.tune import get, names, register
from jmpc.errors import JmpcError


def _plan(n=4, m=1, H=5, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(H + 1, n)), rng.normal(size=(H, m))


def test_quadratic_matches_eq_4_6():
    xs, us = _plan()
    Q, F, R, g = np.array([1.0, 2, 3, 4]), np.array([5.0, 6, 7, 8]), np.array([0.3]), np.array([0.1, -0.2, 0.3, 0.0])
    L = costs.horizon_cost(costs.quadratic(), costs.quadratic_params(Q, F, R, g), jnp.asarray(xs), jnp.asarray(us))
    e = xs - g
    ref = sum(e[t] @ np.diag(Q) @ e[t] + us[t] @ np.diag(R) @ us[t] for t in range(5)) + e[5] @ np.diag(F) @ e[5]
    np.testing.assert_allclose(L, ref, rtol=1e-12)


def test_gaussian_reg_matches_eq_4_8_with_dataset_statistics():
    ds = benchmarks.get("cartpole").generate(jax.random.key(0), 20, 30)
    stats = ds.statistics()
    X, U, _ = ds.transitions()
    mx, Sx, mu, Su = X.mean(0), np.cov(X.T), U.mean(0), np.atleast_2d(np.cov(U.T))
    xs, us = _plan(seed=1)
    p = costs.gaussian_reg_params(stats, 0.7, 0.2)
    L = costs.horizon_cost(costs.gaussian_reg(), p, jnp.asarray(xs), jnp.asarray(us))
    Px, Pu = np.linalg.inv(Sx), np.linalg.inv(Su)
    ref = sum(0.7 * (xs[t] - mx) @ Px @ (xs[t] - mx) for t in range(6)) + \
        sum(0.2 * (us[t] - mu) @ Pu @ (us[t] - mu) for t in range(5))
    np.testing.assert_allclose(L, ref, rtol=1e-9)


def test_bound_penalty_zero_inside_and_quadratic_outside():
    task = benchmarks.get("cartpole").task._replace(x_min=np.array([-1.0, -np.inf, -2, -np.inf]),
                                                    x_max=np.array([1.0, np.inf, 2, np.inf]))
    c, p = costs.bound_penalty(), costs.bound_params(task, 3.0)
    assert c.stage(p, jnp.array([0.5, 100.0, -1.0, -50.0]), jnp.array([19.0]), 0) == 0.0
    v = c.stage(p, jnp.array([1.5, 0.0, -2.5, 0.0]), jnp.array([21.0]), 0)
    np.testing.assert_allclose(v, 3.0 * (0.25 + 0.25 + 1.0))


def test_log_barrier_grows_towards_bound():
    task = benchmarks.get("cartpole").task
    c, p = costs.log_barrier(), costs.bound_params(task, 1.0, key="barrier", sharpness=5.0)
    x = jnp.zeros(4)
    vals = [float(c.stage(p, x, jnp.array([u]), 0)) for u in (0.0, 10.0, 19.0, 19.9, 25.0)]
    assert all(a < b for a, b in zip(vals, vals[1:])) and np.isfinite(vals[-1])


def test_sum_and_scale():
    xs, us = _plan()
    p = {**costs.quadratic_params(np.ones(4), np.ones(4), np.ones(1), np.zeros(4)), "s": jnp.asarray(2.5)}
    q = costs.horizon_cost(costs.quadratic(), p, xs, us)
    np.testing.assert_allclose(costs.horizon_cost(costs.scale(costs.quadratic(), "s"), p, xs, us), 2.5 * q)
    np.testing.assert_allclose(costs.horizon_cost(costs.add(costs.quadratic(), costs.quadratic()), p, xs, us), 2 * q)
    assert costs.add(costs.quadratic(), costs.bound_penalty()).traits.quadratic is False


def test_transformer_serves_many_tasks_with_one_structure():
    bm = benchmarks.get("cartpole-multitask")
    tt = costs.quad_transformer([1, 1, 1, 1], [1, 1, 1, 1], [0.1])
    ps = costs.stack_params([tt.params(t) for t in bm.tasks])
    np.testing.assert_allclose(ps["goal"][:, 2], [-6, -3, 0, 3, 6])
    x = jnp.array([0.0, 0.0, 3.0, 0.0])
    vals = jax.vmap(lambda p: tt.cost.terminal(p, x))(ps)
    np.testing.assert_allclose(vals, [81, 36, 9, 0, 9])


def test_components_and_table_4_1_names():
    assert {"quad", "quad+gaussreg"} <= set(names("objective"))
    system = benchmarks.get("cartpole").system
    cs = get("objective", "quad+gaussreg").space(system)
    expect = {f"qdiagvals{i}" for i in range(1, 5)} | {f"fdiagvals{i}" for i in range(1, 5)} | {"rdiagvals1"} \
        | {"stateregweight", "controlregweight"}
    assert set(cs.keys()) == expect
    cfg = dict(cs.sample_configuration())
    tt = get("objective", "quad+gaussreg").build(cfg, system)
    p = tt.params(benchmarks.get("cartpole").task, (np.zeros(4), np.eye(4), np.zeros(1), np.eye(1)))
    np.testing.assert_allclose(p["quad"]["Q"][2], cfg["qdiagvals3"])
    assert float(p["gaussreg"]["wx"]) == pytest.approx(cfg["stateregweight"])
    # same static structure for any configuration -> the same Cost object (jit caches hit)
    tt2 = get("objective", "quad+gaussreg").build(dict(cs.sample_configuration()), system)
    assert tt2.cost is tt.cost
    with pytest.raises(JmpcError):
        tt.params(benchmarks.get("cartpole").task, None)


def test_user_defined_objective_registers():
    import ConfigSpace as CS

    energy = costs.Cost(lambda p, x, u, t: p["w"] * jnp.sum(u * u), lambda p, x: 0.0 * jnp.sum(x),
                        costs.CostTraits(True, True))
    space = lambda system: CS.ConfigurationSpace({"w": (0.1, 10.0)})
    register(costs.objective_component("test-energy", energy, lambda c, task, s: {"w": jnp.asarray(c["w"])}, space))
    comp = get("objective", "test-energy")
    tt = comp.build({"w": 2.0}, None)
    assert tt.cost.stage(tt.params(None), jnp.zeros(2), jnp.array([3.0]), 0) == 18.0


def test_selected_quad_objective_weights_named_dims_and_tunes_their_goal():
    """selected_quad_component: the NumPy sum over the weighted dims only, with the tuned target."""
    from jmpc.types import System
    system = System(("p", "z", "v", "a"), ("u1", "u2"), 0.1)
    comp = costs.selected_quad_component("sel", system, ("z", "v"), {"v": (0.0, 5.0, 1.0)}, R=0.3)
    cs = comp.space(system)
    assert set(cs) == {"w_z", "w_v", "target_v"} and cs["target_v"].default_value == 1.0
    task = benchmarks.get("cartpole").task._replace(goal=np.array([9.0, -1.0, 2.0, 7.0]))
    tt = comp.build({"w_z": 2.0, "w_v": 5.0, "target_v": 3.5}, system)
    rng = np.random.default_rng(2)
    xs, us = rng.normal(size=(7, 4)), rng.normal(size=(6, 2))
    L = costs.horizon_cost(tt.cost, tt.params(task), jnp.asarray(xs), jnp.asarray(us))
    def stage(x):   # z's goal is the task's (-1), v's is the tuned 3.5; p and a carry no weight
        return 2.0 * (x[1] + 1.0) ** 2 + 5.0 * (x[2] - 3.5) ** 2
    ref = sum(stage(xs[t]) + 0.3 * us[t] @ us[t] for t in range(6)) + stage(xs[6])
    np.testing.assert_allclose(L, ref, rtol=1e-6)
    with pytest.raises(JmpcError, match="unknown state dim 'w'"):
        costs.selected_quad_component("bad", system, ("w",))
    with pytest.raises(JmpcError, match="defined for the state"):
        comp.space(benchmarks.get("pendulum").system)


def test_selected_quad_objective_with_gaussreg_adds_eq_4_8():
    """gaussreg=True: the selected-dims quadratic plus h1 (x - mu_x)^T Sx^+ (x - mu_x) + h2 (u - mu_u)^T Su^+ (u - mu_u)
    at every stage and the state part at the end, from the dataset statistics (NumPy's pinv)."""
    from jmpc.types import System
    system = System(("p", "z", "v"), ("u1",), 0.1)
    comp = costs.selected_quad_component("selg", system, ("z",), {"v": (0.0, 5.0, 1.0)}, R=0.5, gaussreg=True)
    assert set(comp.space(system)) == {"w_z", "target_v", "stateregweight", "controlregweight"}
    tt = comp.build({"w_z": 3.0, "target_v": 2.0, "stateregweight": 0.7, "controlregweight": 0.2}, system)
    rng = np.random.default_rng(4)
    a = rng.normal(size=(3, 3))
    stats = (rng.normal(size=3), a @ a.T + np.eye(3), rng.normal(size=1), np.array([[2.5]]))
    task = benchmarks.get("pendulum").task._replace(goal=np.array([0.0, 1.5, 0.0]))
    xs, us = rng.normal(size=(5, 3)), rng.normal(size=(4, 1))
    L = costs.horizon_cost(tt.cost, tt.params(task, stats), jnp.asarray(xs), jnp.asarray(us))
    Px, Pu = np.linalg.pinv(stats[1]), np.linalg.pinv(stats[3])
    def stage(x):
        return 3.0 * (x[1] - 1.5) ** 2 + 0.7 * (x - stats[0]) @ Px @ (x - stats[0])
    ref = sum(stage(xs[t]) + 0.5 * us[t] @ us[t] + 0.2 * (us[t] - stats[2]) @ Pu @ (us[t] - stats[2])
              for t in range(4)) + stage(xs[4])
    np.testing.assert_allclose(L, ref, rtol=1e-6)
    with pytest.raises(JmpcError, match="needs dataset statistics"):
        tt.params(task)


def test_halfcheetah_objective_is_the_thesis_choice_of_dims():
    """The registered ``cheetah`` objective weights rootz, the forward velocity and the front leg's
    three angles (thesis 5.4) and tunes the target forward velocity."""
    import jmpc.tune.halfcheetah_objective  # noqa: F401 - registers it
    bm = benchmarks.get("halfcheetah")
    assert bm.objectives == ("cheetah",) and {"cheetah", "cheetah+gaussreg"} <= set(names("objective"))
    assert set(get("objective", "cheetah+gaussreg").space(bm.system)) == {
        "w_q_rootz", "w_v_rootx", "w_q_fthigh", "w_q_fshin", "w_q_ffoot", "target_v_rootx", "stateregweight",
        "controlregweight"}
    cs = get("objective", "cheetah").space(bm.system)
    assert set(cs) == {"w_q_rootz", "w_v_rootx", "w_q_fthigh", "w_q_fshin", "w_q_ffoot", "target_v_rootx"}
    tt = get("objective", "cheetah").build(dict(cs.get_default_configuration()), bm.system)
    p = tt.params(bm.task)["cheetah"]
    idx = [bm.system.state_names.index(d) for d in ("q_rootz", "v_rootx", "q_fthigh", "q_fshin", "q_ffoot")]
    assert np.flatnonzero(np.asarray(p["Q"])).tolist() == sorted(idx)
    assert float(tt.params(bm.task)["goal"][bm.system.state_names.index("v_rootx")]) == 2.0
    # registered, it is left out of other systems' spaces unless named
    from jmpc.tune import config_space
    assert "cheetah" not in config_space(benchmarks.get("pendulum").system)["objective"].choices
    assert "cheetah" in config_space(bm.system)["objective"].choices
