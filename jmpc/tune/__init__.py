"""Automatic MPC tuning with SMAC3 (thesis ch. 4 and 6).

One configuration walks: SMAC (:mod:`._loop`) -> configuration -> controller (:mod:`._pipeline`)
-> :func:`jmpc.sim.batched_closed_loop` over surrogate members x tasks x initial states -> metric
-> aggregate (:mod:`._evaluate`) -> SMAC, in a worker process, in this process or on Dask
(:mod:`._backends`). Components come from the catalog (:mod:`._catalog`); the joint space from
:mod:`._space`; the facade :class:`AutoMPC` composes the modes from SMAC phases.

Example::

    import jmpc
    from jmpc.tune import AutoMPC, SearchSpace, Scoring
    bm = jmpc.benchmarks.get("cartpole")
    data = bm.generate(jax.random.key(0), 200, 200)
    res = AutoMPC(bm.system, bm.task, data, space=SearchSpace(models=["mlp"], objectives=["quad"],
                  optimizers=["ilqr"]), scoring=Scoring(ensemble=4), plant=bm.plant, out="runs/cp").tune(50)
    ctrl = jmpc.load_controller("runs/cp")
"""
from jmpc.tune._backends import Execution
from jmpc.tune._catalog import get, names, register
from jmpc.io import load_pytree, save_pytree
from jmpc.tasks import aggregate, shaped_distance
from jmpc.tune._evaluate import Evaluator, ProblemSpec, TrialResult, fit_surrogates
from jmpc.tune._pipeline import (KeySchedule, Pipeline, build_model, build_pipeline, default_config, key_schedule,
                                 structure_key)
from jmpc.tune._space import check_compatible, compatible, config_space, split_config
from jmpc.tune._store import LoadedController, load_controller
from jmpc.tune._refine import Refinement
from jmpc.tune._tuner import AutoMPC, Scoring, SearchSpace, TuneResult, tune_model

__all__ = [
    "AutoMPC", "SearchSpace", "Scoring", "Execution", "TuneResult", "tune_model", "register", "get", "names",
    "config_space", "compatible", "check_compatible", "split_config", "Pipeline", "build_pipeline", "build_model",
    "default_config", "structure_key", "KeySchedule", "key_schedule", "load_controller", "LoadedController",
    "save_pytree", "load_pytree", "aggregate", "shaped_distance", "fit_surrogates", "Evaluator", "ProblemSpec",
    "TrialResult", "Refinement",
]
