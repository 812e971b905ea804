"""Fault-isolated job pools (thesis 6.3's parallel evaluation, for any evaluator, not only the tuner's).

A job is a list of items evaluated together (the tuner: configurations of one structure, one
vmapped call). ``pool.run(jobs, on_result)`` calls ``on_result(job_index, position, result)`` as
results arrive. Every pool gives the same fault semantics: an item that raises, dies, passes its
time limit or hangs yields ``fail(kind, seconds, message)`` (kind ``crashed``/``timeout``/``hung``)
and the next jobs run normally.

- :class:`ProcessPool`: W long-lived workers started with ``spawn`` (never ``fork``: JAX in the
  parent makes forked children hang), the payload sent once per worker. A worker that dies, passes
  its deadline (``timeout`` per item, counted from when its job starts) or makes no CPU progress
  for ``stall_timeout`` seconds (a deadlock: 0 % CPU) is killed and replaced; a job of several
  items that fails is re-run one item at a time so only the culprit fails. ``env`` is set in
  every worker's environment before it starts (the tuner points JAX's persistent compilation
  cache there, so a replacement loads the programs its killed predecessor compiled).
- :class:`DaskPool`: a LocalCluster or an external scheduler. The payload reaches every worker,
  restarted ones included, through a worker plugin; each worker loads one evaluator per problem.
  Jobs are submitted no faster than workers take them, so a deadline counts from a job's start; a
  job past it is cancelled and its worker restarted.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections import deque
from multiprocessing.connection import wait
from typing import Callable, NamedTuple, Sequence

from jmpc.errors import JmpcError


def limit_message(seconds) -> str:
    return f"exceeded the time limit of {seconds} s"


def _worker_main(conn, load, payload):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        ev = load(payload)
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
        conn.send((tag, ev.evaluate(cfgs)))


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of a process (all its threads), or None where /proc is missing."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


class _Job(NamedTuple):
    index: int
    positions: list
    configs: list
    started: float
    deadline: float | None


class _Worker:
    def __init__(self, ctx, load, payload):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, load, payload), daemon=True)
        self.proc.start()
        child.close()
        self.ready = False
        self.job: _Job | None = None
        self.cpu, self.progress_at = None, time.monotonic()

    def give(self, job: _Job):
        self.conn.send((job.index, job.configs))
        self.job, self.cpu, self.progress_at = job, _cpu_seconds(self.proc.pid), time.monotonic()

    def stalled(self, stall_timeout: float) -> bool:
        cpu, now = _cpu_seconds(self.proc.pid), time.monotonic()
        if cpu is None or self.cpu is None or cpu - self.cpu > 0.05 * stall_timeout:   # > 5 % of a core
            self.cpu, self.progress_at = cpu, now
            return False
        return now - self.progress_at >= stall_timeout

    def kill(self):
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(5)
        self.conn.close()


class ProcessPool:
    """W isolated worker processes with per-item time limits and a hang watchdog.

    Args:
      load: ``load(payload) -> evaluator`` run once in each worker (a module-level function, so
        it pickles by reference); ``evaluator.evaluate(items) -> list`` of picklable results.
      payload: bytes sent once per worker (started and restarted ones).
      fail: ``fail(kind, seconds, message) -> result`` for an item that failed (kind ``crashed``,
        ``timeout`` or ``hung``).
      workers: W; timeout: seconds per item of a job, from its start (None: no limit);
      stall_timeout: seconds without CPU progress that count as a hang.
      env: environment variables of every worker (set before it starts, so before it imports JAX).
    """

    name = "process"

    def __init__(self, load: Callable, payload: bytes, fail: Callable, workers: int = 1,
                 timeout: float | None = None, stall_timeout: float = 120.0, start_method: str = "spawn",
                 startup_timeout: float = 300.0, env: dict | None = None):
        self.load, self.payload, self.fail = load, payload, fail
        self.env = dict(env or {})
        self.W, self.timeout, self.stall = max(1, int(workers)), timeout, stall_timeout
        self.ctx = mp.get_context(start_method)
        self.startup_timeout = startup_timeout
        self.workers = [self._start() for _ in range(self.W)]

    def _start(self) -> _Worker:
        # each spawned worker sees its share of the cores as XLA host devices (jmpc.runtime)
        from jmpc.runtime import FLAG, usable_cores

        kept = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(FLAG)]
        n = max(1, usable_cores() // self.W)
        env = {**self.env, "XLA_FLAGS": " ".join(kept + ([f"{FLAG}={n}"] if n > 1 else []))}
        old = {k: os.environ.get(k) for k in env}
        os.environ.update(env)
        try:
            return _Worker(self.ctx, self.load, self.payload)
        finally:
            for k, v in old.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    def _await_ready(self, w: _Worker):
        if not w.conn.poll(self.startup_timeout):
            w.kill()
            raise JmpcError("a worker process did not start")
        try:
            tag, msg = w.conn.recv()
        except EOFError:
            raise JmpcError("a worker process died while loading the problem") from None
        if tag == "setup_error":
            raise JmpcError(f"worker setup failed: {msg}")
        w.ready = True

    def _outcome(self, w: _Worker, ready) -> tuple | None:
        if w.conn in ready:
            try:
                return "ok", w.conn.recv()[1]
            except (EOFError, OSError):
                return "crashed", None
        if w.proc.sentinel in ready or not w.proc.is_alive():
            return "crashed", None
        if w.job.deadline is not None and time.monotonic() >= w.job.deadline:
            return "timeout", None
        if w.stalled(self.stall):
            return "hung", None
        return None

    def run(self, jobs: Sequence[list], on_result: Callable) -> None:
        queue = deque((j, list(range(len(job))), list(job)) for j, job in enumerate(jobs))
        for w in self.workers:
            if not w.ready:
                self._await_ready(w)
        while queue or any(w.job is not None for w in self.workers):
            for w in self.workers:
                if w.job is None and queue:
                    j, pos, cfgs = queue.popleft()
                    now = time.monotonic()
                    w.give(_Job(j, pos, cfgs, now, now + self.timeout * len(cfgs) if self.timeout else None))
            busy = [w for w in self.workers if w.job is not None]
            deadlines = [w.job.deadline for w in busy if w.job.deadline is not None]
            wait_s = min([5.0, *(max(0.0, d - time.monotonic()) for d in deadlines)])
            ready = wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout=wait_s)
            for idx, w in enumerate(self.workers):
                if w.job is None:
                    continue
                outcome = self._outcome(w, ready)
                if outcome is None:
                    continue
                job, (kind, res) = w.job, outcome
                w.job = None
                if kind == "ok":
                    for p, r in zip(job.positions, res):
                        on_result(job.index, p, r)
                    continue
                w.proc.join(1)
                code = w.proc.exitcode
                w.kill()
                self.workers[idx] = self._start()
                self._await_ready(self.workers[idx])
                if len(job.configs) > 1:          # isolate the culprit: re-run one by one
                    queue.extend((job.index, [p], [c]) for p, c in zip(job.positions, job.configs))
                    continue
                msg = {"crashed": f"worker died (exit code {code})", "timeout": limit_message(self.timeout),
                       "hung": f"no CPU progress for {self.stall:g} s (a deadlock?); worker killed"}[kind]
                on_result(job.index, job.positions[0], self.fail(kind, time.monotonic() - job.started, msg))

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


# ----------------------------------------------------------------------------------------------
# Dask

_DASK_PROBLEMS: dict = {}      # token -> (load, payload), set on each worker by the plugin
_DASK_EVALUATORS: dict = {}    # token -> evaluator (built on first use, one per worker process)


def _dask_plugin(load: Callable, payload: bytes, token: str):
    from distributed.diagnostics.plugin import WorkerPlugin

    class ProblemPlugin(WorkerPlugin):
        """Puts the problem on every worker, including workers that join or restart later."""

        name = f"jmpc-problem-{token}"

        def __init__(self):
            self.problem, self.token = (load, payload), token

        def setup(self, worker):   # this class travels by value: reach the module's table by import
            from jmpc import workers
            workers._DASK_PROBLEMS[self.token] = self.problem

    return ProblemPlugin()


def dask_evaluate(token: str, items: list) -> list:
    """Runs on a Dask worker: one evaluator per problem token (built on first use)."""
    ev = _DASK_EVALUATORS.get(token)
    if ev is None:
        _DASK_EVALUATORS.clear()
        load, payload = _DASK_PROBLEMS[token]
        ev = _DASK_EVALUATORS[token] = load(payload)
    return ev.evaluate(items)


class DaskPool:
    """Dask distributed: a LocalCluster of W workers by default, or ``scheduler`` to join one.
    ``load``, ``payload``, ``fail`` and ``timeout`` as for :class:`ProcessPool`; ``token`` names
    the problem on long-lived workers."""

    name = "dask"

    def __init__(self, load: Callable, payload: bytes, token: str, fail: Callable, workers: int = 1,
                 scheduler: str | None = None, timeout: float | None = None):
        import dask
        from distributed import Client, LocalCluster

        dask.config.set({"distributed.scheduler.allowed-failures": 0})
        self.fail, self.timeout, self.cluster, self.token = fail, timeout, None, token
        try:
            if scheduler:
                self.client = Client(scheduler, timeout=30)
            else:
                self.cluster = LocalCluster(n_workers=max(1, int(workers)), threads_per_worker=1,
                                            processes=True, dashboard_address=None)
                self.client = Client(self.cluster)
        except (OSError, TimeoutError) as e:
            raise JmpcError(f"cannot reach Dask scheduler {scheduler}: {e}") from None
        self.client.register_plugin(_dask_plugin(load, payload, token))

    def _slots(self) -> int:
        return max(1, len(self.client.scheduler_info().get("workers", {})))

    def run(self, jobs: Sequence[list], on_result: Callable) -> None:
        from distributed import wait as dwait

        pending = deque((j, list(job), 0) for j, job in enumerate(jobs))
        inflight: dict = {}                       # future -> (job index, configs, start, retries)
        suspect: set = set()                      # futures in flight when a worker was restarted
        while pending or inflight:
            while pending and len(inflight) < self._slots():
                j, cfgs, tries = pending.popleft()
                f = self.client.submit(dask_evaluate, self.token, cfgs, pure=False)
                inflight[f] = (j, cfgs, time.monotonic(), tries)
            limit = lambda v: None if self.timeout is None else v[2] + self.timeout * len(v[1])
            deadlines = [d for d in map(limit, inflight.values()) if d is not None]
            wait_s = None if not deadlines else max(0.0, min(deadlines) - time.monotonic())
            try:
                dwait(list(inflight), timeout=wait_s, return_when="FIRST_COMPLETED")
            except Exception:  # noqa: BLE001 - distributed's TimeoutError: handled below
                pass
            for f, v in list(inflight.items()):
                j, cfgs, t0, tries = v
                if f.status == "finished":
                    del inflight[f]
                    for p, r in enumerate(f.result()):
                        on_result(j, p, r)
                elif f.status in ("error", "cancelled", "lost"):
                    del inflight[f]
                    if tries == 0 and f in suspect:   # lost with a worker we restarted: run it again
                        pending.append((j, cfgs, 1))
                        continue
                    try:
                        err = f.exception()
                    except Exception as e:  # noqa: BLE001
                        err = e
                    for p in range(len(cfgs)):
                        on_result(j, p, self.fail("crashed", time.monotonic() - t0, f"{type(err).__name__}: {err}"))
                elif limit(v) is not None and time.monotonic() >= limit(v):
                    del inflight[f]
                    secs = time.monotonic() - t0
                    workers = [w for w, keys in self.client.processing().items() if f.key in keys]
                    f.cancel()
                    if workers:
                        n = self._slots()
                        try:
                            self.client.restart_workers(workers)
                            self.client.wait_for_workers(n, timeout=120)
                        except Exception:  # noqa: BLE001 - the next job then reports what is wrong
                            pass
                        suspect.update(inflight)
                    for p in range(len(cfgs)):
                        on_result(j, p, self.fail("timeout", secs, limit_message(self.timeout)))

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()
