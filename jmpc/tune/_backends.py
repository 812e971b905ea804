"""Where trials run (thesis 6.3): in this process, isolated local worker processes, or Dask.

A job is a list of configurations of one declared structure (evaluated in one vmapped call).
``run(jobs, on_result)`` calls ``on_result(job_index, position, TrialResult)`` as results arrive.
Every backend gives the same fault semantics: a configuration that raises, dies, passes its time
limit or hangs costs that configuration (status ``crashed``/``timeout``/``hung``, the finite crash
cost), never the run, and the next trials run normally.

- :class:`InProcessBackend`: no isolation, no time limits (it refuses ``trial_timeout``: a running
  XLA computation cannot be stopped from Python).
- :class:`ProcessBackend`: W long-lived workers started with ``spawn`` (never ``fork``: JAX in the
  parent makes forked children hang), the problem sent once per worker (cloudpickle, so plants that
  are local closures travel too). A worker that dies, passes its deadline (``trial_timeout`` per
  configuration, counted from when it starts) or makes no CPU progress for ``stall_timeout``
  seconds (a deadlock: 0 % CPU) is killed and replaced; a job of several configurations that fails
  is re-run one configuration at a time so only the culprit fails.
- :class:`DaskBackend`: a LocalCluster or an external scheduler. The problem reaches every worker,
  restarted ones included, through a worker plugin; each worker builds one evaluator per problem,
  so it compiles once per structure. Jobs are submitted no faster than workers take them, so a
  deadline counts from a job's start; a job past it is cancelled and its worker restarted.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections import deque
from multiprocessing.connection import wait
from typing import Callable, NamedTuple, Sequence

from jmpc.errors import JmpcError
from jmpc.tune._evaluate import Evaluator, ProblemSpec, TrialResult, failed, match_precision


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


def check_execution(ex: Execution) -> Execution:
    """``ex`` with its backend resolved, or a one-line JmpcError."""
    backend = "dask" if ex.scheduler else ex.backend
    if backend not in ("inprocess", "process", "dask"):
        raise JmpcError(f"unknown backend {backend!r} (inprocess, process, dask)")
    if ex.trial_timeout is not None and not ex.trial_timeout > 0:
        raise JmpcError("--trial-timeout must be positive")
    if not ex.stall_timeout > 0:
        raise JmpcError("the stall timeout must be positive")
    if backend == "inprocess" and ex.trial_timeout is not None:
        raise JmpcError("in-process evaluation cannot stop a running trial, so it cannot honour --trial-timeout; "
                        "use the default process backend (or Dask) for time limits")
    if ex.batch < 1 or ex.workers < 1:
        raise JmpcError("--batch and --workers must be positive")
    return ex._replace(backend=backend)


def _limit_message(seconds) -> str:
    return f"exceeded the trial time limit of {seconds} s"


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
    import cloudpickle

    spec = cloudpickle.loads(payload)
    match_precision(spec)
    return Evaluator(spec)


def _worker_main(conn, payload):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        ev = _load_problem(payload)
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
        conn.send((tag, [tuple(r) for r in ev.evaluate(cfgs)]))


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
    def __init__(self, ctx, payload):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, payload), daemon=True)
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


class ProcessBackend:
    """W isolated worker processes with per-configuration time limits and a hang watchdog."""

    name = "process"

    def __init__(self, spec: ProblemSpec, ex: Execution, start_method: str = "spawn",
                 startup_timeout: float = 300.0):
        import cloudpickle

        self.spec, self.W, self.timeout, self.stall = spec, max(1, int(ex.workers)), ex.trial_timeout, ex.stall_timeout
        self.payload = cloudpickle.dumps(spec)
        self.ctx = mp.get_context(start_method)
        self.startup_timeout = startup_timeout
        self.workers = [self._start() for _ in range(self.W)]

    def _start(self) -> _Worker:
        # each spawned worker sees its share of the cores as XLA host devices (jmpc.runtime)
        from jmpc.runtime import FLAG, usable_cores

        old = os.environ.get("XLA_FLAGS")
        kept = [f for f in (old or "").split() if not f.startswith(FLAG)]
        n = max(1, usable_cores() // self.W)
        os.environ["XLA_FLAGS"] = " ".join(kept + ([f"{FLAG}={n}"] if n > 1 else []))
        try:
            return _Worker(self.ctx, self.payload)
        finally:
            if old is None:
                os.environ.pop("XLA_FLAGS", None)
            else:
                os.environ["XLA_FLAGS"] = old

    def _await_ready(self, w: _Worker):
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
                        on_result(job.index, p, TrialResult(*r))
                    continue
                w.proc.join(1)
                code = w.proc.exitcode
                w.kill()
                self.workers[idx] = self._start()
                self._await_ready(self.workers[idx])
                if len(job.configs) > 1:          # isolate the culprit: re-run one by one
                    queue.extend((job.index, [p], [c]) for p, c in zip(job.positions, job.configs))
                    continue
                msg = {"crashed": f"worker died (exit code {code})", "timeout": _limit_message(self.timeout),
                       "hung": f"no CPU progress for {self.stall:g} s (a deadlock?); worker killed"}[kind]
                on_result(job.index, job.positions[0],
                          failed(self.spec.crash_cost, kind, time.monotonic() - job.started, msg))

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

_DASK_PAYLOADS: dict = {}      # token -> pickled ProblemSpec (set on each worker by the plugin)
_DASK_EVALUATORS: dict = {}    # token -> Evaluator (built on first use, one per worker process)


def _dask_plugin(payload: bytes, token: str):
    from distributed.diagnostics.plugin import WorkerPlugin

    class ProblemPlugin(WorkerPlugin):
        """Puts the tuning problem on every worker, including workers that join or restart later."""

        name = f"jmpc-problem-{token}"

        def __init__(self):
            self.payload, self.token = payload, token

        def setup(self, worker):   # this class travels by value: reach the module's table by import
            from jmpc.tune import _backends
            _backends._DASK_PAYLOADS[self.token] = self.payload

    return ProblemPlugin()


def dask_evaluate(token: str, cfgs: list) -> list:
    """Runs on a Dask worker: one Evaluator per problem token (built on first use)."""
    ev = _DASK_EVALUATORS.get(token)
    if ev is None:
        _DASK_EVALUATORS.clear()
        ev = _DASK_EVALUATORS[token] = _load_problem(_DASK_PAYLOADS[token])
    return [tuple(r) for r in ev.evaluate(cfgs)]


class DaskBackend:
    """Dask distributed: a LocalCluster of W workers by default, or ``scheduler`` to join one."""

    name = "dask"

    def __init__(self, spec: ProblemSpec, ex: Execution):
        import cloudpickle
        import dask
        from distributed import Client, LocalCluster

        dask.config.set({"distributed.scheduler.allowed-failures": 0})
        self.spec, self.timeout, self.cluster = spec, ex.trial_timeout, None
        try:
            if ex.scheduler:
                self.client = Client(ex.scheduler, timeout=30)
            else:
                self.cluster = LocalCluster(n_workers=max(1, int(ex.workers)), threads_per_worker=1,
                                            processes=True, dashboard_address=None)
                self.client = Client(self.cluster)
        except (OSError, TimeoutError) as e:
            raise JmpcError(f"cannot reach Dask scheduler {ex.scheduler}: {e}") from None
        self.token = spec.token
        self.client.register_plugin(_dask_plugin(cloudpickle.dumps(spec), self.token))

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
                        on_result(j, p, TrialResult(*r))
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
                        on_result(j, p, failed(self.spec.crash_cost, "crashed", time.monotonic() - t0,
                                               f"{type(err).__name__}: {err}"))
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
                        on_result(j, p, failed(self.spec.crash_cost, "timeout", secs, _limit_message(self.timeout)))

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def make_backend(spec: ProblemSpec, ex: Execution):
    """The backend ``ex.backend`` (``inprocess`` | ``process`` | ``dask``) holding ``spec``."""
    ex = check_execution(ex)
    return {"inprocess": InProcessBackend, "process": ProcessBackend, "dask": DaskBackend}[ex.backend](spec, ex)
