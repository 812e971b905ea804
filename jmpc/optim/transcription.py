"""Direct transcription (thesis Sec. 4.2.3): an NLP in states and controls, solved by fixed-budget SQP.

Decision variables are the model states z_{1:H} and controls u_{0:H-1}; the dynamics are equality
constraints (multiple shooting), control and observed-state bounds inequality constraints:

    min  sum_{t<H} l_t(x_t, u_t) + l_H(x_H),  x_t = observe(z_t)
    s.t. z_{t+1} = f(z_t, u_t),  u_min <= u_t <= u_max,  x_min <= x_t <= x_max.

Each of ``maxiter`` SQP iterations (one ``lax.scan``, fixed budget: vmapped lanes never wait for
each other; a converged lane stops moving):

1. builds the QP in the step (dZ, dU) at the current plan (:func:`jmpc.optim.qp.horizon_qp`):
   f and observe linearised (Jacobians by ``jacfwd``), the exact Hessian of the stage and
   terminal costs with each block's eigenvalues raised to ``reg`` (:func:`jmpc._linalg.psd_project`),
   plus ``reg * I``; no second derivatives of the dynamics (Gauss-Newton in the constraints);
2. solves it with :func:`admm_qp`, this module's own OSQP-style ADMM: ``qp_maxiter`` iterations
   exactly (no stopping test), fixed step sizes, the KKT matrix inverted once per SQP iteration
   in plain JAX (no LAPACK), the primal started at 0 and the multipliers warm-started from the
   previous iteration (and, across MPC steps, from the shifted previous solve);
3. takes the best step length of a parallel line search (all ``line_search`` lengths at once,
   0.0 included so the merit never rises) on the l1 merit
   ``L + nu * (||defects||_1 + ||state-bound violation||_1)``, nu = max(merit_weight, 2 max|y|);
   a non-finite QP step is rejected (the plan is kept, result NONFINITE if it never recovers).
   With ``rollout_search`` each length's controls are also rolled out through the model (states
   with no defects) and the best of both candidate sets is taken. On a learned model whose
   linearisation holds only near the plan this is what moves the SQP: on the half-cheetah's 2 x 200
   MLP, at the first MPC step, the multiple-shooting candidates raise the merit at every length
   >= 0.025 and the plan stays at its zero-control start (``benchmarks/dt_halfcheetah_probe.py``). Off by default, so the
   tuned DT results in docs/results stay those of this solver.

Every matrix product of ``solve`` runs at full float32/float64 precision
(:func:`jmpc.optim._common.full_precision`): under a GPU's default TF32 products the ill-conditioned
KKT inverse (equality rows weighted 1e3 x rho, sigma 1e-6) made every QP step useless, and on the
half-cheetah the plan stayed at zero controls for the whole closed loop (an H200, session 27:
mean |u| 0.0 against 0.307 at full precision and 0.309 on the CPU).

Converged (``info["converged"]``): the full step and the largest dynamics defect below ``tol``.
The original AutoMPC used IPOPT; this is a JAX-native replacement.

Padded horizon: with ``params.solver["horizon"] = h`` (traced, h <= H) the NLP is the horizon-h
one inside the H-step program, so one compiled program serves every horizon up to H. The cost
is masked (:func:`jmpc.optim._common.mask_cost`: the terminal cost at step h, nothing after) and
the QP of each SQP iteration drops the variables and rows of the steps after h
(:func:`jmpc.optim.qp.mask_qp`: dynamics, control- and state-bound rows zeroed, padded variables
an identity block, their multipliers zero), so the ADMM's KKT matrix is block-diagonal between
the real and the padded variables and its iterates on the first h steps are those of
``transcription(horizon=h)``; the padded defects and violations are out of the merit and the
convergence test. The returned plan, states and multipliers hold step h - 1 after it, so the
controller's shifted warm start is the unpadded one. Controls and gradients equal the unpadded
solver's to float64 rounding (``tests/optim/test_padded_horizon.py``).

Gradients through ``solve`` come from unrolling: through the SQP iterations, the selected
line-search step (the selection itself is piecewise constant) and every ADMM iteration (the KKT
inverse with its closed-form derivative); no implicit differentiation.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jmpc import _linalg as _la
from jmpc.errors import JmpcError
from jmpc.optim._common import full_precision, hold_after, mask_cost, traced_horizon
from jmpc.optim.base import RESULT, Problem, ProblemParams, Requirements, Solver
from jmpc.optim.qp import (QPState, flat_problem, horizon_qp, init_qp_state, mask_qp, plan_cost, rollout_states,
                           split_duals, split_step, warm_plan)
from jmpc.types import Array, Component

DTState = QPState  # same fields: U, U_solved, Z, y_dyn, y_u, y_x, key, solved (see jmpc.optim.qp.QPState)

def admm_qp(P: Array, q: Array, G: Array, l: Array, h: Array, w0: Array, y0: Array, iters: int,
            rho: float = 0.1, rho_eq_scale: float = 1e3, sigma: float = 1e-6, alpha: float = 1.6):
    """Fixed-iteration OSQP-style ADMM for ``min 1/2 w'Pw + q'w s.t. l <= G w <= h`` (one ``lax.scan``).

    Step sizes are fixed (``rho``, times ``rho_eq_scale`` on rows with ``l == h``, as OSQP does), so
    the (SPD) KKT matrix ``K = P + sigma I + G' diag(rho) G`` is inverted once per call
    (:func:`jmpc._linalg.spd_inverse`: a plain-JAX Cholesky, no LAPACK call, which deadlocked
    jaxlib 0.10's CPU thread pool when vmapped on two host devices) and each iteration applies
    ``K^{-1}`` as one matrix-vector product. Gradients flow by unrolling the iterations (the
    inverse has the closed-form derivative -K^{-1} dK K^{-1}).

    Args:
      P: (N, N), q: (N,), G: (M, N), l, h: (M,); w0 (N,), y0 (M,) warm start; iters static.
    Returns:
      (w (N,), y (M,), primal residual ||G w - s||_inf, dual residual ||P w + q + G'y||_inf).

    Reference: Stellato et al. (2020), OSQP, Algorithm 1.
    """
    dt = q.dtype
    r = jnp.where(l == h, rho * rho_eq_scale, rho).astype(dt)
    K = P + sigma * jnp.eye(P.shape[0], dtype=dt) + (G.T * r) @ G
    Kinv = _la.spd_inverse(0.5 * (K + K.T))
    s0 = jnp.clip(G @ w0, l, h)

    def body(c, _):
        w, s, y = c
        wt = Kinv @ (sigma * w - q + G.T @ (r * s - y))
        st = G @ wt
        w = alpha * wt + (1 - alpha) * w
        sr = alpha * st + (1 - alpha) * s
        s_new = jnp.clip(sr + y / r, l, h)
        y = y + r * (sr - s_new)
        return (w, s_new, y), None

    (w, s, y), _ = jax.lax.scan(body, (w0, s0, y0), None, length=iters)
    prim = jnp.max(jnp.abs(G @ w - s))
    dual = jnp.max(jnp.abs(P @ w + q + G.T @ y))
    return w, y, prim, dual


REQUIREMENTS = Requirements(differentiable_model=True, twice_differentiable_cost=True)


@functools.lru_cache(maxsize=None)   # same arguments -> the same Solver object: jit caches hit
def transcription(horizon: int = 20, maxiter: int = 10, qp_maxiter: int = 50, tol: float = 1e-5,
                  line_search: tuple = (1.0, 0.5, 0.25, 0.1, 0.025, 0.0), reg: float = 1e-6,
                  merit_weight: float = 10.0, rollout_search: bool = False) -> Solver:
    """Direct transcription solved by SQP with a fixed iteration budget.

    Args:
      horizon: H (static; Table 4.1 ``horizon``, or its padded maximum ``horizon_max`` with the
        actual horizon traced in ``params.solver["horizon"]``, see the module docstring). The defaults (20, ``maxiter`` 10, ``qp_maxiter``
        50) swing up both true plants with the hand-set weights of ``jmpc control`` (cart-pole
        J = 23, pendulum J = 27; horizon 10 left the cart-pole at J = 147).
      maxiter: SQP iterations per solve (static, fixed budget).
      qp_maxiter: ADMM iterations per QP subproblem (static; all of them run, no stopping test).
      tol: convergence tolerance on the step and the dynamics defects (inf-norm).
      line_search: step lengths tried in parallel (static); 0.0 keeps the merit monotone.
      reg: Hessian eigenvalue floor / proximal term.
      merit_weight: lower bound on the l1 merit weight nu (raised to 2 max|multiplier|).
      rollout_search: also try each line-search length's controls rolled out through the model
        (static; module docstring, step 3).
    Returns:
      :class:`~jmpc.optim.base.Solver`: ``init(problem, params, z0, key) -> DTState`` (zero
      controls, rolled-out states) and ``solve(problem, params, state, z0) -> (U (H, m), state,
      info)``; ``info``: ``cost``, ``converged``, ``iterations``, ``result``, ``defect`` (max
      |z_{t+1} - f(z_t, u_t)|), ``X`` (H+1, n) planned observed states.

    Example::

        solver = transcription(horizon=20, maxiter=10)
        state = solver.init(problem, params, z0, key)
        U, state, info = solver.solve(problem, params, state, z0)

    Reference: thesis Sec. 4.2.3 (direct transcription, requires a differentiable model).
    """
    if int(horizon) < 1 or int(maxiter) < 1 or int(qp_maxiter) < 1:
        raise JmpcError(f"transcription needs horizon, maxiter, qp_maxiter >= 1; got {horizon}, {maxiter}, {qp_maxiter}")
    alphas_py = tuple(float(a) for a in line_search)
    if not alphas_py:
        raise JmpcError("transcription line_search must list at least one step length")

    def init(problem: Problem, params: ProblemParams, z0, key):
        return init_qp_state(problem, params, z0, key, jnp.shape(params.u_min)[0], int(horizon))

    @full_precision
    def solve(problem: Problem, params: ProblemParams, state: DTState, z0):
        f, obs, zf0, _ = flat_problem(problem, z0)
        H, m = state.U.shape
        nz, n = zf0.shape[0], state.y_x.shape[1]
        dt = zf0.dtype
        mp = params.model
        alphas = jnp.asarray(alphas_py, dt)
        hor = traced_horizon(params, H)
        if hor is None:
            real = None
        else:   # padded: rows t < h (z_{t+1}, u_t) are the problem; the rest has no cost, rows or merit
            problem = problem._replace(cost=mask_cost(problem.cost, hor, H))
            real = jnp.arange(H) < hor
            keep_w = jnp.concatenate([jnp.repeat(real, nz), jnp.repeat(real, m)])
            keep_rows = jnp.concatenate([jnp.repeat(real, nz), jnp.repeat(real, m), jnp.repeat(real, n)])
        Z, (y_dyn, y_u, y_x) = warm_plan(state, state.Z, (state.y_dyn, state.y_u, state.y_x))
        U = jnp.clip(state.U, params.u_min, params.u_max).astype(dt)
        y = jnp.concatenate([y_dyn.reshape(-1), y_u.reshape(-1), y_x.reshape(-1)])
        if real is not None:
            y = jnp.where(keep_rows, y, 0.0)

        def violation(Z, U):
            Zs = jnp.concatenate([zf0[None], Z[:-1]])
            dfc = jax.vmap(f, in_axes=(None, 0, 0))(mp, Zs, U) - Z
            X = jax.vmap(obs, in_axes=(None, 0))(mp, Z)
            bnd = jax.nn.relu(X - params.x_max) + jax.nn.relu(params.x_min - X)
            if real is not None:
                dfc, bnd = jnp.where(real[:, None], dfc, 0.0), jnp.where(real[:, None], bnd, 0.0)
            return jnp.sum(jnp.abs(dfc)) + jnp.sum(bnd), jnp.max(jnp.abs(dfc))

        def merit(Z, U, nu):
            v, _ = violation(Z, U)
            return plan_cost(problem, params, zf0, Z, U, obs) + nu * v

        class Carry(NamedTuple):
            Z: Array          # (H, nz)
            U: Array          # (H, m)
            y: Array          # (M,) QP multipliers
            converged: Array  # () bool
            iterations: Array  # () int32, SQP iterations until convergence
            nonfinite: Array  # () bool, a non-finite step was rejected

        def body(c: Carry, _):
            hqp = horizon_qp(problem, params, zf0, c.Z, c.U, f, obs, psd_floor=reg)
            if real is not None:
                hqp = mask_qp(hqp, keep_w, keep_rows)
            P = hqp.P + reg * jnp.eye(hqp.P.shape[0], dtype=dt)
            w, y_new, _, _ = admm_qp(P, hqp.q, hqp.G, hqp.l, hqp.h, jnp.zeros_like(hqp.q), c.y, qp_maxiter)
            dZ, dU = split_step(w, H, nz, m)
            ok = jnp.all(jnp.isfinite(w)) & jnp.all(jnp.isfinite(y_new))
            dZ = jnp.where(ok, dZ, 0.0)
            dU = jnp.where(ok, dU, 0.0)
            y_new = jnp.where(ok, y_new, c.y)
            nu = jnp.maximum(merit_weight, 2.0 * jnp.max(jnp.abs(y_new)))
            Us = jax.vmap(lambda a: jnp.clip(c.U + a * dU, params.u_min, params.u_max))(alphas)
            Zs = c.Z[None] + alphas[:, None, None] * dZ[None]
            if rollout_search:   # also each step's controls rolled out through the model (no defects)
                Zs = jnp.concatenate([Zs, jax.vmap(lambda U: rollout_states(f, mp, zf0, U))(Us)])
                Us = jnp.concatenate([Us, Us])
                alphas_all = jnp.concatenate([alphas, alphas])
            else:
                alphas_all = alphas
            cand = jax.vmap(lambda Z, U: merit(Z, U, nu))(Zs, Us)
            cand = jnp.where(jnp.isfinite(cand), cand, jnp.inf)
            best = jnp.argmin(cand)
            a = alphas_all[best]
            Zn, Un = Zs[best], Us[best]
            _, dmax = violation(Zn, Un)
            step = a * jnp.maximum(jnp.max(jnp.abs(dZ)), jnp.max(jnp.abs(dU)))
            full = jnp.maximum(jnp.max(jnp.abs(dZ)), jnp.max(jnp.abs(dU)))
            conv = (full < tol) & (dmax < tol) & ok
            iters = jnp.where(c.converged, c.iterations, c.iterations + 1)
            keep = c.converged                     # converged lanes stop moving
            Zn = jnp.where(keep, c.Z, Zn)
            Un = jnp.where(keep, c.U, Un)
            y_new = jnp.where(keep, c.y, y_new)
            return Carry(Zn, Un, y_new, c.converged | conv, iters, c.nonfinite | (~ok & ~keep)), None

        c0 = Carry(Z, U, y, jnp.asarray(False), jnp.asarray(0, jnp.int32), jnp.asarray(False))
        c, _ = jax.lax.scan(body, c0, None, length=maxiter)
        result = jnp.where(c.converged, RESULT.SUCCESS,
                           jnp.where(c.nonfinite, RESULT.NONFINITE, RESULT.MAX_ITERATIONS)).astype(jnp.int32)
        _, dmax = violation(c.Z, c.U)
        cost = plan_cost(problem, params, zf0, c.Z, c.U, obs)
        Zo, Uo, (yd, yu, yx) = c.Z, c.U, split_duals(c.y, H, nz, m)
        if hor is not None:   # the tail holds step h - 1: the shifted warm start is the unpadded one
            Zo, Uo, yd, yu, yx = (hold_after(a, hor) for a in (Zo, Uo, yd, yu, yx))
        X = jnp.concatenate([obs(mp, zf0)[None], jax.vmap(obs, in_axes=(None, 0))(mp, Zo)])
        info = {"cost": cost, "converged": c.converged,
                "iterations": c.iterations, "result": result, "defect": dmax, "X": X}
        return Uo, DTState(Uo, Uo, Zo, yd, yu, yx, state.key, jnp.asarray(True)), info

    return Solver("dt", init, solve, REQUIREMENTS)


def _space(system=None):
    """ConfigSpace (Table 4.1): horizon in 5..25, default 20 (10 was too short to swing up the
    cart-pole), traced under the padded ``horizon_max`` 25 (one compile for every horizon)."""
    from jmpc.optim._common import horizon_space

    return horizon_space(5, 25, 20, padded=True)


def _build(config, system=None):
    from jmpc.optim._common import padded_horizon

    H, sp = padded_horizon(config)
    return transcription(horizon=H), sp


# horizon_max is static (the program's length), horizon traced; a configuration without
# horizon_max (saved before padding) plans over its horizon, unpadded.
COMPONENT = Component("optimizer", "dt", _space, _build, REQUIREMENTS, static=("horizon_max",))
