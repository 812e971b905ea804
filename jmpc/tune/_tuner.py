"""The :class:`AutoMPC` facade (thesis Alg. 4.1, 6.1) and :func:`tune_model` (thesis 5.2).

Modes are compositions of SMAC phases (:func:`jmpc.tune._loop.run_phase`):

- ``end-to-end``: model + objective + optimizer scored in closed loop on the surrogate;
- ``sysid``: the model alone, k-step validation RMSE on D_H;
- ``decoupled``: the ``sysid`` phase, then objective + optimizer with its incumbent model
  (kept from its trial, not refitted) fixed.
"""
from __future__ import annotations

import json
import logging
import os
import sys
import time
from typing import Any, Mapping, NamedTuple, Sequence

import jax
import numpy as np

from jmpc.data import Dataset
from jmpc.errors import JmpcError
from jmpc.tune._backends import Execution, check_execution
from jmpc.io import atomic_open, load_pytree, save_pytree
from jmpc.plots import plot_tuning_curve
from jmpc.tasks import check_aggregate, integer_valued, task_to_dict
from jmpc.tune._evaluate import (ProblemSpec, fit_surrogates, new_token, start_surrogates,
                                  surrogate_ahead_default)
from jmpc.tune._loop import HISTORY, Phase, PhaseResult, best_record, read_history, run_config, run_phase
from jmpc.tune._pipeline import KeySchedule, build_model, key_schedule
from jmpc.tune._portfolio import AUTO_EXCLUDED, auto_maxima, portfolio, task_weights
from jmpc.tune._refine import Refinement
from jmpc.tune._space import CLASS_KEYS, config_space, plain, split_config
from jmpc.tune._store import plot_trajectory, save_controller, write_history
from jmpc.types import Plant, System, Task

MODES = ("end-to-end", "sysid", "decoupled")
#: which trials a known plant also scores (``Scoring.true_scores``)
TRUE_SCORES = ("incumbent", "all")
#: default fraction of a free-class run's trials in its focus phase (``SearchSpace.focus``)
FOCUS = 0.8


class SearchSpace(NamedTuple):
    """What SMAC searches (:func:`jmpc.tune.config_space`).

    Attributes:
      models, objectives, optimizers: allowed class names (None: every one in the catalog).
      fixed: ``{"ilqr:horizon": 20}`` fix a hyperparameter; ``{"model": "mlp"}`` fix a class.
      bounds: ``{"mlp:learnrate": (1e-4, 1e-2)}`` or ``{"mlp:activation": ["tanh"]}``.
      freeze: names fixed at their default value.
      initial: configurations (flat dicts) evaluated first, e.g. hand-tuned ones; when given they
        replace SMAC's Sobol initial design.
      portfolio: start from :func:`jmpc.tune._portfolio.portfolio` (one configuration per robust
        (model, optimizer) pair) instead of a Sobol design; None = when the model or optimizer
        class is free and no ``initial`` is given (end-to-end and control phases). True on a space
        that no pair fits (e.g. direct transcription alone) starts from its defaults with the
        task's weights.
      hints: flat values the portfolio's configurations take where they apply (a benchmark's
        hand-set ``CONTROL_DEFAULTS``); without quadratic weights among them the portfolio's
        weights come from the task and the data (:func:`jmpc.tune._portfolio.task_weights`).
      pad: declare the padded maxima of :data:`jmpc.tune._portfolio.AUTO_MAXIMA` (model sizes, MPPI's
        samples and iterations as traced data, quad as quad+gaussreg's program: one compiled
        program per (model, optimizer) class pair; the maxima also bound the sizes); None =
        when the model class is free. Sizes or maxima in ``fixed``/``bounds`` take precedence.
        The padded (auto) space also leaves out :data:`jmpc.tune._portfolio.AUTO_EXCLUDED`
        (direct transcription over ARX or Koopman) while model and optimizer are both free.
      focus: the fraction of an end-to-end run's trials spent last on the incumbent's structure: a
        second SMAC phase (``"focus"``) over the same padded space with the incumbent's classes and
        discrete hyperparameters fixed (:func:`focus_narrowing`; the continuous ones stay free),
        its model started from the earlier trials of that structure, on the same workers. The
        first phase keeps at least its portfolio. None = :data:`FOCUS` (0.8) when the model and
        optimizer classes are both free (auto mode), else 0; 0 = off.
      unpad_focus: in the focus phase, run each trial at its own sizes
        (:func:`~jmpc.tune._pipeline.fixed_structure_config`): the objective's and optimizer's
        padded maxima dropped, as a deployed controller is (the plans are the padded ones), and
        the model's replaced where its component declares an unpadded equivalent
        (``Component.unpadded``; the MLP's trains to the same network). One more program is
        compiled, and each focus trial stops paying for the maxima (an iLQR horizon of 20 padded
        to 40 plans twice the steps). SMAC's configuration stays the record's ``"config"``; the
        one that ran is its ``"run_config"``. False: the focus phase reuses the first phase's
        padded program.
    """

    models: Sequence[str] | None = None
    objectives: Sequence[str] | None = None
    optimizers: Sequence[str] | None = None
    fixed: Mapping = {}
    bounds: Mapping = {}
    freeze: Sequence[str] = ()
    initial: Sequence[dict] = ()
    portfolio: bool | None = None
    hints: Mapping = {}
    pad: bool | None = None
    focus: float | None = None
    unpad_focus: bool = True


class Scoring(NamedTuple):
    """How a configuration is scored (thesis 4.1.3, 6.1).

    Attributes:
      surrogate: surrogate model class, trained on D_H (its catalog default configuration unless
        ``surrogate_config``).
      ensemble: M surrogates on bootstrap resamples of D_H (Alg. 6.1); 1 = D_H itself.
      aggregate: ``median`` | ``mean`` | ``worst`` | ``pXX`` over members x tasks x initial states.
      holdout: fraction of trajectories in D_H.
      plausible: (low, high) surrogate-score range; outside -> failed (thesis 5.5).
      tie_break: add eps * shaped distance-to-goal to counting metrics (flat-landscape remedy).
      kstep: validation horizon for SysID scoring (1 = one-step RMSE).
      crash_cost: finite cost of a failed trial (None: steps + 2 for counting metrics, else 1e6).
      true_scores: with a known plant (a benchmark), which trials are also scored on it, a
        diagnostic the tuning never sees: ``"incumbent"`` (each trial that beats every earlier one,
        which is all the incumbent curve and the result need; the plant's closed loops run in a
        program of their own, compiled when a structure first leads; a process or Dask worker
        judges by the trials it ran, so it may also score a trial that another worker's beat) or
        ``"all"`` (every trial, in the scoring program: each class pair's cold, mostly compiling, trial took 18-38 % longer on
        cart-pole, ``benchmarks/trial_cost.py``; a whole auto run took 0.68x (cart-pole) and 0.92x
        (pendulum) the time without it, docs/results/tuning.md, session 17).
    """

    surrogate: str = "mlp"
    surrogate_config: Mapping | None = None
    ensemble: int = 1
    aggregate: str = "median"
    holdout: float = 0.5
    plausible: tuple | None = None
    tie_break: bool = True
    kstep: int = 1
    crash_cost: float | None = None
    true_scores: str = "incumbent"


class TuneResult(NamedTuple):
    """Outcome of :meth:`AutoMPC.tune` (and :func:`tune_model`).

    Attributes:
      best_config: flat incumbent configuration (dict; empty when every trial failed).
      surrogate_score: its aggregated surrogate score J-hat (validation RMSE in SysID mode).
      true_score: its score on the true dynamics (None when unknown).
      iterations: number of trials in the history.
      seconds: wall time of this call.
      history: trial records (dicts).
      out: output directory (or None).
      model_params: the incumbent's fitted model parameters (kept from its trial).
      test: :func:`tune_model`'s held-out test figures, else None.
      stopped: ``Execution.walltime`` ended the call before ``iters`` trials (resume to go on).
    """

    best_config: dict
    surrogate_score: float | None
    true_score: float | None
    iterations: int
    seconds: float
    history: list
    out: str | None
    model_params: Any = None
    test: dict | None = None
    stopped: bool = False


def focus_narrowing(cs, config: Mapping) -> dict:
    """What the focus phase fixes: the incumbent's classes and every discrete hyperparameter it
    sets (sizes, horizons, sample counts, categorical options), and its Constants (the padded
    maxima, restated so that fixing a size does not lower its maximum: the program stays the
    one compiled), so SMAC tunes only the continuous knobs (weights, learning rates,
    temperatures) of the incumbent's structure, as in the fixed-structure protocol."""
    from ConfigSpace.hyperparameters import FloatHyperparameter

    return {k: v for k, v in config.items() if k in cs and not isinstance(cs[k], FloatHyperparameter)}


class _Run(NamedTuple):
    """What one :meth:`AutoMPC.tune` call shares between its phases (never stored on the tuner)."""

    keys: KeySchedule
    train: Dataset
    holdout: Dataset


class AutoMPC:
    """Tune a data-driven MPC for tasks from a dataset (thesis ch. 4 and 6).

    Args:
      system: the System.
      tasks: a Task or a list of tasks (multi-task tuning, thesis 6.2; they share steps and metric).
      dataset: trajectories, split by trajectory into D_I and the holdout D_H
        (``scoring.holdout``), or an explicit ``(D_I, D_H)`` pair.
      mode: ``end-to-end`` | ``sysid`` | ``decoupled``.
      space: :class:`SearchSpace`; scoring: :class:`Scoring`; execution: :class:`Execution`.
      plant: the true Plant when known (every trial's true score is recorded).
      sysid_iters: trials of the SysID phase in decoupled mode (default half).
      seed: the tuner seed (:func:`key_schedule`: split, fits, rollouts, surrogate; SMAC).
      out: output directory (history, incumbent, controller, plots); None keeps nothing.
      refine: :class:`~jmpc.tune._refine.Refinement`: gradient refinement of the incumbent's
        quadratic weights on the surrogate between SMAC rounds (end-to-end and control phases).
    Example::

        bm = jmpc.benchmarks.get("cartpole")
        res = jmpc.AutoMPC(bm.system, bm.task, data, space=SearchSpace(models=["mlp"], optimizers=["ilqr"],
                           objectives=["quad"]), plant=bm.plant, out="runs/cp").tune(100)
    """

    def __init__(self, system: System, tasks, dataset, *, mode: str = "end-to-end",
                 space: SearchSpace = SearchSpace(), scoring: Scoring = Scoring(),
                 execution: Execution = Execution(), plant: Plant | None = None, sysid_iters: int | None = None,
                 seed: int = 0, out: str | None = None, refine: Refinement = Refinement()):
        if mode not in MODES:
            raise JmpcError(f"unknown mode {mode!r} ({', '.join(MODES)})")
        tasks = [tasks] if isinstance(tasks, Task) else list(tasks)
        if not tasks and mode != "sysid":
            raise JmpcError("tuning needs at least one task")
        for t in tasks:
            if t.system.n != system.n or t.system.m != system.m:
                raise JmpcError(f"task {t.name!r} has n={t.system.n}, m={t.system.m}; system has n={system.n}, m={system.m}")
        for d in ((dataset,) if isinstance(dataset, Dataset) else tuple(dataset)):
            if d.n != system.n or d.m != system.m:
                raise JmpcError(f"dataset has n={d.n}, m={d.m}; system has n={system.n}, m={system.m}")
        if not 0 < scoring.holdout < 1:
            raise JmpcError(f"holdout fraction must be in (0, 1), got {scoring.holdout}")
        if scoring.ensemble < 1:
            raise JmpcError("--ensemble must be positive")
        if scoring.plausible is not None and not scoring.plausible[0] < scoring.plausible[1]:
            raise JmpcError("plausible range must have low < high")
        check_aggregate(scoring.aggregate)
        if scoring.true_scores not in TRUE_SCORES:
            raise JmpcError(f"true_scores must be one of {', '.join(TRUE_SCORES)}, got {scoring.true_scores!r}")
        if scoring.crash_cost is None:
            counting = tasks and integer_valued(tasks[0].metric.spec)
            scoring = scoring._replace(crash_cost=float(max(t.steps for t in tasks) + 2) if counting else 1e6)
        self.system, self.tasks, self.dataset, self.mode, self.plant = system, tasks, dataset, mode, plant
        self.space_options, self.scoring, self.execution = space, scoring, check_execution(execution)
        self.sysid_iters, self.seed, self.out = sysid_iters, int(seed), out
        if refine.every < 0 or refine.steps < 1:
            raise JmpcError(f"refinement needs every >= 0 and steps >= 1, got {refine.every}, {refine.steps}")
        self.refine = refine

    # ------------------------------------------------------------------------------------------
    def space(self, kinds: Sequence[str] = CLASS_KEYS, fixed: Mapping | None = None, narrow: Mapping = {}):
        """The joint ConfigSpace (see :func:`jmpc.tune.config_space`); ``narrow``: classes and
        hyperparameters fixed on top of it (the focus phase, :func:`focus_narrowing`), with the
        maxima and exclusions of the space without them."""
        from jmpc.tune import _catalog

        s = self.space_options
        # settings of kinds not in this space (a fixed model's hyperparameters in decoupled mode's
        # control phase) belong to another phase's space
        other = {n for kind in CLASS_KEYS if kind not in kinds for n in _catalog.names(kind)}
        fixed = {k: v for k, v in (fixed if fixed is not None else s.fixed).items() if k.split(":", 1)[0] not in other}
        bounds = {k: v for k, v in s.bounds.items() if k.split(":", 1)[0] not in other}
        free = "model" not in fixed and (s.models is None or len(s.models) > 1)
        auto = "model" in kinds and (s.pad if s.pad is not None else free)
        if auto:
            classes = {"model": s.models, "objective": s.objectives, "optimizer": s.optimizers}
            fixed = {**auto_maxima(self.system, classes, fixed, bounds), **fixed}
        if narrow:   # the maxima of classes the narrowing leaves out go with them
            gone = {n for kind, name in narrow.items() if kind in CLASS_KEYS for n in _catalog.names(kind) if n != name}
            fixed = {k: v for k, v in fixed.items() if k.split(":", 1)[0] not in gone}
            fixed.update(narrow)
        return config_space(self.system, s.models, s.objectives, s.optimizers, fixed, bounds, s.freeze, self.seed,
                            kinds, exclude=AUTO_EXCLUDED if auto else ())

    def _surrogate_config(self) -> tuple:
        """(name, config) of the surrogate: ``Scoring``'s, its config defaulting to the component's."""
        from jmpc.tune import _catalog

        name, cfg = self.scoring.surrogate, self.scoring.surrogate_config
        if cfg is None:
            cfg = plain(_catalog.get("model", name).space(self.system).get_default_configuration())
        return name, dict(cfg)

    def _surrogate(self, run: _Run) -> tuple:
        """((name, config), stacked member params), cached in ``out`` for resumed runs."""
        name, cfg = self._surrogate_config()
        path = os.path.join(self.out, "surrogate.npz") if self.out else None
        if path and os.path.exists(path):
            return (name, dict(cfg)), load_pytree(path)
        args = (name, dict(cfg), self.system, run.holdout, self.scoring.ensemble, run.keys.surrogate)
        save = (lambda params: save_pytree(path, params)) if path else None
        if self.execution.backend == "inprocess" and surrogate_ahead_default():
            # the first trials fit and compile while the surrogates train (PendingSurrogate)
            return (name, dict(cfg)), start_surrogates(*args, done=save)
        params = fit_surrogates(*args)
        if save:
            save(params)
        return (name, dict(cfg)), params

    def _spec(self, mode: str, train: Dataset, holdout: Dataset, surrogate=None, fixed_model=None) -> ProblemSpec:
        sc, ex = self.scoring, self.execution
        sur, sur_params = surrogate if surrogate is not None else (None, None)
        return ProblemSpec(self.system, tuple(task_to_dict(t) for t in self.tasks), train, holdout, sur,
                           sur_params, self.plant, mode, sc.aggregate, sc.crash_cost, sc.plausible, sc.tie_break,
                           self.seed, sc.kstep, fixed_model, tuple(ex.imports),
                           tuple(ex.sys_path) + tuple(p for p in sys.path if p), bool(jax.config.jax_enable_x64),
                           new_token(), sc.true_scores)

    def _initial(self, phase: Phase, train: Dataset) -> list:
        """The configurations evaluated first: ``initial``, else the portfolio when it is on."""
        s = self.space_options
        if s.initial or phase.spec.mode == "sysid":
            return list(s.initial)
        cs = phase.space
        free = any(k in cs and len(cs[k].choices) > 1 for k in ("model", "optimizer"))
        if not (s.portfolio if s.portfolio is not None else free):
            return []
        hints = dict(s.hints)
        weights = hints if any(":qdiagvals" in k for k in hints) else (
            task_weights(self.tasks[0], train) if self.tasks else {})
        for name in (list(cs["objective"].choices) if "objective" in cs else []):
            # weights named for "quad" (given or derived) serve every quadratic objective
            hints.update({name + k[4:]: v for k, v in weights.items()
                          if k.startswith("quad:") and name + k[4:] not in s.hints})
        return portfolio(cs, hints, fallback=bool(s.portfolio))   # asked for: never an empty start

    def _phase(self, phase: Phase, train: Dataset | None = None, shared: dict | None = None,
               initial: list | None = None, **kw) -> PhaseResult:
        if os.environ.get("PYTHONHASHSEED") is None and not getattr(self, "_hash_warned", False):
            # here, once the space is built: bad input fails with its own one-line error first
            self._hash_warned = True
            logging.getLogger("jmpc.tune").warning(
                "PYTHONHASHSEED is not set: SMAC's model-based asks then differ between processes "
                "(the same seed reproduces only within one process; `jmpc tune` sets it)")
        refine = self.refine if phase.spec.mode != "sysid" else Refinement()
        if initial is None:   # a phase told an earlier phase's trials (focus) starts from them alone
            initial = ([] if kw.get("prior") else self._initial(phase, train) if train is not None
                       else list(self.space_options.initial))
        return run_phase(phase, self.execution, self.seed, self.scoring.crash_cost, initial, self.out, refine,
                         shared=shared, deadline=getattr(self, "_deadline", None), **kw)

    # --- the modes -----------------------------------------------------------------------------
    def _sysid(self, iters: int, run: _Run, offset: int = 0) -> PhaseResult:
        return self._phase(Phase("sysid", self.space(("model",)), self._spec("sysid", run.train, run.holdout), iters, offset))

    def _focus_trials(self, cs, iters: int, opening: int) -> int:
        """Trials of the focus phase: ``focus`` of ``iters``, leaving the first phase at least its
        ``opening`` (the portfolio) and one trial."""
        s = self.space_options
        free = all(k in cs and len(cs[k].choices) > 1 for k in ("model", "optimizer"))
        frac = s.focus if s.focus is not None else (FOCUS if free else 0.0)
        if not 0 <= frac < 1:
            raise JmpcError(f"focus must be a fraction in [0, 1), got {frac}")
        return max(0, min(int(round(frac * iters)), iters - max(1, opening))) if free else 0

    def _end_to_end(self, iters: int, run: _Run) -> PhaseResult:
        cs = self.space()
        spec = self._spec("end-to-end", run.train, run.holdout, self._surrogate(run))
        opening = self._initial(Phase("end-to-end", cs, spec, iters), run.train)
        n_focus = self._focus_trials(cs, iters, len(opening))
        if not n_focus:
            return self._phase(Phase("end-to-end", cs, spec, iters), run.train, initial=opening)
        shared: dict = {}   # one backend for both phases: the focus phase reuses its compiled programs
        try:
            first = self._phase(Phase("end-to-end", cs, spec, iters - n_focus), run.train, shared, initial=opening)
            if first.best is None:
                return first
            narrow = focus_narrowing(cs, first.best["config"])
            prior = [r for r in first.history if all(r["config"].get(k) == v for k, v in narrow.items())]
            logging.getLogger("jmpc.tune").info(
                "focus: the last %d trials on %s + %s, structure fixed (%d earlier trials of it)%s", n_focus,
                narrow["model"], narrow["optimizer"], len(prior),
                ", each trial at its own sizes" if self.space_options.unpad_focus else "")
            phase = Phase("focus", self.space(narrow=narrow), spec, n_focus, offset=len(first.history),
                          unpad=self.space_options.unpad_focus)
            focus = self._phase(phase, None, shared, prior=prior, incumbent=(first.best, first.model_params))
        finally:
            if shared.get("backend") is not None:
                shared["backend"].close()
        history = first.history + focus.history
        best = best_record(history)
        params = focus.model_params if focus.best is not None and best["index"] == focus.best["index"] \
            else first.model_params
        return PhaseResult(history, best, params, first.stopped or focus.stopped)

    def _decoupled(self, iters: int, run: _Run) -> PhaseResult:
        n1 = self.sysid_iters if self.sysid_iters is not None else max(1, iters // 2)
        n1 = min(n1, iters - 1) if iters > 1 else 1
        ident = self._sysid(n1, run)
        if ident.stopped:   # the walltime came within the SysID phase: no controller yet
            return ident._replace(best=None)
        if ident.best is None:
            raise JmpcError("decoupled tuning: every SysID trial failed")
        mname, mcfg = split_config(ident.best["config"])["model"]
        mparams = ident.model_params
        if mparams is None:   # a resumed run whose kept model file is missing: fit it again
            mparams = build_model(mname, mcfg, self.system).fit(run.train, run.keys.fit)
        mparams = jax.tree_util.tree_map(np.asarray, mparams)
        spec = self._spec("control", run.train, run.holdout, self._surrogate(run), (mname, mcfg, mparams))
        control = self._phase(Phase("control", self.space(("objective", "optimizer"), {**self.space_options.fixed,
                                                                                      "model": mname}),
                                    spec, iters - n1, offset=n1), run.train)
        model_part = {k: v for k, v in ident.best["config"].items() if k == "model" or k.startswith(mname + ":")}
        history = ident.history + [{**r, "config": {**model_part, **r["config"]}} for r in control.history]
        best = None if control.best is None else {**control.best, "config": {**model_part, **control.best["config"]}}
        return PhaseResult(history, best, mparams, control.stopped)

    # ------------------------------------------------------------------------------------------
    def tune(self, iters: int, resume: bool = False) -> TuneResult:
        """Run (or, with ``resume``, continue) ``iters`` trials and save the results in ``out``."""
        t_start = time.perf_counter()
        wall = self.execution.walltime
        self._deadline = None if wall is None else {"at": t_start + float(wall), "new": 0}
        if iters < 1:
            raise JmpcError(f"--iters must be positive, got {iters}")
        if self.out:
            os.makedirs(self.out, exist_ok=True)
            if not resume and read_history(os.path.join(self.out, HISTORY)):
                raise JmpcError(f"{self.out} already holds a tuning run; pass --resume to continue it or pick another --out")
        keys = key_schedule(self.seed)
        if not isinstance(self.dataset, Dataset):
            d_i, d_h = self.dataset
        else:
            d_i, d_h = self.dataset.split((1.0 - self.scoring.holdout, self.scoring.holdout), keys.split)
        run = _Run(keys, d_i, d_h)
        mode = {"end-to-end": self._end_to_end, "sysid": self._sysid, "decoupled": self._decoupled}[self.mode]
        res = mode(iters, run)
        best, params = res.best, res.model_params
        if best is not None and params is None and self.mode != "decoupled":   # resumed without the kept file
            params = build_model(*split_config(run_config(best))["model"], self.system).fit(d_i, keys.fit)
        out = TuneResult(best["config"] if best else {}, best["score"] if best else None,
                         best.get("true_score") if best else None, len(res.history), time.perf_counter() - t_start,
                         res.history, self.out, params, stopped=bool(res.stopped))
        if self.out:
            self._save(out, d_i, run_config(best) if best else {})
        return out

    def _save(self, res: TuneResult, d_i: Dataset, ran: dict):
        """History, incumbent and the saved controller; ``ran``: the configuration the incumbent's
        trial ran (its model parameters have its shapes: the focus phase's are unpadded)."""
        write_history(self.out, res.history)
        with atomic_open(os.path.join(self.out, "incumbent.json")) as fh:
            json.dump({"best_config": res.best_config, **({"run_config": ran} if ran != res.best_config else {}),
                       "surrogate_score": res.surrogate_score,
                       "true_score": res.true_score, "iterations": res.iterations, "mode": self.mode}, fh, indent=1)
        if not res.best_config:
            return
        if self.mode == "sysid":
            plot_tuning_curve(res.history, "validation RMSE", os.path.join(self.out, "tuning_curve.png"))
            return
        d = save_controller(self.out, ran, self.system, [task_to_dict(t) for t in self.tasks],
                            res.model_params, self.seed, self.execution.imports,
                            {"surrogate": list(self._surrogate_config()), "mode": self.mode})
        save_pytree(os.path.join(d, "stats.npz"), list(d_i.statistics()))
        plot_tuning_curve(res.history, "surrogate score", os.path.join(self.out, "tuning_curve.png"))
        try:
            plot_trajectory(self.out, self.plant, self.tasks[0])
        except Exception as e:  # noqa: BLE001 - a plot must not lose the tuning run
            logging.getLogger("jmpc.tune").warning("trajectory plot failed: %s", e)


def tune_model(name: str, dataset: Dataset, system: System, iters: int, seed: int, crash_cost: float = 1e3,
               kstep: int | None = None, execution: Execution = Execution(backend="inprocess"),
               out: str | None = None, resume: bool = False) -> TuneResult:
    """SMAC-tune one SysID model on 1 s open-loop RMSE (thesis 5.2): the ``sysid`` mode on a 70/15/15 split.

    The trajectories are split 70/15/15 (train/validation/test, key ``seed``); each trial fits on
    train and scores validation; the incumbent (the default configuration if ``iters`` is 0) is
    refitted on train + validation and scored on test. ``out``: the tuning run's directory (its
    ``history.jsonl``, written trial by trial, and a tuning curve); ``resume``: continue the run
    saved there (a killed run loses at most the trial it was in).
    Returns:
      :class:`TuneResult` with ``test = {"rmse", "rmse_1step", "fit_seconds"}`` and the refitted
      ``model_params``.
    Example::

        r = tune_model("arx", ds, bm.system, iters=10, seed=0); r.test["rmse"]
    """
    from jmpc.sysid.metrics import horizon_steps, one_step_rmse, rollout_rmse

    train, val, test = dataset.split((0.7, 0.15, 0.15), jax.random.split(jax.random.key(int(seed)))[0])
    k = kstep or horizon_steps(system.dt)
    # the initial design: the model's default configuration (its hand-chosen structure), then seeded
    # random ones (SMAC's own Sobol design leaves the default out)
    cs = config_space(system, models=[name], kinds=("model",), seed=int(seed))
    first = [plain(cs.get_default_configuration())]
    n_random = min(int(iters), 5) - 1
    drawn = cs.sample_configuration(n_random) if n_random > 1 else ([cs.sample_configuration()] if n_random else [])
    first += [c for c in map(plain, drawn) if c not in first]
    tuner = AutoMPC(system, [], (train, val), mode="sysid", space=SearchSpace(models=[name], initial=tuple(first)),
                    scoring=Scoring(kstep=k, crash_cost=crash_cost), execution=execution, seed=seed, out=out)
    if iters > 0:
        res = tuner.tune(int(iters), resume=resume)
    else:   # nothing to tune: the default configuration
        res = TuneResult({}, None, None, 0, 0.0, [], None)
    cfg = res.best_config or plain(tuner.space(("model",)).get_default_configuration())
    model = build_model(*split_config(cfg)["model"], system)
    full = Dataset(np.concatenate([train.x, val.x]), np.concatenate([train.u, val.u]),
                   np.concatenate([train.lengths, val.lengths]))
    t0 = time.perf_counter()
    params = jax.block_until_ready(model.fit(full, key_schedule(seed).fit))
    test_fig = {"rmse": float(rollout_rmse(model, params, test, k)), "rmse_1step": float(one_step_rmse(model, params, test)),
                "fit_seconds": time.perf_counter() - t0}
    return res._replace(best_config=cfg, model_params=params, test=test_fig)
