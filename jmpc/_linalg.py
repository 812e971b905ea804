"""Small dense Cholesky and triangular solves in plain JAX (no LAPACK custom calls).

Why: on CPU, jaxlib 0.10's LAPACK kernels split a batched call (``vmap`` of ``cholesky`` or
``solve_triangular``) over XLA's intra-op thread pool and block the calling pool thread until the
pieces finish. When the thunk executor runs two such calls at once, e.g. the independent
triangular solves of a vmapped GP ELBO gradient, every pool thread of a 2-core machine waits on
work that no free thread can run: the program hangs with all threads idle (seen here: the sparse
GP's default fit on cart-pole data never returned; native stacks in
``jax::ParallelBatchMap``/``BlockingCounter::Wait``). These versions are scans of vector
operations, so XLA compiles them into the program itself; they vmap, differentiate and run on
every backend. Cost: ``M`` sequential steps for an ``M x M`` factor, fine for the inducing-point
and KKT sizes of MPC and SysID (tens to a few hundred).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def cholesky(A: jax.Array) -> jax.Array:
    """Lower Cholesky factor L of a symmetric positive definite ``A`` (M, M): A = L L^T.

    Column by column (left-looking): column j is ``(A[:, j] - L L[j]^T) / L[j, j]`` below the
    diagonal, using only the columns before j. Use ``jax.vmap`` for batches.
    """
    M = A.shape[-1]
    idx = jnp.arange(M)

    def col(L, j):
        s = A[:, j] - L @ L[j]                      # L[:, >= j] is still zero
        d = jnp.sqrt(s[j])
        c = jnp.where(idx > j, s / d, jnp.where(idx == j, d, 0.0))
        return L.at[:, j].set(c), None

    L, _ = jax.lax.scan(col, jnp.zeros_like(A), idx)
    return L


def _substitute(T: jax.Array, B: jax.Array, rows: jax.Array) -> jax.Array:
    """X with T X = B for triangular T, solving row by row in the order ``rows`` (each row uses
    only rows already solved: the others of X are still zero)."""
    vec = B.ndim == 1
    B2 = B[:, None] if vec else B

    def row(X, i):
        return X.at[i].set((B2[i] - T[i] @ X) / T[i, i]), None

    X, _ = jax.lax.scan(row, jnp.zeros_like(B2), rows)
    return X[:, 0] if vec else X


def solve_lower(L: jax.Array, B: jax.Array) -> jax.Array:
    """X with L X = B for lower-triangular L (M, M) and B (M,) or (M, K): forward substitution."""
    return _substitute(L, B, jnp.arange(L.shape[-1]))


def solve_upper(U: jax.Array, B: jax.Array) -> jax.Array:
    """X with U X = B for upper-triangular U (M, M): back substitution."""
    return _substitute(U, B, jnp.arange(U.shape[-1] - 1, -1, -1))


def cho_solve(L: jax.Array, B: jax.Array) -> jax.Array:
    """X with (L L^T) X = B, given the lower Cholesky factor L."""
    return solve_upper(L.T, solve_lower(L, B))


def spd_solve(A: jax.Array, B: jax.Array) -> jax.Array:
    """X with A X = B for symmetric positive definite A, by :func:`cholesky` and :func:`cho_solve`."""
    return cho_solve(cholesky(A), B)
