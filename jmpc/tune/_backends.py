"""Where trials run (thesis 6.3): in-process, isolated local worker processes, or Dask.

A job is a list of configurations of one static structure (evaluated in one vmapped call).
``run(jobs, on_result)`` calls ``on_result(job_index, position, TrialResult)`` as results arrive.

Isolation: :class:`ProcessBackend` keeps W long-lived worker processes started with ``spawn``
(never ``fork``: JAX in the parent makes forked children hang). The master watches each worker's
pipe; a worker that dies (``os.abort``, segfault in native code) or passes its deadline is killed
and replaced, its trial recorded as ``crashed``/``timeout`` with the finite crash cost. A job of
several configurations that crashes is re-run one configuration at a time so only the culprit fails.
The problem (datasets, surrogate parameters) is sent once per worker, never per trial.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections import deque
from multiprocessing.connection import wait
from typing import Callable, Sequence

from jmpc.tune._evaluate import Evaluator, ProblemSpec, TrialResult, failed, match_precision


class InProcessBackend:
    """No isolation: evaluate in this process (fast; a native crash ends the run; no timeouts)."""

    name = "inprocess"

    def __init__(self, spec: ProblemSpec, trial_timeout: float | None = None):
        self.spec = spec
        self.evaluator = Evaluator(spec)

    def run(self, jobs: Sequence[list], on_result: Callable) -> None:
        for j, job in enumerate(jobs):
            for p, r in enumerate(self.evaluator.evaluate(job)):
                on_result(j, p, r)

    def close(self):
        pass


def _worker_main(conn, spec):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        match_precision(spec)
        ev = Evaluator(spec)
    except BaseException as e:  # noqa: BLE001 - reported to the master, which stops
        conn.send(("setup_error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ready", None))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        tag, cfgs = msg
        res = ev.evaluate(cfgs)
        conn.send((tag, [tuple(r) for r in res]))


class _Worker:
    def __init__(self, ctx, spec):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, spec), daemon=True)
        self.proc.start()
        child.close()
        self.ready = False
        self.job = None        # (job id, configs, deadline)

    def kill(self):
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(5)
        self.conn.close()


class ProcessBackend:
    """W isolated worker processes; per-configuration time limit ``trial_timeout`` seconds."""

    name = "process"

    def __init__(self, spec: ProblemSpec, workers: int = 1, trial_timeout: float | None = None,
                 start_method: str = "spawn", startup_timeout: float = 300.0):
        self.spec, self.W, self.timeout = spec, max(1, int(workers)), trial_timeout
        self.ctx = mp.get_context(start_method)
        self.startup_timeout = startup_timeout
        self.workers = [self._start() for _ in range(self.W)]

    def _start(self) -> _Worker:
        # each spawned worker sees its share of the cores as XLA host devices (jmpc._host)
        from jmpc._host import FLAG, usable_cores

        old = os.environ.get("XLA_FLAGS")
        kept = [f for f in (old or "").split() if not f.startswith(FLAG)]
        n = max(1, usable_cores() // self.W)
        os.environ["XLA_FLAGS"] = " ".join(kept + ([f"{FLAG}={n}"] if n > 1 else []))
        try:
            return _Worker(self.ctx, self.spec)
        finally:
            if old is None:
                os.environ.pop("XLA_FLAGS", None)
            else:
                os.environ["XLA_FLAGS"] = old

    def _await_ready(self, w: _Worker):
        from jmpc.errors import JmpcError

        if not w.conn.poll(self.startup_timeout):
            w.kill()
            raise JmpcError("a tuning worker did not start")
        try:
            tag, msg = w.conn.recv()
        except EOFError:
            raise JmpcError("a tuning worker died while loading the problem") from None
        if tag == "setup_error":
            raise JmpcError(f"tuning worker setup failed: {msg}")
        w.ready = True

    def run(self, jobs: Sequence[list], on_result: Callable) -> None:
        queue = deque((j, None, list(job)) for j, job in enumerate(jobs))   # (job, positions, configs)
        for i, w in enumerate(self.workers):
            if not w.ready:
                self._await_ready(w)
        while queue or any(w.job is not None for w in self.workers):
            for i, w in enumerate(self.workers):
                if w.job is None and queue:
                    j, pos, cfgs = queue.popleft()
                    pos = list(range(len(cfgs))) if pos is None else pos
                    deadline = time.monotonic() + self.timeout * len(cfgs) if self.timeout else None
                    w.conn.send((j, cfgs))
                    w.job = (j, pos, cfgs, deadline, time.monotonic())
            busy = [w for w in self.workers if w.job is not None]
            deadlines = [w.job[3] for w in busy if w.job[3] is not None]
            wait_s = max(0.0, min(deadlines) - time.monotonic()) if deadlines else None
            ready = wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout=wait_s)
            for idx, w in enumerate(self.workers):
                if w.job is None:
                    continue
                j, pos, cfgs, deadline, started = w.job
                outcome = None
                if w.conn in ready:
                    try:
                        tag, res = w.conn.recv()
                        outcome = ("ok", res)
                    except (EOFError, OSError):
                        outcome = ("crashed", None)
                elif w.proc.sentinel in ready or not w.proc.is_alive():
                    outcome = ("crashed", None)
                elif deadline is not None and time.monotonic() >= deadline:
                    outcome = ("timeout", None)
                if outcome is None:
                    continue
                w.job = None
                kind, res = outcome
                if kind == "ok":
                    for p, r in zip(pos, res):
                        on_result(j, p, TrialResult(*r))
                    continue
                w.proc.join(1)
                code = w.proc.exitcode
                w.kill()
                self.workers[idx] = self._start()
                self._await_ready(self.workers[idx])
                if len(cfgs) > 1:          # isolate the culprit: re-run one by one
                    for p, c in zip(pos, cfgs):
                        queue.append((j, [p], [c]))
                    continue
                secs = time.monotonic() - started
                msg = (f"worker died (exit code {code})" if kind == "crashed"
                       else f"exceeded the trial time limit of {self.timeout} s")
                on_result(j, pos[0], failed(self.spec.crash_cost, kind, secs, msg))

    def close(self):
        for w in self.workers:
            try:
                if w.proc.is_alive():
                    w.conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        for w in self.workers:
            w.proc.join(2)
            w.kill()


# ----------------------------------------------------------------------------------------------
# Dask

_DASK_EVALUATORS: dict = {}


def _dask_evaluate(spec: ProblemSpec, cfgs: list) -> list:
    """Runs on a Dask worker: one Evaluator per scattered problem (built on first use)."""
    ev = _DASK_EVALUATORS.get(id(spec))
    if ev is None:
        _DASK_EVALUATORS.clear()
        match_precision(spec)
        ev = _DASK_EVALUATORS[id(spec)] = Evaluator(spec)
    return [tuple(r) for r in ev.evaluate(cfgs)]


class DaskBackend:
    """Dask distributed: a LocalCluster of W workers by default, or ``scheduler`` to join one.

    The problem is scattered to every worker once (``broadcast=True``). A worker that dies marks
    its trials crashed (``allowed-failures`` 0, no retry); a trial past its deadline is cancelled
    and its worker restarted.
    """

    name = "dask"

    def __init__(self, spec: ProblemSpec, workers: int = 2, scheduler: str | None = None,
                 trial_timeout: float | None = None):
        import dask
        from distributed import Client, LocalCluster

        from jmpc.errors import JmpcError

        dask.config.set({"distributed.scheduler.allowed-failures": 0})
        self.spec, self.timeout, self.cluster = spec, trial_timeout, None
        try:
            if scheduler:
                self.client = Client(scheduler, timeout=30)
            else:
                self.cluster = LocalCluster(n_workers=max(1, int(workers)), threads_per_worker=1,
                                            processes=True, dashboard_address=None)
                self.client = Client(self.cluster)
        except (OSError, TimeoutError) as e:
            raise JmpcError(f"cannot reach Dask scheduler {scheduler}: {e}") from None
        self.spec_future = self.client.scatter(spec, broadcast=True)

    def run(self, jobs: Sequence[list], on_result: Callable) -> None:
        from distributed import wait as dwait

        futs = [(j, self.client.submit(_dask_evaluate, self.spec_future, list(job), pure=False), time.monotonic())
                for j, job in enumerate(jobs)]
        for j, f, t0 in futs:
            n = len(jobs[j])
            limit = None if self.timeout is None else self.timeout * n
            try:
                remaining = None if limit is None else max(0.0, t0 + limit - time.monotonic())
                dwait(f, timeout=remaining)
            except Exception:
                pass
            if f.status == "finished":
                for p, r in enumerate(f.result()):
                    on_result(j, p, TrialResult(*r))
                continue
            if f.status == "pending":   # past its deadline
                workers = [w for w, keys in self.client.processing().items() if f.key in keys]
                f.cancel()
                if workers:
                    try:
                        self.client.restart_workers(workers)
                    except Exception:
                        pass
                for p in range(n):
                    on_result(j, p, failed(self.spec.crash_cost, "timeout", time.monotonic() - t0,
                                           f"exceeded the trial time limit of {self.timeout} s"))
                continue
            try:
                err = f.exception()
            except Exception as e:  # noqa: BLE001
                err = e
            for p in range(n):
                on_result(j, p, failed(self.spec.crash_cost, "crashed", time.monotonic() - t0,
                                       f"{type(err).__name__}: {err}"))

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def make_backend(spec: ProblemSpec, backend: str, workers: int, scheduler: str | None,
                 trial_timeout: float | None):
    """``backend``: ``inprocess`` | ``process`` | ``dask``."""
    from jmpc.errors import JmpcError

    if backend == "inprocess":
        return InProcessBackend(spec, trial_timeout)
    if backend == "process":
        return ProcessBackend(spec, workers, trial_timeout)
    if backend == "dask":
        return DaskBackend(spec, workers, scheduler, trial_timeout)
    raise JmpcError(f"unknown backend {backend!r} (inprocess, process, dask)")
