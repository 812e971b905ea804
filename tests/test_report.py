"""``jmpc report``: the k-step prediction heatmap, hyperparameter importance and the command."""
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc.cli import main
from jmpc.data import Dataset
from jmpc.sysid import arx, known
from jmpc.sysid.metrics import kstep_rmse_grid


@pytest.fixture(autouse=True)
def _no_reexec(monkeypatch):
    monkeypatch.setenv("JMPC_NO_REEXEC", "1")


A_TRUE = np.array([[1.0, 0.05], [-0.4, 0.97]])
B_TRUE = np.array([[0.0], [0.05]])
A_MODEL = np.array([[1.0, 0.052], [-0.38, 0.95]])    # a slightly wrong linear model
B_MODEL = np.array([[0.001], [0.06]])


def _linear_data(N=5, T=12, seed=0, noise=0.0):
    """Trajectories of x' = A x + B u (+ noise) with varying lengths (padding as Dataset documents)."""
    rng = np.random.default_rng(seed)
    lengths = np.array([T, T - 3, 5, T - 1, 2][:N])
    x = np.zeros((N, T + 1, 2))
    u = np.zeros((N, T, 1))
    for i in range(N):
        x[i, 0] = rng.normal(size=2)
        for t in range(T):
            if t < lengths[i]:
                u[i, t] = rng.normal()
                x[i, t + 1] = A_TRUE @ x[i, t] + B_TRUE @ u[i, t] + noise * rng.normal(size=2)
            else:
                x[i, t + 1] = x[i, t]
    return Dataset(x, u, lengths)


def _reference_grid(predict, data, K):
    """Plain loops: cell (k-1, s) = RMSE over trajectories with s + k <= L of the k-th prediction from s."""
    N, T = data.u.shape[:2]
    out = np.full((K, T), np.nan)
    for k in range(1, K + 1):
        for s in range(T):
            errs = [predict(i, s, k) - data.x[i, s + k] for i in range(N) if s + k <= data.lengths[i]]
            if errs:
                out[k - 1, s] = np.sqrt(np.mean(np.square(errs)))
    return out


def test_kstep_grid_linear_model_equals_numpy_loop():
    data, K = _linear_data(), 4
    model = known(lambda p, x, u: p[0] @ x + p[1] @ u, None)
    params = (jnp.asarray(A_MODEL), jnp.asarray(B_MODEL))

    def predict(i, s, k):
        x = data.x[i, s]
        for j in range(k):
            x = A_MODEL @ x + B_MODEL @ data.u[i, s + j]
        return x

    E = np.asarray(kstep_rmse_grid(model, params, data, K))
    ref = _reference_grid(predict, data, K)
    assert E.shape == (K, data.horizon)
    np.testing.assert_array_equal(np.isnan(E), np.isnan(ref))
    np.testing.assert_allclose(E, ref, rtol=1e-12, atol=1e-14)
    # the longest trajectory has length 12: nothing starts at s with s + k > 12
    assert np.isnan(E[3, 9:]).all() and np.isfinite(E[3, :9]).all() and np.isfinite(E[0]).all()
    assert (E[:, :5] > 0).all()      # the model is wrong: nonzero errors, growing with k on average
    assert np.nanmean(E[3]) > np.nanmean(E[0])


def test_kstep_grid_exact_model_is_zero():
    data = _linear_data()
    model = known(lambda p, x, u: p[0] @ x + p[1] @ u, None)
    E = np.asarray(kstep_rmse_grid(model, (jnp.asarray(A_TRUE), jnp.asarray(B_TRUE)), data, 3))
    np.testing.assert_allclose(E[np.isfinite(E)], 0.0, atol=1e-12)


def test_kstep_grid_arx_equals_stepwise_loop():
    """A non-Markov model (ARX window): the grid equals the model's own functions called one step at a time."""
    data, K = _linear_data(noise=0.05), 3
    m = arx(history=2)
    p = m.fit(data, jax.random.key(0))

    def predict(i, s, k):
        z = m.init(p, jnp.asarray(data.x[i, 0]))
        for t in range(s):
            z = m.update(p, z, jnp.asarray(data.u[i, t]), jnp.asarray(data.x[i, t + 1]))
        for j in range(k):
            z = m.step(p, z, jnp.asarray(data.u[i, s + j]))
        return np.asarray(m.observe(p, z))

    E = np.asarray(kstep_rmse_grid(m, p, data, K))
    ref = _reference_grid(predict, data, K)
    np.testing.assert_array_equal(np.isnan(E), np.isnan(ref))
    np.testing.assert_allclose(E, ref, rtol=1e-9, atol=1e-12)
    assert np.nanmin(E) > 1e-3     # noisy data: the fitted ARX predicts with error
