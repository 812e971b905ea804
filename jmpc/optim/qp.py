"""Linear QP-MPC (thesis ch. 3, eq. 3.3; OSQP): an exact QP for affine models and quadratic costs.

For a model with affine step ``z' = A z + B u + c`` (ARX, Koopman), affine ``observe`` and a
quadratic cost, the horizon problem

    min_{z_{1:H}, u_{0:H-1}}  sum_{t<H} l_t(x_t, u_t) + l_H(x_H),   x_t = observe(z_t)
    s.t.  z_{t+1} = A z_t + B u_t + c,   u_min <= u_t <= u_max,   x_min <= x_t <= x_max

is a convex QP. QP-MPC solves it in condensed form (:func:`condensed_qp`: states eliminated,
controls the only decision variables), with every matrix from JAX autodiff of the rollout and the
cost at the warm-start plan (exact for affine/quadratic problems, at any point). The sparse form
(:func:`horizon_qp`: states and controls both variables, dynamics as equality rows) gives direct
transcription its SQP subproblem.

Two backends (``backend=``): ``"jax"`` — jaxopt's BoxOSQP through :mod:`jmpc._jaxopt`
(jittable, vmappable, implicitly differentiable; the default inside the controller), and
``"osqp"`` — the OSQP C solver through ``jax.pure_callback`` (``vmap_method="sequential"``;
not differentiable).

Padded horizon: with ``params.solver["horizon"] = h`` (traced, h <= H) QP-MPC solves the horizon-h
QP inside its H-step program (one compiled program for every horizon up to H): the cost is
masked (:func:`jmpc.optim._common.mask_cost`: the terminal cost at step h) and :func:`mask_qp`
drops the controls and rows of the steps after h (control and state-bound rows zeroed, padded
controls an identity block, their multipliers zero). The Ruiz scaling, the KKT inverse and
BoxOSQP's residuals and step-size updates (infinity norms) of the real part are then those of
``qp(horizon=h)``, so plans and implicit gradients agree to rounding wherever the ADMM converges
(an iterate stopped unconverged at ``maxiter`` can part at the tolerance's scale). The returned
plan and multipliers hold step h - 1 after it: the shifted warm start is the unpadded one.

Tracking (thesis eq. 3.3) is a cost: :func:`tracking_cost` penalises deviation from a reference
trajectory ``xref (H+1, n)``, ``uref (H, m)`` with full matrices Q, R, F; the QP is exact for it
like for any quadratic (time-varying) cost.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from jmpc import _jaxopt
from jmpc import _linalg as _la
from jmpc.costs.base import Cost, CostTraits
from jmpc.errors import JmpcError
from jmpc.optim._common import full_precision, hold_after, mask_cost, traced_horizon
from jmpc.optim.base import RESULT, Problem, ProblemParams, Requirements, Solver
from jmpc.types import Array, Component

BACKENDS = ("jax", "osqp")


# ----------------------------------------------------------------------------------------------
# The horizon QP in step variables, shared with direct transcription.

class HorizonQP(NamedTuple):
    """``min 1/2 w'Pw + q'w  s.t.  l <= G w <= h`` in the step ``w = [vec dZ (H*nz), vec dU (H*m)]``.

    Rows of G: dynamics defects (H*nz, equalities), control bounds (H*m), observed-state bounds
    (H*n). ``defects`` (H, nz) = f(z_t, u_t) - z_{t+1} at the linearisation point.
    """

    P: Array
    q: Array
    G: Array
    l: Array
    h: Array
    defects: Array


def flat_problem(problem: Problem, z0):
    """(f(mp, z (nz,), u), obs(mp, z (nz,)), z0 (nz,), unravel) with z flattened by ``ravel_pytree``."""
    zf0, unravel = ravel_pytree(z0)

    def f(mp, z, u):
        return ravel_pytree(problem.dynamics(mp, unravel(z), u))[0]

    def obs(mp, z):
        return problem.observe(mp, unravel(z))

    return f, obs, zf0, unravel


def _stage_cost(problem: Problem, obs):
    def stage(params, z, u, t):
        return problem.cost.stage(params.cost, obs(params.model, z), u, t)

    def terminal(params, z):
        return problem.cost.terminal(params.cost, obs(params.model, z))

    return stage, terminal


def plan_cost(problem: Problem, params: ProblemParams, zf0: Array, Z: Array, U: Array, obs) -> Array:
    """L over a plan in model states: Z (H, nz) = z_{1:H}, U (H, m)."""
    stage, terminal = _stage_cost(problem, obs)
    Zs = jnp.concatenate([zf0[None], Z[:-1]])
    t = jnp.arange(U.shape[0])
    return jnp.sum(jax.vmap(stage, in_axes=(None, 0, 0, 0))(params, Zs, U, t)) + terminal(params, Z[-1])


def _psd(Hm: Array, floor: float) -> Array:
    """Symmetric blocks Hm (p, p) or (H, p, p) with eigenvalues raised to ``floor``
    (:func:`jmpc._linalg.psd_project`: Jacobi eigenvectors, no LAPACK ``eigh``)."""
    if Hm.ndim == 3:
        return jax.vmap(_la.psd_project, in_axes=(0, None))(Hm, floor)
    return _la.psd_project(Hm, floor)


def horizon_qp(problem: Problem, params: ProblemParams, zf0: Array, Z: Array, U: Array, f, obs,
               psd_floor: float | None = None) -> HorizonQP:
    """The QP in the step (dZ, dU) at the plan (Z (H, nz), U (H, m)) from the fixed z_0 = zf0.

    Dynamics and observation are linearised, the cost quadratised (exact Hessian of the stage
    and terminal costs in (z, u)); ``psd_floor`` (static) projects each stage Hessian block on
    eigenvalues >= floor (for nonconvex costs in SQP), ``None`` keeps it as is.
    """
    H, nz = Z.shape
    m = U.shape[1]
    dt = Z.dtype
    mp = params.model
    Zs = jnp.concatenate([zf0[None], Z[:-1]])                          # z_0..z_{H-1}
    A, B = jax.vmap(jax.jacfwd(f, argnums=(1, 2)), in_axes=(None, 0, 0))(mp, Zs, U)
    defects = jax.vmap(f, in_axes=(None, 0, 0))(mp, Zs, U) - Z
    X = jax.vmap(obs, in_axes=(None, 0))(mp, Z)                         # x_1..x_H
    C = jax.vmap(jax.jacfwd(obs, argnums=1), in_axes=(None, 0))(mp, Z)  # (H, n, nz)
    n = X.shape[1]

    stage, terminal = _stage_cost(problem, obs)

    def stage_v(zu, t):
        return stage(params, zu[:nz], zu[nz:], t)

    t = jnp.arange(H)
    ZU = jnp.concatenate([Zs, U], axis=1)
    Hs = jax.vmap(jax.hessian(stage_v))(ZU, t)                          # (H, nz+m, nz+m)
    gs = jax.vmap(jax.grad(stage_v))(ZU, t)                             # (H, nz+m)
    HT = jax.hessian(lambda z: terminal(params, z))(Z[-1])
    gT = jax.grad(lambda z: terminal(params, z))(Z[-1])
    if psd_floor is not None:
        # one batched projection for all H + 1 blocks (one compiled eigen-solver, not two): HT is
        # embedded as diag(HT, c I_m), c >= floor, whose projection is diag(proj(HT), c I_m)
        c = max(1.0, float(psd_floor))
        HT_pad = jnp.zeros((nz + m, nz + m), dt).at[:nz, :nz].set(HT).at[nz:, nz:].set(c * jnp.eye(m, dtype=dt))
        blocks = _psd(jnp.concatenate([Hs, HT_pad[None]]), psd_floor)
        Hs, HT = blocks[:-1], blocks[-1, :nz, :nz]

    # P over w = [dz_1..dz_H, du_0..du_{H-1}]; stage t couples z_t (t >= 1) with u_t.
    eyeH = jnp.eye(H, dtype=dt)
    Hzz = jnp.concatenate([Hs[1:, :nz, :nz], HT[None]])                 # for z_1..z_H
    Pzz = jnp.einsum("tij,ts->tisj", Hzz, eyeH).reshape(H * nz, H * nz)
    Puu = jnp.einsum("tij,ts->tisj", Hs[:, nz:, nz:], eyeH).reshape(H * m, H * m)
    Pzu = jnp.zeros((H, nz, H, m), dt)
    if H > 1:
        idx = jnp.arange(1, H)
        Pzu = Pzu.at[idx - 1, :, idx, :].set(Hs[1:, :nz, nz:])
    Pzu = Pzu.reshape(H * nz, H * m)
    P = jnp.block([[Pzz, Pzu], [Pzu.T, Puu]])
    q = jnp.concatenate([jnp.concatenate([gs[1:, :nz], gT[None]]).reshape(-1), gs[:, nz:].reshape(-1)])

    # Dynamics rows: dz_{t+1} - A_t dz_t - B_t du_t = defect_t (dz_0 = 0).
    Gz = jnp.zeros((H, nz, H, nz), dt)
    if H > 1:
        idx = jnp.arange(1, H)
        Gz = Gz.at[idx, :, idx - 1, :].set(-A[1:])
    Gz = Gz.reshape(H * nz, H * nz) + jnp.eye(H * nz, dtype=dt)
    Gu = -jnp.einsum("tij,ts->tisj", B, eyeH).reshape(H * nz, H * m)
    # Control rows and observed-state rows.
    Gx = jnp.einsum("tij,ts->tisj", C, eyeH).reshape(H * n, H * nz)
    G = jnp.block([[Gz, Gu],
                   [jnp.zeros((H * m, H * nz), dt), jnp.eye(H * m, dtype=dt)],
                   [Gx, jnp.zeros((H * n, H * m), dt)]])
    d = defects.reshape(-1)
    u_lo = (jnp.broadcast_to(params.u_min, U.shape) - U).reshape(-1)
    u_hi = (jnp.broadcast_to(params.u_max, U.shape) - U).reshape(-1)
    x_lo = (jnp.broadcast_to(params.x_min, X.shape) - X).reshape(-1)
    x_hi = (jnp.broadcast_to(params.x_max, X.shape) - X).reshape(-1)
    l = jnp.concatenate([d, u_lo, x_lo]).astype(dt)
    h = jnp.concatenate([d, u_hi, x_hi]).astype(dt)
    return HorizonQP(P, q, G, l, h, defects)


def condensed_qp(problem: Problem, params: ProblemParams, zf0: Array, U: Array, f, obs) -> HorizonQP:
    """The QP in the control step dU alone (states eliminated through the rollout), at plan U (H, m).

    ``P = d^2 L(rollout(U)) / dU^2``, ``q = dL/dU``, rows: control bounds (H*m) and observed-state
    bounds (H*n) through ``dX/dU``; exact for affine models and quadratic costs.
    """
    H, m = U.shape
    mp = params.model

    def states(u_flat):
        return rollout_states(f, mp, zf0, u_flat.reshape(H, m))

    def total(u_flat):
        return plan_cost(problem, params, zf0, states(u_flat), u_flat.reshape(H, m), obs)

    def observed(u_flat):
        return jax.vmap(obs, in_axes=(None, 0))(mp, states(u_flat)).reshape(-1)

    u = U.reshape(-1)
    P = jax.hessian(total)(u)
    q = jax.grad(total)(u)
    X = observed(u)
    Jx = jax.jacfwd(observed)(u)
    n = X.shape[0] // H
    dt = U.dtype
    G = jnp.concatenate([jnp.eye(H * m, dtype=dt), Jx])
    u_lo = (jnp.broadcast_to(params.u_min, U.shape) - U).reshape(-1)
    u_hi = (jnp.broadcast_to(params.u_max, U.shape) - U).reshape(-1)
    x_lo = jnp.broadcast_to(params.x_min, (H, n)).reshape(-1) - X
    x_hi = jnp.broadcast_to(params.x_max, (H, n)).reshape(-1) - X
    l = jnp.concatenate([u_lo, x_lo]).astype(dt)
    h = jnp.concatenate([u_hi, x_hi]).astype(dt)
    return HorizonQP(0.5 * (P + P.T), q, G, l, h, jnp.zeros((H, zf0.shape[0]), dt))


def mask_qp(qp: HorizonQP, keep_w: Array, keep_rows: Array) -> HorizonQP:
    """The QP restricted to the variables ``keep_w`` (N,) bool and rows ``keep_rows`` (M,) bool,
    at its full size: a dropped variable gets ``P = 1`` on its diagonal, ``q = 0`` and no other
    coupling, a dropped row becomes the free row 0 in [-1, 1].

    The KKT matrix of any splitting method is then block-diagonal between kept and dropped
    variables (exact zeros: a Cholesky factor or inverse keeps them), so from zero starts the
    dropped variables and multipliers stay exactly 0 and the kept ones follow the iterates of
    the smaller QP, to rounding. This is how a padded horizon (h traced of H) solves the
    horizon-h QP in one program of size H.
    """
    dt = qp.q.dtype
    P = jnp.where(keep_w[:, None] & keep_w[None, :], qp.P, 0.0) + jnp.diag(jnp.where(keep_w, 0.0, 1.0).astype(dt))
    G = jnp.where(keep_rows[:, None] & keep_w[None, :], qp.G, 0.0)
    return HorizonQP(P, jnp.where(keep_w, qp.q, 0.0), G, jnp.where(keep_rows, qp.l, -1.0).astype(dt),
                     jnp.where(keep_rows, qp.h, 1.0).astype(dt), qp.defects)


# ----------------------------------------------------------------------------------------------
# Backends: (P, q, G, l, h, w0, y0) -> (w, y, iterations, status as RESULT)

def _finite_rows(G, l, h):
    """Rows unbounded on both sides become 0 in [-1, 1]; remaining ±inf bounds become ±1e6.

    Infinite (or 1e20-sized) bounds make the KKT system of the implicit gradients singular or
    ill-conditioned; step bounds beyond 1e6 are treated as inactive.
    """
    free = jnp.isinf(l) & jnp.isinf(h)
    big = jnp.asarray(1e6, l.dtype)
    G = jnp.where(free[:, None], 0.0, G)
    l = jnp.where(free, -1.0, jnp.clip(l, -big, big))
    h = jnp.where(free, 1.0, jnp.clip(h, -big, big))
    return G, l, h


def _solve_jax(qp: HorizonQP, w0, y0, maxiter, tol):
    G, l, h = _finite_rows(qp.G, qp.l, qp.h)
    sol = _jaxopt.box_qp(qp.P, qp.q, G, l, h, init=(w0, y0), maxiter=maxiter, tol=tol)
    result = jnp.where(sol.status == _jaxopt.SOLVED, RESULT.SUCCESS,
                       jnp.where(sol.status == _jaxopt.UNSOLVED, RESULT.MAX_ITERATIONS, RESULT.INFEASIBLE))
    dt = qp.q.dtype
    return sol.w.astype(dt), sol.y.astype(dt), sol.iterations.astype(jnp.int32), result.astype(jnp.int32)


_OSQP_INF = 1e30


def osqp_solve_numpy(P, q, G, l, h, w0=None, y0=None, maxiter=4000, tol=1e-3):
    """Solve one dense-given QP with the OSQP C solver (scipy.sparse CSC); NumPy in and out.

    Returns (w (N,), y (M,), iterations (), status ()) with status a :class:`RESULT`.
    """
    import osqp
    import scipy.sparse as sp

    P = np.asarray(P, dtype=np.float64)
    Pu = sp.triu(sp.csc_matrix(0.5 * (P + P.T)), format="csc")
    G = np.asarray(G, dtype=np.float64)
    lo = np.clip(np.asarray(l, np.float64), -_OSQP_INF, _OSQP_INF)
    hi = np.clip(np.asarray(h, np.float64), -_OSQP_INF, _OSQP_INF)
    # a row bounded on neither side constrains nothing (its multiplier is 0): OSQP gets the others
    # only, so a padded horizon's unused (often dense) state-bound rows cost neither its KKT
    # factorisation nor its iterations; one row stays when every row is free (OSQP wants m >= 1)
    keep = (lo > -_OSQP_INF) | (hi < _OSQP_INF)
    if not keep.any():
        keep[:1] = True
    solver = osqp.OSQP()
    solver.setup(Pu, np.asarray(q, np.float64), sp.csc_matrix(G[keep]), lo[keep], hi[keep], verbose=False,
                 eps_abs=tol, eps_rel=tol, max_iter=int(maxiter), polishing=True)
    if w0 is not None:
        solver.warm_start(x=np.asarray(w0, np.float64), **({} if y0 is None else {"y": np.asarray(y0, np.float64)[keep]}))
    res = solver.solve(raise_error=False)
    st = res.info.status_val
    if st == osqp.SolverStatus.OSQP_SOLVED:
        code = RESULT.SUCCESS
    elif st in (osqp.SolverStatus.OSQP_SOLVED_INACCURATE, osqp.SolverStatus.OSQP_MAX_ITER_REACHED):
        code = RESULT.MAX_ITERATIONS
    else:
        code = RESULT.INFEASIBLE
    w = res.x if res.x is not None and np.all(np.isfinite(res.x)) else np.zeros(P.shape[0])
    y = np.zeros(G.shape[0])
    if res.y is not None and np.all(np.isfinite(res.y)):
        y[keep] = res.y
    return w, y, int(res.info.iter), int(code)


def _solve_osqp(qp: HorizonQP, w0, y0, maxiter, tol):
    dt = qp.q.dtype
    N, M = qp.q.shape[0], qp.l.shape[0]

    def host(P, q, G, l, h, w0, y0):
        w, y, it, code = osqp_solve_numpy(P, q, G, l, h, w0, y0, maxiter, tol)
        return (w.astype(dt), y.astype(dt), np.asarray(it, np.int32), np.asarray(code, np.int32))

    shapes = (jax.ShapeDtypeStruct((N,), dt), jax.ShapeDtypeStruct((M,), dt),
              jax.ShapeDtypeStruct((), jnp.int32), jax.ShapeDtypeStruct((), jnp.int32))
    return jax.pure_callback(host, shapes, qp.P, qp.q, qp.G, qp.l, qp.h, w0, y0, vmap_method="sequential")


def solve_horizon_qp(qp: HorizonQP, w0, y0, backend: str, maxiter: int, tol: float):
    """Dispatch to a backend; returns (w, y, iterations, result)."""
    return (_solve_jax if backend == "jax" else _solve_osqp)(qp, w0, y0, maxiter, tol)


def split_step(w: Array, H: int, nz: int, m: int):
    """w -> (dZ (H, nz), dU (H, m))."""
    return w[: H * nz].reshape(H, nz), w[H * nz:].reshape(H, m)


def split_duals(y: Array, H: int, nz: int, m: int):
    """y -> (dynamics (H, nz), control-bound (H, m), state-bound (H, n)) multipliers."""
    return y[: H * nz].reshape(H, nz), y[H * nz: H * (nz + m)].reshape(H, m), y[H * (nz + m):].reshape(H, -1)


def shift_rows(a: Array) -> Array:
    """Drop row 0, repeat the last row (warm start one step later)."""
    return jnp.concatenate([a[1:], a[-1:]], axis=0)


def rollout_states(f, mp, zf0: Array, U: Array) -> Array:
    """z_{1:H} (H, nz) under U (H, m) from z_0."""
    def body(z, u):
        zn = f(mp, z, u)
        return zn, zn

    return jax.lax.scan(body, zf0, U)[1]


def warm_plan(state, Z_shift: Array, Y_shift: Array):
    """Use the shifted Z, y when ``state.U`` is the shifted solved plan (controller shifted it)."""
    shifted = state.solved & jnp.all(state.U == shift_rows(state.U_solved))
    Z = jnp.where(shifted, shift_rows(state.Z), state.Z)
    y = jax.tree_util.tree_map(lambda a: jnp.where(shifted, shift_rows(a), a), Y_shift)
    return Z, y


# ----------------------------------------------------------------------------------------------
# The QP-MPC solver.

class QPState(NamedTuple):
    """QP-MPC warm start.

    Attributes:
      U: (H, m) plan (the controller may shift it with ``shift_plan``).
      U_solved: (H, m) the plan as last solved (tells whether U was shifted).
      Z: (H, nz) predicted model states z_1..z_H of the last solve.
      y_dyn: (H, nz), y_u: (H, m), y_x: (H, n) QP multipliers of the last solve.
      key: PRNG key (unused, carried for the interface).
      solved: () bool, False until the first solve.
    """

    U: Array
    U_solved: Array
    Z: Array
    y_dyn: Array
    y_u: Array
    y_x: Array
    key: Array
    solved: Array


def init_qp_state(problem: Problem, params: ProblemParams, z0, key, m: int, H: int) -> QPState:
    """The first :class:`QPState` (QP-MPC and direct transcription): zero controls clipped to the
    bounds (U (H, m)), the states Z (H, nz) they roll out to from z0, zero multipliers, ``solved`` False."""
    f, obs, zf0, _ = flat_problem(problem, z0)
    dt = zf0.dtype
    U = jnp.clip(jnp.zeros((H, m), dt), params.u_min, params.u_max).astype(dt)
    Z = rollout_states(f, params.model, zf0, U)
    n = obs(params.model, zf0).shape[0]
    nz = zf0.shape[0]
    return QPState(U, U, Z, jnp.zeros((H, nz), dt), jnp.zeros((H, m), dt), jnp.zeros((H, n), dt), key, jnp.asarray(False))


@functools.lru_cache(maxsize=None)   # same arguments -> the same Solver object: jit caches hit
def qp(horizon: int = 10, backend: str = "jax", maxiter: int = 1000, tol: float = 1e-4) -> Solver:
    """Linear QP-MPC: the exact sparse QP of an affine model + quadratic cost, solved by OSQP.

    Args:
      horizon: H (static; Table 4.1 ``horizon``, or its padded maximum ``horizon_max`` with the
        actual horizon traced in ``params.solver["horizon"]``, see the module docstring).
      backend: ``"jax"`` (jaxopt BoxOSQP: jit/vmap/grad by implicit differentiation) or
        ``"osqp"`` (the OSQP C library via ``jax.pure_callback``, sequential under vmap, no grad).
      maxiter, tol: ADMM iteration budget and absolute tolerance on the (Ruiz-scaled) primal and
        dual residuals (static). The default 1e-4 is reached in 16-26 iterations on a pendulum
        ARX QP in float32; 1e-6 was never reached there (likely below float32 rounding) and ran the whole 4000-iteration
        budget at every step (``benchmarks/arx_qp_trial.py``, docs/results/tuning.md session 11).
    Returns:
      :class:`~jmpc.optim.base.Solver` with ``init(problem, params, z0, key) -> QPState`` and
      ``solve(problem, params, state, z0) -> (U (H, m), state, info)``; info has ``cost``,
      ``converged``, ``iterations``, ``result``, ``X`` (H+1, n) predicted observed states.

    The plan is exact only where ``problem.dynamics`` is affine in (z, u), ``observe`` affine and
    the cost quadratic (``requirements``); otherwise it is one Gauss-Newton step.

    Example::

        solver = qp(horizon=20)
        state = solver.init(problem, params, z0, key)
        U, state, info = solver.solve(problem, params, state, z0)

    Reference: thesis ch. 3, eq. (3.3) (QP with OSQP); Sec. 4.2.3.
    """
    if backend not in BACKENDS:
        raise JmpcError(f"qp backend must be one of {BACKENDS}, got {backend!r}")
    if int(horizon) < 1:
        raise JmpcError(f"qp horizon must be >= 1, got {horizon}")

    def init(problem: Problem, params: ProblemParams, z0, key):
        return init_qp_state(problem, params, z0, key, jnp.shape(params.u_min)[0], int(horizon))

    @full_precision
    def solve(problem: Problem, params: ProblemParams, state: QPState, z0):
        f, obs, zf0, _ = flat_problem(problem, z0)
        H, m = state.U.shape
        n = state.y_x.shape[1]
        hor = traced_horizon(params, H)
        if hor is not None:
            problem = problem._replace(cost=mask_cost(problem.cost, hor, H))
        Z, (y_dyn, y_u, y_x) = warm_plan(state, state.Z, (state.y_dyn, state.y_u, state.y_x))
        U = jnp.clip(state.U, params.u_min, params.u_max)
        hqp = condensed_qp(problem, params, zf0, U, f, obs)
        y0 = jnp.concatenate([y_u.reshape(-1), y_x.reshape(-1)])
        if hor is not None:   # steps from h on: no variables, no rows (block-diagonal KKT)
            real = jnp.arange(H) < hor
            keep_rows = jnp.concatenate([jnp.repeat(real, m), jnp.repeat(real, n)])
            hqp = mask_qp(hqp, jnp.repeat(real, m), keep_rows)
            y0 = jnp.where(keep_rows, y0, 0.0)
        w, y, iters, result = solve_horizon_qp(hqp, jnp.zeros_like(hqp.q), y0, backend, maxiter, tol)
        dU = w.reshape(H, m)
        U_new = jnp.clip(U + dU, params.u_min, params.u_max)
        finite = jnp.all(jnp.isfinite(U_new)) & jnp.all(jnp.isfinite(y))
        U_new = jnp.where(finite, U_new, U)
        result = jnp.where(finite, result, RESULT.NONFINITE).astype(jnp.int32)
        y = jnp.where(finite, y, y0)
        yu, yx = y[: H * m].reshape(H, m), y[H * m:].reshape(H, -1)
        yd = y_dyn
        if hor is not None:   # the tail holds step h - 1: the shifted warm start is the unpadded one
            U_new, yu, yx = hold_after(U_new, hor), hold_after(yu, hor), hold_after(yx, hor)
        Z_new = rollout_states(f, params.model, zf0, U_new)
        if hor is not None:
            Z_new = hold_after(Z_new, hor)
        X = jnp.concatenate([obs(params.model, zf0)[None], jax.vmap(obs, in_axes=(None, 0))(params.model, Z_new)])
        info = {"cost": plan_cost(problem, params, zf0, Z_new, U_new, obs),
                "converged": result == RESULT.SUCCESS, "iterations": iters, "result": result, "X": X}
        return U_new, QPState(U_new, U_new, Z_new, yd, yu, yx, state.key, jnp.asarray(True)), info

    return Solver("qp", init, solve, Requirements(linear_model=True, quadratic_cost=True))


def tracking_cost(key: str = "track") -> Cost:
    """Reference tracking (thesis eq. 3.3): sum_t (x_t-r_t)'Q(x_t-r_t) + (u_t-v_t)'R(u_t-v_t) + (x_H-r_H)'F(x_H-r_H).

    Reads ``p[key] = {"xref": (H+1, n), "uref": (H, m), "Q": (n, n), "R": (m, m), "F": (n, n)}``;
    ``t`` indexes the reference, so the planning horizon must equal ``H``.

    Example::

        cost = tracking_cost()
        p = {"track": {"xref": xr, "uref": ur, "Q": jnp.eye(n), "R": 0.1 * jnp.eye(m), "F": 10 * jnp.eye(n)}}

    Reference: thesis ch. 3, eq. (3.3).
    """

    def stage(p, x, u, t):
        w = p[key]
        e = x - w["xref"][t]
        v = u - w["uref"][t]
        return e @ w["Q"] @ e + v @ w["R"] @ v

    def terminal(p, x):
        w = p[key]
        e = x - w["xref"][-1]
        return e @ w["F"] @ e

    return Cost(stage, terminal, CostTraits(quadratic=True, twice_differentiable=True))


def _space(system=None):
    """ConfigSpace (Table 4.1): horizon in 5..25, traced under the padded ``horizon_max`` 25 (one compile)."""
    from jmpc.optim._common import horizon_space

    return horizon_space(5, 25, 10, padded=True)


def _build(config, system=None):
    from jmpc.optim._common import padded_horizon

    H, sp = padded_horizon(config)
    return qp(horizon=H), sp


# horizon_max is static (the program's length), horizon traced; a configuration without
# horizon_max (saved before padding) plans over its horizon, unpadded.
COMPONENT = Component("optimizer", "qp", _space, _build, Requirements(linear_model=True, quadratic_cost=True),
                      static=("horizon_max",))
