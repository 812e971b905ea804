"""jmpc._linalg (plain-JAX factorisations and solves, no LAPACK custom calls) against NumPy/SciPy."""
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jmpc import _linalg as la


def vjit(f, in_axes=0):
    """jit of vmap (eager vmap of scans dispatches and compiles piece by piece: slow)."""
    return jax.jit(jax.vmap(f, in_axes))


def _spd(rng, M):
    A = rng.standard_normal((M, M))
    return A @ A.T + M * np.eye(M)


@pytest.mark.parametrize("M", [1, 5, 33])
def test_against_scipy(M):
    rng = np.random.default_rng(M)
    A, B = _spd(rng, M), rng.standard_normal((M, 3))
    L = np.asarray(la.cholesky(jnp.asarray(A)))
    np.testing.assert_allclose(L, scipy.linalg.cholesky(A, lower=True), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(la.solve_lower(jnp.asarray(L), jnp.asarray(B))),
                               scipy.linalg.solve_triangular(L, B, lower=True), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(la.solve_upper(jnp.asarray(L.T), jnp.asarray(B[:, 0]))),
                               scipy.linalg.solve_triangular(L.T, B[:, 0], lower=False), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(la.spd_solve(jnp.asarray(A), jnp.asarray(B))),
                               scipy.linalg.solve(A, B, assume_a="pos"), rtol=1e-10, atol=1e-12)


@pytest.mark.slow   # about 9 s in one process (the default tier's ~10 minutes, issue 15)
def test_vmap_and_gradient_match_lapack_versions():
    """Batched values and gradients through a symmetric parametrisation A(T) = T T^T + 6 I (the
    factor reads A's lower triangle, so only derivatives along symmetric directions are defined)."""
    rng = np.random.default_rng(0)
    Ts = jnp.asarray(rng.standard_normal((4, 6, 6)))
    b = jnp.asarray(rng.standard_normal(6))
    A = lambda T: T @ T.T + 6.0 * jnp.eye(6)
    f_ours = lambda T: jnp.sum(la.spd_solve(A(T), b) ** 2) + jnp.sum(jnp.log(jnp.diagonal(la.cholesky(A(T)))))
    f_ref = lambda T: (jnp.sum(jnp.linalg.solve(A(T), b) ** 2)
                       + jnp.sum(jnp.log(jnp.diagonal(jnp.linalg.cholesky(A(T))))))
    np.testing.assert_allclose(np.asarray(vjit(f_ours)(Ts)), np.asarray(vjit(f_ref)(Ts)), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(vjit(jax.grad(f_ours))(Ts)), np.asarray(vjit(jax.grad(f_ref))(Ts)),
                               rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("mode", ["rev", "fwd"])
def test_large_factors_differentiate_by_their_jvp_like_lapack(mode):
    """Above LARGE rows the factor and the substitutions run by blocks (here a size that is no
    multiple of the block) and differentiate by closed-form JVPs, not through their loops: reverse
    and forward mode, vmapped, against LAPACK's through A(T) = T T^T + M I, and the triangular
    solves' derivatives in both the factor and the right-hand side."""
    M = la.LARGE + 24
    rng = np.random.default_rng(1)
    Ts = jnp.asarray(rng.standard_normal((3, M, M)))
    Bs = jnp.asarray(rng.standard_normal((3, M, 4)))
    A = lambda T: T @ T.T + M * jnp.eye(M)
    tri = jax.scipy.linalg.solve_triangular

    def ours(T, B):
        L = la.cholesky(A(T))
        return (jnp.sum(la.solve_lower(L, B) ** 2) + jnp.sum(jnp.sin(la.solve_upper(L.T, B[:, 0])))
                + jnp.sum(jnp.log(jnp.diagonal(L))) + jnp.sum(la.spd_solve(A(T), B) ** 2))

    def ref(T, B):
        L = jnp.linalg.cholesky(A(T))
        return (jnp.sum(tri(L, B, lower=True) ** 2) + jnp.sum(jnp.sin(tri(L.T, B[:, 0], lower=False)))
                + jnp.sum(jnp.log(jnp.diagonal(L))) + jnp.sum(jnp.linalg.solve(A(T), B) ** 2))

    if mode == "rev":
        d_ours = jax.grad(ours, argnums=(0, 1))
        d_ref = jax.jit(jax.grad(ref, argnums=(0, 1)))
    else:   # forward mode along random directions (a full jacfwd is M^2 + 4M tangents)
        Vs, Ws = jnp.asarray(rng.standard_normal(Ts.shape)), jnp.asarray(rng.standard_normal(Bs.shape))
        d_ours = lambda T, B, V, W: jax.jvp(ours, (T, B), (V, W))[1]                 # noqa: E731
        d_ref = jax.jit(lambda T, B, V, W: jax.jvp(ref, (T, B), (V, W))[1])          # noqa: E731
    args = (Ts, Bs) if mode == "rev" else (Ts, Bs, Vs, Ws)
    got = vjit(d_ours)(*args)
    # LAPACK one problem at a time: its batched kernels (a vmap) are what jmpc avoids (module docstring)
    want = [d_ref(*(a[i] for a in args)) for i in range(Ts.shape[0])]
    want = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *want)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("M", [la.INVERSE_PLAIN, la.INVERSE_PLAIN + 7])
def test_spd_inverse_on_either_side_of_its_blocked_size_against_numpy(M):
    A = _spd(np.random.default_rng(M), M)
    np.testing.assert_allclose(np.asarray(la.spd_inverse(jnp.asarray(A))), np.linalg.inv(A), rtol=1e-9, atol=1e-12)


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
def test_large_factors_gradients_read_the_triangle_their_values_read():
    """The factor reads A's lower triangle and each substitution one triangle of its matrix, so
    their gradients are zero in the other triangle and equal central differences in theirs."""
    M = la.LARGE + 5
    rng = np.random.default_rng(2)
    A0 = _spd(rng, M)
    f = lambda A: jnp.sum(jnp.tanh(la.cholesky(A)))
    g = np.asarray(jax.grad(f)(jnp.asarray(A0)))
    assert np.all(g[np.triu_indices(M, 1)] == 0.0)
    h = 1e-6
    lower = np.tril_indices(M)
    top = np.argsort(-np.abs(g[lower]))[[0, 1, 2, M]]          # entries whose differences resolve
    for i, j in zip(lower[0][top], lower[1][top]):
        E = np.zeros((M, M))
        E[i, j] = h
        fd = (float(f(jnp.asarray(A0 + E))) - float(f(jnp.asarray(A0 - E)))) / (2 * h)
        assert g[i, j] == pytest.approx(fd, rel=1e-6, abs=1e-9)
    # the substitutions read one triangle of a full matrix
    T = rng.standard_normal((M, M)) + 2 * M * np.eye(M)
    B = rng.standard_normal((M, 2))
    for solve, unread in [(la.solve_lower, np.triu_indices(M, 1)), (la.solve_upper, np.tril_indices(M, -1))]:
        f = lambda T: jnp.sum(jnp.tanh(solve(T, jnp.asarray(B))))
        g = np.asarray(jax.grad(f)(jnp.asarray(T)))
        assert np.all(g[unread] == 0.0)
        read = np.tril_indices(M) if solve is la.solve_lower else np.triu_indices(M)
        k = np.argmax(np.abs(g[read] * (read[0] != read[1])))     # the largest off the diagonal
        i, j = read[0][k], read[1][k]
        E = np.zeros((M, M))
        E[i, j] = h
        fd = (float(f(jnp.asarray(T + E))) - float(f(jnp.asarray(T - E)))) / (2 * h)
        assert g[i, j] == pytest.approx(fd, rel=1e-6, abs=1e-9)


GP_FIT = """
import jax
from jmpc import benchmarks
from jmpc.sysid.gp import gp
bm = benchmarks.get("cartpole")
ds = bm.generate(jax.random.key(0), 50, 100)
p = gp().fit(ds, jax.random.key(0))           # the default config (1000 steps)
jax.block_until_ready(p)
print("done")
"""


@pytest.mark.slow   # ~40 s; CI runs it (.ci/run)
def test_sparse_gp_default_fit_finishes_on_two_host_devices():
    """Regression: with LAPACK kernels this fit hung forever (batched triangular solves of the
    ELBO gradient deadlocking jaxlib 0.10's CPU thread pool); now it must finish."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS",)}
    # two host devices set directly: `import jmpc` no longer applies JMPC_HOST_DEVICES (jmpc.runtime)
    env.update(XLA_FLAGS="--xla_force_host_platform_device_count=2")
    code = "import jax\nassert jax.device_count() == 2\n" + GP_FIT
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0 and "done" in r.stdout, r.stderr[-500:]


# ---------------------------------------------------------------------------------------------
# The LAPACK-free solver kernels (SPD inverse, pivoted LU solve, Jacobi eigh, PSD projection,
# least squares) against NumPy/SciPy: values, vmap, gradients, and no LAPACK call when compiled.

def _lapack_calls(fn, *args):
    """The LAPACK custom-call targets in the compiled CPU program of ``fn``."""
    import re

    hlo = jax.jit(fn).lower(*args).compile().as_text()
    return sorted({t for t in re.findall(r'custom_call_target="([^"]+)"', hlo) if "lapack" in t.lower()})


def test_spd_inverse_values_vmap_gradient():
    rng = np.random.default_rng(1)
    As = np.stack([_spd(rng, 7) for _ in range(3)])
    np.testing.assert_allclose(np.asarray(vjit(la.spd_inverse)(jnp.asarray(As))), np.linalg.inv(As), rtol=1e-11, atol=1e-13)
    b = jnp.asarray(rng.standard_normal(7))
    f_ours = lambda A: jnp.sum((la.spd_inverse(A) @ b) ** 2)
    f_ref = lambda A: jnp.sum((jnp.linalg.inv(A) @ b) ** 2)
    np.testing.assert_allclose(np.asarray(vjit(jax.grad(f_ours))(jnp.asarray(As))),
                               np.asarray(vjit(jax.grad(f_ref))(jnp.asarray(As))), rtol=1e-9, atol=1e-13)
    assert _lapack_calls(jax.vmap(jax.grad(f_ours)), jnp.asarray(As)) == []


def test_spd_inverse_is_the_plain_scans_on_a_cpu_and_the_backends_factorisation_on_a_gpu():
    """``spd_inverse`` picks its factor when lowered: a CPU program has no custom call (no LAPACK:
    module docstring), a CUDA program (cross-lowered here) calls cuSOLVER's Cholesky. The GPU
    branch, ``spd_inverse_native``, run here on LAPACK, is NumPy's inverse, batched too."""
    rng = np.random.default_rng(3)
    As = np.stack([_spd(rng, M) for M in (40,) * 3])
    got = vjit(la.spd_inverse_native)(jnp.asarray(As))
    np.testing.assert_allclose(np.asarray(got), np.linalg.inv(As), rtol=1e-9, atol=1e-12)
    A32 = jnp.asarray(As[0], jnp.float32)
    cpu = jax.jit(la.spd_inverse).trace(A32).lower(lowering_platforms=("cpu",)).as_text()
    cuda = jax.jit(la.spd_inverse).trace(A32).lower(lowering_platforms=("cuda",)).as_text()
    assert "custom_call" not in cpu
    assert "cusolver_potrf" in cuda


@pytest.mark.parametrize("M", [1, 2, 5, 12])
def test_solve_with_pivoting_against_scipy(M):
    rng = np.random.default_rng(M)
    A = rng.standard_normal((M, M))
    if M > 1:
        A[0, 0] = 0.0                                     # needs a row swap
    B = rng.standard_normal((M, 3))
    np.testing.assert_allclose(np.asarray(la.solve(jnp.asarray(A), jnp.asarray(B))), scipy.linalg.solve(A, B), rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(la.solve(jnp.asarray(A), jnp.asarray(B[:, 0]))), scipy.linalg.solve(A, B[:, 0]), rtol=1e-9, atol=1e-11)
    LU, perm = la.lu_factor(jnp.asarray(A))
    P = np.eye(M)[np.asarray(perm)]
    L, U = np.tril(np.asarray(LU), -1) + np.eye(M), np.triu(np.asarray(LU))
    np.testing.assert_allclose(P @ A, L @ U, atol=1e-12)
    assert np.all(np.abs(L) <= 1.0 + 1e-15)              # partial pivoting: |multipliers| <= 1
    np.testing.assert_allclose(np.asarray(la.lu_solve(LU, perm, jnp.asarray(B), trans=True)), scipy.linalg.solve(A.T, B),
                               rtol=1e-9, atol=1e-11)


def test_solve_vmap_and_gradient_match_jnp():
    rng = np.random.default_rng(3)
    As = jnp.asarray(rng.standard_normal((4, 6, 6)) + 3 * np.eye(6))
    Bs = jnp.asarray(rng.standard_normal((4, 6, 2)))
    f_ours = lambda A, B: jnp.sum(jnp.sin(la.solve(A, B)))
    f_ref = lambda A, B: jnp.sum(jnp.sin(jnp.linalg.solve(A, B)))
    np.testing.assert_allclose(np.asarray(vjit(f_ours)(As, Bs)), np.asarray(vjit(f_ref)(As, Bs)), rtol=1e-11)
    g_ours = vjit(jax.grad(f_ours, argnums=(0, 1)))(As, Bs)
    g_ref = vjit(jax.grad(f_ref, argnums=(0, 1)))(As, Bs)
    for a, b in zip(g_ours, g_ref):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-12)
    assert _lapack_calls(jax.vmap(jax.grad(f_ours, argnums=(0, 1))), As, Bs) == []


@pytest.mark.parametrize("p", [1, 2, 5, 8, 33])
def test_eigh_against_numpy(p):
    rng = np.random.default_rng(p)
    X = rng.standard_normal((p, p))
    A = X + X.T
    w, V = (np.asarray(a) for a in la.eigh(jnp.asarray(A)))
    np.testing.assert_allclose(w, np.linalg.eigvalsh(A), rtol=1e-12, atol=1e-12 * np.abs(A).max())
    np.testing.assert_allclose(V.T @ V, np.eye(p), atol=1e-13)
    np.testing.assert_allclose((V * w) @ V.T, A, atol=1e-12 * np.abs(A).max())
    # repeated eigenvalues (a diagonal matrix with equal entries) and float32
    D = np.diag(np.r_[np.full(p // 2, 2.0), np.arange(p - p // 2, dtype=float)])
    wd, Vd = (np.asarray(a) for a in la.eigh(jnp.asarray(D)))
    np.testing.assert_allclose(wd, np.sort(np.diag(D)))
    np.testing.assert_allclose((Vd * wd) @ Vd.T, D, atol=1e-14)
    w32, V32 = la.eigh(jnp.asarray(A, jnp.float32))
    assert w32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(w32), np.linalg.eigvalsh(A), rtol=1e-5, atol=2e-5 * np.abs(A).max())


def test_eigh_vmap_and_eigenvalue_gradient_match_jnp():
    rng = np.random.default_rng(4)
    Xs = jnp.asarray(rng.standard_normal((3, 6, 6)))
    sym = lambda X: X + X.T
    f_ours = lambda X: jnp.sum(jnp.sin(la.eigh(sym(X))[0]))
    f_ref = lambda X: jnp.sum(jnp.sin(jnp.linalg.eigh(sym(X))[0]))
    np.testing.assert_allclose(np.asarray(vjit(f_ours)(Xs)), np.asarray(vjit(f_ref)(Xs)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(vjit(jax.grad(f_ours))(Xs)), np.asarray(vjit(jax.grad(f_ref))(Xs)),
                               rtol=1e-9, atol=1e-12)
    # eigenvector tangents too (distinct eigenvalues): a sign-invariant function of V
    g_vec = lambda f: jax.grad(lambda X: jnp.sum(f(sym(X))[1][:, 0] ** 2 * jnp.arange(6.0)))
    np.testing.assert_allclose(np.asarray(g_vec(la.eigh)(Xs[0])), np.asarray(g_vec(jnp.linalg.eigh)(Xs[0])), rtol=1e-8, atol=1e-11)
    assert _lapack_calls(jax.vmap(jax.grad(f_ours)), Xs) == []


def _psd_ref(A, floor):
    w, V = np.linalg.eigh(0.5 * (A + A.T))
    return (V * np.maximum(w, floor)) @ V.T


@pytest.mark.parametrize("p", [2, 5, 9])
def test_psd_project_against_numpy_and_finite_differences(p):
    rng = np.random.default_rng(10 + p)
    X = rng.standard_normal((p, p))
    A = X + X.T
    np.testing.assert_allclose(np.asarray(la.psd_project(jnp.asarray(A), 0.3)), _psd_ref(A, 0.3), atol=1e-12 * np.abs(A).max())
    np.testing.assert_allclose(np.asarray(la.psd_project(jnp.asarray(A), -100.0)), A, atol=1e-12 * np.abs(A).max())
    C = jnp.asarray(rng.standard_normal((p, p)))
    f = lambda A: jnp.sum(C * la.psd_project(A, 0.3))
    f_np = lambda A: np.sum(np.asarray(C) * _psd_ref(A, 0.3))
    E = rng.standard_normal((p, p))
    E = E + E.T
    e = 1e-6
    fd = (f_np(A + e * E) - f_np(A - e * E)) / (2 * e)
    np.testing.assert_allclose(float(jnp.sum(jax.grad(f)(jnp.asarray(A)) * E)), fd, rtol=1e-6, atol=1e-8)
    # repeated eigenvalues (an equal-weight diagonal Hessian, half below the floor): finite and equal
    # to finite differences (the map is smooth there), where jnp.linalg.eigh's gradient is not finite
    D = jnp.asarray(np.diag(np.r_[np.full(p // 2, 1e-3), np.full(p - p // 2, 2.0)]))
    gD = jax.grad(f)(D)
    assert np.all(np.isfinite(np.asarray(gD)))
    fdD = (f_np(np.asarray(D) + e * E) - f_np(np.asarray(D) - e * E)) / (2 * e)
    np.testing.assert_allclose(float(jnp.sum(gD * E)), fdD, rtol=1e-5, atol=1e-8)


def test_psd_project_vmap_matches_eigh_version():
    rng = np.random.default_rng(5)
    X = rng.standard_normal((4, 5, 5))
    As = jnp.asarray(X + np.swapaxes(X, 1, 2))
    ref = lambda A: (lambda w, V: (V * jnp.maximum(w, 0.1)) @ V.T)(*jnp.linalg.eigh(A))
    np.testing.assert_allclose(np.asarray(vjit(la.psd_project, (0, None))(As, 0.1)), np.asarray(vjit(ref)(As)), atol=1e-12)
    f_ours = lambda A: jnp.sum(jnp.sin(la.psd_project(A, 0.1)))
    f_ref = lambda A: jnp.sum(jnp.sin(ref(0.5 * (A + A.T))))
    np.testing.assert_allclose(np.asarray(vjit(jax.grad(f_ours))(As)), np.asarray(vjit(jax.grad(f_ref))(As)),
                               rtol=1e-8, atol=1e-11)
    assert _lapack_calls(jax.vmap(jax.grad(f_ours)), As) == []


@pytest.mark.parametrize("case", ["tall", "zero-column", "duplicate-column", "collinear-lags", "wide", "chunk-remainder"])
def test_lstsq_against_numpy(case):
    rng = np.random.default_rng(7)
    M, N, chunk = (6, 9, None) if case == "wide" else (301, 8, 64 if case == "chunk-remainder" else None)
    A = rng.standard_normal((M, N))
    if case == "zero-column":
        A[:, 3] = 0.0
    if case == "duplicate-column":
        A[:, 5] = A[:, 1]
    if case == "collinear-lags":                        # ARX-like: lagged samples of a smooth signal
        s = np.cumsum(rng.standard_normal(M + N)) * 0.05
        A = np.stack([np.sin(s[N - j: N - j + M]) for j in range(N)], 1)
    B = rng.standard_normal((M, 3))
    ref = np.linalg.lstsq(A, B, rcond=None)[0]
    got = np.asarray(la.lstsq(jnp.asarray(A), jnp.asarray(B), None, chunk))
    np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())
    np.testing.assert_allclose(np.asarray(la.lstsq(jnp.asarray(A), jnp.asarray(B[:, 0]))), ref[:, 0], rtol=1e-8,
                               atol=1e-10 * np.abs(ref).max())
    if case == "zero-column":
        assert np.all(got[3] == 0.0)


@pytest.mark.slow   # about 10 s in one process (the default tier's ~10 minutes, issue 15)
def test_lstsq_vmap_and_gradient():
    rng = np.random.default_rng(8)
    As = jnp.asarray(rng.standard_normal((3, 40, 5)))
    Bs = jnp.asarray(rng.standard_normal((3, 40, 2)))
    f_ours = lambda A, B: jnp.sum(jnp.sin(la.lstsq(A, B)))
    f_ref = lambda A, B: jnp.sum(jnp.sin(jnp.linalg.lstsq(A, B)[0]))
    np.testing.assert_allclose(np.asarray(vjit(f_ours)(As, Bs)), np.asarray(vjit(f_ref)(As, Bs)), rtol=1e-11)
    for a, b in zip(vjit(jax.grad(f_ours, (0, 1)))(As, Bs), vjit(jax.grad(f_ref, (0, 1)))(As, Bs)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-8, atol=1e-11)
    # rank deficient (a zero column): finite differences along directions that keep the rank
    A0 = np.asarray(As[0]).copy()
    A0[:, 2] = 0.0
    E = rng.standard_normal(A0.shape)
    E[:, 2] = 0.0
    f_np = lambda A: np.sum(np.sin(np.linalg.lstsq(A, np.asarray(Bs[0]), rcond=None)[0]))
    e = 1e-6
    fd = (f_np(A0 + e * E) - f_np(A0 - e * E)) / (2 * e)
    g = jax.grad(f_ours)(jnp.asarray(A0), Bs[0])
    np.testing.assert_allclose(float(jnp.sum(g * E)), fd, rtol=1e-6, atol=1e-9)
    assert _lapack_calls(jax.vmap(jax.grad(f_ours, (0, 1))), As, Bs) == []


@pytest.mark.slow   # about 15 s in one process (the default tier's ~10 minutes, issue 15)
@pytest.mark.parametrize("lower", [False, True])
def test_scipy_cholesky_stand_ins_against_scipy(lower):
    """``scipy_cho_factor``/``scipy_cho_solve`` (what MJX plants trace instead of LAPACK): the
    factor's triangle and the solves equal SciPy's, for vector, matrix and batched right-hand sides,
    with a factor from either implementation; gradients match jax.scipy's."""
    import jax.scipy.linalg as jsl

    rng = np.random.default_rng(1)
    A, b, B = _spd(rng, 7), rng.normal(size=7), rng.normal(size=(7, 3))
    c_ref = scipy.linalg.cho_factor(A, lower=lower)
    factor = jax.jit(la.scipy_cho_factor, static_argnames="lower")
    solve = jax.jit(lambda c, rhs: la.scipy_cho_solve((c, lower), rhs))
    c = factor(A, lower=lower)
    tri = np.tril if lower else np.triu
    assert c[1] == lower
    np.testing.assert_allclose(np.asarray(c[0]), tri(c_ref[0]), atol=1e-12)
    for rhs in (b, B):
        ref = scipy.linalg.cho_solve(c_ref, rhs)
        np.testing.assert_allclose(np.asarray(solve(c[0], rhs)), ref, atol=1e-10)
        np.testing.assert_allclose(np.asarray(solve(jsl.cho_factor(A, lower=lower)[0], rhs)), ref, atol=1e-10)
    As = np.stack([A, _spd(rng, 7)])
    cs = factor(As, lower=lower)
    for i in range(2):
        np.testing.assert_allclose(np.asarray(solve(cs[0], np.stack([b, b]))[i]),
                                   scipy.linalg.cho_solve(scipy.linalg.cho_factor(As[i], lower=lower), b), atol=1e-10)

    def f(impl_factor, impl_solve):
        return lambda a: jnp.sum(impl_solve(impl_factor(a @ a.T + 7 * jnp.eye(7), lower=lower), jnp.asarray(b)) ** 2)

    g = jax.jit(jax.grad(f(la.scipy_cho_factor, la.scipy_cho_solve)))(jnp.asarray(A))
    g_ref = jax.grad(f(jsl.cho_factor, jsl.cho_solve))(jnp.asarray(A))
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-8, atol=1e-12)
