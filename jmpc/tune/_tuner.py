"""The SMAC3 tuning loop (ask/tell, outside jit) and the :class:`AutoMPC` facade (thesis Alg. 4.1, 6.1).

Modes: ``end-to-end`` (model + objective + optimizer scored in closed loop on the surrogate),
``sysid`` (model only, k-step validation RMSE on D_H), ``decoupled`` (SysID first, then objective +
optimizer with the SysID incumbent fixed).

Each finished trial is appended to ``history.jsonl`` at once (flushed and fsynced). ``resume=True``
replays the run: SMAC is asked again with the same seed and every recorded trial is told its
recorded result instead of being evaluated, so a killed run continues where it stopped without
losing or repeating trials.
"""
from __future__ import annotations

import json
import logging
import os
import time
from typing import Any, NamedTuple, Sequence

import jax
import numpy as np

from jmpc._smac import ask as _ask
from jmpc.data import Dataset
from jmpc.errors import JmpcError
from jmpc.tasks import task_to_dict
from jmpc.tune._backends import make_backend
from jmpc.tune._evaluate import (ProblemSpec, STATUS_OK, TrialResult, check_aggregate, fit_surrogates,
                                 integer_valued, structure_key)
from jmpc.tune._space import CLASS_KEYS, DELIM, config_space, split_config
from jmpc.types import Plant, System, Task

HISTORY = "history.jsonl"


class TuneResult(NamedTuple):
    """Outcome of :meth:`AutoMPC.tune`.

    Attributes:
      best_config: flat incumbent configuration (dict).
      surrogate_score: its aggregated surrogate score J-hat (RMSE in SysID mode).
      true_score: its score on the true dynamics (None when unknown).
      iterations: number of trials in the history.
      seconds: wall time of this call.
      history: list of trial records (dicts).
      initial: configurations (flat dicts) evaluated first, e.g. hand-tuned ones; when given they
        replace SMAC's Sobol initial design.
      out: output directory (or None).
    """

    best_config: dict
    surrogate_score: float | None
    true_score: float | None
    iterations: int
    seconds: float
    history: list
    out: str | None


def _jsonable(v):
    if isinstance(v, (np.generic,)):
        return v.item()
    return v


def _read_history(path: str) -> list:
    if not os.path.exists(path):
        return []
    out = []
    with open(path) as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                break   # a line cut by a kill: dropped, that trial re-runs
    return out


class AutoMPC:
    """Tune a data-driven MPC for tasks from a dataset (thesis ch. 4 and 6).

    Args:
      system: the System.
      tasks: a Task or a list of tasks (multi-task tuning, thesis 6.2; they share steps and metric).
      dataset: Dataset of trajectories, split by trajectory into D_I and the holdout D_H.
      models, objectives, optimizers: allowed class names (None: all registered).
      mode: ``end-to-end`` | ``sysid`` | ``decoupled``.
      surrogate: ``(model name, config dict or None)`` trained on D_H (default MLP at defaults).
      ensemble: M surrogates on bootstrap resamples of D_H (Alg. 6.1); 1 = train on D_H itself.
      aggregate: ``median`` | ``mean`` | ``worst`` | ``pXX`` over members x tasks x initial states.
      holdout: fraction of trajectories in D_H.
      plant: the true Plant when known (the incumbent's true score is recorded).
      fixed, bounds, freeze: see :func:`jmpc.tune.config_space`.
      crash_cost: finite cost of a failed trial (default: steps + 2 for counting metrics).
      plausible: (low, high) surrogate-score range; outside -> failed (thesis 5.5).
      tie_break: add eps * shaped distance-to-goal to counting metrics (flat-landscape remedy).
      kstep: validation horizon for SysID tuning (1 = one-step RMSE).
      sysid_iters: trials of the SysID phase in decoupled mode (default half).
      seed: the tuner seed (split, surrogate, SMAC, fits, rollouts).
      batch: configurations asked from SMAC per round.
      backend: ``inprocess`` | ``process`` | ``dask`` (default ``process``).
      workers: worker processes (process/dask); scheduler: Dask scheduler address to join.
      trial_timeout: seconds per configuration (process/dask backends).
      imports: modules workers import first (to register user components).
      initial: configurations (flat dicts) evaluated first, e.g. hand-tuned ones; when given they
        replace SMAC's Sobol initial design.
      out: output directory (history, incumbent, controller, plots); None keeps nothing.
      progress: show a tqdm bar.
    Example::

        bm = jmpc.benchmarks.get("cartpole")
        res = jmpc.AutoMPC(bm.system, bm.task, data, models=["mlp"], optimizers=["ilqr"],
                           objectives=["quad"], plant=bm.plant, out="runs/cp").tune(100)
    """

    def __init__(self, system: System, tasks, dataset: Dataset, *, models=None, objectives=None,
                 optimizers=None, mode: str = "end-to-end", surrogate=("mlp", None), ensemble: int = 1,
                 aggregate: str = "median", holdout: float = 0.5, plant: Plant | None = None,
                 fixed: dict | None = None, bounds: dict | None = None, freeze: Sequence[str] = (),
                 crash_cost: float | None = None, plausible: tuple | None = None, tie_break: bool = True,
                 kstep: int = 1, sysid_iters: int | None = None, seed: int = 0, batch: int = 1,
                 backend: str = "process", workers: int = 1, scheduler: str | None = None,
                 trial_timeout: float | None = None, imports: Sequence[str] = (), sys_path: Sequence[str] = (),
                 initial: Sequence[dict] = (), out: str | None = None, progress: bool = False):
        if mode not in ("end-to-end", "sysid", "decoupled"):
            raise JmpcError(f"unknown mode {mode!r} (end-to-end, sysid, decoupled)")
        tasks = [tasks] if isinstance(tasks, Task) else list(tasks)
        if not tasks and mode != "sysid":
            raise JmpcError("tuning needs at least one task")
        for t in tasks:
            if t.system.n != system.n or t.system.m != system.m:
                raise JmpcError(f"task {t.name!r} has n={t.system.n}, m={t.system.m}; system has n={system.n}, m={system.m}")
        if dataset.n != system.n or dataset.m != system.m:
            raise JmpcError(f"dataset has n={dataset.n}, m={dataset.m}; system has n={system.n}, m={system.m}")
        if not 0 < holdout < 1:
            raise JmpcError(f"holdout fraction must be in (0, 1), got {holdout}")
        if ensemble < 1 or batch < 1:
            raise JmpcError("--ensemble and --batch must be positive")
        if trial_timeout is not None and not trial_timeout > 0:
            raise JmpcError("--trial-timeout must be positive")
        if plausible is not None and not plausible[0] < plausible[1]:
            raise JmpcError("plausible range must have low < high")
        self.system, self.tasks, self.dataset = system, tasks, dataset
        self.models, self.objectives, self.optimizers = models, objectives, optimizers
        self.mode, self.surrogate, self.ensemble = mode, surrogate, int(ensemble)
        self.aggregate = check_aggregate(aggregate)
        self.holdout, self.plant, self.seed = holdout, plant, int(seed)
        self.fixed, self.bounds, self.freeze = dict(fixed or {}), dict(bounds or {}), tuple(freeze)
        if crash_cost is None:
            if tasks and integer_valued(tasks[0].metric.spec):
                crash_cost = float(max(t.steps for t in tasks) + 2)
            else:
                crash_cost = 1e6
        self.crash_cost = float(crash_cost)
        self.plausible, self.tie_break, self.kstep = plausible, tie_break, int(kstep)
        self.sysid_iters = sysid_iters
        self.batch, self.backend, self.workers, self.scheduler = int(batch), backend, int(workers), scheduler
        self.trial_timeout, self.imports, self.sys_path = trial_timeout, tuple(imports), tuple(sys_path)
        self.out, self.progress, self.initial = out, progress, [dict(c) for c in initial]
        self._log = logging.getLogger("jmpc.tune")

    # ------------------------------------------------------------------------------------------
    def space(self, kinds=CLASS_KEYS):
        """The joint ConfigSpace (see :func:`jmpc.tune.config_space`)."""
        return config_space(self.system, self.models, self.objectives, self.optimizers, self.fixed,
                            self.bounds, self.freeze, self.seed, kinds)

    def _split(self):
        key = jax.random.fold_in(jax.random.key(self.seed), 0)
        d_i, d_h = self.dataset.split((1.0 - self.holdout, self.holdout), key)
        return d_i, d_h

    def _surrogate_params(self, d_h):
        from jmpc.tune._store import load_pytree, save_pytree

        name, cfg = self.surrogate
        if cfg is None:
            from jmpc import components
            cfg = {k: _jsonable(v) for k, v in dict(components.get("model", name).space(self.system)
                                                   .get_default_configuration()).items()}
        path = os.path.join(self.out, "surrogate.npz") if self.out else None
        if path and os.path.exists(path):
            return (name, cfg), load_pytree(path)
        params = fit_surrogates(name, cfg, self.system, d_h, self.ensemble,
                                jax.random.fold_in(jax.random.key(self.seed), 3))
        if path:
            save_pytree(path, params)
        return (name, cfg), params

    def _spec(self, mode, d_i, d_h, sur, sur_params, fixed_model=None) -> ProblemSpec:
        import sys
        return ProblemSpec(self.system, tuple(task_to_dict(t) for t in self.tasks), d_i, d_h, sur, sur_params,
                           self.plant, mode, self.aggregate, self.crash_cost, self.plausible, self.tie_break,
                           self.seed, self.kstep, fixed_model, self.imports,
                           tuple(self.sys_path) + tuple(p for p in sys.path if p), bool(jax.config.jax_enable_x64))

    # ------------------------------------------------------------------------------------------
    def tune(self, iters: int, resume: bool = False) -> TuneResult:
        """Run (or, with ``resume``, continue) ``iters`` trials and save the results in ``out``.

        Returns:
          :class:`TuneResult`.
        """
        t_start = time.perf_counter()
        if os.environ.get("PYTHONHASHSEED") is None:
            self._log.warning("PYTHONHASHSEED is not set: SMAC's model-based asks then differ between processes "
                              "(the same seed reproduces only within one process; `jmpc tune` sets it)")
        if iters < 1:
            raise JmpcError(f"--iters must be positive, got {iters}")
        if self.out:
            os.makedirs(self.out, exist_ok=True)
            hist_path = os.path.join(self.out, HISTORY)
            if os.path.exists(hist_path) and not resume and _read_history(hist_path):
                raise JmpcError(f"{self.out} already holds a tuning run; pass --resume to continue it or pick another --out")
        d_i, d_h = self._split()
        history: list = []
        if self.mode == "sysid":
            spec = self._spec("sysid", d_i, d_h, None, None)
            history = self._loop(self.space(("model",)), spec, iters, "sysid", offset=0)
            best = self._best(history)
        else:
            sur, sur_params = self._surrogate_params(d_h)
            self._sur = sur
            if self.mode == "end-to-end":
                spec = self._spec("end-to-end", d_i, d_h, sur, sur_params)
                history = self._loop(self.space(), spec, iters, "end-to-end", offset=0)
                best = self._best(history)
            else:
                n1 = self.sysid_iters if self.sysid_iters is not None else max(1, iters // 2)
                n1 = min(n1, iters - 1) if iters > 1 else 1
                spec1 = self._spec("sysid", d_i, d_h, None, None)
                h1 = self._loop(self.space(("model",)), spec1, n1, "sysid", offset=0)
                best1 = self._best(h1)
                if best1 is None:
                    raise JmpcError("decoupled tuning: every SysID trial failed")
                from jmpc.tune._evaluate import build_model
                mname, mcfg = split_config(best1["config"])["model"]
                model = build_model(mname, mcfg, self.system)
                mparams = jax.tree_util.tree_map(np.asarray, model.fit(d_i, jax.random.fold_in(jax.random.key(self.seed), 1)))
                spec2 = self._spec("control", d_i, d_h, sur, sur_params, (mname, mcfg, mparams))
                fixed = {**self.fixed, "model": mname}
                cs2 = config_space(self.system, [mname], self.objectives, self.optimizers, fixed, self.bounds,
                                   self.freeze, self.seed, ("objective", "optimizer"))
                h2 = self._loop(cs2, spec2, iters - n1, "control", offset=n1)
                for r in h2:
                    r["config"] = {**{k: v for k, v in best1["config"].items()}, **r["config"]}
                history = h1 + h2
                best = self._best(h2)
        seconds = time.perf_counter() - t_start
        if best is None:
            res = TuneResult({}, None, None, len(history), seconds, history, self.out)
        else:
            res = TuneResult(best["config"], best["score"], best.get("true_score"), len(history), seconds,
                             history, self.out)
        if self.out:
            self._save(res, d_i)
        return res

    @staticmethod
    def _best(history):
        ok = [r for r in history if r["status"] == STATUS_OK]
        return min(ok, key=lambda r: (r["cost"], r["index"])) if ok else None

    # ------------------------------------------------------------------------------------------
    def _loop(self, cs, spec: ProblemSpec, n_trials: int, phase: str, offset: int) -> list:
        """SMAC ask/tell for ``n_trials`` trials of ``phase``; replays recorded trials."""
        from smac import HyperparameterOptimizationFacade as HPO, Scenario
        from smac.runhistory import StatusType, TrialInfo, TrialValue
        from ConfigSpace import Configuration

        smac_dir = os.path.join(self.out or os.path.join(os.getcwd(), ".jmpc_smac"), "smac", phase)
        scenario = Scenario(cs, deterministic=True, n_trials=n_trials + 1, seed=self.seed,
                            crash_cost=self.crash_cost, output_directory=smac_dir)
        try:
            extra = [Configuration(cs, values={k: v for k, v in c.items() if k in cs}) for c in self.initial]
        except Exception as e:  # noqa: BLE001 - ConfigSpace's own error names the value
            raise JmpcError(f"initial configuration is not in the space: {e}") from None
        smac = HPO(scenario, target_function=lambda config, seed=0: 0.0, overwrite=True, logging_level=40,
                   intensifier=HPO.get_intensifier(scenario, max_config_calls=1),
                   initial_design=(HPO.get_initial_design(scenario, n_configs=0, additional_configs=extra)
                                   if extra else HPO.get_initial_design(scenario)))
        hist_path = os.path.join(self.out, HISTORY) if self.out else None
        recorded = {r["index"]: r for r in (_read_history(hist_path) if hist_path else []) if r.get("phase") == phase}
        history: list = []
        status_map = {STATUS_OK: StatusType.SUCCESS, "timeout": StatusType.TIMEOUT}
        backend = None
        bar = None
        if self.progress:
            from tqdm import tqdm
            bar = tqdm(total=n_trials, initial=len(recorded), desc=f"tune[{phase}]", unit="trial", dynamic_ncols=True)
        try:
            i = 0
            while i < n_trials:
                B = min(self.batch, n_trials - i)
                infos = [_ask(smac) for _ in range(B)]
                configs = [{k: _jsonable(v) for k, v in dict(info.config).items()} for info in infos]
                results: dict = {}
                for b in range(B):
                    r = recorded.get(offset + i + b)
                    if r is not None:
                        if r["config"] != configs[b]:
                            self._log.warning("resume: trial %d differs from the replayed ask; using the record",
                                              offset + i + b)
                            infos[b] = TrialInfo(Configuration(cs, values=r["config"]), seed=infos[b].seed)
                            configs[b] = r["config"]
                        results[b] = r
                todo = [b for b in range(B) if b not in results]
                if todo:
                    if backend is None:
                        backend = make_backend(spec, self.backend, self.workers, self.scheduler, self.trial_timeout)
                    groups: dict = {}
                    for b in todo:
                        groups.setdefault(structure_key(configs[b]), []).append(b)
                    jobs = list(groups.values())
                    if backend.name == "inprocess":
                        jobs = [sum(jobs, [])]

                    def on_result(j, p, tr: TrialResult, jobs=jobs):
                        b = jobs[j][p]
                        rec = self._record(offset + i + b, phase, configs[b], tr)
                        results[b] = rec
                        if hist_path:
                            with open(hist_path, "a") as fh:
                                fh.write(json.dumps(rec) + "\n")
                                fh.flush()
                                os.fsync(fh.fileno())
                        history_so_far = [*history, *[results[k] for k in sorted(results)]]
                        if bar is not None:
                            best = self._best(history_so_far)
                            bar.set_postfix(best=None if best is None else round(best["score"], 3))
                            bar.update(1)

                    backend.run([[configs[b] for b in job] for job in jobs], on_result)
                for b in range(B):
                    r = results[b]
                    smac.tell(infos[b], TrialValue(cost=float(r["cost"]), time=float(r["seconds"]),
                                                   status=status_map.get(r["status"], StatusType.CRASHED)))
                    history.append(r)
                i += B
        finally:
            if backend is not None:
                backend.close()
            if bar is not None:
                bar.close()
        return history

    @staticmethod
    def _record(index, phase, config, tr: TrialResult) -> dict:
        return {"index": int(index), "phase": phase, "config": config, "status": tr.status,
                "cost": float(tr.cost), "score": tr.score, "shaped": tr.shaped, "true_score": tr.true_score,
                "band": list(tr.band) if tr.band is not None else None, "seconds": float(tr.seconds),
                "message": tr.message}

    # ------------------------------------------------------------------------------------------
    def _save(self, res: TuneResult, d_i: Dataset):
        from jmpc.tune import _results
        from jmpc.tune._store import save_controller, save_pytree

        _results.write_history(self.out, res.history)
        inc = {"best_config": res.best_config, "surrogate_score": res.surrogate_score,
               "true_score": res.true_score, "iterations": res.iterations, "mode": self.mode}
        with open(os.path.join(self.out, "incumbent.json"), "w") as fh:
            json.dump(inc, fh, indent=1)
        if not res.best_config or self.mode == "sysid":
            if res.best_config and self.mode == "sysid":
                _results.plot_curve(self.out, res.history, "validation RMSE")
            return
        from jmpc.tune._evaluate import build_model
        mname, mcfg = split_config(res.best_config)["model"]
        model = build_model(mname, mcfg, self.system)
        mparams = model.fit(d_i, jax.random.fold_in(jax.random.key(self.seed), 1))
        d = save_controller(self.out, res.best_config, self.system, [task_to_dict(t) for t in self.tasks],
                            mparams, self.seed, self.imports,
                            {"surrogate": list(getattr(self, "_sur", None) or []) or None, "mode": self.mode})
        save_pytree(os.path.join(d, "stats.npz"), list(d_i.statistics()))
        _results.plot_curve(self.out, res.history, "surrogate score")
        try:
            _results.plot_trajectory(self.out, self.plant, self.tasks[0])
        except Exception as e:  # noqa: BLE001 - a plot must not lose the tuning run
            self._log.warning("trajectory plot failed: %s", e)
