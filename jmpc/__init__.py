"""jmpc: JAX-native automatic synthesis of data-driven model predictive controllers.

Everything is imported lazily, and importing jmpc changes no global JAX/XLA state (the command
line sets its process defaults itself: :mod:`jmpc.runtime`)::

    import jmpc
    bm = jmpc.benchmarks.get("cartpole")
    ds = bm.generate(jax.random.key(0), 500, 200)
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

_SUBMODULES = {"benchmarks", "sysid", "costs", "optim", "control", "tune", "sim", "data", "tasks", "types",
               "parallel", "runtime", "errors"}
_LAZY = {
    "JmpcError": ("jmpc.errors", "JmpcError"),
    "Controller": ("jmpc.types", "Controller"), "Metric": ("jmpc.types", "Metric"), "Plant": ("jmpc.types", "Plant"),
    "System": ("jmpc.types", "System"), "Task": ("jmpc.types", "Task"), "Component": ("jmpc.types", "Component"),
    "Dataset": ("jmpc.data", "Dataset"), "load_dataset": ("jmpc.data", "load_dataset"),
    "make_dataset": ("jmpc.data", "make_dataset"), "evaluate_in_env": ("jmpc.data", "evaluate_in_env"),
    "load_task": ("jmpc.tasks", "load_task"), "make_task": ("jmpc.tasks", "make_task"),
    "Rollout": ("jmpc.sim", "Rollout"), "closed_loop": ("jmpc.sim", "closed_loop"),
    "batched_closed_loop": ("jmpc.sim", "batched_closed_loop"),
    "AutoMPC": ("jmpc.tune", "AutoMPC"), "load_controller": ("jmpc.tune", "load_controller"),
    "mpc": ("jmpc.control", "mpc"),
}


def __getattr__(name):
    if name in _SUBMODULES:
        return importlib.import_module(f"jmpc.{name}")
    if name in _LAZY:
        mod, attr = _LAZY[name]
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module 'jmpc' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | _SUBMODULES | set(_LAZY))
