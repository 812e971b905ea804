"""iLQR with box control bounds, Levenberg-Marquardt regularisation and a parallel line search.

Each iteration (fixed budget ``maxiter``, no while loop, so vmapped lanes never wait):

1. Jacobians A_t = df/dz, B_t = df/du along the whole horizon at once (``vmap(jacfwd)``) and the
   second-order expansion of the stage/terminal costs (``vmap(hessian)``).
2. Backward pass (one ``lax.scan``): Q-function expansion; the control step solves the box QP
   min_k 1/2 k^T Quu k + Qu^T k, u + k in [u_min, u_max] by one projected-Newton step (exact for
   m = 1): clamp the Newton step, then re-solve on the free dimensions with the clamped ones
   fixed; feedback rows of clamped dimensions are zero. Quu is shifted by mu + a Gershgorin bound
   so it is positive definite (LM regularisation, mu adapted per lane: /2 on success, x4 on
   failure).
3. Forward pass for all step sizes alpha in {1, 1/2, ..., 2^-(L-1)} at once (``vmap``); the
   cheapest finite rollout is taken if it lowers the cost, else the plan is kept.

Padded horizon: with ``params.solver["horizon"] = h`` (traced, h <= H) the solver plans over the
first h of its H steps (:func:`jmpc.optim._common.mask_horizon`): one compiled program serves every
horizon up to H, and the plan's first h controls are those of ``ilqr(horizon=h)``; the steps after
h hold control h - 1, so the controller's shifted warm start is the unpadded one too.

Gradients: ``solve`` is differentiable by unrolling these fixed iterations (through the Riccati
recursion, the clamps and the selected line-search lane); no implicit differentiation.

Reference: thesis Sec. 4.2.3; Tassa, Mansard & Todorov (2014) "Control-limited DDP" for the box QP.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jmpc import _linalg as _la
from jmpc.optim._common import clip_u, finite_or_inf, flatten, hold_after, mask_horizon, rollout_cost, traced_horizon
from jmpc.optim.base import RESULT, Problem, ProblemParams, Requirements, Solver
from jmpc.types import Array, Component, PRNGKey

REQUIREMENTS = Requirements(differentiable_model=True, twice_differentiable_cost=True)


class ILQRState(NamedTuple):
    U: Array    # (H, m) warm-start plan (shifted by the controller)
    key: PRNGKey  # carried, unused by iLQR
    mu: Array   # () Levenberg-Marquardt regularisation, adapted across iterations and MPC steps


def _mm_elementwise(a, b):
    """a (p, q) @ b (q, r) as one fusible broadcast-multiply-sum."""
    return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)


def _mv_elementwise(a, v):
    """a (p, q) @ v (q,) as one fusible broadcast-multiply-sum."""
    return jnp.sum(a * v[None, :], axis=1)


def _solve_box(Quu, Qu, Qux, u, lo, hi):
    """One projected-Newton step of the box QP; returns (k (m,), K (m, nz)).

    ``Quu`` is SPD (regularised by the caller), and so is the free-dimension matrix ``Hf``, so both
    solves are Cholesky solves in plain JAX (:func:`jmpc._linalg.spd_solve`, unrolled for m <= 8),
    not LAPACK calls (batched LAPACK kernels can deadlock jaxlib 0.10's CPU thread pool).
    """
    m = Qu.shape[0]
    if m == 1:
        k_free = -Qu / Quu[0, 0]
        k = jnp.clip(u + k_free, lo, hi) - u
        free = (u + k_free > lo) & (u + k_free < hi)
        K = jnp.where(free[:, None], -Qux / Quu[0, 0], 0.0)
        return k, K
    k_free = -_la.spd_solve(Quu, Qu)
    k_c = jnp.clip(u + k_free, lo, hi) - u
    free = (u + k_free > lo) & (u + k_free < hi)
    ff = free[:, None] & free[None, :]
    Hf = jnp.where(ff, Quu, 0.0) + jnp.diag(jnp.where(free, 0.0, 1.0))
    gf = jnp.where(free, Qu + Quu @ jnp.where(free, 0.0, k_c), 0.0)
    rhs = jnp.concatenate([gf[:, None], jnp.where(free[:, None], Qux, 0.0)], axis=1)
    sol = -_la.spd_solve(Hf, rhs)
    k = jnp.where(free, sol[:, 0], k_c)
    K = jnp.where(free[:, None], sol[:, 1:], 0.0)
    return k, K


def ilqr(horizon: int = 20, maxiter: int = 3, linesearch: int = 4, tol: float = 1e-6,
         mu_init: float = 1e-3, unroll: int | bool = 1, elementwise_max: int = 16,
         unroll_iterations: bool = False) -> Solver:
    """iLQR solver factory (see module docstring).

    Args:
      horizon: H, planning steps (static).
      maxiter: iterations per ``solve`` (static; 1-5 with MPC warm start).
      linesearch: number of step sizes tried in parallel, alpha = 2^-i (static).
      tol: relative cost decrease counted as converged (reported in info, does not stop early).
      mu_init: initial LM regularisation.
      elementwise_max: state sizes up to this use broadcast-multiply-sum products in the
        backward/forward passes (XLA fuses them; tiny dots in a loop cost a kernel each); 0 = off.
      unroll_iterations: unroll the (short) iteration loop too.
      unroll: ``lax.scan`` unroll of the horizon scans (1 measured fastest on this CPU and compiles
        quickest); ``True`` unrolls them fully (the horizon).
    Returns:
      Solver("ilqr", init, solve, requirements).
    Example::

        solver = ilqr(horizon=20, maxiter=3)
        ctrl = jmpc.control.mpc(model, cost, solver)
    """
    # True == 1 as a cache key: spell a full unroll as the horizon, so ilqr(unroll=True) is not
    # the cached ilqr(unroll=1)
    full = unroll is True or (unroll is not False and int(unroll) >= int(horizon))
    return _ilqr(int(horizon), int(maxiter), int(linesearch), float(tol), float(mu_init),
                 int(horizon) if full else max(int(unroll), 1), int(elementwise_max), bool(unroll_iterations))


@functools.lru_cache(maxsize=None)   # same arguments -> the same Solver object: jit caches hit
def _ilqr(horizon, maxiter, linesearch, tol, mu_init, unroll, elementwise_max, unroll_iterations) -> Solver:
    H, L = int(horizon), int(linesearch)
    if H < 1 or maxiter < 1 or L < 1:
        raise ValueError("ilqr needs horizon, maxiter, linesearch >= 1")

    def init(problem: Problem, params: ProblemParams, z0, key) -> ILQRState:
        m = params.u_min.shape[0]
        zf = jax.flatten_util.ravel_pytree(z0)[0]
        U = clip_u(jnp.zeros((H, m), zf.dtype), params)
        return ILQRState(U, key, jnp.asarray(mu_init, zf.dtype))

    def solve(problem: Problem, params: ProblemParams, state: ILQRState, z0):
        z0f, fp = flatten(problem, params, z0)
        h = traced_horizon(params, H)
        if h is not None:
            fp = mask_horizon(fp, h, H)
        dt = z0f.dtype
        lo, hi = params.u_min.astype(dt), params.u_max.astype(dt)
        alphas = 0.5 ** jnp.arange(L, dtype=dt)
        ts = jnp.arange(H)
        U0 = clip_u(state.U.astype(dt), params)
        Z0, J0 = rollout_cost(fp, z0f, U0, unroll)

        small = z0f.shape[0] <= elementwise_max if elementwise_max else False
        mm = _mm_elementwise if small else jnp.matmul
        mv = _mv_elementwise if small else jnp.matmul
        jac = jax.vmap(jax.jacfwd(fp.f, argnums=(0, 1)))
        grad_c = jax.vmap(jax.grad(fp.stage, argnums=(0, 1)))
        hess_c = jax.vmap(jax.hessian(fp.stage, argnums=(0, 1)))

        def iteration(carry, _):
            U, Z, J, mu, done = carry
            A, B = jac(Z[:-1], U)
            lz, lu = grad_c(Z[:-1], U, ts)
            (lzz, lzu), (_, luu) = hess_c(Z[:-1], U, ts)
            Vz, Vzz = jax.grad(fp.terminal)(Z[-1]), jax.hessian(fp.terminal)(Z[-1])

            def backward(c, inp):
                Vz, Vzz = c
                A, B, lz, lu, lzz, lzu, luu, u = inp
                At, Bt = A.T, B.T
                VA, VB = mm(Vzz, A), mm(Vzz, B)
                Qz, Qu = lz + mv(At, Vz), lu + mv(Bt, Vz)
                Qzz = lzz + mm(At, VA)
                Quu = luu + mm(Bt, VB)
                Qux = lzu.T + mm(Bt, VA)
                d = jnp.diagonal(Quu)
                gersh = jnp.maximum(jnp.max(jnp.sum(jnp.abs(Quu), 1) - jnp.abs(d) - d), 0.0)
                Qreg = Quu + (mu + gersh) * jnp.eye(Quu.shape[0], dtype=dt)
                k, K = _solve_box(Qreg, Qu, Qux, u, lo, hi)
                Kt = K.T
                Vz = Qz + mv(Kt, mv(Quu, k) + Qu) + mv(Qux.T, k)
                KQ = mm(Kt, Qux)
                Vzz = Qzz + mm(Kt, mm(Quu, K)) + KQ + KQ.T
                return (Vz, 0.5 * (Vzz + Vzz.T)), (k, K)

            _, (k, K) = jax.lax.scan(backward, (Vz, Vzz), (A, B, lz, lu, lzz, lzu, luu, U),
                                     reverse=True, unroll=unroll)

            def forward(alpha):
                def body(z, inp):
                    t, u, zr, k, K = inp
                    un = jnp.clip(u + alpha * k + mv(K, z - zr), lo, hi)
                    zn = fp.f(z, un)
                    return zn, (zn, un, fp.stage(z, un, t))

                zH, (Zn, Un, c) = jax.lax.scan(body, z0f, (ts, U, Z[:-1], k, K), unroll=unroll)
                return jnp.concatenate([z0f[None], Zn]), Un, jnp.sum(c) + fp.terminal(zH)

            Zs, Us, Js = jax.vmap(forward)(alphas)
            Js = finite_or_inf(Js)
            i = jnp.argmin(Js)
            Jn = Js[i]
            accept = jnp.isfinite(Jn) & ((Jn < J) | ~jnp.isfinite(J))
            conv = jnp.abs(J - Jn) <= tol * (1.0 + jnp.abs(J))
            U = jnp.where(accept, Us[i], U)
            Z = jnp.where(accept, Zs[i], Z)
            mu = jnp.clip(jnp.where(accept, mu * 0.5, mu * 4.0), 1e-8, 1e8).astype(dt)
            J = jnp.where(accept, Jn, J)
            return (U, Z, J, mu, done | conv | ~accept & (mu >= 1e8)), None

        carry0 = (U0, Z0, J0, state.mu.astype(dt), jnp.zeros((), bool))
        (U, Z, J, mu, done), _ = jax.lax.scan(iteration, carry0, None, length=maxiter,
                                                  unroll=maxiter if unroll_iterations else 1)
        finite = jnp.isfinite(J)
        result = jnp.where(~finite, RESULT.NONFINITE, jnp.where(done, RESULT.SUCCESS, RESULT.MAX_ITERATIONS))
        info = {"cost": J, "converged": done & finite, "iterations": jnp.asarray(maxiter, jnp.int32),
                "result": result.astype(jnp.int32), "mu": mu}
        if h is not None:
            U = hold_after(U, h)
        return U, ILQRState(U, state.key, mu), info

    return Solver("ilqr", init, solve, REQUIREMENTS)


def ilqr_space(system):
    """ConfigSpace of iLQR (Table 4.1): horizon, traced under a padded ``horizon_max`` (one compile)."""
    from jmpc.optim._common import horizon_space

    return horizon_space(5, 40, 20, padded=True)


def _build(config, system):
    from jmpc.optim._common import padded_horizon

    H, sp = padded_horizon(config)
    return ilqr(horizon=H, maxiter=int(config.get("maxiter", 3))), sp


# horizon_max is static (the program's length); horizon is traced. A configuration without
# horizon_max (saved before padding) plans over its horizon, which the declared statics then miss:
# it is still built correctly, only not grouped with others.
COMPONENT = Component("optimizer", "ilqr", ilqr_space, _build, REQUIREMENTS, static=("horizon_max",))
