"""The needle-advancement MPC: its plan against eq. 3.3 built here with scipy.sparse and solved by
OSQP directly (states and controls as variables, the ARX recursion as equality rows), outlier
rejection of a planted outlier, and one compiled step for every plan length m."""
import jax
import jax.numpy as jnp
import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from jmpc.data import make_dataset
from jmpc.needle.mpc import needle_mpc, needle_params
from jmpc.sysid import arx

K, M, L = 3, 30, 3


def toy_needle_data(seed=0, N=8, T=30):
    """A linear needle-like system with lag: enough to fit a well-posed ARX."""
    rng = np.random.default_rng(seed)
    x = np.zeros((N, T + 1, 6))
    u = np.c_[rng.uniform(60, 110, (N * T, 1)), rng.uniform(-20, 20, (N * T, 1)), rng.uniform(-1, 1, (N * T, 1))].reshape(N, T, 3)
    x[:, 0] = np.c_[rng.uniform(-2800, -2300, N), rng.uniform(-60, 0, N), rng.uniform(0, 3, N), np.zeros((N, 2)), rng.uniform(0.45, 0.55, N)]
    for t in range(T):
        prev = u[:, t - 1] if t else 0 * u[:, 0]
        step = 0.7 * u[:, t] + 0.3 * prev
        step[:, 1] -= 0.2 * u[:, t, 0]
        xt = x[:, t]
        x[:, t + 1] = xt + np.c_[step, 0.003 * u[:, t, 0], -0.005 * u[:, t, 0], -0.0016 * step[:, 1] + 0.0001 * step[:, 0]]
        x[:, t + 1] += rng.normal(0, 0.5, (N, 6)) * np.r_[1, 1, 0.01, 1, 1, 0.001]
    return make_dataset(x, u)


@pytest.fixture(scope="module")
def setup():
    ds = toy_needle_data()
    model = arx(K)
    mp = model.fit(ds, jax.random.key(0))
    return ds, model, mp


def osqp_plan(coef, hist_x, hist_u, x_init, goal, m, p, d_max=None):
    """Eq. 3.3 with variables w = [x_0..x_{m+L} (6 each), u_0..u_{m-1} (3 each)], solved by OSQP;
    ``d_max``: also d_i <= d_max for 1 <= i <= m + L."""
    n, nu = 6, 3
    S = m + L + 1
    nx, nw = S * n, S * n + m * nu
    xi = lambda i: slice(i * n, (i + 1) * n)                     # noqa: E731
    ui = lambda i: slice(nx + i * nu, nx + (i + 1) * nu)          # noqa: E731
    Q, R, F, G = (np.asarray(p[k]) for k in ("Q", "R", "F", "G"))
    xref = np.array([min(i, m) / m * goal + (1 - min(i, m) / m) * x_init for i in range(S)])
    uref = np.diff(xref[:, :3], axis=0)
    sel = np.zeros((3, 6))
    sel[[0, 1, 2], [0, 1, 5]] = 1.0
    P = np.zeros((nw, nw))
    q = np.zeros(nw)
    for i in range(1, m + 1):
        P[xi(i), xi(i)] += 2 * Q
        q[xi(i)] += -2 * Q @ xref[i]
    for i in range(m):
        P[ui(i), ui(i)] += 2 * R
        q[ui(i)] += -2 * R @ uref[i]
    for i, W in ((m, F), (m + L, G)):
        P[xi(i), xi(i)] += 2 * sel.T @ W @ sel
        q[xi(i)] += -2 * sel.T @ W @ sel @ goal
    rows, lo, hi = [], [], []
    r = np.zeros(nw); A0 = np.zeros((n, nw)); A0[:, xi(0)] = np.eye(n)
    rows.append(A0); lo.append(x_init); hi.append(x_init)
    # window before the plan: measured history (newest first) with x_0 = x_init
    for i in range(S - 1):
        h = min(len(hist_x) + 1 + i, K)                            # states in the window at step i
        A = np.asarray(coef[h - 1])                                 # (6, K*6 + K*3 + 1)
        row = np.zeros((n, nw)); row[:, xi(i + 1)] = -np.eye(n)
        const = A[:, -1].copy()
        for j in range(h):                                         # x_{i-j}
            c = A[:, j * n:(j + 1) * n]
            if i - j >= 0:
                row[:, xi(i - j)] += c
            else:
                const += c @ hist_x[-(j - i)]
        for j in range(h):                                         # u_{i-j}
            c = A[:, K * n + j * nu:K * n + (j + 1) * nu]
            if i - j >= 0:
                if i - j < m:
                    row[:, ui(i - j)] += c
            else:
                const += c @ hist_u[-(j - i)]
        rows.append(row); lo.append(-const); hi.append(-const)
    Bu = np.zeros((m * nu, nw)); Bu[:, nx:] = np.eye(m * nu)
    rows.append(Bu); lo.append(np.tile(p["u_min"], m)); hi.append(np.tile(p["u_max"], m))
    if d_max is not None:
        Dr = np.zeros((S - 1, nw)); Dr[np.arange(S - 1), [i * n + 5 for i in range(1, S)]] = 1.0
        rows.append(Dr); lo.append(np.full(S - 1, -np.inf)); hi.append(np.full(S - 1, d_max))
    Am = sp.csc_matrix(np.vstack(rows))
    solver = osqp.OSQP()
    solver.setup(sp.triu(sp.csc_matrix(P), format="csc"), q, Am, np.concatenate(lo), np.concatenate(hi),
                 verbose=False, eps_abs=1e-9, eps_rel=1e-9, max_iter=200000, polishing=True)
    res = solver.solve(raise_error=True)   # the reference must be a solved QP
    w = res.x
    return w[nx:].reshape(m, nu), w[:nx].reshape(S, n)


@pytest.mark.parametrize("backend", ["osqp", pytest.param("jax", marks=pytest.mark.slow)])
def test_plan_equals_an_independent_osqp_solve_of_eq_3_3(setup, backend):
    ds, model, mp = setup
    params = needle_params(mp, t_lag=0.3, outlier_thresh=1e9)
    params = {k: np.asarray(v) if k != "model" else v for k, v in params.items()}
    ctrl = needle_mpc(model, max_steps=M, tail=L, backend=backend, tol=1e-9, maxiter=20000)
    step = jax.jit(ctrl.step)
    xs = ds.x[1]
    state = ctrl.init(jnp.asarray(xs[0]), params, jax.random.key(0))
    hist_x, hist_u = [], []
    for t in range(4):
        u, state, info = step(state, jnp.asarray(xs[t]), params)
        x_used, u_prev = xs[t], (hist_u[-1] if hist_u else np.zeros(3))
        if t == 3:
            x_init = x_used.copy()
            x_init[:3] += 0.3 * u_prev                              # t_lag start compensation
            goal = np.r_[x_used[3], x_used[4] + 57.5, 0.0, x_used[3], x_used[4], 0.9]
            m = int(np.floor(abs(x_init[0] - goal[0]) / 90.0))
            assert int(info["m"]) == m and bool(info["replanned"])
            U_ref, X_ref = osqp_plan(np.asarray(mp.coef), hist_x, hist_u, x_init, goal, m, params)
            tol = dict(rtol=1e-5, atol=1e-4) if backend == "osqp" else dict(rtol=1e-3, atol=2e-2)
            np.testing.assert_allclose(np.asarray(state.plan)[:m], U_ref, **tol)
            np.testing.assert_array_equal(np.asarray(state.plan)[m:], 0.0)
            np.testing.assert_allclose(np.asarray(info["plan_x"])[:m + L + 1], X_ref, **tol)
            np.testing.assert_allclose(u, U_ref[0], **tol)
        hist_x.append(x_used)
        hist_u.append(np.asarray(u))


def _plan_at_step_3(model, mp, xs, **kw):
    """The controller run on the measurements xs[0..3]: (its plan, planned states, m, x_init, goal,
    the measurements and controls before step 3)."""
    params = needle_params(mp, outlier_thresh=1e9, **kw)
    ctrl = needle_mpc(model, max_steps=M, tail=L, backend="osqp", tol=1e-9, maxiter=20000)
    step = jax.jit(ctrl.step)
    state = ctrl.init(jnp.asarray(xs[0]), params, jax.random.key(0))
    hist_x, hist_u = [], []
    for t in range(4):
        u, state, info = step(state, jnp.asarray(xs[t]), params)
        if t < 3:
            hist_x.append(xs[t])
            hist_u.append(np.asarray(u))
    x_init = xs[3].copy()
    goal = np.r_[x_init[3], x_init[4] + 57.5, 0.0, x_init[3], x_init[4], 0.9]
    m = int(info["m"])
    return np.asarray(state.plan), np.asarray(info["plan_x"]), m, x_init, goal, hist_x, hist_u, params


def test_a_depth_ceiling_is_the_independent_solve_with_the_depth_rows(setup):
    """``d_max`` bounds every planned depth d_1..d_{m+L}: the plan equals eq. 3.3 with those rows
    added (built and solved independently), and the ceiling is active where the free plan went above it."""
    ds, model, mp = setup
    xs = ds.x[1]
    _, X_free, m, *_ = _plan_at_step_3(model, mp, xs)
    d_free = X_free[1:m + L + 1, 5]
    d_max = float(xs[3, 5] + 0.6 * (d_free.max() - xs[3, 5]))      # below the free plan's deepest point
    U, X, m2, x_init, goal, hist_x, hist_u, params = _plan_at_step_3(model, mp, xs, d_max=d_max)
    assert m2 == m and d_free.max() > d_max + 1e-3
    params = {k: np.asarray(v) if k != "model" else v for k, v in params.items()}
    U_ref, X_ref = osqp_plan(np.asarray(mp.coef), hist_x, hist_u, x_init, goal, m, params, d_max=d_max)
    # with the ceiling active the late controls are weakly determined: two solvers agree to 0.01 µm
    np.testing.assert_allclose(U[:m], U_ref, rtol=1e-4, atol=1e-2)
    np.testing.assert_allclose(X[:m + L + 1], X_ref, rtol=1e-4, atol=1e-2)
    assert X[1:m + L + 1, 5].max() <= d_max + 1e-6
    assert X[1:m + L + 1, 5].max() >= d_max - 1e-4                   # active


@pytest.mark.slow   # about 8 s in one process (the default tier's ~10 minutes, issue 15)
def test_a_ceiling_the_plan_cannot_keep_gives_the_plan_without_it(setup):
    """A ceiling below the current depth makes the QP infeasible: the controller then plans eq. 3.3
    as if there were none (the same plan as ``d_max = inf``), not the infeasible solver's iterate."""
    ds, model, mp = setup
    xs = ds.x[1]
    U_free, X_free, m, *_ = _plan_at_step_3(model, mp, xs)
    U, X, m2, *_ = _plan_at_step_3(model, mp, xs, d_max=float(xs[:4, 5].min() - 0.3))   # out of one step's reach
    assert m2 == m
    np.testing.assert_allclose(U, U_free, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(X, X_free, rtol=1e-6, atol=1e-6)


def test_outlier_is_replaced_by_the_rigid_prediction(setup):
    ds, model, mp = setup
    params = needle_params(mp, outlier_thresh=60.0)
    ctrl = needle_mpc(model, max_steps=M, tail=L, backend="osqp")
    step = jax.jit(ctrl.step)
    x = ds.x[2, 0].copy()
    state = ctrl.init(jnp.asarray(x), params, jax.random.key(0))
    rng = np.random.default_rng(0)
    flags = []
    for t in range(6):                      # measurements follow the rigid model of the applied controls, plus 10 µm noise
        seen = x.copy()
        if t == 3:
            seen[1] += 300.0                # a planted tracking failure in n_y
            seen[5] += 0.2
        u_before, x_before = np.asarray(state.u_prev), np.asarray(state.x_prev)
        u, state, info = step(state, jnp.asarray(seen), params)
        flags.append(bool(info["outlier"]))
        if t == 3:
            clean = np.asarray(info["x_clean"])
            np.testing.assert_allclose(clean[:3], x_before[:3] + u_before, rtol=1e-12)   # rigid prediction
            assert clean[5] == x_before[5]                                             # previous depth
            np.testing.assert_array_equal(clean[3:5], seen[3:5])                       # apex not rejected
            np.testing.assert_array_equal(np.asarray(state.z.xs[0]), clean)            # the model sees the clean one
        x = x + np.r_[np.asarray(u), 0.0, 0.0, 0.0] + np.r_[rng.normal(0, 10, 2), 0, 0, 0, 0]
    assert flags == [False, False, False, True, False, False]


@pytest.mark.parametrize("resync", [True, False])
def test_a_first_frame_outlier_does_not_lock_the_estimate_out(setup, resync):
    """Frame 0 has no earlier measurement to be rejected against. With ``resync`` the second
    measurement that agrees with its predecessor (and not with the estimate built on the outlier)
    is accepted, and from then on the estimate follows the measurements; the thesis's rule alone
    rejects every later frame against the outlier's rigid prediction."""
    ds, model, mp = setup
    params = needle_params(mp, outlier_thresh=60.0, resync=resync)
    ctrl = needle_mpc(model, max_steps=M, tail=L, backend="osqp")
    step = jax.jit(ctrl.step)
    x = ds.x[2, 0].copy()
    first = x.copy()
    first[1] += 300.0                       # the first frame's tip is a tracking failure
    state = ctrl.init(jnp.asarray(first), params, jax.random.key(0))
    rng = np.random.default_rng(1)
    flags, gaps = [], []
    for t in range(6):
        seen = first if t == 0 else x
        u, state, info = step(state, jnp.asarray(seen), params)
        flags.append(bool(info["outlier"]))
        gaps.append(float(np.linalg.norm(np.asarray(info["x_clean"])[:2] - x[:2])))
        x = x + np.r_[np.asarray(u), 0.0, 0.0, 0.0] + np.r_[rng.normal(0, 10, 2), 0, 0, 0, 0]
    if resync:
        assert flags == [False, True, False, False, False, False]
        assert max(gaps[2:]) == 0.0          # the accepted measurements are the true ones
    else:
        assert flags == [False] + [True] * 5
        assert min(gaps[1:]) > 200.0         # the estimate stays near the outlier's rigid path


def test_the_resync_flag_is_traced_so_both_rules_share_one_program(setup):
    ds, model, mp = setup
    ctrl = needle_mpc(model, max_steps=M, tail=L, backend="osqp")
    step = jax.jit(ctrl.step)
    x = jnp.asarray(ds.x[2, 0])
    for resync in (True, False):
        params = needle_params(mp, resync=resync)
        step(ctrl.init(x, params, jax.random.key(0)), x, params)
    assert step._cache_size() == 1


def test_one_program_for_every_plan_length(setup):
    ds, model, mp = setup
    params = needle_params(mp)
    ctrl = needle_mpc(model, max_steps=M, tail=L, backend="osqp")
    step = jax.jit(ctrl.step)
    ms = []
    for i, t in ((0, 0), (1, 0), (3, 0)):
        x = ds.x[i, t] * np.r_[0.5 + 0.2 * i, 1, 1, 1, 1, 1]          # different distances: different m
        state = ctrl.init(jnp.asarray(x), params, jax.random.key(0))
        _, state, info = step(state, jnp.asarray(x), params)
        ms.append(int(info["m"]))
    assert len(set(ms)) == 3
    assert step._cache_size() == 1


def test_without_a_ceiling_a_batched_replanning_step_solves_the_qp_once(setup):
    """The ceiling is static (a ``"d_max"`` key or none): without it the vmapped step carries one
    OSQP call, the thesis's single solve; with it two (the infeasibility fallback's select)."""
    ds, model, mp = setup
    ctrl = needle_mpc(model, max_steps=M, tail=L, backend="osqp")
    x = jnp.asarray(ds.x[:2, 0])
    calls = {}
    for name, kw in (("none", {}), ("inf", dict(d_max=float("inf"))), ("0.95", dict(d_max=0.95))):
        params = needle_params(mp, **kw)
        state = jax.vmap(ctrl.init, in_axes=(0, None, None))(x, params, jax.random.key(0))
        jaxpr = jax.make_jaxpr(jax.vmap(ctrl.step, in_axes=(0, 0, None)))(state, x, params)
        calls[name] = str(jaxpr).count("pure_callback")
        assert ("d_max" in params) == (name == "0.95")
    assert calls == {"none": 1, "inf": 1, "0.95": 2}
