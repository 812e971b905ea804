"""Registry of tunable components: SysID models, objectives (task transformers), optimizers.

Each component declares its own ConfigSpace next to its factory (hyperparameter names equal the
factory's keyword arguments, Table 4.1 names) and a ``build`` that maps a configuration to
(static structure, traced numbers). The tuner assembles the joint space from this registry and
forbids incompatible pairs from ``traits`` (models, objectives) and ``requirements`` (optimizers).

Contracts of ``build`` by kind (``config`` holds only this component's active hyperparameters):

- ``"model"``:     ``build(config, system) -> Model``. Configs that share static structure
  must return functions that are the *same objects* (memoize inner builders), so jit caches hit.
- ``"objective"``: ``build(config, system) -> TaskTransformer``; ``transformer.cost`` is the
  static :class:`~jmpc.costs.base.Cost`, ``transformer.params(task, stats) -> p`` the traced
  parameters for one task (thesis 6.2), ``stats`` = ``Dataset.statistics()``.
- ``"optimizer"``: ``build(config, system) -> (Solver, solver_params)``; integers that fix
  shapes (horizon, numtrajs) are static, floats (noisemagn, costscale) are traced.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

from jmpc.errors import JmpcError

KINDS = ("model", "objective", "optimizer")


class Component(NamedTuple):
    kind: str
    name: str
    space: Callable[[Any], Any]     # space(system) -> ConfigSpace.ConfigurationSpace
    build: Callable[..., Any]
    meta: Any = None                # ModelTraits | CostTraits | Requirements


_REGISTRY: dict[str, dict[str, Component]] = {k: {} for k in KINDS}


def register(component: Component) -> Component:
    if component.kind not in KINDS:
        raise ValueError(f"unknown component kind {component.kind!r}")
    _REGISTRY[component.kind][component.name] = component
    return component


def _load_builtin():
    import jmpc.costs  # noqa: F401  (registers objectives)
    import jmpc.optim  # noqa: F401  (registers optimizers)
    import jmpc.sysid  # noqa: F401  (registers models)


def names(kind: str) -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY[kind])


def get(kind: str, name: str) -> Component:
    _load_builtin()
    if name not in _REGISTRY[kind]:
        raise JmpcError(f"unknown {kind} {name!r}; choose from {', '.join(sorted(_REGISTRY[kind]))}")
    return _REGISTRY[kind][name]
