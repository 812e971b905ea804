"""iLQR: LQ optimum (unbounded and box-bounded, vs NumPy / SciPy), swing-ups, NaN safety, per-lane info."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from lq_reference import lq_box_optimum, lq_cost, lq_optimum

from jmpc import benchmarks
from jmpc.control import mpc, mpc_params
from jmpc.costs import quad_transformer, quadratic, quadratic_params
from jmpc.optim import RESULT, Problem, ProblemParams, ilqr
from jmpc.sim import closed_loop
from jmpc.sysid.base import known, markov_model

A = np.array([[1.0, 0.1, 0.0], [0.2, 1.0, 0.1], [0.0, -0.1, 0.95]])
B = np.array([[0.0, 0.02], [0.05, 0.0], [0.1, 0.1]])
Q, F, R, G = np.array([1.0, 0.5, 0.2]), np.array([4.0, 1.0, 1.0]), np.array([0.3, 0.1]), np.array([0.5, 0.0, 0.0])
X0, H = np.array([1.0, -0.5, 0.3]), 12


def _lin(step=None):
    return markov_model("lin", None, step or (lambda p, x, u: p["A"] @ x + p["B"] @ u))


def _solve(solver, model, lo, hi, x0=X0):
    prob = Problem(model.step, model.observe, quadratic(), H, model.init)
    params = ProblemParams({"A": jnp.asarray(A), "B": jnp.asarray(B)}, quadratic_params(Q, F, R, G),
                           jnp.full(2, lo), jnp.full(2, hi), jnp.full(3, -jnp.inf), jnp.full(3, jnp.inf), {})
    s0 = solver.init(prob, params, jnp.asarray(x0), jax.random.key(0))
    return jax.jit(solver.solve, static_argnums=0)(prob, params, s0, jnp.asarray(x0))


def test_linear_quadratic_reaches_the_closed_form_optimum():
    U, state, info = _solve(ilqr(horizon=H, maxiter=3, mu_init=1e-12), _lin(), -1e6, 1e6)
    np.testing.assert_allclose(U, lq_optimum(A, B, Q, F, R, G, X0, H), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(info["cost"], lq_cost(A, B, Q, F, R, G, X0, np.asarray(U)), rtol=1e-10)
    assert bool(info["converged"]) and int(info["result"]) == RESULT.SUCCESS


@pytest.mark.slow   # 16 s: an unrolled variant, not the default solver
def test_full_unroll_is_its_own_solver_with_the_same_optimum():
    # unroll=True == 1 as a cache key: it must not hand back the rolled solver
    rolled, full = ilqr(horizon=H, maxiter=3, mu_init=1e-12), ilqr(horizon=H, maxiter=3, mu_init=1e-12, unroll=True)
    assert full is not rolled and full is ilqr(horizon=H, maxiter=3, mu_init=1e-12, unroll=H)
    assert rolled is ilqr(H, 3, mu_init=1e-12)
    U, _, _ = _solve(full, _lin(), -1e6, 1e6)
    np.testing.assert_allclose(U, lq_optimum(A, B, Q, F, R, G, X0, H), rtol=1e-7, atol=1e-9)


def test_default_regularisation_converges_to_optimum():
    U, _, _ = _solve(ilqr(horizon=H, maxiter=8), _lin(), -1e6, 1e6)
    np.testing.assert_allclose(U, lq_optimum(A, B, Q, F, R, G, X0, H), rtol=1e-5, atol=1e-7)


def test_box_bounds_reach_the_box_qp_optimum():
    x0 = np.array([3.0, -2.0, 1.0])
    ref = lq_box_optimum(A, B, Q, F, R, G, x0, H, -0.4, 0.4)
    assert np.sum(np.isclose(np.abs(ref), 0.4)) >= 3, "test needs active bounds"
    U, _, info = _solve(ilqr(horizon=H, maxiter=25, mu_init=1e-9), _lin(), -0.4, 0.4, x0)
    assert np.all(np.abs(U) <= 0.4 + 1e-15)
    np.testing.assert_allclose(U, ref, atol=1e-5)
    np.testing.assert_allclose(info["cost"], lq_cost(A, B, Q, F, R, G, x0, ref), rtol=1e-8)


def test_nan_model_keeps_a_finite_plan():
    def step(p, x, u):  # undefined (NaN) for |u| > 0.05
        return jnp.where(jnp.max(jnp.abs(u)) > 0.05, jnp.nan, 1.0) * (p["A"] @ x + p["B"] @ u)

    U, state, info = _solve(ilqr(horizon=H, maxiter=3), _lin(step), -1.0, 1.0)
    assert np.all(np.isfinite(U)) and np.isfinite(info["cost"])
    assert np.all(np.abs(U) <= 0.05 + 1e-12)
    assert float(state.mu) > 1e-3  # failed steps raised the LM regularisation


def test_per_lane_info_under_vmap():
    model = _lin()
    prob = Problem(model.step, model.observe, quadratic(), H, model.init)
    solver = ilqr(horizon=H, maxiter=2)
    params = ProblemParams({"A": jnp.asarray(A), "B": jnp.asarray(B)}, quadratic_params(Q, F, R, G),
                           jnp.full(2, -1e6), jnp.full(2, 1e6), jnp.full(3, -jnp.inf), jnp.full(3, jnp.inf), {})
    x0s = jnp.stack([jnp.asarray(X0), 10 * jnp.asarray(X0)])
    s0 = jax.vmap(lambda x: solver.init(prob, params, x, jax.random.key(0)))(x0s)
    # lane 0 starts at its optimum (warm start), lane 1 from zeros far away
    s0 = s0._replace(U=s0.U.at[0].set(lq_optimum(A, B, Q, F, R, G, X0, H)))
    U, s, info = jax.jit(jax.vmap(lambda st, x: solver.solve(prob, params, st, x)))(s0, x0s)
    assert info["converged"].shape == (2,) and info["result"].shape == (2,)
    assert bool(info["converged"][0]) and int(info["result"][0]) == RESULT.SUCCESS
    assert not bool(info["converged"][1]) and int(info["result"][1]) == RESULT.MAX_ITERATIONS


SWINGUP = {
    "cartpole": ([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001]),
    "pendulum": ([100, 1], [100, 1], [0.001]),
}


@pytest.mark.parametrize("name", ["cartpole", "pendulum"])
def test_swing_up_with_true_model(name):
    bm = benchmarks.get(name)
    tt = quad_transformer(*SWINGUP[name])
    ctrl = mpc(known(bm.plant.step, bm.plant.params), tt.cost, ilqr(horizon=20, maxiter=2))
    params = mpc_params(bm.plant.params, tt.params(bm.task), bm.task)
    ro = jax.jit(lambda p, x0: closed_loop(bm.plant.step, bm.plant.params, ctrl, p, x0, 200, jax.random.key(0)))(
        params, jnp.asarray(bm.task.init_states[0]))
    J = float(bm.task.score(ro.xs, ro.us))
    assert J <= 40.0, J
    assert np.all(np.abs(ro.us) <= bm.task.u_max + 1e-12)
