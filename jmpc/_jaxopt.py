"""The one module that imports jaxopt (frozen upstream): a box-constrained QP solve.

Everything else in jmpc calls :func:`box_qp`; if jaxopt ever has to go, only this file changes.

The problem (OSQP form, dense matrices)::

    min_w  1/2 w^T P w + q^T w   s.t.  l <= G w <= h

solved by jaxopt's ``BoxOSQP`` (ADMM, Stellato et al. 2020). Its inner linear system
``(P + sigma I + rho G^T G) x = b`` is symmetric positive definite: it is inverted once per step
size with :func:`jmpc._linalg.spd_inverse` (plain JAX), so each ADMM iteration is one
matrix-vector product and no batched LAPACK call (which can deadlock two vmapped solves on a
2-core CPU, see :mod:`jmpc._linalg`) is left in the program; the implicit-differentiation KKT
system is solved with :func:`jmpc._linalg.lstsq` for the same reason.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import jaxopt
from jax.flatten_util import ravel_pytree
from jaxopt import base as _jaxopt_base
from jaxopt._src.osqp import OSQPLUSolver

from jmpc import _linalg
from jmpc.types import Array

# BoxOSQP status codes, re-exported so callers need not import jaxopt.
UNSOLVED = jaxopt.BoxOSQP.UNSOLVED
SOLVED = jaxopt.BoxOSQP.SOLVED
DUAL_INFEASIBLE = jaxopt.BoxOSQP.DUAL_INFEASIBLE
PRIMAL_INFEASIBLE = jaxopt.BoxOSQP.PRIMAL_INFEASIBLE


class QPSolution(NamedTuple):
    """Result of :func:`box_qp`.

    Attributes:
      w: (N,) primal solution.
      s: (M,) constraint slack (G w projected on [l, h]).
      y: (M,) constraint multipliers (y > 0 at an active upper bound, y < 0 at a lower one).
      iterations: () int, ADMM iterations run.
      status: () int, one of UNSOLVED / SOLVED / DUAL_INFEASIBLE / PRIMAL_INFEASIBLE.
      error: () the primal/dual residual error used as stopping criterion.
    """

    w: Array
    s: Array
    y: Array
    iterations: Array
    status: Array
    error: Array


def _dense_lstsq(matvec, b, **kwargs):
    """Solve the implicit-diff KKT system densely (least squares: it may be rank deficient)."""
    bf, unravel = ravel_pytree(b)
    A = jax.jacfwd(lambda x: ravel_pytree(matvec(unravel(x)))[0])(bf)
    return unravel(_linalg.lstsq(A, bf))


class _SPDInverseSolver(OSQPLUSolver):
    """BoxOSQP's direct inner solve with the LU factor replaced by an SPD inverse (plain JAX)."""

    def _lu_factor_dense(self, Q, A, sigma, rho_bar):
        # the dtype promotion of jaxopt's own LU (its step-size cond relies on it)
        return _linalg.spd_inverse(Q + sigma * jnp.eye(Q.shape[0]) + rho_bar * A.T @ A)

    def run(self, b, osqp_state):
        _, inverses = osqp_state.solver_state
        return jax.tree_util.tree_map(lambda b, K: K @ b, b, inverses), osqp_state.solver_state


def ruiz_scaling(P: Array, G: Array, iters: int = 10) -> tuple[Array, Array]:
    """Ruiz equilibration of the KKT matrix [[P, G'], [G, 0]] (as OSQP does): diagonal D (N,), E (M,).

    The scaled problem has ``D P D``, ``D q``, ``E G D``, ``E l``, ``E h``; w = D w_s, y = E y_s.
    """
    N = P.shape[0]
    D = jnp.ones(N, P.dtype)
    E = jnp.ones(G.shape[0], P.dtype)
    for _ in range(iters):
        Ps = D[:, None] * P * D[None, :]
        Gs = E[:, None] * G * D[None, :]
        col = jnp.maximum(jnp.max(jnp.abs(Ps), axis=0), jnp.max(jnp.abs(Gs), axis=0))
        row = jnp.max(jnp.abs(Gs), axis=1)
        D = D * jnp.where(col > 1e-8, 1.0 / jnp.sqrt(jnp.maximum(col, 1e-8)), 1.0)
        E = E * jnp.where(row > 1e-8, 1.0 / jnp.sqrt(jnp.maximum(row, 1e-8)), 1.0)
    return D, E


def box_qp(P: Array, q: Array, G: Array, l: Array, h: Array, init: Optional[tuple] = None, *,
           maxiter: int = 4000, tol: float = 1e-3, rho_start: float = 0.1,
           rho_update_every: Optional[int] = 10, scale: bool = True, check_infeasibility: bool = False, implicit_diff: bool = True) -> QPSolution:
    """Solve ``min 1/2 w'Pw + q'w  s.t.  l <= G w <= h`` with jaxopt's BoxOSQP.

    Jittable and vmappable; the loop is a ``lax.while_loop`` bounded by ``maxiter``. Gradients
    come from implicit differentiation of the KKT conditions (``implicit_diff=True``).

    Args:
      P: (N, N) PSD matrix; q: (N,).
      G: (M, N) constraint matrix; l, h: (M,) bounds (``l == h`` for equalities; ±inf allowed).
      init: optional warm start ``(w (N,), y (M,))``.
      maxiter, tol, rho_start: ADMM budget, absolute tolerance, initial step size (static).
      rho_update_every: adapt the step size every this many iterations; ``None`` keeps it fixed
        (static; BoxOSQP's adaptation can drift on MPC problems, fixed ``rho`` is more robust).
      scale: Ruiz-equilibrate the problem first, as OSQP does (static; BoxOSQP does not).
      check_infeasibility: run BoxOSQP's infeasibility detection (static).
      implicit_diff: implicit (True) or unrolled (False) differentiation (static).
    Returns:
      :class:`QPSolution`.

    Example::

        sol = box_qp(jnp.eye(2), -jnp.ones(2), jnp.eye(2), -jnp.zeros(2), 0.5 * jnp.ones(2))
        sol.w  # [0.5, 0.5]
    """
    if scale:
        # the solution does not depend on the scaling: no gradient flows through D, E
        D, E = jax.lax.stop_gradient(ruiz_scaling(P, G))
        sol = box_qp(D[:, None] * P * D[None, :], D * q, E[:, None] * G * D[None, :], E * l, E * h,
                     None if init is None else (init[0] / D, init[1] / E), maxiter=maxiter, tol=tol,
                     rho_start=rho_start, rho_update_every=rho_update_every, scale=False,
                     check_infeasibility=check_infeasibility, implicit_diff=implicit_diff)
        return sol._replace(w=D * sol.w, s=sol.s / E, y=E * sol.y)
    every = 2**31 - 1 if rho_update_every is None else int(rho_update_every)
    solver = jaxopt.BoxOSQP(eq_qp_solve="lu", maxiter=maxiter, tol=tol, rho_start=rho_start,
                            stepsize_updates_frequency=every,
                            check_primal_dual_infeasability=check_infeasibility,
                            implicit_diff=implicit_diff, unroll=not implicit_diff, jit=True,
                            implicit_diff_solve=_dense_lstsq)
    solver._eq_qp_solve_impl = _SPDInverseSolver()   # set by __post_init__ for "lu"; same interface
    if init is None:
        init_params = None
    else:
        w0, y0 = init
        init_params = _jaxopt_base.KKTSolution((w0, jnp.clip(G @ w0, l, h)), y0,
                                               (jnp.maximum(y0, 0), jnp.maximum(-y0, 0)))
    sol, state = solver.run(init_params, params_obj=(P, q), params_eq=G, params_ineq=(l, h))
    dt = q.dtype
    return QPSolution(sol.primal[0].astype(dt), sol.primal[1].astype(dt), sol.dual_eq.astype(dt),
                      jnp.asarray(state.iter_num),
                      jnp.asarray(state.status), jnp.asarray(state.error))
