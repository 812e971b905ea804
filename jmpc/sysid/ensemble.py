"""Bootstrap ensembles of one SysID model, stacked as one params pytree (thesis 6.1)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.data import Dataset, bootstrap_indices
from jmpc.sysid.base import Model
from jmpc.types import Params, PRNGKey


def fit_ensemble(model: Model, dataset: Dataset, key: PRNGKey, size: int) -> Params:
    """Fit ``size`` members on bootstrap resamples by trajectory; params with leading axis ``size``.

    Jittable fits are one ``jax.vmap`` over member keys (indices drawn and gathered inside),
    with the member axis split over all visible devices when there are several and the model's
    traits allow it (``shardable_fit``; :func:`jmpc.parallel.sharded_vmap`, identical members
    either way); others loop and stack. Member i uses ``jax.random.split(key, size)[i]`` split into
    (resample key, fit key), so both paths draw the same resamples.

    Example:
      >>> ps = fit_ensemble(mlp(), ds, key, 4); p1 = member(ps, 1)
    """
    N = dataset.num_trajectories
    keys = jax.random.split(key, int(size))
    if model.traits.jittable_fit:
        one = member_fit(model, dataset)
        if model.traits.shardable_fit and jax.device_count() > 1:   # members split over the devices
            from jmpc.parallel import sharded_vmap
            return sharded_vmap(one)(keys)
        return jax.jit(jax.vmap(one))(keys)
    members = []
    for k in keys:
        kb, kf = jax.random.split(k)
        members.append(model.fit(dataset.take(np.asarray(bootstrap_indices(kb, N))), kf))
    return jax.tree.map(lambda *a: jnp.stack(a), *members)


def member_fit(model: Model, dataset: Dataset):
    """``fit(member_key) -> params`` of one bootstrap member (traceable; what :func:`fit_ensemble`
    vmaps): the key splits into (resample key, fit key) and the resample is drawn by trajectory."""
    N = dataset.num_trajectories
    x, u, L = jnp.asarray(dataset.x), jnp.asarray(dataset.u), jnp.asarray(dataset.lengths)

    def one(k):
        kb, kf = jax.random.split(k)
        idx = bootstrap_indices(kb, N)
        return model.fit(Dataset(x[idx], u[idx], L[idx]), kf)

    return one


def member(params: Params, i: int) -> Params:
    """Member ``i`` of stacked ensemble params."""
    return jax.tree.map(lambda a: a[i], params)


def ensemble_step(model: Model):
    """``step(stacked_params, z (N, ...), u (m,) or (N, m)) -> z (N, ...)`` over all members."""
    def step(params, z, u):
        u_axis = 0 if jnp.ndim(u) == 2 else None
        return jax.vmap(model.step, in_axes=(0, 0, u_axis))(params, z, u)
    return step
