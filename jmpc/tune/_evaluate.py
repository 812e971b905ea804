"""Scoring configurations (thesis Alg. 4.1 lines 7-12, Alg. 6.1 lines 12-26).

The evaluator is :func:`~jmpc.tune._pipeline.build_pipeline` + a SysID fit +
:func:`jmpc.sim.batched_closed_loop` over every surrogate member x (configuration x task) x initial
state in ONE jitted call + the task metric + an aggregate; it owns no scan. Compiled programs are
cached by :attr:`Pipeline.key` (the static functions), so configurations that differ only in numbers
(cost weights, learning rate, MPPI noise, ...) never recompile, and configurations of one structure
are scored together with their traced parameters stacked on the configuration axis.
"""
from __future__ import annotations

import os
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jmpc import _memo
from jmpc.data import Dataset
from jmpc.errors import JmpcError
from jmpc.runtime import OFF, usable_cores
from jmpc.sim import batched_closed_loop
from jmpc.sysid.metrics import rollout_rmse
from jmpc.tasks import aggregate, integer_valued, shaped_distance, task_from_dict
from jmpc.tune._pipeline import build_model, build_pipeline, key_schedule
from jmpc.tune._space import split_config
from jmpc.types import Plant, System

STATUS_OK = "success"


def compile_ahead_default() -> bool:
    """Whether an evaluator compiles scorers ahead (:meth:`Evaluator._compile_ahead`).

    ``JMPC_COMPILE_AHEAD`` (``0``/``off`` or ``1``/``on``) decides when set. Otherwise on, except
    on a CPU backend with one usable core: there the background compile takes the core from the fit,
    and nothing overlaps (W1 ``--quick`` on one core: trials 21.2 and 23.5 s with it, 22.6 and
    20.0 s without; docs/results/speed.md, session 21).
    """
    want = os.environ.get("JMPC_COMPILE_AHEAD", "").strip().lower()
    if want:
        return want not in OFF
    return jax.default_backend() != "cpu" or usable_cores() > 1


# ----------------------------------------------------------------------------------------------
# the problem a worker holds (picklable) and the evaluator built from it

class ProblemSpec(NamedTuple):
    """Everything a worker needs, sent once per worker; picklable (cloudpickle for plant closures)."""

    system: System
    task_dicts: tuple
    train: Dataset                  # D_I
    holdout: Dataset                # D_H
    surrogate: tuple | None         # (model name, config) or None for SysID tuning
    surrogate_params: Any           # pytree, leading axis M (NumPy)
    plant: Plant | None             # true dynamics, when known
    mode: str                       # "end-to-end" | "sysid" | "control" (decoupled phase 2)
    aggregate: str
    crash_cost: float
    plausible: tuple | None         # (low, high) for the surrogate score, else None
    tie_break: bool
    seed: int
    kstep: int
    fixed_model: tuple | None       # (name, config, params) for mode "control"
    imports: tuple = ()
    sys_path: tuple = ()
    x64: bool = False               # the tuner's jax_enable_x64: workers compute in the same precision
    token: str = ""                 # identifies this problem on long-lived (Dask) workers
    true_scores: str = "all"        # with a plant: "all" trials or each new "incumbent" (Scoring.true_scores)
    best_known: float = float("inf")  # the run's lowest successful cost when the evaluator starts (a resumed
                                      # run's replayed trials): with "incumbent", only a trial below it is scored


def new_token() -> str:
    return uuid.uuid4().hex


class TrialResult(NamedTuple):
    status: str                     # success | crashed | timeout | hung | nonfinite | implausible
    cost: float                     # what SMAC sees (finite)
    score: float | None             # aggregated surrogate J (or RMSE in SysID mode)
    shaped: float | None            # aggregated tie-breaking score in [0, 1)
    true_score: float | None
    band: tuple | None              # (p20, p80) over members x tasks x x0
    seconds: float
    message: str = ""
    model_params: Any = None        # the fitted model (NumPy pytree) of a successful trial: kept, not refitted
    compiles: int = 0               # XLA programs this evaluation compiled
    loaded: int = 0                 # programs it loaded from the persistent compilation cache instead
    true_compiles: int = 0          # programs of the true plant's own scorer it compiled (a diagnostic)


def failed(crash_cost: float, status: str, seconds: float, message: str) -> TrialResult:
    return TrialResult(status, float(crash_cost), None, None, None, None, float(seconds), message[:500])


def match_precision(spec: ProblemSpec) -> None:
    """In a worker process: compute in the tuner's precision (``spec.x64``).

    Only worker entry points call this; an in-process evaluator never changes the caller's
    global JAX configuration.
    """
    if bool(jax.config.jax_enable_x64) != spec.x64:
        jax.config.update("jax_enable_x64", spec.x64)


_CACHE_HITS = [0]   # persistent-compilation-cache hits in this process (jax.monitoring)


def _count_cache_hits() -> int:
    """Persistent-cache hits so far in this process (a listener is registered on first use)."""
    if not getattr(_count_cache_hits, "registered", False):
        def listen(event, **kw):
            if event == "/jax/compilation_cache/cache_hits":
                _CACHE_HITS[0] += 1
        jax.monitoring.register_event_listener(listen)
        _count_cache_hits.registered = True
    return _CACHE_HITS[0]


def _numpy(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


class Evaluator:
    """Worker-side state: tasks, surrogate, compiled programs. ``evaluate(configs) -> [TrialResult]``."""

    def __init__(self, spec: ProblemSpec):
        import importlib
        import sys

        for p in spec.sys_path:
            if p not in sys.path:
                sys.path.append(p)
        for mod in spec.imports:
            importlib.import_module(mod)
        self.spec = spec
        self.keys = key_schedule(spec.seed)
        self.tasks = [task_from_dict(d) for d in spec.task_dicts]
        self.stats = spec.train.statistics()
        self.surrogate = build_model(*spec.surrogate, spec.system) if spec.surrogate is not None else None
        self.fixed = None
        if spec.fixed_model is not None:
            name, cfg, params = spec.fixed_model
            self.fixed = (build_model(name, cfg, spec.system), jax.tree_util.tree_map(jnp.asarray, params))
        if self.tasks:
            t0 = self.tasks[0]
            for t in self.tasks[1:]:
                if t.steps != t0.steps or t.metric.spec != t0.metric.spec or t.init_states.shape != t0.init_states.shape:
                    raise JmpcError("tuning tasks must share steps, metric and the number of initial states")
            self.metric, self.steps = t0.metric, t0.steps
            self.shaped = shaped_distance(t0.metric.spec) if spec.tie_break else None
            self.x0s = np.stack([t.init_states for t in self.tasks])     # (N, S, n)
            self.goals = np.stack([t.goal for t in self.tasks])          # (N, n)
        self._programs: dict = {}
        self._true_programs: dict = {}   # the true plant's scorers (``true_scores="incumbent"``)
        self._best = float(spec.best_known)   # the lowest successful cost this evaluator knows of
        self._member_params = None
        # compile-ahead (:meth:`_compile_ahead`): scorer programs compiled in a thread while models fit
        self.compile_ahead = compile_ahead_default()
        self._ahead: dict = {}           # (structure key, configurations) -> Future of its compile
        self._pool = None
        self._lock = threading.Lock()

    # --- compiled scorers per static structure
    def _scorer(self, pipe, true_only: bool = False):
        """The jitted scorer of ``pipe``'s structure: surrogate members x configurations x tasks x
        x0 in one call, with the true plant's closed loops in the same program when every trial gets
        a true score (``ProblemSpec.true_scores == "all"``). ``true_only``: the true plant's alone
        (``"incumbent"``: run for new incumbents only, so no other trial pays for it)."""
        programs = self._true_programs if true_only else self._programs
        if pipe.key in programs:
            return programs[pipe.key]
        ctrl, metric, shaped, steps, plant = pipe.controller, self.metric.fn, self.shaped, self.steps, self.spec.plant
        if jax.device_count() > 1:   # surrogate members split over every visible device (same results)
            from jmpc.parallel import sharded_vmap as member_map
        else:
            member_map = jax.vmap
        per_x0 = lambda f: jax.vmap(f, in_axes=(0, 0, None))
        over = lambda f: jax.vmap(jax.vmap(per_x0(f), in_axes=(0, 0, 0)), in_axes=(0, 0, None))  # members, tasks, x0

        def scores(ro, goals):
            fin = jnp.all(jnp.isfinite(ro.xs), axis=(-2, -1)) & jnp.all(jnp.isfinite(ro.us), axis=(-2, -1))
            J = over(metric)(ro.xs, ro.us, goals)
            sh = over(lambda xs, us, g: shaped(xs, g))(ro.xs, ro.us, goals) if shaped is not None else jnp.zeros_like(J)
            return J, sh, fin

        def on_plant(cparams, x0s, goals, key, plant_params):
            one = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], plant_params)
            Jt, _, fint = scores(batched_closed_loop(plant.step, one, ctrl, cparams, x0s, steps, key), goals)
            return {"J_true": Jt[0], "finite_true": fint[0]}

        def evaluate(member_params, cparams, x0s, goals, key, plant_params):
            ro = batched_closed_loop(self.surrogate, member_params, ctrl, cparams, x0s, steps, key, member_map)
            J, sh, fin = scores(ro, goals)                                  # (M, C*N, S)
            out = {"J": J, "shaped": sh, "finite": fin}
            if plant is not None and self.spec.true_scores == "all":
                out.update(on_plant(cparams, x0s, goals, key, plant_params))
            return out

        fn = programs[pipe.key] = jax.jit(on_plant if true_only else evaluate)
        return fn

    def programs_compiled(self, true_only: bool = False) -> int:
        """Distinct XLA programs this evaluator's scorers hold (compiled here or loaded from the
        persistent compilation cache: :meth:`evaluate` tells them apart); ``true_only``: those of
        the true plant's separate scorers."""
        return sum(f._cache_size() for f in (self._true_programs if true_only else self._programs).values())

    # --- public
    def evaluate(self, configs: Sequence[dict]) -> list[TrialResult]:
        """Score configurations; those sharing static structure go through one vmapped call."""
        self._relieve_mappings()
        if self.spec.mode == "sysid":
            return [self._evaluate_sysid(c) for c in configs]
        results: list = [None] * len(configs)
        groups: dict = {}
        scored: dict = {}      # index -> (pipeline, its controller params): what a true score needs
        # programs are counted per structure from here: a compile-ahead may finish before its trial runs
        seen = {k: f._cache_size() for k, f in self._programs.items()}
        hits_told = _count_cache_hits()
        fitted = self._fit_all(configs, results)
        if fitted and self.surrogate is not None:
            self._members()   # surrogates still training: wait (their failure is the run's, not a trial's)
        for i, (pipe, mp, tb) in fitted.items():
            ts = time.perf_counter()
            try:
                cps = self._stack_tasks(pipe, mp)
                groups.setdefault(pipe.key, []).append((i, pipe, cps, mp, tb + time.perf_counter() - ts))
            except Exception as e:  # Python-level failure of this configuration
                results[i] = failed(self.spec.crash_cost, "crashed", tb + time.perf_counter() - ts,
                                    f"{type(e).__name__}: {e}")
        for items in groups.values():
            try:
                stacked = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *[it[2] for it in items])
                batches = [(items, stacked)]
            except Exception:   # shapes differ within the structure: one call each
                batches = [([it], it[2]) for it in items]
            for batch, cps in batches:
                ts, key = time.perf_counter(), batch[0][1].key
                try:
                    self._await_ahead(key, len(batch))
                    out = self._run(batch[0][1], cps, len(batch))
                except Exception as e:
                    for it in batch:
                        results[it[0]] = failed(self.spec.crash_cost, "crashed", time.perf_counter() - ts,
                                                f"{type(e).__name__}: {e}")
                    continue
                now = self._programs[key]._cache_size()
                dt, made = (time.perf_counter() - ts) / len(batch), now - seen.get(key, 0)
                seen[key] = now
                loaded = min(made, _count_cache_hits() - hits_told)   # a restarted worker loads, not compiles
                hits_told += loaded
                for c, (i, pipe, cps_i, mp, tb) in enumerate(batch):
                    r = self._score({k: v[..., c, :, :] for k, v in out.items()}, tb + dt)
                    keep = _numpy(mp) if r.status == STATUS_OK and self.fixed is None else None
                    results[i] = r._replace(model_params=keep, compiles=made - loaded if c == 0 else 0,
                                            loaded=loaded if c == 0 else 0)
                    scored[i] = (pipe, cps_i)
        for i in sorted(scored):   # in trial order: a new incumbent is one that beats every earlier trial
            r = results[i]
            if r.status != STATUS_OK:
                continue
            if self.spec.plant is not None and self.spec.true_scores == "incumbent" and r.cost < self._best:
                results[i] = self._true_score(r, *scored[i])
            self._best = min(self._best, r.cost)
        return results

    def _true_score(self, r: TrialResult, pipe, cps) -> TrialResult:
        """``r`` with its true score, from the true plant's own scorer (``true_scores="incumbent"``);
        the seconds it took are the trial's, its compiles are counted apart (``true_compiles``)."""
        ts, before = time.perf_counter(), self.programs_compiled(true_only=True)
        try:
            out = self._scorer(pipe, true_only=True)(cps, jnp.asarray(self.x0s), jnp.asarray(self.goals),
                                                     self.keys.rollout, self.spec.plant.params)
            J, fin = np.asarray(out["J_true"]), np.asarray(out["finite_true"])
            true = aggregate(J, self.spec.aggregate) if bool(np.all(fin)) else None
        except Exception:  # noqa: BLE001 - a diagnostic: its failure costs the trial nothing
            true = None
        return r._replace(true_score=true, seconds=r.seconds + time.perf_counter() - ts,
                          true_compiles=self.programs_compiled(true_only=True) - before)

    def _fit_all(self, configs, results) -> dict:
        """{index: (pipeline, fitted model params, seconds)}; failures go to ``results``.

        Models that share a ``fit_with`` (one structure, e.g. padded MLPs of different sizes and
        learning rates) are fitted in one vmapped call (:func:`jmpc.sysid.base.fit_population`).
        """
        pipes, out = {}, {}
        for i, cfg in enumerate(configs):
            ts = time.perf_counter()
            try:
                pipes[i] = (build_pipeline(cfg, self.spec.system, self.fixed[0] if self.fixed else None),
                            time.perf_counter() - ts)
            except Exception as e:  # Python-level failure of this configuration
                results[i] = failed(self.spec.crash_cost, "crashed", time.perf_counter() - ts, f"{type(e).__name__}: {e}")
        if self.fixed is not None:
            return {i: (p, self.fixed[1], tb) for i, (p, tb) in pipes.items()}
        together: dict = {}
        for i, (p, _) in pipes.items():
            fw = p.model.fit_with
            together.setdefault(id(fw) if fw is not None else ("alone", i), []).append(i)
        self._compile_ahead({i: p for i, (p, _) in pipes.items()}, together)
        for idx in together.values():
            ts = time.perf_counter()
            try:
                params = self._fit_call([pipes[i][0].model for i in idx])
                jax.block_until_ready(params)
            except Exception as e:  # the fit failed: every configuration of this call fails
                for i in idx:
                    results[i] = failed(self.spec.crash_cost, "crashed", time.perf_counter() - ts,
                                        f"{type(e).__name__}: {e}")
                continue
            share = (time.perf_counter() - ts) / len(idx)
            for i, mp in zip(idx, params):
                out[i] = (pipes[i][0], mp, pipes[i][1] + share)
        return dict(sorted(out.items()))

    def _fit_call(self, models) -> list:
        """Fitted params of ``models`` (one structure) on D_I: one vmapped call when they share ``fit_with``."""
        from jmpc.sysid.base import fit_population

        if len(models) > 1:
            return fit_population(models, self.spec.train, self.keys.fit)
        return [models[0].fit(self.spec.train, self.keys.fit)]

    def _stack_tasks(self, pipe, mp):
        """``pipe``'s controller params for every task, stacked on a task axis."""
        cps = [pipe.params(mp, t, self.stats) for t in self.tasks]
        return jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *cps)

    def _members(self, shapes_only: bool = False):
        """The surrogate members on the device (moved once, not per trial); while they still
        train (a :class:`PendingSurrogate`) and ``shapes_only``, their shapes."""
        params = self.spec.surrogate_params
        if shapes_only and isinstance(params, PendingSurrogate) and not params.done():
            return params.shapes
        with self._lock:
            if self._member_params is None:
                self._member_params = jax.tree_util.tree_map(jnp.asarray, resolved(params))
        return self._member_params

    def _run_args(self, cps, C, shapes_only: bool = False):
        """The scorer's arguments for ``C`` configurations' stacked controller params ``cps``."""
        plant_params = self.spec.plant.params if self.spec.plant is not None else None
        return (self._members(shapes_only), cps, jnp.asarray(np.tile(self.x0s, (C, 1, 1))),
                jnp.asarray(np.tile(self.goals, (C, 1))), self.keys.rollout, plant_params)

    def _compile_ahead(self, pipes: dict, together: dict) -> None:
        """Compile each new structure's scorer in a background thread while its models fit.

        The scorer's inputs depend on the fit only through their shapes, which ``jax.eval_shape``
        gives without fitting; XLA's compile releases the GIL, so on a machine with a core to spare
        (a GPU host, the in-process backend on a multi-core CPU) the fit and the closed loop's
        compile overlap instead of queueing. The program lands in the scorer's own jit cache, so the
        trial's call finds it; predicted shapes that turn out wrong (a fit failed and shrank the
        batch) only waste the background compile. Only models whose fit traces (``jittable_fit``)
        take part; ``JMPC_COMPILE_AHEAD=0`` turns it off.
        """
        if not self.compile_ahead or self.surrogate is None:
            return
        structures: dict = {}
        for idx in together.values():
            for i in idx:
                structures.setdefault(pipes[i].key, []).append((i, idx))
        for key, members in structures.items():
            C, pipe = len(members), pipes[members[0][0]]
            if (key, C) in self._ahead or not pipe.model.traits.jittable_fit:
                continue
            group = [pipes[i].model for i in members[0][1]]
            pos = members[0][1].index(members[0][0])
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="jmpc-compile")
            self._ahead[(key, C)] = self._pool.submit(self._compile_one, pipe, group, pos, C)

    def _compile_one(self, pipe, group, pos, C) -> None:
        # D_I and the key stay concrete: the fit's jit then traces the call the fit itself makes
        mp = jax.eval_shape(lambda: self._fit_call(group)[pos])
        cps = jax.eval_shape(lambda m: jax.tree_util.tree_map(lambda a: jnp.concatenate([a] * C),
                                                              self._stack_tasks(pipe, m)), mp)
        with self._lock:
            fn = self._scorer(pipe)
        fn.lower(*self._run_args(cps, C, shapes_only=True)).compile()

    def _relieve_mappings(self) -> None:
        """Between trials, drop every compiled program if the process nears its cap on memory
        mappings (:func:`jmpc._memo.relieve_mappings`); not while a compile-ahead still runs."""
        if all(f.done() for f in self._ahead.values()) and _memo.relieve_mappings():
            self._ahead.clear()

    def _await_ahead(self, key, C) -> None:
        """Wait for a compile-ahead of this structure and batch size; its failure is ignored (the
        trial's own call then compiles, and reports any real error)."""
        fut = self._ahead.get((key, C))
        if fut is not None:
            try:
                fut.result()
            except Exception:  # noqa: BLE001
                pass

    def _run(self, pipe, cps, C):
        N, S = len(self.tasks), self.x0s.shape[1]
        out = self._scorer(pipe)(*self._run_args(cps, C))
        # configuration x task axis: (..., C*N, S) -> (..., C, N, S)
        return {k: np.asarray(v).reshape(v.shape[:-2] + (C, N, S)) for k, v in out.items()}

    def _score(self, out: dict, seconds: float) -> TrialResult:
        spec = self.spec
        J, sh, fin = out["J"], out["shaped"], out["finite"]
        true = None
        if "J_true" in out and bool(np.all(out["finite_true"])):
            true = aggregate(out["J_true"], spec.aggregate)
        if not bool(np.all(fin)) or not np.all(np.isfinite(J)):
            bad = int(np.size(fin) - np.sum(fin))
            r = failed(spec.crash_cost, "nonfinite", seconds, f"{bad} surrogate rollouts are not finite")
            return r._replace(true_score=true)
        score = aggregate(J, spec.aggregate)
        # the same nearest-rank percentiles as a pXX aggregate: a p80 incumbent is its band's upper edge
        band = (aggregate(J, "p20"), aggregate(J, "p80"))
        shaped = float(np.mean(sh)) if self.shaped is not None else 0.0
        if spec.plausible is not None and not (spec.plausible[0] <= score <= spec.plausible[1]):
            return TrialResult("implausible", float(spec.crash_cost), score, shaped, true, band, seconds,
                               f"score {score} outside plausible range {list(spec.plausible)}")
        eps = 1.0 / (J.size + 1) if (self.shaped is not None and integer_valued(self.metric.spec)) else 0.0
        return TrialResult(STATUS_OK, score + eps * shaped, score, shaped, true, band, seconds)

    def _evaluate_sysid(self, cfg: dict) -> TrialResult:
        """k-step validation RMSE on D_H, the model state filtered from data (:func:`jmpc.sysid.rollout_rmse`)."""
        ts = time.perf_counter()
        try:
            model = build_model(*split_config(cfg)["model"], self.spec.system)
            params = model.fit(self.spec.train, self.keys.fit)
            r = float(rollout_rmse(model, params, self.spec.holdout, self.spec.kstep))
        except Exception as e:
            return failed(self.spec.crash_cost, "crashed", time.perf_counter() - ts, f"{type(e).__name__}: {e}")
        dt = time.perf_counter() - ts
        if not np.isfinite(r):
            return failed(self.spec.crash_cost, "nonfinite", dt, "validation RMSE is not finite")
        return TrialResult(STATUS_OK, min(r, self.spec.crash_cost), r, 0.0, None, None, dt, "", _numpy(params))


def _fit_members(model, holdout: Dataset, members: int, key):
    if members == 1:
        return jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], model.fit(holdout, key))
    from jmpc.sysid import fit_ensemble
    return fit_ensemble(model, holdout, key, members)


def fit_surrogates(name: str, cfg: dict, system: System, holdout: Dataset, members: int, key) -> Any:
    """Surrogate dynamics (Alg. 6.1 lines 4-7): M = 1 fits D_H itself; M > 1 fits bootstrap
    resamples of D_H (``jmpc.sysid.fit_ensemble``: one vmap when the fit is jittable).
    Returns params stacked on axis 0 (NumPy)."""
    return _numpy(_fit_members(build_model(name, cfg, system), holdout, members, key))


def surrogate_ahead_default() -> bool:
    """Whether in-process tuning trains the surrogates in a background thread
    (:func:`start_surrogates`): ``JMPC_SURROGATE_AHEAD`` (``1``/``on``); off unless set.

    Measured on W1 (docs/results/speed.md, session 22), it is no reliable gain: on one H200 cold
    W1 took 25.5, 18.1, 15.8 and 20.9 s with it against 22.6, 23.1, 18.4 and 19.2 s without, since
    the compiles it runs side by side slow each other down on the host; on this 2-core CPU the
    trials take cores from the surrogate's training (127.9 s against 121.4 s).
    """
    want = os.environ.get("JMPC_SURROGATE_AHEAD", "").strip().lower()
    return bool(want) and want not in OFF


class PendingSurrogate:
    """Surrogate member params being fitted in a background thread.

    ``shapes`` (their ``jax.ShapeDtypeStruct`` pytree, from ``jax.eval_shape``) is known at once,
    so an :class:`Evaluator` holding one fits the first trials' models and compiles their scorers
    while the surrogates train, and waits for ``result()`` (NumPy, or the fit's own exception)
    only when a closed loop runs. Only the in-process backend takes one; the others are sent
    :func:`resolved` params.
    """

    def __init__(self, fit, shapes, done=None):
        # placement is the Evaluator's (plain device arrays), not the fit's member sharding
        self.shapes = jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), shapes)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="jmpc-surrogate")

        def run():
            params = _numpy(fit())
            if done is not None:
                done(params)
            return params

        self._future = self._pool.submit(run)
        self._pool.shutdown(wait=False)

    def done(self) -> bool:
        return self._future.done()

    def result(self):
        return self._future.result()


def resolved(params):
    """``params``, waited for when it is a :class:`PendingSurrogate`."""
    return params.result() if isinstance(params, PendingSurrogate) else params


def start_surrogates(name: str, cfg: dict, system: System, holdout: Dataset, members: int, key, done=None):
    """:func:`fit_surrogates` in a background thread (a :class:`PendingSurrogate`), or its result
    at once where the fit does not trace (``jittable_fit`` off: its shapes are not known ahead).
    ``done(params)`` runs when the fit ends (the tuner saves them there)."""
    model = build_model(name, cfg, system)
    if model.traits.jittable_fit:
        try:
            shapes = jax.eval_shape(lambda: _fit_members(model, holdout, members, key))
        except Exception:  # noqa: BLE001 - not traceable after all: fit in the foreground
            shapes = None
        if shapes is not None:
            return PendingSurrogate(lambda: _fit_members(model, holdout, members, key), shapes, done)
    params = _numpy(_fit_members(model, holdout, members, key))
    if done is not None:
        done(params)
    return params
