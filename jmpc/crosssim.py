"""Cross-simulation controller selection (thesis §3.5.2): score a controller against simulation
models fitted on bootstrap resamples of its training set, in place of a simulator.

Trial i (key_i = split(key, num_trials)[i], then (k_boot, k_x0, k_run) = split(key_i, 3)):

1. resample the N training trajectories with replacement (``bootstrap_indices(k_boot, N)``);
2. fit the simulation model on the resample (``sim_model.fit(resample, k_boot)``);
3. draw an initial configuration ``x0s[randint(k_x0, 0, S)]`` (e.g. first states of real data);
4. run the controller against the simulation model (:func:`jmpc.sim.closed_loop`) for ``steps``;
5. ``score(rollout) -> {name: ()}``.

All trials are one ``vmap`` (the simulation model's fit must be jittable: ARX, rigid, hybrids of
them). Any model class and any :class:`~jmpc.types.Controller` work.
"""
from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.data import Dataset, bootstrap_indices
from jmpc.errors import JmpcError
from jmpc.sim import Rollout, closed_loop
from jmpc.sysid.base import Model
from jmpc.types import Controller, PRNGKey


class CrossSimResult(NamedTuple):
    """Per-trial outcomes of :func:`cross_simulation`.

    metrics: {name: (num_trials,)} from ``score``.
    x0_index: (num_trials,) int, the initial configuration of each trial.
    boot: (num_trials, N) int, each trial's bootstrap indices.
    """

    metrics: dict
    x0_index: jax.Array
    boot: jax.Array


def cross_simulation(sim_model: Model, train: Dataset, controller: Controller, ctrl_params, x0s,
                     steps: int, key: PRNGKey, num_trials: int = 100,
                     score: Callable[[Rollout], dict] = None) -> CrossSimResult:
    """Cross-simulate ``controller`` (module docstring).

    Args:
      sim_model: the simulation model class (fitted once per trial).
      train: the planning model's training set (resampled by trajectory).
      controller, ctrl_params: the controller under test and its traced params.
      x0s: (S, n) initial configurations.
      steps: closed-loop length (static).
      key: PRNG key; the same key gives the same trials.
      num_trials: trials (static).
      score: ``score(rollout) -> {name: ()}``; default ``{"final_error": ||x_T - x_0||}``.
    Returns:
      :class:`CrossSimResult`.
    Example::

        res = cross_simulation(arx(4), train, needle_mpc(arx(4)), p, train.x[:, 0], 45, key, 100, needle_score)
    """
    if num_trials < 1:
        raise JmpcError(f"cross_simulation needs num_trials >= 1, got {num_trials}")
    x0s = jnp.asarray(x0s)
    if x0s.ndim != 2:
        raise JmpcError(f"cross_simulation x0s must be (S, n), got shape {tuple(x0s.shape)}")
    score = _default_score if score is None else score
    run = _trials(sim_model, controller, score, int(steps), int(num_trials))
    metrics, j, idx = run(jnp.asarray(train.x), jnp.asarray(train.u), jnp.asarray(train.lengths), ctrl_params, x0s, key)
    return CrossSimResult(metrics, j, idx)


def _default_score(ro):
    return {"final_error": jnp.linalg.norm(ro.xs[-1] - ro.xs[0])}


@functools.lru_cache(maxsize=64)
def _trials(sim_model, controller, score, steps, num_trials):
    """The jitted, vmapped trials: one program per (model, controller, score, steps, trials)."""

    def trial(X, U, lengths, ctrl_params, x0s, k):
        kb, kx, kr = jax.random.split(k, 3)
        idx = bootstrap_indices(kb, X.shape[0])
        sim_params = sim_model.fit(Dataset(X[idx], U[idx], lengths[idx]), kb)
        j = jax.random.randint(kx, (), 0, x0s.shape[0])
        ro = closed_loop(sim_model, sim_params, controller, ctrl_params, x0s[j], steps, kr)
        return score(ro), j, idx

    def run(X, U, lengths, ctrl_params, x0s, key):
        return jax.vmap(trial, in_axes=(None, None, None, None, None, 0))(X, U, lengths, ctrl_params, x0s,
                                                                         jax.random.split(key, num_trials))

    return jax.jit(run)


def mean_ci(values, level: float = 0.95) -> tuple[float, float, float]:
    """(mean, half-width of the ``level`` t-interval of the mean, sample std) of ``values``."""
    from scipy import stats

    v = np.asarray(values, float).reshape(-1)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return float(v.mean()) if v.size else float("nan"), float("nan"), float("nan")
    sd = float(v.std(ddof=1))
    half = float(stats.t.ppf(0.5 + level / 2, v.size - 1) * sd / np.sqrt(v.size))
    return float(v.mean()), half, sd
