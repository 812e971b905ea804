"""Prediction-error metrics of SysID models on held-out trajectories (thesis 5.2).

k-step open-loop RMSE. For every held-out trajectory i and every window start s in
{0, stride, 2 stride, ...} with s + k <= length_i, the model state at s is obtained by
*filtering the true data*: z_0 = init(x_0), z_{t+1} = update(z_t, u_t, x_{t+1}) for t < s
(Markov models: z_s = x_s; ARX: the true window of up to k past states/controls; Koopman:
psi(x_s)). From z_s the model runs open loop under the true controls u_s..u_{s+k-1}. The RMSE is

    sqrt( sum_{valid windows} sum_{j=1..k} sum_{d=1..n} (xhat_{s+j,d} - x_{s+j,d})^2 / (#windows k n) ),

i.e. over all state dims, all k steps and all valid windows of all trajectories (unnormalised
state units). ``one_step_rmse`` is the case k = 1, stride = 1 (every valid transition).
Everything is one jitted, vmapped function (trajectories x windows).
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from jmpc.data import Dataset
from jmpc.sysid.base import Model


def horizon_steps(dt: float, seconds: float = 1.0) -> int:
    """k = round(seconds / dt) (20 for 1 s at dt = 0.05)."""
    return max(1, int(round(seconds / dt)))


@partial(jax.jit, static_argnames=("fns", "k", "stride"))
def _sq_errors(fns, params, x, u, lengths, k: int, stride: int):
    # fns = (init, step, observe, update): the static key is the functions only, so configs with
    # equal structure (identical function objects) share one compilation
    model = Model("", None, *fns, None)
    T = u.shape[1]
    starts = jnp.arange(0, max(T - k, 0) + 1, stride)

    def traj(xi, ui, Li):
        z0 = model.init(params, xi[0])

        def filt(z, t):
            return model.update(params, z, ui[t], xi[t + 1]), z

        _, zs = jax.lax.scan(filt, z0, jnp.arange(T))  # zs[t] = state at t (t < T)

        def window(s):
            zs_s = jax.tree.map(lambda a: a[s], zs)
            us = jax.lax.dynamic_slice_in_dim(ui, s, k)
            xt = jax.lax.dynamic_slice_in_dim(xi, s + 1, k)

            def body(z, uu):
                zn = model.step(params, z, uu)
                return zn, model.observe(params, zn)

            _, xh = jax.lax.scan(body, zs_s, us)
            err = jnp.where(jnp.isfinite(xh), xh - xt, jnp.inf)
            return (err ** 2).sum(), (s + k <= Li)

        return jax.vmap(window)(starts)

    se, valid = jax.vmap(traj)(x, u, lengths)
    se = jnp.where(valid, se, 0.0)
    return se.sum(), valid.sum()


def rollout_rmse(model: Model, params, dataset: Dataset, k: int, stride: int | None = None):
    """k-step open-loop RMSE (module docstring); ``stride`` defaults to k (disjoint windows).

    Returns a scalar (inf if the prediction diverges, nan if no window fits).
    """
    if k > dataset.horizon:
        k = dataset.horizon
    x = jnp.asarray(dataset.x)
    se, cnt = _sq_errors((model.init, model.step, model.observe, model.update), params, x, jnp.asarray(dataset.u, x.dtype), jnp.asarray(dataset.lengths),
                         int(k), int(stride or k))
    return jnp.sqrt(se / (cnt * k * dataset.n))


def one_step_rmse(model: Model, params, dataset: Dataset):
    """1-step RMSE over every valid transition (model state filtered from true data)."""
    return rollout_rmse(model, params, dataset, 1, 1)


@partial(jax.jit, static_argnames=("fns", "horizon"))
def _grid_errors(fns, params, x, u, lengths, horizon: int):
    # (K, T) sums of squared errors of the k-step-ahead prediction from start s, and the
    # number of trajectories with s + k <= length; fns as in _sq_errors
    model = Model("", None, *fns, None)
    N, T = u.shape[0], u.shape[1]
    K = horizon
    # pad so that every window slice stays in bounds; padded steps are masked out below
    up = jnp.concatenate([u, jnp.zeros((N, K, u.shape[2]), u.dtype)], axis=1)
    xp = jnp.concatenate([x, jnp.repeat(x[:, -1:], K, axis=1)], axis=1)

    def traj(xi, ui, upi, Li):
        z0 = model.init(params, xi[0])

        def filt(z, t):
            return model.update(params, z, ui[t], xi[t + 1]), z

        _, zs = jax.lax.scan(filt, z0, jnp.arange(T))   # zs[s] = model state filtered up to s

        def window(s):
            us = jax.lax.dynamic_slice_in_dim(upi, s, K)
            xt = jax.lax.dynamic_slice_in_dim(xi, s + 1, K)

            def body(z, uu):
                zn = model.step(params, z, uu)
                return zn, model.observe(params, zn)

            _, xh = jax.lax.scan(body, jax.tree.map(lambda a: a[s], zs), us)   # (K, n)
            err = jnp.where(jnp.isfinite(xh), xh - xt, jnp.inf)
            valid = s + jnp.arange(1, K + 1) <= Li                                # (K,)
            return jnp.where(valid, (err ** 2).sum(-1), 0.0), valid

        return jax.vmap(window)(jnp.arange(T))                                   # (T, K) each

    se, valid = jax.vmap(traj)(xp, u, up, lengths)                                # (N, T, K)
    return se.sum(0).T, valid.sum(0).T


def kstep_rmse_grid(model: Model, params, dataset: Dataset, horizon: int):
    """RMSE of the k-step-ahead open-loop prediction from every start step (thesis Fig. 3.5).

    For start s (0 <= s < T) and horizon k (1 <= k <= K) the model state z_s is filtered from the
    true data (module docstring) and the model runs open loop under the true controls
    u_s .. u_{s+k-1}; the cell is

        E[k-1, s] = sqrt( sum_{i: s+k <= L_i} sum_d (xhat^{(s)}_{s+k,d} - x_{i,s+k,d})^2 / (#{i: s+k <= L_i} n) ),

    the error of the k-th predicted state alone (not averaged over steps 1..k), over every
    trajectory long enough and every state dimension (unnormalised state units). One jitted
    function, vmapped over trajectories and start steps.

    Args:
      model, params: a SysID model and its fitted parameters.
      dataset: held-out trajectories, x (N, T+1, n), u (N, T, m), lengths (N,).
      horizon: K, the longest prediction horizon (rows of the grid).
    Returns:
      (K, T) array: row k-1 is the k-step horizon, column s the start step; NaN where no
      trajectory has s + k <= its length, inf where the prediction diverged.
    Example::

        E = kstep_rmse_grid(m, p, test, horizon_steps(system.dt))   # (20, T)
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    x = jnp.asarray(dataset.x)
    se, cnt = _grid_errors((model.init, model.step, model.observe, model.update), params, x,
                           jnp.asarray(dataset.u, x.dtype), jnp.asarray(dataset.lengths), int(horizon))
    return jnp.where(cnt > 0, jnp.sqrt(se / (jnp.maximum(cnt, 1) * dataset.n)), jnp.nan)
