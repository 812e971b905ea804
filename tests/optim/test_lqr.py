"""LQR against SciPy's DARE and the stacked closed-form LQ optimum; LQR holds the poles upright."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl
from lq_reference import lq_optimum

from jmpc import benchmarks
from jmpc.control import mpc, mpc_params
from jmpc.costs import quad_transformer, quadratic, quadratic_params
from jmpc.optim import Problem, ProblemParams, dare, lqr
from jmpc.sim import closed_loop
from jmpc.sysid.base import known, markov_model


@pytest.mark.parametrize("seed", range(4))
def test_dare_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    n, m = 4, 2
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    C = rng.normal(size=(n, n))
    Q = C @ C.T + 0.1 * np.eye(n)
    R = np.diag(rng.uniform(0.5, 2.0, m))
    N = 0.1 * rng.normal(size=(n, m))
    ref = sl.solve_discrete_are(A, B, Q, R, s=N)
    np.testing.assert_allclose(dare(A, B, Q, R, N), ref, rtol=1e-9, atol=1e-9)
    P32 = dare(*(jnp.asarray(a, jnp.float32) for a in (A, B, Q, R, N)))
    assert P32.dtype == jnp.float32
    np.testing.assert_allclose(P32, ref, rtol=2e-3, atol=2e-3 * np.abs(ref).max())


LIN = markov_model("lin", None, lambda p, x, u: p["A"] @ x + p["B"] @ u)
A = np.array([[1.0, 0.1, 0.0], [0.2, 1.0, 0.1], [0.0, -0.1, 0.95]])  # open-loop unstable
B = np.array([[0.0], [0.05], [0.1]])


def _params(goal, Q, F, R, big=1e6):
    return ProblemParams({"A": jnp.asarray(A), "B": jnp.asarray(B)}, quadratic_params(Q, F, R, goal),
                         jnp.array([-big]), jnp.array([big]), jnp.full(3, -jnp.inf), jnp.full(3, jnp.inf), {})


def _problem(H):
    return Problem(LIN.step, LIN.observe, quadratic(), H, LIN.init)


def test_finite_horizon_lqr_is_the_lq_optimum():
    Q, F, R, g, x0, H = np.array([1.0, 0.5, 0.2]), np.array([4.0, 1.0, 1.0]), np.array([0.3]), np.array([0.5, 0, 0]), \
        np.array([1.0, -0.5, 0.3]), 15
    solver = lqr(horizon=H, ishorizonfinite=True)
    prob, params = _problem(H), _params(g, Q, F, R)
    U, _, info = jax.jit(solver.solve, static_argnums=0)(prob, params, solver.init(prob, params, jnp.asarray(x0), None),
                                                         jnp.asarray(x0))
    # goal 0.5 on dim 0 is not an equilibrium of A with u = 0: the affine terms matter
    np.testing.assert_allclose(U, lq_optimum(A, B, Q, F, R, g, x0, H), rtol=1e-8, atol=1e-9)
    assert int(info["result"]) == 0


def test_infinite_horizon_gain_matches_scipy():
    Q, R = np.array([1.0, 0.5, 0.2]), np.array([0.3])
    P = sl.solve_discrete_are(A, B, np.diag(Q), np.diag(R))
    K = np.linalg.solve(np.diag(R) + B.T @ P @ B, B.T @ P @ A)
    solver = lqr(horizon=5, ishorizonfinite=False)
    prob, params = _problem(5), _params(np.zeros(3), Q, Q, R)
    solve = jax.jit(solver.solve, static_argnums=0)
    for x0 in (np.array([0.3, -0.2, 0.1]), np.array([-1.0, 0.5, 2.0])):
        U, _, _ = solve(prob, params, solver.init(prob, params, jnp.asarray(x0), None), jnp.asarray(x0))
        np.testing.assert_allclose(U[0], -K @ x0, rtol=1e-8)
        x1 = A @ x0 + B @ U[0]
        np.testing.assert_allclose(U[1], -K @ x1, rtol=1e-8)


def test_clips_to_bounds():
    solver = lqr(horizon=5, ishorizonfinite=False)
    prob, params = _problem(5), _params(np.zeros(3), np.ones(3), np.ones(3), np.array([1e-3]), big=0.1)
    U, _, _ = jax.jit(solver.solve, static_argnums=0)(prob, params, solver.init(prob, params, jnp.ones(3), None),
                                                      jnp.ones(3) * 5)
    assert np.all(np.abs(U) <= 0.1 + 1e-15) and np.any(np.abs(U) == 0.1)


@pytest.mark.parametrize("name,x0,weights", [
    ("cartpole", [0.15, -0.1, 0.3, 0.0], ([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001])),
    ("pendulum", [0.08, 0.0], ([100, 1], [100, 1], [0.001])),
])
@pytest.mark.parametrize("finite", [True, False])
def test_lqr_from_upright_holds_the_pole(name, x0, weights, finite):
    bm = benchmarks.get(name)
    tt = quad_transformer(*weights)
    ctrl = mpc(known(bm.plant.step, bm.plant.params), tt.cost, lqr(horizon=30, ishorizonfinite=finite))
    params = mpc_params(bm.plant.params, tt.params(bm.task), bm.task)
    ro = jax.jit(lambda p, x0: closed_loop(bm.plant.step, bm.plant.params, ctrl, p, x0, 200, jax.random.key(0)))(
        params, jnp.asarray(x0))
    assert bm.task.score(ro.xs, ro.us) <= 10.0   # a transient kick at most; never falls
    assert np.max(np.abs(ro.xs[-1][:2])) < 1e-2


def _scan_lengths(jaxpr):
    """Lengths of every lax.scan in a jaxpr, nested ones included."""
    out = []
    for e in jaxpr.eqns:
        if e.primitive.name == "scan":
            out.append(int(e.params["length"]))
        for v in e.params.values():
            sub = getattr(v, "jaxpr", None)
            if sub is not None:
                out += _scan_lengths(sub if hasattr(sub, "eqns") else sub.jaxpr)
    return out


@pytest.mark.parametrize("finite", [True, False])
def test_gains_are_computed_once_per_closed_loop(finite):
    """The expansion, Riccati recursion / DARE and gains depend on the parameters only: ``init``
    computes them and an MPC step only rolls them out (its program holds the H-step forward scan
    and nothing else), with the same closed loop as recomputing them at every step."""
    bm = benchmarks.get("cartpole")
    tt = quad_transformer([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001])
    solver = lqr(horizon=17, ishorizonfinite=finite, dare_iterations=37)
    model = known(bm.plant.step, bm.plant.params)
    params = mpc_params(bm.plant.params, tt.params(bm.task), bm.task)
    x0 = jnp.asarray([0.15, -0.1, 0.3, 0.0])
    ctrl = mpc(model, tt.cost, solver)
    state = ctrl.init(x0, params, jax.random.key(0))
    assert _scan_lengths(jax.make_jaxpr(ctrl.step)(state, x0, params).jaxpr) == [17]
    assert (37 if not finite else 17) in _scan_lengths(jax.make_jaxpr(ctrl.init)(x0, params, jax.random.key(0)).jaxpr)

    def recompute(problem, p, st, z0):   # the gains dropped after every step: solved again each time
        U, st, info = solver.solve(problem, p, st._replace(gains=None), z0)
        return U, st._replace(gains=None), info

    per_step = mpc(model, tt.cost, solver._replace(init=lambda *a: solver.init(*a)._replace(gains=None), solve=recompute))
    run = lambda c: jax.jit(lambda p: closed_loop(bm.plant.step, bm.plant.params, c, p, x0, 60, jax.random.key(0)))(params)
    a, b = run(ctrl), run(per_step)
    np.testing.assert_allclose(a.us, b.us, rtol=1e-10, atol=1e-10)
