"""Benchmark plants, tasks and data generators, and a registry by name.

Example::

    bm = jmpc.benchmarks.get("cartpole")
    ds = bm.generate(jax.random.key(0), 500, 200)
    x1 = bm.plant.step(bm.plant.params, x0, u0)
"""
from __future__ import annotations

from typing import Callable

from jmpc.errors import JmpcError
from jmpc.benchmarks._base import Benchmark


def _pendulum():
    from jmpc.benchmarks import pendulum as p
    return Benchmark("pendulum", p.SYSTEM, p.PLANT, p.TASK, (p.TASK,), p.generate, p.CONTROL_DEFAULTS)


def _cartpole():
    from jmpc.benchmarks import cartpole as c
    return Benchmark("cartpole", c.SYSTEM, c.PLANT, c.TASK, (c.TASK,), c.generate, c.CONTROL_DEFAULTS)


def _cartpole_multitask():
    from jmpc.benchmarks import cartpole as c
    tasks = c.multitask_tasks()
    return Benchmark("cartpole-multitask", c.SYSTEM, c.PLANT, tasks[2], tasks, c.generate, c.MULTITASK_DEFAULTS)


def _torque_pendulum():
    from jmpc.benchmarks import torque_pendulum as t
    return Benchmark("pendulum-torque", t.SYSTEM, t.PLANT, t.TASK, (t.TASK,), t.generate, t.CONTROL_DEFAULTS)


def _halfcheetah():
    from jmpc.benchmarks import halfcheetah as h
    return h.benchmark()


def _needle():
    from jmpc.benchmarks import needle as nd
    return nd.benchmark()


def _softarm():
    from jmpc.benchmarks import softarm as s
    return s.benchmark()


_REGISTRY: dict[str, Callable[[], Benchmark]] = {
    "pendulum": _pendulum,
    "cartpole": _cartpole,
    "cartpole-multitask": _cartpole_multitask,
    "halfcheetah": _halfcheetah,
    "pendulum-torque": _torque_pendulum,
    "needle": _needle,
    "softarm": _softarm,
}


def names() -> list[str]:
    """Registered benchmark names."""
    return sorted(_REGISTRY)


def register(name: str, factory: Callable[[], Benchmark]) -> None:
    """Register a user benchmark factory under ``name``."""
    _REGISTRY[name] = factory


def get(name: str) -> Benchmark:
    """The benchmark called ``name`` (see :func:`names`), or ``"brax:ENV"`` for any ``brax.envs``
    environment on the MJX backend (:mod:`jmpc.benchmarks.brax_env`; imports brax only then)."""
    if name.startswith("brax:") and name not in _REGISTRY:
        from jmpc.benchmarks import brax_env
        return brax_env.benchmark(name[len("brax:"):])
    if name not in _REGISTRY:
        raise JmpcError(f"unknown benchmark {name!r}; choose from {', '.join(names())} or brax:ENV")
    return _REGISTRY[name]()
