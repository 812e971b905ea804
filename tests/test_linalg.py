"""jmpc._linalg (Cholesky and triangular solves without LAPACK custom calls) against SciPy."""
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jmpc import _linalg as la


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
    np.testing.assert_allclose(np.asarray(jax.vmap(f_ours)(Ts)), np.asarray(jax.vmap(f_ref)(Ts)), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(jax.vmap(jax.grad(f_ours))(Ts)), np.asarray(jax.vmap(jax.grad(f_ref))(Ts)),
                               rtol=1e-8, atol=1e-12)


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


def test_sparse_gp_default_fit_finishes_on_two_host_devices():
    """Regression: with LAPACK kernels this fit hung forever (batched triangular solves of the
    ELBO gradient deadlocking jaxlib 0.10's CPU thread pool); now it must finish."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS",)}
    env.update(JMPC_HOST_DEVICES="2")
    code = "import jmpc\n" + GP_FIT
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0 and "done" in r.stdout, r.stderr[-500:]
