"""Task transformers (thesis 6.2) with their ConfigSpaces (Table 4.1), exported as components
(``COMPONENTS``) for the tuner's catalog.

A transformer maps (task, configuration) to an objective: the :class:`Cost` is static and shared
by all tasks and configurations of one structure; the weights, goal and data statistics are the
traced parameters ``transformer.params(task, stats)``.
"""
from __future__ import annotations

import functools
from typing import Any, Callable

import jax.numpy as jnp
import numpy as np

from jmpc.costs.base import Cost, TaskTransformer, add
from jmpc.costs.gaussreg import gaussian_reg, gaussian_reg_params
from jmpc.costs.quadratic import quadratic
from jmpc.errors import JmpcError
from jmpc.types import Component

WEIGHT_RANGE = (1e-3, 1e4)
REG_RANGE = (1e-4, 1e2)


def _weights_space(system):
    import ConfigSpace as CS

    cs = CS.ConfigurationSpace()
    for prefix, k in (("qdiagvals", system.n), ("fdiagvals", system.n), ("rdiagvals", system.m)):
        cs.add([CS.Float(f"{prefix}{i + 1}", WEIGHT_RANGE, default=1.0, log=True) for i in range(k)])
    return cs


def quad_space(system):
    """ConfigSpace of the quadratic objective: qdiagvals1..n, fdiagvals1..n, rdiagvals1..m (log),
    and ``gaussreg_max`` (a Constant, 0 = off; auto mode declares 1): build the program of
    ``quad+gaussreg`` with both regularisation weights 0, the same objective, so the two classes
    share one compiled program."""
    import ConfigSpace as CS

    cs = _weights_space(system)
    cs.add(CS.Constant("gaussreg_max", 0))
    return cs


def quad_gaussreg_space(system):
    """The quadratic weights plus stateregweight, controlregweight (log)."""
    import ConfigSpace as CS

    cs = _weights_space(system)
    cs.add([CS.Float("stateregweight", REG_RANGE, default=1e-2, log=True),
            CS.Float("controlregweight", REG_RANGE, default=1e-2, log=True)])
    return cs


def _diag(config, prefix, k):
    try:
        return np.array([float(config[f"{prefix}{i + 1}"]) for i in range(k)])
    except KeyError as e:
        raise JmpcError(f"objective configuration is missing {e.args[0]!r}") from None


def quad_transformer(Q, F, R) -> TaskTransformer:
    """The quadratic task transformer: L_{tau,h} = eq. 4.6 with x_goal = ``task.goal``.

    Args:
      Q, F: (n,) state and terminal weights; R: (m,) control weights.
    Returns:
      TaskTransformer whose ``params(task, stats=None)`` is ``{"goal", "quad": {Q, F, R}}``.
    Example::

        tt = quad_transformer([10, 1, 1, 1], [10, 1, 10, 1], [0.01])
        ps = stack_params([tt.params(t, None) for t in bm.tasks])   # vmap over tasks
    """
    Q, F, R = (np.asarray(a, float) for a in (Q, F, R))

    def params(task, stats=None):
        return {"goal": jnp.asarray(task.goal), "quad": {"Q": jnp.asarray(Q), "F": jnp.asarray(F), "R": jnp.asarray(R)}}

    return TaskTransformer(quadratic(), params)


@functools.lru_cache(maxsize=None)
def _quad_gaussreg_cost() -> Cost:
    return add(quadratic(), gaussian_reg())


def quad_gaussreg_transformer(Q, F, R, stateregweight, controlregweight) -> TaskTransformer:
    """Quadratic objective plus the Gaussian data regularisation (eq. 4.6 + 4.8).

    ``params(task, stats)`` needs ``stats = Dataset.statistics()``, unless both weights are 0
    (the quadratic objective in quad+gaussreg's program: the statistics are then unused).
    """
    quad = quad_transformer(Q, F, R)
    off = stateregweight == 0 and controlregweight == 0

    def params(task, stats=None):
        if stats is None and off:
            n, m = len(np.atleast_1d(Q)), len(np.atleast_1d(R))
            stats = (np.zeros(n), np.eye(n), np.zeros(m), np.eye(m))
        if stats is None:
            raise JmpcError("the quad+gaussreg objective needs dataset statistics (Dataset.statistics())")
        return {**quad.params(task), **gaussian_reg_params(stats, stateregweight, controlregweight)}

    return TaskTransformer(_quad_gaussreg_cost(), params)


def _build_quad(config, system):
    if config.get("gaussreg_max"):   # quad+gaussreg's program at weight 0 (one program for both classes)
        return quad_gaussreg_transformer(_diag(config, "qdiagvals", system.n), _diag(config, "fdiagvals", system.n),
                                         _diag(config, "rdiagvals", system.m), 0.0, 0.0)
    return quad_transformer(_diag(config, "qdiagvals", system.n), _diag(config, "fdiagvals", system.n),
                            _diag(config, "rdiagvals", system.m))


def _build_quad_gaussreg(config, system):
    try:
        wx, wu = float(config["stateregweight"]), float(config["controlregweight"])
    except KeyError as e:
        raise JmpcError(f"objective configuration is missing {e.args[0]!r}") from None
    return quad_gaussreg_transformer(_diag(config, "qdiagvals", system.n), _diag(config, "fdiagvals", system.n),
                                     _diag(config, "rdiagvals", system.m), wx, wu)


def quad_config(Q, F, R, name: str = "quad") -> dict:
    """Flat tuner configuration values (``"quad:qdiagvals1"``, ...) of the quadratic weights Q, F (n,), R (m,)."""
    out = {}
    for prefix, w in (("qdiagvals", Q), ("fdiagvals", F), ("rdiagvals", R)):
        out.update({f"{name}:{prefix}{i + 1}": float(v) for i, v in enumerate(w)})
    return out


def objective_component(name: str, cost: Cost, params: Callable[[Any, Any, Any], Any],
                        space: Callable[[Any], Any]) -> Component:
    """A user-defined objective with its own ConfigSpace, as a component (``jmpc.tune.register`` it).

    Args:
      name: component name.
      cost: the static :class:`Cost` (build it once; the same object serves every configuration).
      params: ``params(config, task, stats) -> p`` the traced parameters.
      space: ``space(system) -> ConfigSpace.ConfigurationSpace``.
    Example::

        jmpc.tune.register(objective_component("energy", my_cost, lambda c, task, s: {"w": jnp.asarray(c["w"])},
                                               my_space))
    """
    build = lambda config, system: TaskTransformer(cost, lambda task, stats=None: params(config, task, stats))
    return Component("objective", name, space, build, cost.traits)


QUAD = Component("objective", "quad", quad_space, _build_quad, quadratic().traits,
                 program_as=("gaussreg_max", "quad+gaussreg"))
QUAD_GAUSSREG = Component("objective", "quad+gaussreg", quad_gaussreg_space, _build_quad_gaussreg,
                          _quad_gaussreg_cost().traits)
COMPONENTS = (QUAD, QUAD_GAUSSREG)
