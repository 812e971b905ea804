"""Helpers shared by the SysID models: transition arrays from a (possibly traced) Dataset."""
from __future__ import annotations

import jax.numpy as jnp

from jmpc import _linalg as _la


def transitions(dataset):
    """All padded transitions with a validity weight, jittable.

    Returns:
      X (N*T, n), U (N*T, m), Xn (N*T, n), w (N*T,) with w = 1 on valid transitions else 0.
    """
    x, u, lengths = jnp.asarray(dataset.x), jnp.asarray(dataset.u), jnp.asarray(dataset.lengths)
    N, T, m = u.shape
    n = x.shape[-1]
    w = (jnp.arange(T)[None, :] < lengths[:, None]).astype(x.dtype)
    return (x[:, :-1].reshape(N * T, n), u.reshape(N * T, m).astype(x.dtype),
            x[:, 1:].reshape(N * T, n), w.reshape(N * T))


def weighted_lstsq(F, Y, w):
    """argmin_W sum_i w_i ||F_i W - Y_i||^2 for 0/1 weights; (p, k), minimum-norm where F is rank deficient.

    By :func:`jmpc._linalg.lstsq` (normal equations of the column-equilibrated rows, Jacobi
    eigendecomposition, truncated like an SVD), not ``jnp.linalg.lstsq``: fits are vmapped over
    bootstrap keys and sharded over host devices, and jaxlib 0.10's batched LAPACK kernels
    (``gesdd``) can deadlock the CPU thread pool there. Zero columns (ARX's padded orders) get
    zero coefficients.
    """
    sw = w[:, None]
    return _la.lstsq(F * sw, Y * sw)
