"""A horizon given as traced data (``params.solver["horizon"] = h`` under a solver built for H >= h)
plans exactly like the solver built for h: the same closed-loop controls (the warm start shifted
by the controller included) and the same gradient with respect to a cost weight, to float64
rounding; several horizons share one compiled program.

Direct transcription and QP-MPC solve a KKT system whose padded part is decoupled
(:func:`jmpc.optim.qp.mask_qp`); they are checked on the contract's linear system with an active
state bound (QP-MPC needs a linear model), DT on the cart-pole too (slow)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from contract import solvers as contract
from jmpc import _linalg as la
from jmpc import benchmarks
from jmpc.control import mpc, mpc_params
from jmpc.costs import quad_transformer
from jmpc.optim import ilqr, lqr, mppi, mppi_params, qp, transcription
from jmpc.optim.qp import HorizonQP, mask_qp
from jmpc.optim.transcription import admm_qp
from jmpc.sim import closed_loop
from jmpc.sysid.base import known

PADDED = {"ilqr": lambda H: ilqr(horizon=H, maxiter=2), "mppi": lambda H: mppi(horizon=H, numtrajs=32, maxiter=2),
          "lqr": lambda H: lqr(horizon=H, ishorizonfinite=True)}
SOLVER_PARAMS = {"ilqr": {}, "mppi": dict(mppi_params(0.3, 5.0, 0.5, 0.5)), "lqr": {}}
KKT = {"dt": lambda H: transcription(horizon=H, maxiter=3, qp_maxiter=50),
       "dt-rollout": lambda H: transcription(horizon=H, maxiter=3, qp_maxiter=50, rollout_search=True),
       "qp": lambda H: qp(horizon=H, maxiter=2000, tol=1e-8)}


def _setup():
    bm = benchmarks.get("cartpole")
    tt = quad_transformer([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001])
    model = known(bm.plant.step, bm.plant.params)
    return bm, tt, model


def _loop(bm, tt, model, solver, h=None, steps=20, base=None, extra=None, x0=(3.1, 0.0, 0.0, 0.0)):
    ctrl = mpc(model, tt.cost, solver)

    def run(r):
        sp = {**(base or {}), **({} if h is None else {"horizon": jnp.asarray(h)}), **(extra or {})}
        cp = tt.params(bm.task)
        cp = {**cp, "quad": {**cp["quad"], "R": cp["quad"]["R"] * r}} if "quad" in cp else cp
        p = mpc_params(bm.plant.params, cp, bm.task, sp)
        ro = closed_loop(bm.plant.step, bm.plant.params, ctrl, p, jnp.asarray(x0), steps,
                         jax.random.key(0))
        return ro.us

    return run


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
@pytest.mark.parametrize("name", sorted(PADDED))
def test_padded_horizon_gives_the_unpadded_controls_and_gradients(name, h=9):
    bm, tt, model = _setup()
    make = PADDED[name]
    ref = _loop(bm, tt, model, make(h), base=SOLVER_PARAMS[name])
    pad = _loop(bm, tt, model, make(16), h=h, base=SOLVER_PARAMS[name])
    np.testing.assert_allclose(jax.jit(pad)(1.0), jax.jit(ref)(1.0), rtol=1e-9, atol=1e-9)
    g = lambda f: jax.jit(jax.grad(lambda r: jnp.sum(f(r)[:10] ** 2)))(1.0)
    np.testing.assert_allclose(g(pad), g(ref), rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("name", sorted(PADDED))
def test_one_program_serves_every_horizon(name):
    bm, tt, model = _setup()
    x0 = jnp.asarray([0.4, 0.3, 0.2, 0.0])

    def first_plan(solver, sp):
        ctrl = mpc(model, tt.cost, solver)
        p = mpc_params(bm.plant.params, tt.params(bm.task), bm.task, sp)
        u, _, info = ctrl.step(ctrl.init(x0, p, jax.random.key(0)), x0, p)
        return jnp.concatenate([u, info["cost"][None]])

    sp = SOLVER_PARAMS[name]
    padded = jax.jit(lambda h: first_plan(PADDED[name](16), {**sp, "horizon": h}))
    for h in (5, 9, 16):
        np.testing.assert_allclose(padded(jnp.asarray(h)), first_plan(PADDED[name](h), sp), rtol=1e-9)
    assert padded._cache_size() == 1


def test_mppi_sample_count_as_traced_data():
    """MPPI built for 64 samples with ``numtrajs = 24`` traced: the plan of mppi(numtrajs=24)."""
    bm, tt, model = _setup()
    sp = SOLVER_PARAMS["mppi"]
    ref = _loop(bm, tt, model, mppi(horizon=12, numtrajs=24, maxiter=2), base=sp)
    pad = _loop(bm, tt, model, mppi(horizon=16, numtrajs=64, maxiter=2), h=12, base=sp,
                extra={"numtrajs": jnp.asarray(24)})
    np.testing.assert_allclose(jax.jit(pad)(1.0), jax.jit(ref)(1.0), rtol=1e-9, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["dt", "dt-rollout"])
def test_dt_padded_horizon_on_the_cartpole(name):
    """DT on a nonlinear plant (line search and l1 merit in play; with ``rollout_search`` the
    rolled-out candidates too), in the cart-pole loop above: 1.4e-13 on the controls, 1e-10
    relative on the gradient measured (plain DT)."""
    bm, tt, model = _setup()
    ref = _loop(bm, tt, model, KKT[name](9))
    pad = _loop(bm, tt, model, KKT[name](16), h=9)
    np.testing.assert_allclose(jax.jit(pad)(1.0), jax.jit(ref)(1.0), rtol=1e-10, atol=1e-10)
    g = lambda f: jax.jit(jax.grad(lambda r: jnp.sum(f(r)[:10] ** 2)))(1.0)
    np.testing.assert_allclose(g(pad), g(ref), rtol=1e-7)


# ---------------------------------------------------------------------------------------------
# Direct transcription and QP-MPC: the contract's linear system, control weight raised to R = 1 so
# the controls are interior, and the velocity bound v >= -0.8 active in the plans (the free loop
# reaches -1.15). QP-MPC's ADMM converges at every step here; at v >= -0.6 it stops unconverged
# at maxiter on two steps, and there padded and unpadded iterates part at the tolerance's scale
# (1e-4: an unconverged iterate is no stable function of rounding), as any two BLAS would.

X_MIN = jnp.asarray([-jnp.inf, -0.8])


def _linear_params(r, sp):
    """(model, cost, task, ProblemParams) of the linear problem, the control weight R = r."""
    model, cost, task, mp, cp = contract.problem()
    c = {**cp, "quad": {**cp["quad"], "R": cp["quad"]["R"] * (100.0 * r)}}
    return model, cost, task, mpc_params(mp, c, task, sp)._replace(x_min=X_MIN)


def _linear_loop(solver, h=None, steps=12):
    """r -> closed-loop rollout with the control weight R = r."""
    model, cost, task, _ = _linear_params(1.0, {})
    ctrl = mpc(model, cost, solver)

    def run(r):
        p = _linear_params(r, {} if h is None else {"horizon": jnp.asarray(h)})[3]
        return closed_loop(contract.linear_step, p.model, ctrl, p, jnp.asarray(task.init_states[0]), steps,
                           jax.random.key(0))

    return run


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
@pytest.mark.parametrize("name", sorted(KKT))
def test_padded_kkt_solvers_give_the_unpadded_controls_and_gradients(name, h=5):
    ref = _linear_loop(KKT[name](h))
    pad = _linear_loop(KKT[name](9), h=h)
    ro_ref, ro_pad = jax.jit(ref)(1.0), jax.jit(pad)(1.0)
    assert np.min(ro_ref.info["X"][..., 1]) < -0.799                      # the bound binds in the plans
    assert np.all(np.asarray(ro_ref.info["converged"])) or name.startswith("dt")
    np.testing.assert_allclose(ro_pad.us, ro_ref.us, rtol=1e-10, atol=1e-10)
    g = lambda f: jax.jit(jax.grad(lambda r: jnp.sum(f(r).us ** 2)))(1.0)
    g_ref = g(ref)
    assert abs(float(g_ref)) > 1e-3
    np.testing.assert_allclose(g(pad), g_ref, rtol=1e-8)


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
@pytest.mark.parametrize("name", sorted(KKT))
def test_one_kkt_program_serves_every_horizon(name):
    """First MPC step: the same control and cost, and a shifted warm start whose first h rows
    are the unpadded one's (the tail holds step h - 1), for three horizons from one program."""
    def first_step(solver, sp):
        model, cost, task, p = _linear_params(1.0, sp)
        x0 = jnp.asarray(task.init_states[0])
        ctrl = mpc(model, cost, solver)
        u, state, info = ctrl.step(ctrl.init(x0, p, jax.random.key(0)), x0, p)
        return u, info["cost"], state.solver

    padded = jax.jit(lambda h: first_step(KKT[name](12), {"horizon": h}))
    for h in (5, 8, 12):
        u, J, warm = padded(jnp.asarray(h))
        u_ref, J_ref, warm_ref = jax.jit(lambda: first_step(KKT[name](h), {}))()   # jit: the same fusions
        np.testing.assert_allclose(u, u_ref, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(J, J_ref, rtol=1e-10)
        for a, b in zip(warm[:6], warm_ref[:6]):                 # U, U_solved, Z, multipliers
            np.testing.assert_allclose(a[:h], b, rtol=1e-10, atol=1e-10)
    assert padded._cache_size() == 1


def _interleaved(n_real=7, n_pad=5, seed=0):
    """A random SPD matrix (n_real,) and its embedding among n_pad padded indices (identity there)."""
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(n_real, n_real))
    A = L @ L.T + 0.1 * np.eye(n_real)
    keep = np.zeros(n_real + n_pad, bool)
    keep[rng.permutation(n_real + n_pad)[:n_real]] = True
    big = np.eye(n_real + n_pad)
    big[np.ix_(keep, keep)] = A
    return A, big, keep


def test_spd_inverse_of_a_block_diagonal_matrix_is_the_block_inverse():
    """Real and padded indices interleaved (as dz, du of a padded horizon are): the Cholesky factor
    and the inverse keep the exact zeros, and the real block is the inverse of the real matrix."""
    A, big, keep = _interleaved()
    X = np.asarray(la.spd_inverse(jnp.asarray(big)))
    np.testing.assert_allclose(X[np.ix_(keep, keep)], la.spd_inverse(jnp.asarray(A)), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(X[np.ix_(keep, keep)], np.linalg.inv(A), rtol=1e-10)
    assert np.all(X[np.ix_(keep, ~keep)] == 0.0) and np.all(X[np.ix_(~keep, ~keep)] == np.eye((~keep).sum()))


def test_masked_qp_follows_the_smaller_qp():
    """``mask_qp`` of a QP with extra variables and rows: the fixed-iteration ADMM of DT gives the
    small QP's iterate on the kept variables and multipliers, exact zeros on the dropped ones."""
    rng = np.random.default_rng(1)
    A, big, keep = _interleaved(seed=1)
    n, N = A.shape[0], keep.size
    G = rng.normal(size=(6, n))
    l, h = -np.abs(rng.normal(size=6)), np.abs(rng.normal(size=6))
    l[0] = h[0]                                                    # one equality row
    q = rng.normal(size=n)
    rows = np.zeros(9, bool)
    rows[[0, 2, 3, 5, 7, 8]] = True
    Gb = rng.normal(size=(9, N))                                    # junk where dropped
    Gb[np.ix_(rows, keep)] = G
    qb, lb, hb = rng.normal(size=N), -np.ones(9), np.ones(9)
    qb[keep], lb[rows], hb[rows] = q, l, h
    Pb = rng.normal(size=(N, N)) + 5 * np.eye(N)
    Pb[np.ix_(keep, keep)] = A
    Pb = 0.5 * (Pb + Pb.T)
    y0 = rng.normal(size=9)
    m = mask_qp(HorizonQP(*map(jnp.asarray, (Pb, qb, Gb, lb, hb)), None), jnp.asarray(keep), jnp.asarray(rows))
    w, y, _, _ = admm_qp(m.P, m.q, m.G, m.l, m.h, jnp.zeros(N), jnp.where(jnp.asarray(rows), y0, 0.0), 40)
    w_ref, y_ref, _, _ = admm_qp(*map(jnp.asarray, (A, q, G, l, h, np.zeros(n), y0[rows])), 40)
    np.testing.assert_allclose(w[keep], w_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(y[rows], y_ref, rtol=1e-12, atol=1e-12)
    assert np.all(np.asarray(w)[~keep] == 0.0) and np.all(np.asarray(y)[~rows] == 0.0)


def _grad_r(f):
    return jax.jit(jax.grad(lambda r: jnp.sum(f(r)[:10] ** 2)))(1.0)


@pytest.mark.slow   # 40-58 s each on one shared core (session 10 suite run)
@pytest.mark.parametrize("finite", [True, False])
def test_lqr_horizon_choice_as_traced_data(finite, h=9):
    """lqr(ishorizonfinite=None) with ``finite`` and the horizon traced: the controls and
    gradients of the solver built for that choice (the infinite plan is longer, its controls the same)."""
    bm, tt, model = _setup()
    x0 = (0.3, 0.2, 0.1, 0.0)   # near upright: unsaturated controls, nonzero gradients
    ref = _loop(bm, tt, model, lqr(horizon=h, ishorizonfinite=finite), x0=x0)
    pad = _loop(bm, tt, model, lqr(horizon=16, ishorizonfinite=None), h=h, extra={"finite": jnp.asarray(finite)}, x0=x0)
    np.testing.assert_allclose(jax.jit(pad)(1.0), jax.jit(ref)(1.0), rtol=1e-9, atol=1e-9)
    g = _grad_r(ref)
    assert abs(float(g)) > 1e-8
    np.testing.assert_allclose(_grad_r(pad), g, rtol=1e-7, atol=1e-9)


def test_lqr_choice_shares_one_program():
    bm, tt, model = _setup()
    x0 = jnp.asarray([0.05, 0.02, 0.0, 0.0])
    ctrl = mpc(model, tt.cost, lqr(horizon=16, ishorizonfinite=None))

    @jax.jit
    def first(h, fin):
        p = mpc_params(bm.plant.params, tt.params(bm.task), bm.task, {"horizon": h, "finite": fin})
        return ctrl.step(ctrl.init(x0, p, jax.random.key(0)), x0, p)[0]

    outs = [first(jnp.asarray(h), jnp.asarray(f)) for h, f in ((5, True), (12, True), (16, False))]
    assert first._cache_size() == 1 and not np.allclose(outs[0], outs[2])


@pytest.mark.slow   # ~40 s: three MPPI closed loops compiled (session 10)
def test_mppi_iteration_count_as_traced_data():
    """MPPI built for 4 iterations with ``maxiter = 2`` traced: the controls and gradients of
    mppi(maxiter=2) (later iterations keep the plan)."""
    bm, tt, model = _setup()
    sp = SOLVER_PARAMS["mppi"]
    ref = _loop(bm, tt, model, mppi(horizon=12, numtrajs=24, maxiter=2), base=sp)
    pad = _loop(bm, tt, model, mppi(horizon=12, numtrajs=24, maxiter=4), base=sp, extra={"maxiter": jnp.asarray(2)})
    three = _loop(bm, tt, model, mppi(horizon=12, numtrajs=24, maxiter=3), base=sp)
    np.testing.assert_allclose(jax.jit(pad)(1.0), jax.jit(ref)(1.0), rtol=1e-9, atol=1e-9)
    assert not np.allclose(jax.jit(three)(1.0), jax.jit(ref)(1.0))    # the count matters
    np.testing.assert_allclose(_grad_r(pad), _grad_r(ref), rtol=1e-7, atol=1e-9)


@pytest.mark.slow   # 78 s on one shared core (session 10 suite run)
def test_quadratic_objective_in_the_gaussreg_program():
    """quad as quad+gaussreg with both weights 0 (auto mode's shared objective program): the
    controls and gradients of the plain quadratic objective."""
    from jmpc.costs.objectives import quad_gaussreg_transformer

    bm, tt, model = _setup()
    tg = quad_gaussreg_transformer([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001], 0.0, 0.0)
    ref = _loop(bm, tt, model, ilqr(horizon=10, maxiter=2))
    pad = _loop(bm, tg, model, ilqr(horizon=10, maxiter=2))
    np.testing.assert_allclose(jax.jit(pad)(1.0), jax.jit(ref)(1.0), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(_grad_r(pad), _grad_r(ref), rtol=1e-7, atol=1e-9)
