"""jmpc: JAX-native automatic synthesis of data-driven model predictive controllers.

Public API (lazily imported)::

    import jmpc
    bm = jmpc.benchmarks.get("cartpole")
    ds = bm.generate(jax.random.key(0), 500, 200)
"""
from __future__ import annotations

import importlib

from jmpc import _host

_host.use_host_devices("auto" if _host._is_command_line() else "1")   # before JAX starts
_host.use_compile_cache(default_on=_host._is_command_line())
_host.use_xla_defaults(default_on=_host._is_command_line())

from jmpc.errors import JmpcError
from jmpc.types import Controller, Metric, Plant, System, Task
from jmpc.data import Dataset, load_dataset, make_dataset
from jmpc.tasks import load_task, make_task
from jmpc.sim import Rollout, batched_closed_loop, closed_loop

__version__ = "0.1.0"

_SUBMODULES = {"benchmarks", "sysid", "costs", "optim", "control", "tune", "sim", "data", "tasks"}
_LAZY = {
    "AutoMPC": ("jmpc.tune", "AutoMPC"),
    "load_controller": ("jmpc.tune", "load_controller"),
    "mpc": ("jmpc.control", "mpc"),
}


def __getattr__(name):
    if name in _SUBMODULES:
        return importlib.import_module(f"jmpc.{name}")
    if name in _LAZY:
        mod, attr = _LAZY[name]
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module 'jmpc' has no attribute {name!r}")
