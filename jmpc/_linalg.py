"""Small dense linear algebra in plain JAX (no LAPACK custom calls): Cholesky, triangular and
general solves, an SPD inverse, a symmetric eigendecomposition, a PSD projection, least squares.

Why: on CPU, jaxlib 0.10's LAPACK kernels split a batched call (``vmap`` of ``cholesky``,
``solve_triangular``, ``cho_factor``, ``lu``, ``eigh``, ...) over XLA's intra-op thread pool and
block the calling pool thread until the pieces finish. When the thunk executor runs two such calls
at once (independent triangular solves of a vmapped GP ELBO gradient; the vmapped KKT
``cho_factor`` of direct transcription on two host devices), every pool thread of a 2-core machine
waits on work that no free thread can run: the program hangs with all threads idle (native stacks
in ``lapack_spotrf_ffi`` -> ``jax::ParallelBatchMap`` -> ``BlockingCounter::Wait``). These versions
are scans of vector operations, so XLA compiles them into the program itself; they vmap,
differentiate and run on every backend. Cost: about ``M`` sequential steps for an ``M x M``
factor (a few sweeps of ``M`` steps for the eigendecomposition), fine for the sizes of MPC and
SysID (tens to a few hundred); the Cholesky scans of at most :data:`UNROLL_MAX` steps are
unrolled (straight-line code for the control-sized systems of iLQR and LQR: 30 % faster iLQR
with m = 2), the pivoted LU is not (unrolled, it doubled LQR's compile time). Above :data:`LARGE`
rows (a GP's inducing points) the Cholesky factor and the substitutions run by blocks of
:data:`BLOCK` rows, so most of their work is matrix products (:func:`spd_inverse` keeps the
scans up to :data:`INVERSE_PLAIN` rows).

Gradients: up to :data:`LARGE` rows :func:`cholesky`, the triangular solves and :func:`spd_solve`
differentiate through their scans (control-sized programs are unchanged); above it by closed-form
JVPs whose substitutions are linear in the tangent, so reverse mode transposes them instead of
keeping every step's factor (a 100-step GP fit at M = 256: 5.5x faster than through the scans,
``benchmarks/linalg_grad.py``, docs/results/speed.md); :func:`solve` by implicit differentiation
(``lax.custom_linear_solve``);
:func:`spd_inverse`, :func:`eigh`, :func:`psd_project` and :func:`lstsq` have closed-form JVPs.
"""
from __future__ import annotations

import contextlib
import functools

import jax
import jax.numpy as jnp
import numpy as np

UNROLL_MAX = 8   # scans up to this length are fully unrolled
LARGE = 32       # factors and substitutions of more rows: blocked, differentiated by their JVPs
BLOCK = 16       # rows per block of those
INVERSE_PLAIN = 128   # spd_inverse up to this size: the row/column scans (see spd_inverse)


def _unroll(n: int) -> int:
    return n if n <= UNROLL_MAX else 1


def cholesky(A: jax.Array) -> jax.Array:
    """Lower Cholesky factor L of a symmetric positive definite ``A`` (M, M): A = L L^T.

    Column by column (left-looking): column j is ``(A[:, j] - L L[j]^T) / L[j, j]`` below the
    diagonal, using only the columns before j. Reads the lower triangle of ``A``. Use
    ``jax.vmap`` for batches. Above :data:`LARGE` rows it runs by blocks (:func:`_cholesky_blocked`)
    and differentiates by its JVP (:func:`_cholesky_jvp`), not through the loop.
    """
    A = jnp.asarray(A)
    return _cholesky_scan(A) if A.shape[-1] <= LARGE else _cholesky_large(A)


def _cholesky_scan(A: jax.Array, unroll=None) -> jax.Array:
    M = A.shape[-1]
    idx = jnp.arange(M)

    def col(L, j):
        s = A[:, j] - L @ L[j]                      # L[:, >= j] is still zero
        d = jnp.sqrt(s[j])
        c = jnp.where(idx > j, s / d, jnp.where(idx == j, d, 0.0))
        return L.at[:, j].set(c), None

    L, _ = jax.lax.scan(col, jnp.zeros_like(A), idx, unroll=_unroll(M) if unroll is None else unroll)
    return L


def _pad_identity(A: jax.Array, Mp: int) -> jax.Array:
    """``A`` (M, M) in the top-left block of an (Mp, Mp) identity."""
    M = A.shape[-1]
    return jnp.eye(Mp, dtype=A.dtype).at[:M, :M].set(A)


def _cholesky_blocked(A: jax.Array) -> jax.Array:
    """:func:`_cholesky_scan` by blocks of :data:`BLOCK` columns (left-looking): block k's columns
    are ``(A[:, k] - L L[k]^T)`` with its diagonal block factored by the column scan and the rows
    below divided by that factor, so the bulk of the work is M / BLOCK matrix products rather than
    M matrix-vector products; ``A`` is padded with an identity block to a multiple of BLOCK."""
    M, b = A.shape[-1], BLOCK
    nb = -(-M // b)
    Ap = _pad_identity(jnp.tril(A), nb * b)
    rows = jnp.arange(nb * b)

    def block(L, k):
        S = jax.lax.dynamic_slice_in_dim(Ap, k * b, b, axis=1) - L @ jax.lax.dynamic_slice_in_dim(L, k * b, b).T
        Lkk = _cholesky_scan(jax.lax.dynamic_slice_in_dim(S, k * b, b), 1)
        below = _substitute(Lkk, S.T, jnp.arange(b), unroll=1).T           # S Lkk^{-T}
        col = jnp.where((rows >= (k + 1) * b)[:, None], below, 0.0)
        col = jax.lax.dynamic_update_slice_in_dim(col, Lkk, k * b, axis=0)
        return jax.lax.dynamic_update_slice_in_dim(L, col, k * b, axis=1), None

    L, _ = jax.lax.scan(block, jnp.zeros_like(Ap), jnp.arange(nb))
    return L[:M, :M]


@jax.custom_jvp
def _cholesky_large(A: jax.Array) -> jax.Array:
    return _cholesky_blocked(A)


@_cholesky_large.defjvp
def _cholesky_jvp(primals, tangents):
    """dL = L Phi(L^{-1} dA L^{-T}), Phi: the lower triangle with its diagonal halved (dA read
    through its lower triangle, as the factor reads A). Differentiating the scan instead keeps
    every step's factor for the reverse pass (module docstring); the substitutions here are linear
    in the tangent, so reverse mode transposes them."""
    (A,), (dA,) = primals, tangents
    L = _cholesky_large(A)
    dA = jnp.tril(dA) + jnp.swapaxes(jnp.tril(dA, -1), -1, -2)
    S = _solve_tri(L, jnp.swapaxes(_solve_tri(L, dA, True), -1, -2), True)    # L^{-1} dA L^{-T}
    phi = jnp.tril(S, -1) + 0.5 * jnp.diag(jnp.diagonal(S))
    return L, L @ phi


def _substitute(T: jax.Array, B: jax.Array, rows: jax.Array, unit: bool = False, unroll: int | None = None) -> jax.Array:
    """X with T X = B for triangular T, solving row by row in the order ``rows`` (each row uses
    only rows already solved: the others of X are still zero). ``unit``: T has a unit diagonal
    (whatever is stored there is ignored). ``unroll``: of the scan (default: all of it up to
    :data:`UNROLL_MAX` rows)."""
    T, B = jnp.asarray(T), jnp.asarray(B)
    vec = B.ndim == 1
    B2 = B[:, None] if vec else B

    def row(X, i):
        r = B2[i] - T[i] @ X
        return X.at[i].set(r if unit else r / T[i, i]), None

    X, _ = jax.lax.scan(row, jnp.zeros_like(B2), rows, unroll=_unroll(rows.shape[0]) if unroll is None else unroll)
    return X[:, 0] if vec else X


def _solve_tri(T: jax.Array, B: jax.Array, lower: bool) -> jax.Array:
    """Forward (``lower``) or back substitution: plain scans, linear in ``B``; above :data:`LARGE`
    rows by blocks of :data:`BLOCK` (each ``T_kk^{-1} (B_k - T[k] X)`` by the row scan), ``T``
    padded with an identity block to a multiple of BLOCK."""
    M = T.shape[-1]
    if M <= LARGE:
        return _substitute(T, B, jnp.arange(M) if lower else jnp.arange(M - 1, -1, -1))
    b = BLOCK
    nb = -(-M // b)
    vec = B.ndim == 1
    B2 = B[:, None] if vec else B
    Tp = _pad_identity(jnp.tril(T) if lower else jnp.triu(T), nb * b)
    Bp = jnp.zeros((nb * b, B2.shape[1]), B2.dtype).at[:M].set(B2)
    sub = jnp.arange(b) if lower else jnp.arange(b - 1, -1, -1)

    def block(X, k):
        Tk = jax.lax.dynamic_slice_in_dim(Tp, k * b, b)
        R = jax.lax.dynamic_slice_in_dim(Bp, k * b, b) - Tk @ X              # unsolved rows of X are 0
        Xk = _substitute(jax.lax.dynamic_slice_in_dim(Tk, k * b, b, axis=1), R, sub, unroll=1)
        return jax.lax.dynamic_update_slice_in_dim(X, Xk, k * b, axis=0), None

    X, _ = jax.lax.scan(block, jnp.zeros_like(Bp), jnp.arange(nb) if lower else jnp.arange(nb - 1, -1, -1))
    return X[:M, 0] if vec else X[:M]


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def _solve_tri_large(T: jax.Array, B: jax.Array, lower: bool) -> jax.Array:
    return _solve_tri(T, B, lower)


@_solve_tri_large.defjvp
def _solve_tri_jvp(lower, primals, tangents):
    """dX = T^{-1} (dB - dT X), dT read through the triangle the substitution reads."""
    (T, B), (dT, dB) = primals, tangents
    X = _solve_tri_large(T, B, lower)
    dT = jnp.tril(dT) if lower else jnp.triu(dT)
    return X, _solve_tri(T, dB - dT @ X, lower)


def _triangular(T: jax.Array, B: jax.Array, lower: bool) -> jax.Array:
    T, B = jnp.asarray(T), jnp.asarray(B)
    return _solve_tri(T, B, lower) if T.shape[-1] <= LARGE else _solve_tri_large(T, B, lower)


def solve_lower(L: jax.Array, B: jax.Array) -> jax.Array:
    """X with L X = B for lower-triangular L (M, M) and B (M,) or (M, K): forward substitution
    (above :data:`LARGE` rows blocked and differentiated by its JVP, dX = L^{-1} (dB - dL X))."""
    return _triangular(L, B, True)


def solve_upper(U: jax.Array, B: jax.Array) -> jax.Array:
    """X with U X = B for upper-triangular U (M, M): back substitution."""
    return _triangular(U, B, False)


def cho_solve(L: jax.Array, B: jax.Array) -> jax.Array:
    """X with (L L^T) X = B, given the lower Cholesky factor L."""
    return solve_upper(L.T, solve_lower(L, B))


def spd_solve(A: jax.Array, B: jax.Array) -> jax.Array:
    """X with A X = B for symmetric positive definite A, by :func:`cholesky` and :func:`cho_solve`."""
    return cho_solve(cholesky(A), B)


@jax.custom_jvp
def spd_inverse(A: jax.Array) -> jax.Array:
    """A^{-1} for a symmetric positive definite ``A`` (M, M): ``X^T X`` with ``X = L^{-1}``.

    For many right-hand sides against one matrix (the fixed-step ADMM of direct transcription
    applies it every iteration): one O(M^3) factorisation, then each solve is one matrix-vector
    product instead of 2 M sequential substitution steps. Accuracy is that of a Cholesky solve
    (relative error ~ cond(A) * eps). Reads the lower triangle of ``A``. JVP: d(A^{-1}) =
    -A^{-1} dA A^{-1}.

    On a CPU the factor is this module's plain-JAX scans (the module docstring says why). Anywhere
    else (``jax.lax.platform_dependent``, chosen when the program is lowered) it is the backend's
    own factorisation, :func:`spd_inverse_native`: on a GPU the scans are about ``M`` sequential
    steps of tiny kernels each, which for direct transcription's KKT matrices (hundreds of rows,
    one per SQP iteration and MPC step) cost more than everything else in a trial.
    """
    A = jnp.asarray(A)
    return jax.lax.platform_dependent(A, cpu=_spd_inverse_plain, default=spd_inverse_native)


def _spd_inverse_plain(A: jax.Array) -> jax.Array:
    M = A.shape[-1]
    eye = jnp.eye(M, dtype=A.dtype)
    if M <= INVERSE_PLAIN:   # forward only (its JVP is below); blocks were no faster at direct transcription's ~100 rows
        Li = _substitute(_cholesky_scan(A), eye, jnp.arange(M))
    else:
        Li = solve_lower(cholesky(A), eye)
    return Li.T @ Li


def spd_inverse_native(A: jax.Array) -> jax.Array:
    """:func:`spd_inverse` by the backend's Cholesky and triangular solve (``lax.linalg.cholesky``,
    ``lax.linalg.triangular_solve``: cuSOLVER and cuBLAS on a GPU, LAPACK on a CPU, where
    :func:`spd_inverse` does not use it). Reads the lower triangle of ``A``."""
    A = jnp.asarray(A)
    L = jax.lax.linalg.cholesky(jnp.tril(A) + jnp.swapaxes(jnp.tril(A, -1), -1, -2), symmetrize_input=False)
    Li = jax.lax.linalg.triangular_solve(L, jnp.eye(A.shape[-1], dtype=A.dtype), left_side=True, lower=True)
    return jnp.swapaxes(Li, -1, -2) @ Li


@spd_inverse.defjvp
def _spd_inverse_jvp(primals, tangents):
    (A,), (dA,) = primals, tangents
    X = spd_inverse(A)
    return X, -X @ dA @ X


def scipy_cho_factor(a, lower: bool = False, overwrite_a: bool = False, check_finite: bool = True):
    """``jax.scipy.linalg.cho_factor`` without LAPACK: ``(c, lower)``, ``c`` the lower or upper
    factor (zeros in the other triangle). Batched inputs (..., M, M) are vectorised."""
    del overwrite_a, check_finite
    L = jnp.vectorize(cholesky, signature="(m,m)->(m,m)")(jnp.asarray(a))
    return (L, True) if lower else (jnp.swapaxes(L, -1, -2), False)


def scipy_cho_solve(c_and_lower, b, overwrite_b: bool = False, check_finite: bool = True):
    """``jax.scipy.linalg.cho_solve`` without LAPACK, for a factor from either ``cho_factor``."""
    del overwrite_b, check_finite
    c, lower = c_and_lower
    c = jnp.asarray(c)
    L = jnp.tril(c) if lower else jnp.swapaxes(jnp.triu(c), -1, -2)
    b = jnp.asarray(b)
    sig = "(m,m),(m)->(m)" if b.ndim == c.ndim - 1 else "(m,m),(m,k)->(m,k)"
    return jnp.vectorize(cho_solve, signature=sig)(L, b)


@contextlib.contextmanager
def scipy_cholesky_without_lapack():
    """While active (trace time), ``jax.scipy.linalg.cho_factor``/``cho_solve`` are
    :func:`scipy_cho_factor`/:func:`scipy_cho_solve`.

    For third-party code that calls them by module attribute and cannot be told otherwise: MJX's
    dense mass-matrix factorisation (``smooth.factor_m``/``solve_m``) and its Newton constraint
    solver. Under ``jacfwd``/``vmap`` (iLQR's linearisation of the half-cheetah) they lowered to
    batched ``lapack_dpotrf_ffi``/``lapack_dtrsm_ffi``, and two of them at once hung the 2-core CI
    machine at 0 % CPU (module docstring). The jitted program traced inside keeps the plain-JAX
    version; it is the same factorisation, equal to rounding. Not thread-safe against another
    thread tracing LAPACK Cholesky at the same moment (that thread then gets this version too,
    which is only slower).
    """
    import jax.scipy.linalg as jsl

    saved = jsl.cho_factor, jsl.cho_solve
    jsl.cho_factor, jsl.cho_solve = scipy_cho_factor, scipy_cho_solve
    try:
        yield
    finally:
        jsl.cho_factor, jsl.cho_solve = saved


# ----------------------------------------------------------------------------------------------
# General square systems: LU with partial pivoting.

def lu_factor(A: jax.Array) -> tuple[jax.Array, jax.Array]:
    """LU factorisation with partial pivoting (Gaussian elimination, one ``lax.scan`` over columns).

    Returns ``(LU (M, M), perm (M,) int32)`` with ``A[perm] = L U``: U is the upper triangle of
    ``LU``, L the strict lower triangle plus a unit diagonal (the layout of LAPACK ``getrf``, with
    the row permutation as an index vector instead of swaps). At step k the row with the largest
    ``|LU[i, k]|``, i >= k, is swapped up; a zero pivot column is left as is (a singular A then
    gives inf/NaN in :func:`lu_solve`, as with LAPACK).
    """
    A = jnp.asarray(A)
    M = A.shape[-1]
    idx = jnp.arange(M)

    def step(carry, k):
        LU, perm = carry
        piv = jnp.argmax(jnp.where(idx >= k, jnp.abs(LU[:, k]), -1.0))
        swap = jnp.where(idx == k, piv, jnp.where(idx == piv, k, idx))
        LU, perm = LU[swap], perm[swap]
        d = LU[k, k]
        below = idx > k
        l = jnp.where(below & (d != 0), LU[:, k] / jnp.where(d != 0, d, 1.0), 0.0)
        LU = LU - l[:, None] * jnp.where(idx > k, LU[k], 0.0)[None, :]
        LU = LU.at[:, k].set(jnp.where(below, l, LU[:, k]))
        return (LU, perm), None

    (LU, perm), _ = jax.lax.scan(step, (A, idx.astype(jnp.int32)), idx)   # not unrolled: compiles 2x faster
    return LU, perm


def lu_solve(LU: jax.Array, perm: jax.Array, B: jax.Array, trans: bool = False) -> jax.Array:
    """X with A X = B (``trans``: A^T X = B) from ``(LU, perm) = lu_factor(A)``; B (M,) or (M, K)."""
    M = LU.shape[-1]
    fwd, bwd = jnp.arange(M), jnp.arange(M - 1, -1, -1)
    if not trans:            # L U X = B[perm]
        return _substitute(LU, _substitute(LU, B[perm], fwd, unit=True, unroll=1), bwd, unroll=1)
    # A^T = U^T L^T P: U^T Y = B, L^T Z = Y, X[perm] = Z
    Z = _substitute(LU.T, _substitute(LU.T, B, fwd, unroll=1), bwd, unit=True, unroll=1)
    return jnp.zeros_like(Z).at[perm].set(Z)


def solve(A: jax.Array, B: jax.Array) -> jax.Array:
    """X with A X = B for a general nonsingular ``A`` (M, M), B (M,) or (M, K) (like ``jnp.linalg.solve``).

    Gaussian elimination with partial pivoting (:func:`lu_factor`); gradients by implicit
    differentiation (``lax.custom_linear_solve``: dX = A^{-1} (dB - dA X)), as ``jnp.linalg.solve``.
    """
    A, B = jnp.asarray(A), jnp.asarray(B)
    LU, perm = jax.lax.stop_gradient(lu_factor(A))
    return jax.lax.custom_linear_solve(lambda x: A @ x, B,
                                       solve=lambda _, b: lu_solve(LU, perm, b),
                                       transpose_solve=lambda _, b: lu_solve(LU, perm, b, trans=True))


# ----------------------------------------------------------------------------------------------
# Symmetric eigendecomposition: cyclic Jacobi, all disjoint rotations of a round at once.

@functools.lru_cache(maxsize=None)
def _rounds(p: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Round-robin ordering of the index pairs of an even ``p``: (p-1, p/2) arrays ``P < Q`` and
    (p-1, p) inverse permutations, so every pair meets once per sweep and the p/2 pairs of one
    round are disjoint."""
    players, Ps, Qs, invs = list(range(p)), [], [], []
    for _ in range(p - 1):
        pairs = [tuple(sorted((players[i], players[p - 1 - i]))) for i in range(p // 2)]
        P = np.array([a for a, _ in pairs])
        Q = np.array([b for _, b in pairs])
        Ps.append(P), Qs.append(Q), invs.append(np.argsort(np.concatenate([P, Q])))
        players = [players[0], players[-1]] + players[1:-1]
    return np.stack(Ps), np.stack(Qs), np.stack(invs)


def _rotate_rows(A, P, Q, inv, c, s):
    """J^T A for the disjoint plane rotations (P_i, Q_i) with [[c, s], [-s, c]] in (P_i, Q_i)."""
    Ap, Aq = A[P], A[Q]
    return jnp.concatenate([c[:, None] * Ap - s[:, None] * Aq, s[:, None] * Ap + c[:, None] * Aq])[inv]


def _jacobi_angles(app, aqq, apq, eps):
    """(c, s) of the rotation that zeroes the (p, q) entry of [[app, apq], [apq, aqq]]
    (Golub & Van Loan, Alg. 8.5.1); none (c=1, s=0) where |apq| is negligible."""
    skip = jnp.abs(apq) <= eps * jnp.sqrt(jnp.abs(app * aqq))
    skip = skip | (apq == 0)
    tau = (aqq - app) / (2.0 * jnp.where(skip, 1.0, apq))
    t = jnp.where(tau >= 0, 1.0, -1.0) / (jnp.abs(tau) + jnp.hypot(1.0, tau))
    t = jnp.where(skip, 0.0, t)
    c = 1.0 / jnp.sqrt(1.0 + t * t)
    return c, t * c


def _pad_even(A):
    """A (p, p) padded with a zero row and column to an even size, and p."""
    p = A.shape[-1]
    return (jnp.pad(A, ((0, 1), (0, 1))), p) if p % 2 else (A, p)


def _sweeps(p: int, sweeps: int | None) -> int:
    """Jacobi sweeps: ``sweeps`` or, by default, ceil(log2 p) + 4 (at least 6): measured on random
    symmetric matrices, float64 rounding is reached after 4 (p = 5), 6 (20), 8 (50), 10 (100)."""
    return int(sweeps) if sweeps is not None else max(6, int(np.ceil(np.log2(max(p, 2)))) + 4)


def _eigh_jacobi(A, sweeps, sort=True):
    A = jnp.asarray(A)
    S, p = _pad_even(0.5 * (A + A.T))
    sweeps = _sweeps(p, sweeps)
    P, Q, inv = (jnp.asarray(a) for a in _rounds(S.shape[-1]))
    eps = jnp.finfo(S.dtype).eps
    V = jnp.eye(S.shape[-1], dtype=S.dtype)

    def rnd(c, r):
        S, V = c
        Pr, Qr, ir = P[r], Q[r], inv[r]
        cs, sn = _jacobi_angles(S[Pr, Pr], S[Qr, Qr], S[Pr, Qr], eps)
        S = _rotate_rows(S, Pr, Qr, ir, cs, sn)
        S = _rotate_rows(S.T, Pr, Qr, ir, cs, sn).T
        V = _rotate_rows(V.T, Pr, Qr, ir, cs, sn).T
        return (S, V), None

    rs = jnp.tile(jnp.arange(P.shape[0]), sweeps)
    (S, V), _ = jax.lax.scan(rnd, (S, V), rs)
    w, V = jnp.diagonal(S)[:p], V[:p, :p]    # the padding index never rotates (zero row/column)
    if not sort:
        return w, V
    order = jnp.argsort(w)
    return w[order], V[:, order]


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def eigh(A: jax.Array, sweeps: int | None = None) -> tuple[jax.Array, jax.Array]:
    """Eigenvalues (ascending) and eigenvectors of a symmetric ``A`` (p, p): ``A = V diag(w) V^T``.

    Cyclic Jacobi (Golub & Van Loan, Sec. 8.5): each rotation zeroes one off-diagonal pair; the
    round-robin ordering groups the p(p-1)/2 pairs into p-1 rounds of p/2 disjoint rotations,
    applied at once, so one sweep is p-1 scan steps of O(p^2) work. Convergence is quadratic;
    ``sweeps`` (static) defaults to ceil(log2 p) + 4, at least 6 (float64 rounding was reached
    after 4 sweeps for p = 5, 10 for p = 100). Uses ``(A + A^T) / 2``.
    JVP as ``jnp.linalg.eigh`` (dw = diag(V^T dA V); eigenvector tangents are undefined for
    repeated eigenvalues there as here).
    """
    return _eigh_jacobi(A, sweeps)


@eigh.defjvp
def _eigh_jvp(sweeps, primals, tangents):
    (A,), (dA,) = primals, tangents
    w, V = eigh(A, sweeps)
    vdv = V.T @ (0.5 * (dA + dA.T)) @ V
    eye = jnp.eye(w.shape[0], dtype=w.dtype)
    F = 1.0 / (eye + w[None, :] - w[:, None]) - eye          # 1 / (w_j - w_i) off the diagonal
    return (w, V), (jnp.diagonal(vdv), V @ (F * vdv))


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def psd_project(A: jax.Array, floor, sweeps: int | None = None) -> jax.Array:
    """``V diag(max(w, floor)) V^T`` for ``(A + A^T)/2 = V diag(w) V^T`` (p, p): eigenvalues raised to ``floor``.

    The nearest (Frobenius) symmetric matrix with eigenvalues >= ``floor``; used to convexify cost
    Hessian blocks in SQP. Eigenvectors from :func:`eigh` (Jacobi, no LAPACK). JVP by the
    Daleckii-Krein formula, ``V (D o (V^T dA V)) V^T`` with divided differences
    ``D_ij = (g(w_i) - g(w_j)) / (w_i - w_j)``, g = max(., floor) (its slope where w_i ~ w_j), so
    repeated eigenvalues (diagonal Hessians, equal weights) give finite gradients.
    """
    w, V = _eigh_jacobi(A, sweeps, sort=False)   # the order does not matter here
    return (V * jnp.maximum(w, floor)[None, :]) @ V.T


@psd_project.defjvp
def _psd_project_jvp(sweeps, primals, tangents):
    (A, floor), (dA, dfloor) = primals, tangents
    w, V = _eigh_jacobi(A, sweeps, sort=False)
    floor = jnp.asarray(floor, w.dtype)
    g = jnp.maximum(w, floor)
    up = (w > floor).astype(w.dtype)
    dw = w[:, None] - w[None, :]
    tol = jnp.sqrt(jnp.finfo(w.dtype).eps) * (1.0 + jnp.max(jnp.abs(w)))
    close = jnp.abs(dw) <= tol
    D = jnp.where(close, 0.5 * (up[:, None] + up[None, :]),
                  (g[:, None] - g[None, :]) / jnp.where(close, 1.0, dw))
    out = (V * g[None, :]) @ V.T
    dS = 0.5 * (dA + dA.T)
    tan = V @ (D * (V.T @ dS @ V)) @ V.T + (V * ((1.0 - up) * jnp.asarray(dfloor, w.dtype))[None, :]) @ V.T
    return out, tan


# ----------------------------------------------------------------------------------------------
# Least squares: Householder QR over row chunks, then a one-sided Jacobi SVD of R.

def _qr_reduce(A, B, chunk):
    """(R (N, N) upper triangular, Q^T B (N, K)) of A (M, N) = Q R, B (M, K), by Householder
    reflections (Golub & Van Loan, Sec. 5.2) applied to row chunks in turn: each chunk of ``chunk``
    rows is reduced against the R of the chunks before it ([R; chunk] -> R), so a reflection only
    touches row k of R and the chunk. Zero columns are left alone (zero row and column in R)."""
    M, N = A.shape
    K = B.shape[1]
    nc = -(-M // chunk)
    AB = jnp.concatenate([A, B], axis=1)
    AB = jnp.pad(AB, ((0, nc * chunk - M), (0, 0))).reshape(nc, chunk, N + K)  # zero rows: no-ops

    def column(carry, k):
        T, C = carry
        x0, xc = T[k, k], C[:, k]
        sc = jnp.sum(xc * xc)
        nrm = jnp.sqrt(x0 * x0 + sc)
        sgn = jnp.where(x0 >= 0, 1.0, -1.0)
        v0 = x0 + sgn * nrm
        beta = jnp.where(sc > 0, 1.0 / jnp.where(sc > 0, nrm * (nrm + jnp.abs(x0)), 1.0), 0.0)
        w = v0 * T[k] + xc @ C                         # (N+K,): v^T [T[k]; C]
        T = T.at[k].add(-beta * v0 * w)
        C = C - beta * xc[:, None] * w[None, :]
        return (T, C), None

    def one_chunk(T, C):
        (T, _), _ = jax.lax.scan(column, (T, C), jnp.arange(N), unroll=_unroll(N))
        return T, None

    T, _ = jax.lax.scan(one_chunk, jnp.zeros((N, N + K), A.dtype), AB)
    return jnp.triu(T[:, :N]), T[:, N:]


def _svd_jacobi(R, sweeps):
    """One-sided (Hestenes) Jacobi on the columns of R (N, N): R V = W with orthogonal columns,
    so R = U diag(s) V^T with s = column norms of W. The rotation of each column pair is that of
    the symmetric Jacobi step on its 2 x 2 Gram matrix; pairs in round-robin rounds as in :func:`eigh`."""
    W, N = _pad_even(R)
    n2 = W.shape[-1]
    # twice the eigh budget: an ill-conditioned R (an ARX(7) fit on 12 short pendulum trajectories)
    # kept spurious small singular values after 9 sweeps and its fit diverged; 18 matched LAPACK
    sweeps = 2 * _sweeps(N, None) if sweeps is None else int(sweeps)
    P, Q, inv = (jnp.asarray(a) for a in _rounds(n2))
    eps = jnp.finfo(R.dtype).eps
    V = jnp.eye(n2, dtype=R.dtype)

    def rnd(c, r):
        W, V = c
        Pr, Qr, ir = P[r], Q[r], inv[r]
        Wp, Wq = W[:, Pr], W[:, Qr]
        cs, sn = _jacobi_angles(jnp.sum(Wp * Wp, 0), jnp.sum(Wq * Wq, 0), jnp.sum(Wp * Wq, 0), eps)
        return (_rotate_rows(W.T, Pr, Qr, ir, cs, sn).T, _rotate_rows(V.T, Pr, Qr, ir, cs, sn).T), None

    (W, V), _ = jax.lax.scan(rnd, (W, V), jnp.tile(jnp.arange(P.shape[0]), sweeps))
    return W[:N, :N], V[:N, :N]


def _lstsq_sizes(A, rcond, chunk):
    """(row chunk, rcond) of :func:`lstsq` for A (M, N)."""
    M, N = A.shape
    eps = jnp.finfo(A.dtype).eps
    c = chunk if chunk is not None else int(min(1024, max(64, -(-M // 64))))
    return c, eps * max(M, N) if rcond is None else rcond


def _lstsq_solve(A, B2, rcond, chunk):
    c, rc = _lstsq_sizes(A, rcond, chunk)
    R, QtB = _qr_reduce(A, B2, c)
    W, V = _svd_jacobi(R, None)
    s = jnp.sqrt(jnp.sum(W * W, axis=0))
    keep = (s > 0) & (s >= jnp.asarray(rc, A.dtype) * jnp.max(s))
    s2inv = jnp.where(keep, 1.0 / jnp.where(keep, s * s, 1.0), 0.0)
    X = V @ (s2inv[:, None] * (W.T @ QtB))        # V diag(1/s) U^T Q^T B
    return X, V, s2inv, keep


@functools.partial(jax.custom_jvp, nondiff_argnums=(2, 3))
def lstsq(A: jax.Array, B: jax.Array, rcond: float | None = None, chunk: int | None = None) -> jax.Array:
    """Minimum-norm least-squares solution X of ``min ||A X - B||`` for A (M, N), B (M,) or (M, K),
    like ``jnp.linalg.lstsq(A, B, rcond)[0]``.

    Householder QR ``A = Q R`` over row chunks of ``chunk`` rows (static; default M/64 clipped
    to 64..1024): about M/chunk * N scan steps, each touching one chunk, and Q^T B on the way;
    then a one-sided Jacobi SVD of the N x N factor, ``R = U diag(s) V^T`` (no normal equations:
    the accuracy is that of an SVD solve, ~ cond(A) * eps). Singular values below ``rcond * max(s)``
    are dropped, ``rcond`` defaulting to ``eps * max(M, N)`` as in ``jnp.linalg.lstsq``; zero
    columns of A get exactly zero coefficients. JVP from the pseudo-inverse derivative (Golub &
    Pereyra 1973) with ``(A^T A)^+ = V diag(1/s^2) V^T``.
    """
    A, B = jnp.asarray(A), jnp.asarray(B)
    vec = B.ndim == 1
    X = _lstsq_solve(A, B[:, None] if vec else B, rcond, chunk)[0]
    return X[:, 0] if vec else X


@lstsq.defjvp
def _lstsq_jvp(rcond, chunk, primals, tangents):
    (A, B), (dA, dB) = primals, tangents
    vec = B.ndim == 1
    B2, dB2 = (B[:, None], dB[:, None]) if vec else (B, dB)
    X, V, s2inv, keep = _lstsq_solve(A, B2, rcond, chunk)
    Gp = lambda Y: V @ (s2inv[:, None] * (V.T @ Y))          # (A^T A)^+
    r = B2 - A @ X
    dX = Gp(A.T @ (dB2 - dA @ X) + dA.T @ r)
    t = dA.T @ (A @ Gp(X))                                    # (I - A^+ A) dA^T A^{+T} X
    dX = dX + t - V @ (keep[:, None] * (V.T @ t))
    return (X[:, 0], dX[:, 0]) if vec else (X, dX)
