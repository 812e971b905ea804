"""Importing this module registers the half-cheetah objectives ``cheetah`` and ``cheetah+gaussreg``
(the same with the Gaussian data regularisation) with the tuner's catalog.

It lives in :mod:`jmpc.tune` because registering imports the tuner, which the benchmark layer
below it never does (``tests/test_import_graph.py``); the component itself is built by
:func:`jmpc.benchmarks.halfcheetah.objective_component`.

``jmpc tune --benchmark halfcheetah`` imports it (and its worker processes do), and uses ``cheetah``
as the objective when ``--objective`` is ``auto``. From Python::

    import jmpc.tune.halfcheetah_objective   # noqa: F401 (registers "cheetah")
    AutoMPC(bm.system, bm.tasks, data, space=SearchSpace(["mlp"], ["cheetah"], ["ilqr"]),
            execution=Execution(imports=("jmpc.tune.halfcheetah_objective",)), ...)
"""
from jmpc.benchmarks.halfcheetah import objective_component
from jmpc.tune import register

OBJECTIVE = register(objective_component())
OBJECTIVE_GAUSSREG = register(objective_component(gaussreg=True))
