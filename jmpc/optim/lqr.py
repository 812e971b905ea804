"""LQR about the goal: finite horizon (time-varying Riccati) or infinite horizon (DARE).

The model is linearised about the operating point (z_g, 0), z_g = ``problem.init(mp, goal)``
(= goal for Markov models), by forward-mode autodiff, giving dz' = A dz + B du + c; the cost is
expanded to second order there (exact for quadratic costs): l = l0 + q^T dz + r^T du +
1/2 dz^T Qm dz + du^T N^T dz + 1/2 du^T Rm du.

- finite horizon (``ishorizonfinite=True``): the exact LQ optimum over H steps of the linearised
  problem by a backward Riccati recursion with affine terms, then a forward rollout. With
  ``params.solver["horizon"] = h`` (traced, <= H) it is the optimum over h steps, the same plan as
  ``lqr(horizon=h)`` from one compiled program.
- the choice as traced data (``ishorizonfinite=None``, what a padded configuration builds):
  ``params.solver["finite"]`` (bool) selects between the two gain sets, both computed, so finite
  and infinite horizons (and every finite h <= H) share one compiled program; the controls equal
  those of the solver built for that choice (the infinite plan's length is H, its first control
  the same).
- infinite horizon: P solves the DARE (structured doubling, fixed iterations in a ``lax.scan``),
  the steady target (z_s, u_s) minimises l subject to z_s = A z_s + B u_s + c (one KKT solve),
  and u = u_s + K (dz - dz_s).

Nothing of this depends on the state: ``init`` computes the expansion and the gains once (a
closed loop solves the DARE once, not at every MPC step, which on a GPU cost 1.35 s per 200-step
closed loop in launches alone) and ``solve`` only rolls the gains forward from z0.

The plan is clipped to the control bounds (LQR does not handle constraints). Differentiable by
unrolling (the doubling iterations included). Linear solves are plain JAX (:mod:`jmpc._linalg`:
Cholesky for the SPD control Hessians, pivoted Gaussian elimination for the doubling step and the
KKT system), not LAPACK calls, whose batched CPU kernels can deadlock jaxlib 0.10's thread pool. Reads the goal from ``params.cost["goal"]``.
Reference: thesis Sec. 4.2.3.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jmpc import _linalg as _la
from jmpc.errors import JmpcError
from jmpc.optim._common import clip_u, flatten, hold_after, traced_horizon
from jmpc.optim.base import RESULT, Problem, ProblemParams, Requirements, Solver
from jmpc.types import Array, Component, PRNGKey

# LQR linearises the model at the goal (jacfwd), so any differentiable model will do (thesis Table 5.2
# pairs it with SINDy); exact for linear models
REQUIREMENTS = Requirements(differentiable_model=True, quadratic_cost=True)


class LQRGains(NamedTuple):
    """The linear-quadratic expansion about (z_g, u_g) and the affine feedback du = k_t + K_t dz."""

    zg: Array     # (nz,)
    ug: Array     # (m,)
    A: Array      # (nz, nz)
    B: Array      # (nz, m)
    c: Array      # (nz,)
    k: Array      # (H, m)
    K: Array      # (H, m, nz)


class LQRState(NamedTuple):
    U: Array      # (H, m) last plan (LQR recomputes it; kept for the common interface)
    key: PRNGKey  # carried, unused
    gains: LQRGains = None   # of the params ``init`` was given


@functools.partial(jax.jit, static_argnames=("iterations",))
def dare(A, B, Q, R, N=None, iterations: int = 40):
    """P solving the DARE P = A^T P A - (A^T P B + N)(R + B^T P B)^{-1}(B^T P A + N^T) + Q.

    Structured doubling algorithm with a fixed number of iterations (quadratic convergence; the
    default suits well-conditioned problems in float32 and float64). Shapes: A (n, n), B (n, m),
    Q (n, n), R (m, m), N (n, m).

    Example::

        P = dare(A, B, Q, R)   # == scipy.linalg.solve_discrete_are(A, B, Q, R)

    Jitted (``iterations`` static), so a call outside jit compiles once per shape and dtype.
    """
    n = A.shape[0]
    if N is not None:
        RiN = _la.spd_solve(R, N.T)
        A = A - B @ RiN
        Q = Q - N @ RiN
    G = B @ _la.spd_solve(R, B.T)
    I = jnp.eye(n, dtype=A.dtype)

    def body(c, _):
        Ak, Gk, Hk = c
        W = I + Gk @ Hk
        V12 = _la.solve(W, jnp.concatenate([Ak, Gk], axis=1))
        V1, V2 = V12[:, :n], V12[:, n:]
        Gn = Gk + Ak @ V2 @ Ak.T
        Hn = Hk + V1.T @ Hk @ Ak
        return (Ak @ V1, 0.5 * (Gn + Gn.T), 0.5 * (Hn + Hn.T)), None

    (_, _, P), _ = jax.lax.scan(body, (A, G, Q), None, length=iterations)
    return P


def _expand(problem, params, z0):
    z0f, fp = flatten(problem, params, z0)
    dt = z0f.dtype
    if not isinstance(params.cost, dict) or "goal" not in params.cost:
        raise JmpcError("LQR needs the goal in the cost parameters (params.cost['goal'])")
    goal = jnp.asarray(params.cost["goal"], dt)
    zg = problem.init(params.model, goal) if problem.init is not None else goal
    zg = jax.flatten_util.ravel_pytree(zg)[0].astype(dt)
    ug = jnp.zeros(params.u_min.shape, dt)
    A, B = jax.jacfwd(fp.f, argnums=(0, 1))(zg, ug)
    c = fp.f(zg, ug) - zg
    t0 = jnp.zeros((), jnp.int32)
    q, r = jax.grad(fp.stage, argnums=(0, 1))(zg, ug, t0)
    (Qm, N), (_, Rm) = jax.hessian(fp.stage, argnums=(0, 1))(zg, ug, t0)
    qT, QT = jax.grad(fp.terminal)(zg), jax.hessian(fp.terminal)(zg)
    return z0f, zg, ug, A, B, c, q, r, Qm, N, Rm, qT, QT


def lq_backward(A, B, c, q, r, Qm, N, Rm, qT, QT, H: int, h=None):
    """Finite-horizon LQ gains for time-invariant expansions: (k (H, m), K (H, m, nz)).

    ``h`` (traced, <= H): the horizon is the first h steps; steps from h on keep the terminal
    value function and zero gains, so the first h gains are those of ``H = h``.
    """

    def body(carry, t):
        P, p = carry
        pc = p + P @ c
        Qz, Qu = q + A.T @ pc, r + B.T @ pc
        Qzz, Quu, Qux = Qm + A.T @ P @ A, Rm + B.T @ P @ B, N.T + B.T @ P @ A
        sol = -_la.spd_solve(0.5 * (Quu + Quu.T), jnp.concatenate([Qu[:, None], Qux], axis=1))
        k, K = sol[:, 0], sol[:, 1:]
        Pn = Qzz + K.T @ Quu @ K + K.T @ Qux + Qux.T @ K
        pn = Qz + K.T @ Quu @ k + K.T @ Qu + Qux.T @ k
        if h is None:
            return (0.5 * (Pn + Pn.T), pn), (k, K)
        on = t < h
        return ((jnp.where(on, 0.5 * (Pn + Pn.T), P), jnp.where(on, pn, p)),
                (jnp.where(on, k, 0.0), jnp.where(on, K, 0.0)))

    _, (k, K) = jax.lax.scan(body, (QT, qT), jnp.arange(H), reverse=True)
    return k, K


def _finite(params: ProblemParams):
    sp = params.solver if isinstance(params.solver, dict) else {}
    if "finite" not in sp:
        raise JmpcError("lqr(ishorizonfinite=None) needs params.solver['finite'] (bool)")
    return jnp.asarray(sp["finite"], bool)


@functools.lru_cache(maxsize=None)   # same arguments -> the same Solver object: jit caches hit
def lqr(horizon: int = 20, ishorizonfinite: bool | None = True, dare_iterations: int = 40) -> Solver:
    """LQR solver factory (see module docstring).

    Args:
      horizon: H, plan length and (finite case) the LQ horizon (static).
      ishorizonfinite: finite-horizon Riccati (True) or infinite-horizon DARE (False) (static);
        None: both, chosen by the traced ``params.solver["finite"]`` (bool).
      dare_iterations: doubling iterations of the DARE (static).
    Example::

        solver = lqr(horizon=20, ishorizonfinite=False)
    """
    H = int(horizon)
    if H < 1:
        raise ValueError("lqr needs horizon >= 1")

    def infinite(A, B, c, q, r, Qm, N, Rm):
        P = dare(A, B, Qm, Rm, N, dare_iterations)
        S = Rm + B.T @ P @ B
        Kinf = -_la.spd_solve(0.5 * (S + S.T), B.T @ P @ A + N.T)
        nz, m = B.shape
        E = jnp.concatenate([A - jnp.eye(nz, dtype=A.dtype), B], axis=1)
        Hs = jnp.block([[Qm, N], [N.T, Rm]])
        eps = 1e-9 * (1.0 + jnp.max(jnp.abs(Hs)))
        KKT = jnp.block([[Hs + eps * jnp.eye(nz + m, dtype=A.dtype), E.T],
                         [E, -eps * jnp.eye(nz, dtype=A.dtype)]])
        w = _la.solve(KKT, jnp.concatenate([-jnp.concatenate([q, r]), -c]))
        dzs, dus = w[:nz], w[nz:nz + m]
        return jnp.broadcast_to(dus - Kinf @ dzs, (H, m)), jnp.broadcast_to(Kinf, (H,) + Kinf.shape)

    def gains(problem: Problem, params: ProblemParams, z0) -> LQRGains:
        z0f, zg, ug, A, B, c, q, r, Qm, N, Rm, qT, QT = _expand(problem, params, z0)
        if ishorizonfinite is None or ishorizonfinite:
            k, K = lq_backward(A, B, c, q, r, Qm, N, Rm, qT, QT, H, traced_horizon(params, H))
        if ishorizonfinite is None or not ishorizonfinite:
            ki, Ki = infinite(A, B, c, q, r, Qm, N, Rm)
        if ishorizonfinite is None:
            fin = _finite(params)
            k, K = jnp.where(fin, k, ki), jnp.where(fin, K, Ki)
        elif not ishorizonfinite:
            k, K = ki, Ki
        return LQRGains(zg, ug, A, B, c, k, K)

    def init(problem: Problem, params: ProblemParams, z0, key) -> LQRState:
        zf = jax.flatten_util.ravel_pytree(z0)[0]
        return LQRState(clip_u(jnp.zeros((H,) + params.u_min.shape, zf.dtype), params), key,
                        gains(problem, params, z0))

    def solve(problem: Problem, params: ProblemParams, state: LQRState, z0):
        g = state.gains if state.gains is not None else gains(problem, params, z0)
        zg, ug, A, B, c, k, K = g
        dz0 = jax.flatten_util.ravel_pytree(z0)[0].astype(zg.dtype) - zg

        def fwd(dz, kK):
            k, K = kK
            du = k + K @ dz
            u = jnp.clip(ug + du, params.u_min.astype(dz.dtype), params.u_max.astype(dz.dtype))
            return A @ dz + B @ (u - ug) + c, u

        _, U = jax.lax.scan(fwd, dz0, (k, K))
        h = traced_horizon(params, H) if ishorizonfinite is None or ishorizonfinite else None
        if h is not None:
            U = hold_after(U, jnp.where(_finite(params), h, H) if ishorizonfinite is None else h)
        finite = jnp.all(jnp.isfinite(U))
        info = {"cost": jnp.zeros((), U.dtype), "converged": finite, "iterations": jnp.ones((), jnp.int32),
                "result": jnp.where(finite, RESULT.SUCCESS, RESULT.NONFINITE).astype(jnp.int32)}
        return U, LQRState(U, state.key, g), info

    return Solver("lqr", init, solve, REQUIREMENTS)


def lqr_space(system):
    """ConfigSpace of LQR (Table 4.1): ishorizonfinite, horizon (active when finite). Under the
    padded ``horizon_max`` both are traced, so every finite horizon and the infinite one share
    one program."""
    import ConfigSpace as CS

    cs = CS.ConfigurationSpace()
    fin = CS.Categorical("ishorizonfinite", ["true", "false"], default="false")
    hor = CS.Integer("horizon", (5, 100), default=20)
    top = CS.Constant("horizon_max", 100)
    cs.add([fin, hor, top, CS.EqualsCondition(hor, fin, "true"), CS.ForbiddenGreaterThanRelation(hor, top)])
    return cs


def _build(config, system):
    import numpy as np

    from jmpc.optim._common import padded_horizon

    finite = str(config.get("ishorizonfinite", "false")).lower() in ("true", "1")
    if config.get("horizon_max") is not None:   # padded: the choice and the horizon are traced data
        H, sp = padded_horizon({"horizon": 20, **config})
        return lqr(horizon=H, ishorizonfinite=None), {**sp, "finite": np.asarray(finite)}
    if not finite:   # the plan length of the infinite-horizon feedback (not tuned)
        return lqr(horizon=int(config.get("horizon", 20)), ishorizonfinite=False), {}
    return lqr(horizon=int(config.get("horizon", 20)), ishorizonfinite=True), {}


COMPONENT = Component("optimizer", "lqr", lqr_space, _build, REQUIREMENTS, static=("ishorizonfinite", "horizon_max"),
                      padded_by={"ishorizonfinite": "horizon_max"})
