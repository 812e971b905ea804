"""System identification: ARX, Koopman, SINDy, GP, MLP models, ensembles and k-step metrics.

Each model module exports its ``COMPONENT`` (:class:`~jmpc.types.Component`: ConfigSpace of Table 4.1
names and ``build(config, system) -> Model``), which the tuner's catalog (:mod:`jmpc.tune`) collects.

Example::

    from jmpc.sysid import mlp, rollout_rmse
    m = mlp(numhiddenlayers=2); p = m.fit(train, key); rollout_rmse(m, p, test, k=20)
"""
from jmpc.sysid.base import Model, ModelTraits, known, linearize, markov_model, rollout
from jmpc.sysid.arx import arx
from jmpc.sysid.ensemble import ensemble_step, fit_ensemble, member
from jmpc.sysid.gp import gp
from jmpc.sysid.koopman import koopman
from jmpc.sysid.metrics import horizon_steps, one_step_rmse, rollout_rmse
from jmpc.sysid.mlp import mlp
from jmpc.sysid.sindy import sindy

MODELS = ("arx", "koopman", "sindy", "gp", "mlp")

__all__ = ["Model", "ModelTraits", "known", "linearize", "markov_model", "rollout", "arx", "koopman",
           "sindy", "gp", "mlp", "fit_ensemble", "ensemble_step", "member", "rollout_rmse",
           "one_step_rmse", "horizon_steps", "MODELS"]
