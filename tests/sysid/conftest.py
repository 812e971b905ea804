"""Small shared datasets for the SysID tests (x64 is on: see tests/conftest.py)."""
import jax
import numpy as np
import pytest

from jmpc.data import make_dataset


def linear_system(seed=0):
    """A stable random linear system x+ = A x + B u + c (n=3, m=2)."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3))
    A = 0.9 * A / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.normal(size=(3, 2)), rng.normal(size=3) * 0.1


def simulate_linear(A, B, c, N=12, T=30, seed=1):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, size=(N, T, B.shape[1]))
    x = np.zeros((N, T + 1, A.shape[0]))
    x[:, 0] = rng.normal(size=(N, A.shape[0]))
    for t in range(T):
        x[:, t + 1] = x[:, t] @ A.T + u[:, t] @ B.T + c
    return make_dataset(x, u)


@pytest.fixture(scope="session")
def linear_data():
    A, B, c = linear_system()
    return (A, B, c), simulate_linear(A, B, c)


@pytest.fixture(scope="session")
def pendulum_data():
    from jmpc import benchmarks
    bm = benchmarks.get("pendulum")
    ds = bm.generate(jax.random.key(0), 40, 100)
    return bm, ds

