"""Direct transcription: closed-form LQ (NumPy Riccati), bounds, jit/vmap/grad, and swing-ups of the true plants."""
import jax
import jax.numpy as jnp
import pytest

import jmpc.benchmarks
from jmpc.control import mpc, mpc_params
from jmpc.costs import quad_transformer
from jmpc.optim import transcription
from jmpc.sim import closed_loop
from jmpc.sysid.base import known


def _swingup_J(name, Q, F, R, solver):
    bm = jmpc.benchmarks.get(name)
    tt = quad_transformer(Q, F, R)
    ctrl = mpc(known(bm.plant.step, bm.plant.params), tt.cost, solver)
    params = mpc_params(bm.plant.params, tt.params(bm.task, None), bm.task)
    x0 = jnp.asarray(bm.task.init_states[0])
    run = jax.jit(lambda p: closed_loop(bm.plant.step, bm.plant.params, ctrl, p, x0, bm.task.steps, jax.random.key(0)))
    ro = run(params)
    assert jnp.all(jnp.isfinite(ro.xs))
    assert jnp.all(ro.us >= bm.task.u_min - 1e-9) and jnp.all(ro.us <= bm.task.u_max + 1e-9)
    return float(bm.task.score(ro.xs, ro.us)), ro


# the hand-set quadratic weights (Q, F, R) that `jmpc control` uses for these benchmarks
HAND_WEIGHTS = {"cartpole": ([100.0, 1.0, 1.0, 0.01], [100.0, 10.0, 0.1, 0.01], [0.001]),
                "pendulum": ([100.0, 1.0], [100.0, 1.0], [0.001])}


def _default_dt():
    from jmpc.optim.transcription import COMPONENT

    solver, _ = COMPONENT.build(COMPONENT.space(None).get_default_configuration(), None)
    return solver


@pytest.mark.slow   # 17 s; the CLI default on the cart-pole (test_cli_benchmarks.py) swings up in the default tier
def test_dt_default_configuration_swings_up_cartpole():
    """The default configuration (horizon 20, maxiter 10, qp_maxiter 50) with the hand-set weights:
    J = 23 measured (horizon 10, the old default, gave 147)."""
    J, ro = _swingup_J("cartpole", *HAND_WEIGHTS["cartpole"], _default_dt())
    assert J <= 40, J
    assert float(jnp.mean(ro.info["converged"])) > 0.8


@pytest.mark.slow   # 26 s in the default tier's -O0 build; `jmpc control --optimizer dt` on the pendulum stays there
def test_dt_default_configuration_swings_up_pendulum():
    J, ro = _swingup_J("pendulum", *HAND_WEIGHTS["pendulum"], _default_dt())   # 27 measured
    assert J <= 40, J


# ---------------------------------------------------------------------------------------------
# Linear-quadratic: DT must reach the closed-form finite-horizon LQ solution (NumPy Riccati).

import numpy as np

from jmpc.costs import quadratic, quadratic_params
from jmpc.optim.base import RESULT, Problem, ProblemParams

A_LQ = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.02, 0.0, 1.01]])
B_LQ = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]])
QD, RD, FD_ = np.array([1.0, 0.5, 0.2]), np.array([0.1, 0.3]), np.array([5.0, 2.0, 1.0])
H_LQ = 10


def riccati_plan(x0, Q, R, F, H):
    """u_t = -K_t x_t for sum_t x'Qx + u'Ru + x_H'F x_H (backward Riccati recursion)."""
    P, Ks = F, []
    for _ in range(H):
        K = np.linalg.solve(R + B_LQ.T @ P @ B_LQ, B_LQ.T @ P @ A_LQ)
        P = Q + A_LQ.T @ P @ (A_LQ - B_LQ @ K)
        Ks.append(K)
    x, U = x0, []
    for K in reversed(Ks):
        u = -K @ x
        U.append(u)
        x = A_LQ @ x + B_LQ @ u
    return np.array(U)


def lq_setup(u_bound=1e3, dtype=jnp.float64):
    cost = quadratic()
    problem = Problem(lambda mp, z, u: mp["A"] @ z + mp["B"] @ u, lambda mp, z: z, cost, H_LQ)
    a = lambda v: jnp.asarray(v, dtype)
    mp = {"A": a(A_LQ), "B": a(B_LQ)}
    pp = ProblemParams(mp, jax.tree_util.tree_map(a, quadratic_params(QD, FD_, RD, np.zeros(3))),
                       a(-u_bound * np.ones(2)), a(u_bound * np.ones(2)), a(np.full(3, -np.inf)), a(np.full(3, np.inf)))
    return problem, pp


def dt_plan(solver, problem, pp, x0):
    U, st, info = solver.solve(problem, pp, solver.init(problem, pp, x0, jax.random.key(0)), x0)
    return U, info


@pytest.mark.parametrize("rollout_search", [False, True])
def test_dt_equals_finite_horizon_lq_riccati(rollout_search):
    problem, pp = lq_setup()
    x0 = jnp.array([1.0, -0.5, 0.3])
    solver = transcription(H_LQ, maxiter=8, qp_maxiter=200, tol=1e-9, rollout_search=rollout_search)
    U, info = jax.jit(lambda pp, x0: dt_plan(solver, problem, pp, x0))(pp, x0)
    U_ref = riccati_plan(np.asarray(x0), np.diag(QD), np.diag(RD), np.diag(FD_), H_LQ)
    np.testing.assert_allclose(U, U_ref, atol=1e-6)
    assert int(info["result"]) == RESULT.SUCCESS and bool(info["converged"])
    assert float(info["defect"]) < 1e-8


def test_dt_bounds_hold_and_no_recompile_for_new_weights():
    problem, pp = lq_setup(u_bound=0.3)
    traces = []
    solver = transcription(H_LQ, maxiter=6, qp_maxiter=100)

    @jax.jit
    def f(pp, x0):
        traces.append(1)
        return dt_plan(solver, problem, pp, x0)

    x0 = jnp.array([2.0, -1.0, 0.5])
    U1, i1 = f(pp, x0)
    pp2 = pp._replace(cost={**pp.cost, "quad": {**pp.cost["quad"], "R": 30.0 * pp.cost["quad"]["R"]}})
    U2, _ = f(pp2, x0)
    assert len(traces) == 1 and not np.allclose(U1, U2)
    assert np.all(np.abs(np.asarray(U1)) <= 0.3 + 1e-12) and np.any(np.isclose(np.abs(U1), 0.3))
    U_free = riccati_plan(np.asarray(x0), np.diag(QD), np.diag(RD), np.diag(FD_), H_LQ)
    assert np.max(np.abs(U_free)) > 0.3                        # bounds are active


@pytest.mark.slow   # 23 s; vmap over x0 and model members is also the solver contract's
def test_dt_vmap_over_x0_and_model_params():
    problem, pp = lq_setup()
    solver = transcription(H_LQ, maxiter=4, qp_maxiter=100)
    plan = lambda mp, x0: dt_plan(solver, problem, pp._replace(model=mp), x0)[0]
    f = jax.jit(plan)
    x0s = jnp.array([[1.0, 0.0, 0.0], [0.0, 1.0, -1.0], [0.5, 0.5, 0.5]])
    np.testing.assert_allclose(jax.jit(jax.vmap(plan, in_axes=(None, 0)))(pp.model, x0s),
                               np.stack([f(pp.model, x) for x in x0s]), atol=1e-10)
    mps = jax.tree_util.tree_map(lambda a: jnp.stack([a, 0.97 * a]), pp.model)
    out = jax.jit(jax.vmap(plan, in_axes=(0, None)))(mps, x0s[0])
    for i in range(2):
        np.testing.assert_allclose(out[i], f(jax.tree_util.tree_map(lambda a: a[i], mps), x0s[0]), atol=1e-10)


@pytest.mark.slow
def test_dt_gradient_wrt_cost_weight_matches_finite_differences_and_riccati():
    """Gradients are unrolled through the fixed SQP and ADMM iterations."""
    problem, pp = lq_setup()
    x0 = jnp.array([1.0, -0.5, 0.3])
    solver = transcription(H_LQ, maxiter=3, qp_maxiter=150, tol=1e-12)

    @jax.jit
    def u0(r):
        c = {**pp.cost, "quad": {**pp.cost["quad"], "R": pp.cost["quad"]["R"].at[0].set(r)}}
        return dt_plan(solver, problem, pp._replace(cost=c), x0)[0][0, 0]

    r, e = 0.1, 1e-5
    g = jax.grad(u0)(r)
    fd = (u0(r + e) - u0(r - e)) / (2 * e)
    ric = lambda rr: riccati_plan(np.asarray(x0), np.diag(QD), np.diag([rr, RD[1]]), np.diag(FD_), H_LQ)[0, 0]
    fd_ric = (ric(r + e) - ric(r - e)) / (2 * e)
    np.testing.assert_allclose(g, fd, rtol=1e-4)
    np.testing.assert_allclose(g, fd_ric, rtol=1e-3)


def test_dt_float32_no_nan_and_result_codes():
    problem, pp = lq_setup(u_bound=1.0, dtype=jnp.float32)
    solver = transcription(H_LQ, maxiter=1, qp_maxiter=20)
    x0s = jax.random.uniform(jax.random.key(0), (8, 3), jnp.float32, -5.0, 5.0)
    U, info = jax.jit(jax.vmap(lambda x: dt_plan(solver, problem, pp, x)))(x0s)
    assert U.dtype == jnp.float32 and np.all(np.isfinite(U)) and np.all(np.isfinite(info["cost"]))
    assert np.all(np.abs(U) <= 1.0 + 1e-6)
    assert np.all(np.asarray(info["result"]) == RESULT.MAX_ITERATIONS)   # one iteration cannot certify


def test_dt_registry_and_bad_arguments():
    from jmpc.errors import JmpcError
    from jmpc.optim.transcription import COMPONENT as comp

    assert comp.kind == "optimizer" and comp.name == "dt"
    assert comp.meta.differentiable_model and comp.meta.twice_differentiable_cost
    assert comp.static == ("horizon_max",)
    cs = comp.space(None)
    solver, sp_ = comp.build(cs.get_default_configuration(), None)   # horizon 20 traced under 25
    assert solver.name == "dt" and solver is transcription(horizon=25) and int(sp_["horizon"]) == 20
    assert {"horizon", "horizon_max"} <= set(cs.keys())
    solver, sp_ = comp.build({"horizon": 20}, None)                   # saved before padding: unpadded
    assert solver is transcription(horizon=20) and sp_ == {}
    with pytest.raises(JmpcError):
        transcription(0)


@pytest.mark.slow   # about 30 s: three first MPC steps on the saved 2 x 200 half-cheetah MLP
def test_rollout_search_moves_dt_off_the_zero_plan_on_the_halfcheetah_mlp():
    """The first-step stall found while probing docs/results/optimizer_table.md's half-cheetah row
    (that row's all-zero GPU plans were TF32, ``gpu_precision.md``; this one is on the CPU too): on
    the MLP fitted by that tune (``optimizer_table_runs/halfcheetah_dt_h100_seed0``), the l1-merit
    line search of plain DT rejects every positive step at the first MPC step and plans zero
    controls; with ``rollout_search`` the rolled-out candidates (no defects) are accepted and the plan
    cost falls well below that of the zero-control rollout."""
    import os
    import sys

    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
    sys.path.insert(0, os.path.join(root, "benchmarks"))
    from dt_halfcheetah_probe import load_run

    bm, hist, mp, pl = load_run(os.path.join(root, "docs", "results", "optimizer_table_runs", "halfcheetah_dt_h100_seed0"))
    x0 = jnp.asarray(bm.task.init_states[0])
    p = pl.params(mp, bm.task)
    H = int(hist[1]["config"]["dt:horizon_max"])

    def first(solver):
        ctrl = mpc(pl.model, pl.transformer.cost, solver)
        u, _, info = jax.jit(ctrl.step)(ctrl.init(x0, p, jax.random.key(0)), x0, p)
        return np.asarray(u), float(info["cost"]), float(info["defect"])

    u0, zero_cost, _ = first(transcription(horizon=H, maxiter=1, line_search=(0.0,)))   # the zero-control rollout
    u_plain, c_plain, _ = first(transcription(horizon=H))
    u_roll, c_roll, d_roll = first(transcription(horizon=H, rollout_search=True))
    assert np.all(u0 == 0.0) and np.all(u_plain == 0.0) and c_plain == pytest.approx(zero_cost, rel=1e-6)
    assert np.max(np.abs(u_roll)) > 0.1 and c_roll < 0.5 * zero_cost and d_roll < 1e-4


def _dot_precisions(jaxpr, acc):
    """The ``precision`` of every dot_general in ``jaxpr`` and its sub-jaxprs (scan, cond, ...)."""
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            acc.append(eqn.params["precision"])
        for v in eqn.params.values():
            for w in v if isinstance(v, (tuple, list)) else (v,):
                inner = getattr(w, "jaxpr", w)
                if hasattr(inner, "eqns"):
                    _dot_precisions(inner, acc)
    return acc


@pytest.mark.parametrize("name", ["dt", "qp"])
def test_kkt_solvers_trace_every_product_at_full_precision(name):
    """On a GPU the default float32 product is TF32; under it DT's KKT inverse gave useless steps and
    the half-cheetah plan stayed at zero for a whole closed loop (an H200, session 27: mean |u| 0.0,
    0.307 at full precision, 0.309 on the CPU). Every product of DT's and QP-MPC's solve is HIGHEST,
    whatever the caller's default; a plain product traced beside it keeps the default."""
    from jmpc.optim import qp

    problem, pp = lq_setup()
    x0 = jnp.array([1.0, -0.5, 0.3])
    solver = transcription(H_LQ, maxiter=2, qp_maxiter=5) if name == "dt" else qp(H_LQ)
    state = solver.init(problem, pp, x0, jax.random.key(0))
    jaxpr = jax.make_jaxpr(lambda st, x: solver.solve(problem, pp, st, x))(state, x0).jaxpr
    precisions = _dot_precisions(jaxpr, [])
    assert len(precisions) > 10
    assert set(precisions) == {(jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)}
    assert _dot_precisions(jax.make_jaxpr(lambda a: a @ a)(jnp.eye(3)).jaxpr, []) == [None]
