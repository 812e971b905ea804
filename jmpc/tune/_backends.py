"""Where trials run (thesis 6.3): in this process, in isolated worker processes, or on Dask.

A job is a list of configurations of one declared structure (evaluated in one vmapped call).
``run(jobs, on_result)`` calls ``on_result(job_index, position, TrialResult)`` as results arrive.
Every backend gives the same fault semantics: a configuration that raises, dies, passes its time
limit or hangs costs that configuration (status ``crashed``/``timeout``/``hung``, the finite crash
cost), never the run, and the next trials run normally. The process and Dask backends are the
generic pools of :mod:`jmpc.workers` holding an :class:`Evaluator` per worker (process workers share
a persistent compilation cache, :func:`jmpc.runtime.worker_cache_env`); in-process
evaluation has no isolation and refuses ``trial_timeout`` (a running XLA computation cannot be
stopped from Python).
"""
from __future__ import annotations

import functools
import os
from typing import Callable, NamedTuple, Sequence

import jax

from jmpc.errors import JmpcError
from jmpc.tune._evaluate import Evaluator, ProblemSpec, TrialResult, failed, match_precision, resolved


class Execution(NamedTuple):
    """Where and how trials run (``AutoMPC(..., execution=Execution(...))``).

    Attributes:
      backend: ``process`` (default: isolated worker processes), ``inprocess`` or ``dask``.
      workers: worker processes (process) or LocalCluster workers (dask).
      scheduler: address of a Dask scheduler to join (implies ``dask``).
      trial_timeout: seconds per configuration (process, dask), counted from its start; None: no limit.
      stall_timeout: seconds without CPU progress after which a process worker counts as hung.
      batch: configurations asked from SMAC per round (one vmapped call per structure).
      imports: modules workers import first (to register user components).
      sys_path: extra import paths for workers.
      progress: show a tqdm bar.
      batch_pool: with ``batch`` > 1, each model-based round asks SMAC for ``batch_pool * batch``
        candidates and keeps a diverse ``batch`` of them (:mod:`jmpc.tune._batch`); 1 = SMAC's
        own consecutive asks.
      walltime: seconds, from the start of :meth:`AutoMPC.tune`, after which no new trial starts
        (a call always evaluates at least one): the trials running finish, the run ends with what
        it has (incumbent, saved controller), and ``tune(..., resume=True)`` on the same ``out``
        continues it. None: no limit.
    """

    backend: str = "process"
    workers: int = 1
    scheduler: str | None = None
    trial_timeout: float | None = None
    stall_timeout: float = 120.0
    batch: int = 1
    imports: Sequence[str] = ()
    sys_path: Sequence[str] = ()
    progress: bool = False
    batch_pool: int = 3
    walltime: float | None = None


def check_execution(ex: Execution) -> Execution:
    """``ex`` with its backend resolved, or a one-line JmpcError."""
    backend = "dask" if ex.scheduler else ex.backend
    if backend not in ("inprocess", "process", "dask"):
        raise JmpcError(f"unknown backend {backend!r} (inprocess, process, dask)")
    if ex.trial_timeout is not None and not ex.trial_timeout > 0:
        raise JmpcError("--trial-timeout must be positive")
    if ex.walltime is not None and not ex.walltime > 0:
        raise JmpcError("--walltime must be positive")
    if not ex.stall_timeout > 0:
        raise JmpcError("the stall timeout must be positive")
    if backend == "inprocess" and ex.trial_timeout is not None:
        raise JmpcError("in-process evaluation cannot stop a running trial, so it cannot honour --trial-timeout; "
                        "use the default process backend (or Dask) for time limits")
    if ex.batch < 1 or ex.workers < 1 or ex.batch_pool < 1:
        raise JmpcError("--batch, --batch-pool and --workers must be positive")
    return ex._replace(backend=backend)


class InProcessBackend:
    """No isolation: evaluate in this process (fast; a native crash ends the run; no timeouts)."""

    name = "inprocess"

    def __init__(self, spec: ProblemSpec, ex: Execution):
        self.evaluator = Evaluator(spec)

    def run(self, jobs: Sequence[list], on_result: Callable) -> None:
        for j, job in enumerate(jobs):
            for p, r in enumerate(self.evaluator.evaluate(job)):
                on_result(j, p, r)

    def close(self):
        pass


def _load_problem(payload: bytes) -> Evaluator:
    """In a worker: the Evaluator of a cloudpickled ProblemSpec, in the tuner's precision."""
    import cloudpickle

    spec = cloudpickle.loads(payload)
    match_precision(spec)
    return Evaluator(spec)


def _compile_ahead_env(workers: int) -> dict:
    """Process workers on a CPU with a worker for every core get ``JMPC_COMPILE_AHEAD=0`` (no core
    is free to compile ahead on), unless the variable is set; see ``compile_ahead_default``."""
    from jmpc.runtime import usable_cores

    if os.environ.get("JMPC_COMPILE_AHEAD") or jax.default_backend() != "cpu" or workers < usable_cores():
        return {}
    return {"JMPC_COMPILE_AHEAD": "0"}


def make_backend(spec: ProblemSpec, ex: Execution):
    """The backend ``ex.backend`` (``inprocess`` | ``process`` | ``dask``) holding ``spec``."""
    import cloudpickle

    from jmpc.workers import DaskPool, ProcessPool

    ex = check_execution(ex)
    if ex.backend == "inprocess":
        return InProcessBackend(spec, ex)
    spec = spec._replace(surrogate_params=resolved(spec.surrogate_params))   # workers get the params
    payload, fail = cloudpickle.dumps(spec), functools.partial(failed, spec.crash_cost)
    if ex.backend == "process":   # a worker replaced after a timeout loads its predecessor's programs
        from jmpc.runtime import worker_cache_env

        env, tmp = worker_cache_env()
        env.update(_compile_ahead_env(ex.workers))
        pool = ProcessPool(_load_problem, payload, fail, ex.workers, ex.trial_timeout, ex.stall_timeout, env=env)
        if tmp is not None:
            import shutil
            import weakref

            weakref.finalize(pool, shutil.rmtree, tmp, True)
        return pool
    return DaskPool(_load_problem, payload, spec.token, fail, ex.workers, ex.scheduler, ex.trial_timeout)
