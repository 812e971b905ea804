"""QP-MPC against an independent QP built here with scipy.sparse and solved by OSQP directly."""
import jax
import jax.numpy as jnp
import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from jmpc.costs import quadratic, quadratic_params
from jmpc.errors import JmpcError
from jmpc.optim import qp, tracking_cost
from jmpc.optim.qp import COMPONENT, osqp_solve_numpy
from jmpc.optim.base import RESULT, Problem, ProblemParams

H, N, M = 8, 3, 2
RNG = np.random.default_rng(0)
A = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.05, 0.0, 0.98]])
B = np.array([[0.0, 0.01], [0.1, 0.0], [0.0, 0.1]])
C_OFF = np.array([0.01, -0.02, 0.0])
A2 = 0.03 * RNG.normal(size=(N, N))
B2 = 0.02 * RNG.normal(size=(N, M))
L_TRACK = RNG.normal(size=(N, N))   # the tracking cost's Q factor, drawn once: every test gets the same Q
U_MIN, U_MAX = np.array([-0.5, -0.4]), np.array([0.5, 0.4])
X_MIN, X_MAX = np.array([-np.inf, -0.05, -np.inf]), np.array([np.inf, np.inf, 0.6])
X0 = np.array([1.0, 0.5, -0.2])


def reference_qp(As, Bs, cs, Cx, s0, Qm, Rm, Fm, xref, uref, u_min, u_max, x_min, x_max):
    """OSQP on v = [u_0, s_1, u_1, s_2, ..., u_{H-1}, s_H] for x_t = Cx s_t, affine s' = As s + Bs u + cs.

    Cost sum_{t<H} (x_t - r_t)'Q(x_t - r_t) + (u_t - v_t)'R(u_t - v_t) + (x_H - r_H)'F(x_H - r_H).
    Returns U (H, m), X (H+1, n).
    """
    ns, m = Bs.shape
    blk = m + ns
    nv = H * blk
    iu = lambda t: slice(t * blk, t * blk + m)                  # u_t
    isx = lambda t: slice((t - 1) * blk + m, t * blk)           # s_t, t >= 1
    P = np.zeros((nv, nv)); q = np.zeros(nv)
    for t in range(H):
        P[iu(t), iu(t)] += 2 * Rm; q[iu(t)] += -2 * Rm @ uref[t]
    for t in range(1, H + 1):
        W = Fm if t == H else Qm
        P[isx(t), isx(t)] += 2 * Cx.T @ W @ Cx; q[isx(t)] += -2 * Cx.T @ W @ xref[t]
    rows, lo, hi = [], [], []
    for t in range(H):                                          # dynamics
        R_ = np.zeros((ns, nv)); R_[:, isx(t + 1)] = np.eye(ns); R_[:, iu(t)] = -Bs
        rhs = cs + (As @ s0 if t == 0 else 0.0)
        if t > 0:
            R_[:, isx(t)] = -As
        rows.append(R_); lo.append(rhs); hi.append(rhs)
    for t in range(H):                                          # control bounds
        R_ = np.zeros((m, nv)); R_[:, iu(t)] = np.eye(m)
        rows.append(R_); lo.append(u_min); hi.append(u_max)
    for t in range(1, H + 1):                                   # state bounds
        R_ = np.zeros((Cx.shape[0], nv)); R_[:, isx(t)] = Cx
        rows.append(R_); lo.append(np.maximum(x_min, -1e30)); hi.append(np.minimum(x_max, 1e30))
    G = np.vstack(rows)
    s = osqp.OSQP()
    s.setup(sp.triu(sp.csc_matrix(P), format="csc"), q, sp.csc_matrix(G), np.concatenate(lo), np.concatenate(hi),
            verbose=False, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=True)
    r = s.solve(raise_error=False)
    assert r.info.status_val == osqp.SolverStatus.OSQP_SOLVED, r.info.status
    U = np.stack([r.x[iu(t)] for t in range(H)])
    X = np.stack([Cx @ s0] + [Cx @ r.x[isx(t)] for t in range(1, H + 1)])
    return U, X


# Two affine models: Markov x' = A x + B u + c, and an ARX(2)-like model with a pytree state.
def markov_problem(cost):
    dyn = lambda mp, z, u: mp["A"] @ z + mp["B"] @ u + mp["c"]
    return Problem(dyn, lambda mp, z: z, cost, H), {"A": jnp.asarray(A), "B": jnp.asarray(B), "c": jnp.asarray(C_OFF)}


def arx_problem(cost):
    def dyn(mp, z, u):
        x = mp["A"] @ z["x"] + mp["A2"] @ z["xp"] + mp["B"] @ u + mp["B2"] @ z["up"] + mp["c"]
        return {"x": x, "xp": z["x"], "up": u}

    mp = {"A": jnp.asarray(A), "A2": jnp.asarray(A2), "B": jnp.asarray(B), "B2": jnp.asarray(B2), "c": jnp.asarray(C_OFF)}
    return Problem(dyn, lambda mp, z: z["x"], cost, H), mp


def arx_augmented():
    """s = [x, xp, up] for the reference."""
    As = np.zeros((2 * N + M, 2 * N + M))
    As[:N, :N], As[:N, N:2 * N], As[:N, 2 * N:] = A, A2, B2
    As[N:2 * N, :N] = np.eye(N)
    Bs = np.vstack([B, np.zeros((N, M)), np.eye(M)])
    cs = np.concatenate([C_OFF, np.zeros(N + M)])
    Cx = np.hstack([np.eye(N), np.zeros((N, N + M))])
    return As, Bs, cs, Cx


def costs():
    Qd, Rd, Fd, goal = np.array([2.0, 1.0, 0.5]), np.array([0.1, 0.2]), np.array([10.0, 5.0, 5.0]), np.array([0.2, 0.0, 0.1])
    quad = (quadratic(), quadratic_params(Qd, Fd, Rd, goal),
            (np.diag(Qd), np.diag(Rd), np.diag(Fd), np.tile(goal, (H + 1, 1)), np.zeros((H, M))))
    Qm, Fm, Rm = L_TRACK @ L_TRACK.T + 0.5 * np.eye(N), 3 * np.eye(N), np.array([[0.3, 0.1], [0.1, 0.2]])
    xref = np.linspace(X0, [0.0, 0.2, 0.8], H + 1)
    uref = 0.1 * np.ones((H, M))
    p = {"track": {"xref": jnp.asarray(xref), "uref": jnp.asarray(uref), "Q": jnp.asarray(Qm), "R": jnp.asarray(Rm),
                   "F": jnp.asarray(Fm)}}
    track = (tracking_cost(), p, (Qm, Rm, Fm, xref, uref))
    return {"quadratic": quad, "tracking": track}


def params_of(mp, cp, dtype=jnp.float64):
    a = lambda v: jnp.asarray(v, dtype)
    return ProblemParams(mp, cp, a(U_MIN), a(U_MAX), a(X_MIN), a(X_MAX))


def z_of(model, x0):
    return jnp.asarray(x0) if model == "markov" else {"x": jnp.asarray(x0), "xp": jnp.asarray(x0), "up": jnp.zeros(M)}


CASES = [(b, mo, c) for b in ("jax", "osqp") for mo in ("markov", "arx") for c in ("quadratic", "tracking")]
FAST = {("jax", "markov", "tracking"), ("osqp", "arx", "quadratic"), ("osqp", "markov", "tracking")}


@pytest.mark.parametrize("backend,model,cost_name",
                         [c if c in FAST else pytest.param(*c, marks=pytest.mark.slow) for c in CASES])
def test_qp_matches_direct_osqp_with_active_bounds(backend, model, cost_name):
    cost, cp, (Qm, Rm, Fm, xref, uref) = costs()[cost_name]
    problem, mp = (markov_problem if model == "markov" else arx_problem)(cost)
    if model == "markov":
        As, Bs, cs, Cx, s0 = A, B, C_OFF, np.eye(N), X0
    else:
        As, Bs, cs, Cx = arx_augmented()
        s0 = np.concatenate([X0, X0, np.zeros(M)])
    # A state bound that cuts the trajectory planned without it (chosen so the QP stays feasible).
    x_min, x_max = np.full(N, -np.inf), np.full(N, np.inf)
    if (cost_name, model) == ("quadratic", "markov"):
        x_min[1] = -0.06                                        # free plan reaches -0.093
    elif model == "markov":
        x_max[2] = 0.4                                          # free plan reaches 0.55
    else:
        x_max[0] = 1.38                                         # free plans reach 1.40-1.42
    U_ref, X_ref = reference_qp(As, Bs, cs, Cx, s0, Qm, Rm, Fm, xref, uref, U_MIN, U_MAX, x_min, x_max)
    assert np.any(np.isclose(np.abs(U_ref), U_MAX, atol=1e-6))
    assert np.any(np.isclose(X_ref[1:], x_max, atol=1e-6) | np.isclose(X_ref[1:], x_min, atol=1e-6))

    solver = qp(H, backend=backend, maxiter=5000, tol=1e-6 if backend == "jax" else 1e-9)
    pp = params_of(mp, cp)._replace(x_min=jnp.asarray(x_min), x_max=jnp.asarray(x_max))
    z0 = z_of(model, X0)
    st = solver.init(problem, pp, z0, jax.random.key(0))
    U, st, info = jax.jit(solver.solve, static_argnums=0)(problem, pp, st, z0)
    atol = 2e-4 if backend == "jax" else 1e-6
    np.testing.assert_allclose(U, U_ref, atol=atol)
    np.testing.assert_allclose(info["X"], X_ref, atol=atol)
    assert int(info["result"]) == RESULT.SUCCESS and bool(info["converged"])
    assert np.all(U >= U_MIN - 1e-9) and np.all(U <= U_MAX + 1e-9)          # clipped: never violated
    X = np.asarray(info["X"])
    assert np.all(X >= x_min - atol) and np.all(X <= x_max + atol)


def _markov_setup(dtype=jnp.float64):
    cost, cp, _ = costs()["quadratic"]
    problem, mp = markov_problem(cost)
    cast = lambda t: jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), t)
    return problem, cast(mp), cast(cp)


def test_jit_does_not_recompile_for_new_weights():
    problem, mp, cp = _markov_setup()
    solver = qp(H, maxiter=2000, tol=1e-5)
    traces = []

    @jax.jit
    def f(cp, x0):
        traces.append(1)
        pp = params_of(mp, cp)
        return solver.solve(problem, pp, solver.init(problem, pp, x0, jax.random.key(0)), x0)[0]

    U1 = f(cp, jnp.asarray(X0))
    cp2 = jax.tree_util.tree_map(lambda a: 2.0 * a, cp)
    U2 = f(cp2, jnp.asarray(X0))
    assert len(traces) == 1
    assert not np.allclose(U1, U2)


@pytest.mark.parametrize("backend", [pytest.param("jax", marks=pytest.mark.slow), "osqp"])
def test_vmap_over_x0_and_model_params(backend):
    problem, mp, cp = _markov_setup()
    solver = qp(H, backend=backend, maxiter=2000, tol=1e-6)

    def plan(mp, x0):
        pp = params_of(mp, cp)
        return solver.solve(problem, pp, solver.init(problem, pp, x0, jax.random.key(0)), x0)[0]

    f = jax.jit(plan)
    x0s = jnp.asarray(X0) * jnp.array([[1.0], [0.5], [-1.0]])
    np.testing.assert_allclose(jax.jit(jax.vmap(plan, in_axes=(None, 0)))(mp, x0s),
                               np.stack([f(mp, x) for x in x0s]), atol=1e-9)
    mps = jax.tree_util.tree_map(lambda a: jnp.stack([a, 1.02 * a]), mp)
    out = jax.jit(jax.vmap(plan, in_axes=(0, None)))(mps, jnp.asarray(X0))
    for i in range(2):
        np.testing.assert_allclose(out[i], f(jax.tree_util.tree_map(lambda a: a[i], mps), jnp.asarray(X0)), atol=1e-9)


@pytest.mark.slow
def test_gradient_wrt_cost_weight_matches_finite_differences():
    """JAX backend: gradients by implicit differentiation of the QP's KKT conditions (jaxopt)."""
    problem, mp, cp = _markov_setup()
    solver = qp(H, maxiter=5000, tol=1e-9)
    x0 = jnp.asarray(X0) * 0.3                                  # bounds inactive: smooth in the weight

    @jax.jit
    def loss(r0):
        c = {"goal": cp["goal"], "quad": {**cp["quad"], "R": cp["quad"]["R"].at[0].set(r0)}}
        pp = params_of(mp, c)
        U = solver.solve(problem, pp, solver.init(problem, pp, x0, jax.random.key(0)), x0)[0]
        return jnp.sum(U[:3, 0]) + U[0, 1]

    r0 = 0.1
    g = jax.grad(loss)(r0)
    e = 1e-4
    fd = (loss(r0 + e) - loss(r0 - e)) / (2 * e)
    assert abs(float(fd)) > 1e-3
    np.testing.assert_allclose(g, fd, rtol=2e-3, atol=1e-6)


def test_float32_and_no_nan_on_bounded_inputs():
    problem, mp, cp = _markov_setup(jnp.float32)
    solver = qp(H, maxiter=500, tol=1e-4)
    x0s = jax.random.uniform(jax.random.key(1), (16, N), jnp.float32, -5.0, 5.0)

    def plan(x0):
        pp = params_of(mp, cp, jnp.float32)
        U, st, info = solver.solve(problem, pp, solver.init(problem, pp, x0, jax.random.key(0)), x0)
        return U, info["cost"]

    U, J = jax.jit(jax.vmap(plan))(x0s)
    assert U.dtype == jnp.float32
    assert np.all(np.isfinite(U)) and np.all(np.isfinite(J))
    assert np.all(U >= U_MIN - 1e-6) and np.all(U <= U_MAX + 1e-6)


def test_bad_arguments_and_registry():
    with pytest.raises(JmpcError):
        qp(10, backend="cvxpy")
    with pytest.raises(JmpcError):
        qp(0)
    comp = COMPONENT
    assert comp.kind == "optimizer" and comp.name == "qp" and comp.static == ("horizon_max",)
    assert comp.meta.linear_model and comp.meta.quadratic_cost
    cs = comp.space(None)
    solver, sp_ = comp.build(cs.get_default_configuration(), None)   # horizon 10 traced under 25
    assert solver.name == "qp" and solver is qp(horizon=25) and int(sp_["horizon"]) == 10
    assert {"horizon", "horizon_max"} <= set(cs.keys())
    solver, sp_ = comp.build({"horizon": 10}, None)                   # saved before padding: unpadded
    assert solver is qp(horizon=10) and sp_ == {}


def test_osqp_host_solve_of_a_qp_with_free_rows_is_osqps_own_solve_of_the_whole_qp():
    """Rows bounded on neither side (a padded horizon's unused state bounds) are left out of the
    OSQP problem: the plan and the other rows' multipliers are those of OSQP given every row, and
    a free row's multiplier is 0. A QP whose rows are all free is its unconstrained minimum."""
    rng = np.random.default_rng(3)
    n, m_box, m_free = 6, 4, 5
    L = rng.normal(size=(n, n))
    P = L @ L.T + 0.1 * np.eye(n)
    q = rng.normal(size=n)
    G = np.vstack([np.eye(n)[:m_box], rng.normal(size=(m_free, n))])
    lo = np.concatenate([-0.2 * np.ones(m_box), -np.inf * np.ones(m_free)])
    hi = np.concatenate([0.2 * np.ones(m_box), np.inf * np.ones(m_free)])
    s = osqp.OSQP()
    s.setup(sp.triu(sp.csc_matrix(P), format="csc"), q, sp.csc_matrix(G), np.clip(lo, -1e30, 1e30),
            np.clip(hi, -1e30, 1e30), verbose=False, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=True)
    ref = s.solve(raise_error=False)
    w, y, _, status = osqp_solve_numpy(P, q, G, lo, hi, maxiter=200000, tol=1e-10)
    assert status == RESULT.SUCCESS
    assert np.sum(np.abs(ref.x[:m_box]) > 0.2 - 1e-6) >= 1   # a box row is active: the multipliers have teeth
    np.testing.assert_allclose(w, ref.x, atol=1e-7)
    np.testing.assert_allclose(y[:m_box], ref.y[:m_box], atol=1e-6)
    np.testing.assert_array_equal(y[m_box:], 0.0)
    w, y, _, status = osqp_solve_numpy(P, q, G[m_box:], lo[m_box:], hi[m_box:], maxiter=200000, tol=1e-10)
    assert status == RESULT.SUCCESS
    np.testing.assert_allclose(w, np.linalg.solve(P, -q), atol=1e-7)
    np.testing.assert_array_equal(y, 0.0)
