"""MPPI: reaches the LQ optimum on a linear-quadratic problem (sampling tolerance); keyed; swing-ups."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from lq_reference import lq_cost, lq_optimum

from jmpc import benchmarks
from jmpc.control import mpc, mpc_params
from jmpc.costs import quad_transformer, quadratic, quadratic_params
from jmpc.optim import Problem, ProblemParams, mppi, mppi_params
from jmpc.sim import closed_loop
from jmpc.sysid.base import known, markov_model

A = np.array([[1.0, 0.1], [-0.1, 0.95]])
B = np.array([[0.0], [0.1]])
Q, F, R, G = np.array([1.0, 0.1]), np.array([5.0, 0.5]), np.array([0.05]), np.array([0.5, 0.0])
X0, H = np.array([2.0, 0.0]), 10
LIN = markov_model("lin", None, lambda p, x, u: p["A"] @ x + p["B"] @ u)


def _solve(solver, sp, key, U0=None):
    prob = Problem(LIN.step, LIN.observe, quadratic(), H, LIN.init)
    params = ProblemParams({"A": jnp.asarray(A), "B": jnp.asarray(B)}, quadratic_params(Q, F, R, G),
                           jnp.array([-10.0]), jnp.array([10.0]), jnp.full(2, -jnp.inf), jnp.full(2, jnp.inf), sp)
    s0 = solver.init(prob, params, jnp.asarray(X0), key)
    if U0 is not None:
        s0 = s0._replace(U=U0)
    return jax.jit(solver.solve, static_argnums=0)(prob, params, s0, jnp.asarray(X0))


def test_linear_quadratic_reaches_lq_optimum():
    ref = lq_optimum(A, B, Q, F, R, G, X0, H)
    Jref = lq_cost(A, B, Q, F, R, G, X0, ref)
    U, _, info = _solve(mppi(horizon=H, numtrajs=512, maxiter=60), mppi_params(0.05, 0.01), jax.random.key(0))
    J = lq_cost(A, B, Q, F, R, G, X0, np.asarray(U))
    assert Jref <= J <= Jref * 1.01, (J, Jref)
    np.testing.assert_allclose(U, ref, atol=0.1 * np.abs(ref).max())
    np.testing.assert_allclose(info["cost"], J, rtol=1e-10)


def test_keyed_sampling_and_warm_start():
    solver, sp = mppi(horizon=H, numtrajs=32), mppi_params(0.3, 1.0)
    U1, s1, _ = _solve(solver, sp, jax.random.key(1))
    U1b, _, _ = _solve(solver, sp, jax.random.key(1))
    U2, _, _ = _solve(solver, sp, jax.random.key(2))
    np.testing.assert_array_equal(U1, U1b)
    assert not np.allclose(U1, U2)
    assert not np.array_equal(jax.random.key_data(s1.key), jax.random.key_data(jax.random.key(1)))
    ref = jnp.asarray(lq_optimum(A, B, Q, F, R, G, X0, H))
    Uw, _, info = _solve(solver, mppi_params(1e-6, 1e-6), jax.random.key(3), U0=ref)
    np.testing.assert_allclose(Uw, ref, atol=1e-4)   # warm start at the optimum stays there


def test_noise_scale_is_traced_and_bounds_hold():
    solver = mppi(horizon=H, numtrajs=64)
    for nm in (0.01, 5.0):
        U, _, _ = _solve(solver, mppi_params(nm, 1.0), jax.random.key(0))
        assert np.all(np.abs(U) <= 10.0)


def test_correlated_noise_has_unit_variance_and_lag_one_correlation():
    from jmpc.optim.mppi import _ar1

    n = jax.random.normal(jax.random.key(0), (20000, 6, 1))
    np.testing.assert_array_equal(_ar1(n, 0.0), n)          # rho = 0 is white noise, unchanged
    e = np.asarray(_ar1(n, 0.8))[..., 0]
    np.testing.assert_allclose(e.std(axis=0), 1.0, atol=0.02)
    for t in range(5):
        np.testing.assert_allclose(np.corrcoef(e[:, t], e[:, t + 1])[0, 1], 0.8, atol=0.02)


@pytest.mark.parametrize("name,weights,maxiter,sp", [
    # classic MPPI: white noise, one iteration per step
    ("cartpole", ([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001]), 1, (0.2, 10.0)),
    # white noise chatters around the unstable top (J = 37-50 over these keys); AR(1) noise annealed
    # over 3 iterations holds it (J = 27-28)
    # (22 s in the default tier's -O0 build: slow tier; `jmpc control --optimizer mppi` swings the
    # pendulum up in the default tier)
    pytest.param("pendulum", ([100, 1], [100, 1], [0.001]), 3, (0.2, 0.1, 0.9, 0.3), marks=pytest.mark.slow),
])
def test_swing_up_with_true_model(name, weights, maxiter, sp):
    bm = benchmarks.get(name)
    tt = quad_transformer(*weights)
    ctrl = mpc(known(bm.plant.step, bm.plant.params), tt.cost, mppi(horizon=20, numtrajs=400, maxiter=maxiter))
    params = mpc_params(bm.plant.params, tt.params(bm.task), bm.task, mppi_params(*sp))
    keys = jax.vmap(jax.random.key)(jnp.arange(3))
    xs = jax.jit(jax.vmap(lambda k: closed_loop(bm.plant.step, bm.plant.params, ctrl, params,
                                                jnp.asarray(bm.task.init_states[0]), 200, k).xs))(keys)
    J = [float(bm.task.score(x, None)) for x in xs]
    assert max(J) <= 40.0, J
