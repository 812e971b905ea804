"""The component catalog: every tunable model, objective and optimizer by kind and name.

Component modules (``jmpc.sysid.mlp``, ``jmpc.costs.objectives``, ``jmpc.optim.ilqr``, ...) export a
:class:`~jmpc.types.Component` and import nothing above them; this catalog collects the built-in
ones and the user's (:func:`register`). Nothing below :mod:`jmpc.tune` imports it.

Example::

    from jmpc import tune
    tune.names("optimizer")                  # ['dt', 'ilqr', 'lqr', 'mppi', 'qp']
    tune.register(my_component)              # a user model / objective / optimizer
"""
from __future__ import annotations

import importlib

from jmpc.errors import JmpcError
from jmpc.types import Component

KINDS = ("model", "objective", "optimizer")

#: modules whose ``COMPONENT`` (or ``COMPONENTS``) are built in
BUILTIN = ("jmpc.sysid.arx", "jmpc.sysid.koopman", "jmpc.sysid.sindy", "jmpc.sysid.gp", "jmpc.sysid.mlp",
           "jmpc.costs.objectives",
           "jmpc.optim.lqr", "jmpc.optim.ilqr", "jmpc.optim.mppi", "jmpc.optim.transcription", "jmpc.optim.qp")

_USER: dict[str, dict[str, Component]] = {k: {} for k in KINDS}
_BUILTIN: dict[str, dict[str, Component]] | None = None


def _builtin() -> dict[str, dict[str, Component]]:
    global _BUILTIN
    if _BUILTIN is None:
        table: dict[str, dict[str, Component]] = {k: {} for k in KINDS}
        for mod in BUILTIN:
            m = importlib.import_module(mod)
            for c in getattr(m, "COMPONENTS", None) or (m.COMPONENT,):
                table[c.kind][c.name] = c
        _BUILTIN = table
    return _BUILTIN


def register(component: Component) -> Component:
    """Add (or replace) a user component; returns it. Worker processes re-register it by importing
    the module that calls this (``AutoMPC(..., execution=Execution(imports=[...]))``)."""
    if component.kind not in KINDS:
        raise JmpcError(f"unknown component kind {component.kind!r}; use one of {', '.join(KINDS)}")
    _USER[component.kind][component.name] = component
    return component


def _table(kind: str) -> dict[str, Component]:
    if kind not in KINDS:
        raise JmpcError(f"unknown component kind {kind!r}; use one of {', '.join(KINDS)}")
    return {**_builtin()[kind], **_USER[kind]}


def names(kind: str) -> list[str]:
    """Names of every ``kind`` component, sorted."""
    return sorted(_table(kind))


def get(kind: str, name: str) -> Component:
    """The ``kind`` component called ``name``; a one-line :class:`JmpcError` names the choices."""
    table = _table(kind)
    if name not in table:
        raise JmpcError(f"unknown {kind} {name!r}; choose from {', '.join(sorted(table))}")
    return table[name]
