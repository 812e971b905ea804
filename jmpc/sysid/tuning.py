"""Tune one SysID model's hyperparameters with SMAC3 on validation k-step RMSE (thesis 5.2).

The dataset is split by trajectory 70/15/15 (train/validation/test). Each SMAC trial builds the
model from its configuration (``Component.build``), fits it on train and scores the 1 s
open-loop RMSE on validation; a fit that raises or gives a non-finite score costs
``crash_cost``. The best configuration is refitted on train + validation and scored on test.
"""
from __future__ import annotations

import math
import tempfile
import time
import warnings
from typing import Any, NamedTuple

import jax
import numpy as np

from jmpc import components
from jmpc._smac import ask
from jmpc.data import Dataset
from jmpc.sysid.metrics import horizon_steps, one_step_rmse, rollout_rmse
from jmpc.types import System


class TuneResult(NamedTuple):
    config: dict            # best configuration (active hyperparameters)
    val_rmse: float         # its validation k-step RMSE
    test_rmse: float        # k-step RMSE on test of the model refitted on train + validation
    test_rmse_1step: float  # 1-step RMSE on test of that model
    fit_seconds: float      # wall time of the refit
    history: list           # [(config dict, cost)] in trial order
    params: Any             # params of the refitted model


def evaluate_config(name: str, config: dict, system: System, train: Dataset, val: Dataset, key,
                    k: int, component=None) -> float:
    """Validation k-step RMSE of ``config``; raises on failure (the caller decides the cost)."""
    comp = component or components.get("model", name)
    model = comp.build(config, system)
    params = model.fit(train, key)
    return float(rollout_rmse(model, params, val, k))


def tune_model(name: str, dataset: Dataset, system: System, iters: int, seed: int,
               crash_cost: float = 1e3, component=None, initial_design: int | None = None) -> TuneResult:
    """SMAC3 HPO-facade search over ``name``'s config space (``iters`` trials, ``seed``).

    Args:
      name: registered model component ("arx", "koopman", "sindy", "gp", "mlp").
      dataset: all trajectories; split 70/15/15 by trajectory with key ``seed``.
      iters: number of SMAC trials; fewer if the space is exhausted (ARX); 0: default config only.
      crash_cost: cost of a failing or non-finite trial (finite: SMAC's forest needs it).
      component: optional Component overriding the registry (e.g. a smaller training budget).
    Returns:
      :class:`TuneResult`.
    Example:
      >>> r = tune_model("arx", ds, bm.system, iters=10, seed=0); r.test_rmse
    """
    from ConfigSpace import Configuration
    from smac import HyperparameterOptimizationFacade as HPO, Scenario

    comp = component or components.get("model", name)
    key = jax.random.key(seed)
    k_split, k_fit = jax.random.split(key)
    train, val, test = dataset.split((0.7, 0.15, 0.15), k_split)
    k = horizon_steps(system.dt)
    space = comp.space(system)
    history = []
    best = (math.inf, None)
    n_space = _space_size(space)
    n_trials = min(int(iters), n_space) if n_space else int(iters)
    n_trials = max(n_trials, 1)

    if len(space) == 0 or iters <= 0:  # nothing to tune: the default configuration
        c = dict(space.get_default_configuration()) if len(space) else {}
        cost = _safe_cost(name, c, system, train, val, k_fit, k, comp, crash_cost)
        history.append((c, cost))
        best = (cost, c)
    else:
        with tempfile.TemporaryDirectory() as out, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scenario = Scenario(space, deterministic=True, n_trials=n_trials, seed=int(seed),
                                output_directory=out, crash_cost=float(crash_cost))
            init = HPO.get_initial_design(scenario, n_configs=initial_design or min(5, n_trials))
            smac = HPO(scenario, lambda config, seed=0: 0.0, initial_design=init, overwrite=True,
                       logging_level=40)
            from smac.runhistory.dataclasses import TrialValue
            cache: dict = {}  # SMAC may propose a configuration again in small spaces
            for _ in range(n_trials):
                info = ask(smac)
                c = dict(info.config)
                sig = tuple(sorted(c.items()))
                if sig not in cache:
                    cache[sig] = _safe_cost(name, c, system, train, val, k_fit, k, comp, crash_cost)
                cost = cache[sig]
                smac.tell(info, TrialValue(cost=cost))
                history.append((c, cost))
                if cost < best[0]:
                    best = (cost, c)
    cost, cfg = best
    if cfg is None or cost >= crash_cost:
        cfg = dict(space.get_default_configuration()) if len(space) else {}
    model = comp.build(cfg, system)
    full = Dataset(np.concatenate([train.x, val.x]), np.concatenate([train.u, val.u]),
                   np.concatenate([train.lengths, val.lengths]))
    t0 = time.perf_counter()
    params = jax.block_until_ready(model.fit(full, k_fit))
    fit_s = time.perf_counter() - t0
    test_k = float(rollout_rmse(model, params, test, k))
    test_1 = float(one_step_rmse(model, params, test))
    return TuneResult(cfg, float(cost), test_k, test_1, fit_s, history, params)


def _safe_cost(name, config, system, train, val, key, k, comp, crash_cost) -> float:
    try:
        r = evaluate_config(name, config, system, train, val, key, k, comp)
    except Exception:  # a failing fit costs this configuration, never the run
        return float(crash_cost)
    return float(min(r, crash_cost)) if np.isfinite(r) else float(crash_cost)


def _space_size(space) -> int | None:
    """Number of configurations of an all-integer/categorical space without conditions, else None."""
    from ConfigSpace import CategoricalHyperparameter, UniformIntegerHyperparameter
    size = 1
    for hp in space.values():
        if isinstance(hp, UniformIntegerHyperparameter):
            size *= hp.upper - hp.lower + 1
        elif isinstance(hp, CategoricalHyperparameter):
            size *= len(hp.choices)
        else:
            return None
    return size if not space.conditions else None
