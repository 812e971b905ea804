"""Task transformers (thesis 6.2) with their ConfigSpaces (Table 4.1), exported as components
(``COMPONENTS``) for the tuner's catalog.

A transformer maps (task, configuration) to an objective: the :class:`Cost` is static and shared
by all tasks and configurations of one structure; the weights, goal and data statistics are the
traced parameters ``transformer.params(task, stats)``.
"""
from __future__ import annotations

import functools
from typing import Any, Callable, Mapping

import jax.numpy as jnp
import numpy as np

from jmpc.costs.base import Cost, TaskTransformer, add
from jmpc.costs.gaussreg import gaussian_reg, gaussian_reg_params
from jmpc.costs.quadratic import quadratic, quadratic_params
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


def selected_quad_component(name: str, system, weighted: tuple, targets: Mapping | None = None,
                            R: float = 0.1, weight_range=WEIGHT_RANGE, gaussreg: bool = False) -> Component:
    """A quadratic objective over a few named state dims, with tunable weights and goal values.

    L = sum_t (x_t - g)^T Q (x_t - g) + u_t^T R u_t + (x_H - g)^T Q (x_H - g), where Q is zero
    except on ``weighted`` (tuned, log, ``weight_range``; hyperparameters ``w_<dim>``), R = ``R`` I
    (fixed), and g is the task's goal with each dim of ``targets`` replaced by a tuned value
    (hyperparameters ``target_<dim>``; ``targets = {dim: (low, high, default)}``). For systems whose
    state is large and whose task cares about a few dims (the thesis's half-cheetah objective, 5.4:
    vertical position, forward velocity and the front leg's angles, plus a target velocity).
    With ``gaussreg``, the Gaussian data regularisation (eq. 4.8) is added, with tuned
    ``stateregweight`` and ``controlregweight`` (log, ``REG_RANGE``), as ``quad+gaussreg`` adds it
    to ``quad``.

    Args:
      name: component name.
      system: the :class:`~jmpc.types.System` whose ``state_names`` name the dims.
      weighted: names of the weighted state dims.
      targets: names of the dims whose goal value is tuned, with their range and default.
      R: the control weight (every control).
      gaussreg: add the Gaussian data regularisation (its params need ``Dataset.statistics()``).
    Example::

        comp = selected_quad_component("cheetah", SYSTEM, ("q_rootz", "v_rootx"),
                                       {"v_rootx": (0.0, 10.0, 2.0)})
        jmpc.tune.register(comp)
    """
    import ConfigSpace as CS

    names_ = tuple(system.state_names)
    targets = dict(targets or {})
    for d in (*weighted, *targets):
        if d not in names_:
            raise JmpcError(f"objective {name!r}: unknown state dim {d!r}; the system's are {', '.join(names_)}")
    iw = np.array([names_.index(d) for d in weighted], dtype=int)
    it = np.array([names_.index(d) for d in targets], dtype=int)

    def space(sys_):
        if tuple(sys_.state_names) != names_:
            raise JmpcError(f"objective {name!r} is defined for the state ({', '.join(names_)})")
        cs = CS.ConfigurationSpace()
        cs.add([CS.Float(f"w_{d}", weight_range, default=1.0, log=True) for d in weighted])
        cs.add([CS.Float(f"target_{d}", (float(lo), float(hi)), default=float(dflt))
                for d, (lo, hi, dflt) in targets.items()])
        if gaussreg:
            cs.add([CS.Float("stateregweight", REG_RANGE, default=1e-2, log=True),
                    CS.Float("controlregweight", REG_RANGE, default=1e-2, log=True)])
        return cs

    cost = add(quadratic(name), gaussian_reg()) if gaussreg else quadratic(name)

    def build(config, sys_):
        try:
            w = np.array([float(config[f"w_{d}"]) for d in weighted])
            g = np.array([float(config[f"target_{d}"]) for d in targets])
            reg = (float(config["stateregweight"]), float(config["controlregweight"])) if gaussreg else None
        except KeyError as e:
            raise JmpcError(f"objective configuration is missing {e.args[0]!r}") from None
        Q = np.zeros(system.n)
        Q[iw] = w
        Rv = np.full(system.m, float(R))

        def params(task, stats=None):
            goal = np.array(task.goal, dtype=float)
            goal[it] = g
            p = quadratic_params(Q, Q, Rv, goal, key=name)
            if reg is None:
                return p
            if stats is None:
                raise JmpcError(f"the {name} objective needs dataset statistics (Dataset.statistics())")
            return {**p, **gaussian_reg_params(stats, *reg)}

        return TaskTransformer(cost, params)

    return Component("objective", name, space, build, cost.traits,
                     applies=lambda sys_: tuple(sys_.state_names) == names_)


QUAD = Component("objective", "quad", quad_space, _build_quad, quadratic().traits,
                 program_as=("gaussreg_max", "quad+gaussreg"))
QUAD_GAUSSREG = Component("objective", "quad+gaussreg", quad_gaussreg_space, _build_quad_gaussreg,
                          _quad_gaussreg_cost().traits)
COMPONENTS = (QUAD, QUAD_GAUSSREG)
