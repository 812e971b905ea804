"""Automatic MPC tuning with SMAC3 (thesis ch. 4 and 6): joint configuration space, surrogate
(ensemble) scoring in one vmapped closed-loop call, isolated/parallel trial evaluation, resumable
history, saved controllers and plots.

Example::

    import jmpc
    bm = jmpc.benchmarks.get("cartpole")
    data = bm.generate(jax.random.key(0), 200, 200)
    res = jmpc.AutoMPC(bm.system, bm.task, data, models=["mlp"], objectives=["quad"],
                       optimizers=["ilqr"], plant=bm.plant, out="runs/cp").tune(50)
    ctrl = jmpc.load_controller("runs/cp")
"""
from jmpc.tune._evaluate import (Evaluator, ProblemSpec, TrialResult, aggregate, fit_surrogates, kstep_rmse,
                                 shaped_distance, structure_key)
from jmpc.tune._space import compatible, config_space, split_config
from jmpc.tune._store import LoadedController, load_controller, load_pytree, save_pytree
from jmpc.tune._tuner import AutoMPC, TuneResult

__all__ = [
    "AutoMPC", "TuneResult", "config_space", "compatible", "split_config", "load_controller",
    "LoadedController", "save_pytree", "load_pytree", "aggregate", "shaped_distance", "kstep_rmse",
    "fit_surrogates", "Evaluator", "ProblemSpec", "TrialResult", "structure_key",
]
