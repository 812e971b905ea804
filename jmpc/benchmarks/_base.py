"""The :class:`Benchmark` record (its own module, so benchmark modules need not import the registry)."""
from __future__ import annotations

from typing import Callable, NamedTuple

from jmpc.types import Plant, System, Task


class Benchmark(NamedTuple):
    """A benchmark: system, true plant, its task (and multi-task set), and data generator.

    ``generate(key, num_trajectories, length) -> Dataset`` draws random-control data;
    ``defaults``: hand-set tuner configuration values (flat names, e.g. ``"quad:qdiagvals1"``,
    ``"mppi:numtrajs"``) that ``jmpc control`` uses instead of the ConfigSpace defaults.
    """

    name: str
    system: System
    plant: Plant
    task: Task
    tasks: tuple
    generate: Callable
    defaults: dict = {}
    imports: tuple = ()
    objectives: tuple = ()
