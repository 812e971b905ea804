"""The one module that imports jaxopt (frozen upstream): a box-constrained QP solve.

Everything else in jmpc calls :func:`box_qp`; if jaxopt ever has to go, only this file changes.

The problem (OSQP form, dense matrices)::

    min_w  1/2 w^T P w + q^T w   s.t.  l <= G w <= h

solved by jaxopt's ``BoxOSQP`` (ADMM, Stellato et al. 2020) with a direct (LU) inner solve.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import jax.numpy as jnp
import jaxopt
from jaxopt import base as _jaxopt_base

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


def box_qp(P: Array, q: Array, G: Array, l: Array, h: Array, init: Optional[tuple] = None, *,
           maxiter: int = 4000, tol: float = 1e-3, rho_start: float = 0.1,
           check_infeasibility: bool = False, implicit_diff: bool = True) -> QPSolution:
    """Solve ``min 1/2 w'Pw + q'w  s.t.  l <= G w <= h`` with jaxopt's BoxOSQP.

    Jittable and vmappable; the loop is a ``lax.while_loop`` bounded by ``maxiter``. Gradients
    come from implicit differentiation of the KKT conditions (``implicit_diff=True``).

    Args:
      P: (N, N) PSD matrix; q: (N,).
      G: (M, N) constraint matrix; l, h: (M,) bounds (``l == h`` for equalities; ±inf allowed).
      init: optional warm start ``(w (N,), y (M,))``.
      maxiter, tol, rho_start: ADMM budget, absolute tolerance, initial step size (static).
      check_infeasibility: run BoxOSQP's infeasibility detection (static).
      implicit_diff: implicit (True) or unrolled (False) differentiation (static).
    Returns:
      :class:`QPSolution`.

    Example::

        sol = box_qp(jnp.eye(2), -jnp.ones(2), jnp.eye(2), -jnp.zeros(2), 0.5 * jnp.ones(2))
        sol.w  # [0.5, 0.5]
    """
    solver = jaxopt.BoxOSQP(eq_qp_solve="lu", maxiter=maxiter, tol=tol, rho_start=rho_start,
                            check_primal_dual_infeasability=check_infeasibility,
                            implicit_diff=implicit_diff, unroll=not implicit_diff, jit=True)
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
