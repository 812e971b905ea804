"""The one SMAC3 ask/tell loop (outside jit), shared by every tuning mode and phase.

Each finished trial is appended to ``history.jsonl`` at once (flushed and fsynced). Resuming
replays the run: SMAC is asked again with the same seed and every recorded trial is told its
recorded result instead of being evaluated, so a killed run continues where it stopped without
losing or repeating trials. The incumbent's fitted model is kept (``incumbent_model.npz``), never
refitted.
"""
from __future__ import annotations

import json
import logging
import os
import time
from typing import Any, NamedTuple, Sequence

import numpy as np

from jmpc._configspace import space_size
from jmpc.tune._batch import ask_batch
from jmpc.errors import JmpcError
from jmpc.tune._backends import Execution, make_backend
from jmpc.tune._evaluate import STATUS_OK, ProblemSpec, TrialResult
from jmpc.tune._pipeline import fixed_structure_config, structure_key
from jmpc.tune._refine import Refinement, refine as refine_config
from jmpc.tune._space import plain

HISTORY = "history.jsonl"
INCUMBENT_MODEL = "incumbent_model.npz"
_log = logging.getLogger("jmpc.tune")


class Phase(NamedTuple):
    """One SMAC run over ``space`` scoring with ``spec`` (mode ``sysid``, ``end-to-end`` or ``control``)."""

    name: str
    space: Any                  # ConfigSpace.ConfigurationSpace
    spec: ProblemSpec
    trials: int
    offset: int = 0             # index of its first trial in the run's history
    unpad: bool = False         # evaluate each configuration at its own sizes
                                # (:func:`fixed_structure_config`): the focus phase


class PhaseResult(NamedTuple):
    history: list               # trial records (dicts) in index order
    best: dict | None           # the incumbent's record
    model_params: Any           # the incumbent's fitted model (NumPy pytree), kept from its trial
    stopped: bool = False       # the deadline came before the phase's last trial


def read_history(path: str) -> list:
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


def best_record(history: Sequence[dict]) -> dict | None:
    ok = [r for r in history if r["status"] == STATUS_OK]
    return min(ok, key=lambda r: (r["cost"], r["index"])) if ok else None


def _record(index: int, phase: str, config: dict, tr: TrialResult) -> dict:
    return {"index": int(index), "phase": phase, "config": config, "status": tr.status, "cost": float(tr.cost),
            "score": tr.score, "shaped": tr.shaped, "true_score": tr.true_score,
            "band": list(tr.band) if tr.band is not None else None, "seconds": float(tr.seconds),
            "message": tr.message, "compiles": int(tr.compiles),
            "loaded": int(tr.loaded), **({"true_compiles": int(tr.true_compiles)} if tr.true_compiles else {})}


def run_config(record: dict) -> dict:
    """The configuration a trial ran (``"run_config"``, where it differs from SMAC's ``"config"``:
    the focus phase's unpadded one); its fitted model and saved controller belong to it."""
    return record.get("run_config", record["config"])


def _complete(cs, config: dict) -> dict:
    """An initial configuration restricted to the space, with the Constants of its chosen classes
    (declared settings such as padded maxima, which a hand-written configuration may omit) added."""
    from ConfigSpace import Constant

    chosen = {config.get(k) for k in ("model", "objective", "optimizer")} - {None}
    values = {k: v for k, v in config.items() if k in cs}
    values.update({hp.name: hp.value for hp in cs.values() if isinstance(hp, Constant) and hp.name not in values
                   and hp.name.split(":", 1)[0] in chosen})
    return values


def _refined_trial(phase: Phase, opts: Refinement, recorded: dict | None, kept: dict, cs, history: list) -> dict | None:
    """The refinement trial due now: its record when replaying one, ``{"config": ...}`` for a new
    refined configuration, or None (nothing refined; a replayed run that refined nothing here
    finds the next SMAC trial's record instead)."""
    if recorded is not None:
        return recorded if recorded.get("origin") == "refine" else None
    t0 = time.perf_counter()
    best = kept["best"]
    try:   # from the configuration that ran (its fitted params have its shapes)
        res = refine_config(phase.spec, run_config(best), kept["params"], opts, cs)
    except Exception as e:  # noqa: BLE001 - a failed refinement costs nothing but itself
        _log.warning("refinement of trial %d failed: %s: %s", kept["best"]["index"], type(e).__name__, e)
        return None
    _log.info("refinement of trial %d: %s", kept["best"]["index"], res.message)
    if res.config is None:
        return None
    # SMAC's form: the refined numbers on the incumbent's own configuration (its padded maxima kept)
    refined = {k: res.config.get(k, v) for k, v in best["config"].items()}
    if any(r["config"] == refined for r in history):
        return None
    return {"config": refined, "origin": "refine", "refined_from": kept["best"]["index"],
            "refine_seconds": time.perf_counter() - t0, "refine_losses": res.losses}


def unseen(cs, seen: Sequence[dict], k: int, draws: int = 2000) -> list:
    """Up to ``k`` configurations of ``cs`` not among ``seen`` (plain dicts), drawn with the space's
    own random state: SMAC's ask raises once its acquisition search finds nothing new, which in a
    small discrete space (Koopman's 72 bases, ARX's ten histories) happens long before every
    configuration was tried. Empty when ``draws`` draws found none (a space fully tried)."""
    key = lambda c: json.dumps(c, sort_keys=True, default=str)   # noqa: E731
    known, out = {key(c) for c in seen}, []
    for c in cs.sample_configuration(max(2, draws)):
        k_c = key(plain(c))
        if k_c not in known:
            known.add(k_c)
            out.append(c)
            if len(out) == k:
                break
    return out


def run_phase(phase: Phase, ex: Execution, seed: int, crash_cost: float, initial: Sequence[dict] = (),
              out: str | None = None, refine: Refinement = Refinement(), prior: Sequence[dict] = (),
              incumbent: tuple | None = None, shared: dict | None = None,
              deadline: dict | None = None) -> PhaseResult:
    """SMAC ask/tell for ``phase.trials`` trials (fewer if the space is smaller); replays recorded trials.

    With ``refine.every``, after every ``refine.every`` SMAC trials the incumbent's quadratic weights
    are refined by gradient descent on the surrogate (:mod:`jmpc.tune._refine`) and the refined
    configuration is scored as the next trial (record ``"origin": "refine"``) and told to SMAC.

    ``prior``: trial records of an earlier phase, told to SMAC before its first ask (restricted to
    this phase's space; they are not re-evaluated and not part of this phase's history); with
    ``prior`` and no ``initial``, SMAC starts model-based, from them. ``incumbent``: ``(record,
    model params)`` of the earlier phase's best, the refinement's starting point until this phase
    beats it. ``shared``: a dict holding the backend across phases (``shared["backend"]``): a
    later phase with the same spec reuses its workers and their compiled programs; the caller
    closes it. ``deadline``: ``{"at": time.perf_counter() value, "new": trials evaluated so far}``,
    shared by a call's phases: past ``at``, no new trial starts once the call has evaluated one
    (so each call makes progress; recorded trials always replay); the phase then ends early,
    ``stopped`` set.
    """
    from ConfigSpace import Configuration
    from smac import HyperparameterOptimizationFacade as HPO, Scenario
    from smac.runhistory import StatusType, TrialInfo, TrialValue

    cs = phase.space
    size = space_size(cs)
    n_trials = min(phase.trials, size) if size else phase.trials
    smac_dir = os.path.join(out or os.path.join(os.getcwd(), ".jmpc_smac"), "smac", phase.name)
    scenario = Scenario(cs, deterministic=True, n_trials=n_trials + 1, seed=seed, crash_cost=crash_cost,
                        output_directory=smac_dir)
    try:
        # SMAC refuses an initial design larger than the budget: the first n_trials of it
        extra = [Configuration(cs, values=_complete(cs, c)) for c in list(initial)[:n_trials]]
    except Exception as e:  # noqa: BLE001 - ConfigSpace's own error names the value
        raise JmpcError(f"initial configuration is not in the space: {e}") from None
    design = (HPO.get_initial_design(scenario, n_configs=0, additional_configs=extra) if extra or prior
              else HPO.get_initial_design(scenario, n_configs=min(5, n_trials) if size else None))
    smac = HPO(scenario, target_function=lambda config, seed=0: 0.0, overwrite=True, logging_level=40,
               intensifier=HPO.get_intensifier(scenario, max_config_calls=1), initial_design=design)
    hist_path = os.path.join(out, HISTORY) if out else None
    recorded = {r["index"]: r for r in (read_history(hist_path) if hist_path else []) if r.get("phase") == phase.name}
    status_map = {STATUS_OK: StatusType.SUCCESS, "timeout": StatusType.TIMEOUT}
    history: list = []
    kept = {"best": None, "params": None}
    if incumbent is not None:
        kept.update(best=incumbent[0], params=incumbent[1])
    model_path = os.path.join(out, phase.name + "_" + INCUMBENT_MODEL) if out else None
    if model_path and os.path.exists(model_path) and recorded:
        from jmpc.io import load_pytree
        try:
            saved = load_pytree(model_path)
            if recorded.get(int(saved["index"])) is not None:
                kept = {"best": recorded[int(saved["index"])], "params": saved["params"]}
        except Exception as e:  # noqa: BLE001 - e.g. a file cut short by an older jmpc killed mid-write
            _log.warning("resume: %s is unreadable (%s); the incumbent's model is refitted at the end",
                         model_path, e)
    backend, bar = (shared or {}).get("backend"), None
    if ex.progress:
        from tqdm import tqdm
        bar = tqdm(total=n_trials, initial=min(len(recorded), n_trials), desc=f"tune[{phase.name}]", unit="trial",
                   dynamic_ncols=True)

    def keep(rec, tr: TrialResult):
        best = kept["best"]
        if rec["status"] == STATUS_OK and (best is None or (rec["cost"], rec["index"]) < (best["cost"], best["index"])):
            kept.update(best=rec, params=tr.model_params)
            if model_path and tr.model_params is not None:
                from jmpc.io import save_pytree
                save_pytree(model_path, {"index": np.asarray(rec["index"]), "params": tr.model_params})

    def evaluate(configs: list, indices: list, extra: dict | None = None) -> list:
        """Trial records of ``configs`` (history ``indices``), run by the backend."""
        nonlocal backend
        if backend is None:   # its evaluator knows the run's best so far: a resumed run's new trials get a
            # true score only when they beat every trial before them, replayed ones included (also when
            # no incumbent model was saved, as in a decoupled run's control phase, whose model is fixed)
            best = best_record([r for r in recorded.values() if r["index"] < min(indices)]
                               + ([] if kept["best"] is None else [kept["best"]]))
            backend = make_backend(phase.spec if best is None else phase.spec._replace(best_known=float(best["cost"])), ex)
        if shared is not None:
            shared["backend"] = backend
        results: dict = {}
        groups: dict = {}
        # the focus phase's structure is fixed: it runs at the tuned sizes, not the maxima (the same
        # plans and fits); the record keeps SMAC's configuration and, apart, the one that ran
        run = [fixed_structure_config(c) for c in configs] if phase.unpad else configs
        for b, c in enumerate(run):
            groups.setdefault(structure_key(c), []).append(b)
        # in-process: one job in trial order (the evaluator groups structures itself, and a new
        # incumbent, the only trial a known plant scores, is one that beats every earlier trial)
        jobs = list(groups.values()) if backend.name != "inprocess" else [list(range(len(run)))]

        def on_result(j, p, tr: TrialResult):
            b = jobs[j][p]
            rec = results[b] = {**_record(indices[b], phase.name, configs[b], tr), **(extra or {}),
                                **({"run_config": run[b]} if run[b] != configs[b] else {})}
            if hist_path:
                with open(hist_path, "a") as fh:
                    fh.write(json.dumps(rec) + "\n")
                    fh.flush()
                    os.fsync(fh.fileno())
            keep(rec, tr)
            if deadline is not None:
                deadline["new"] += 1
            if bar is not None:
                bar.set_postfix(best=None if kept["best"] is None else round(kept["best"]["score"], 3))
                bar.update(1)

        backend.run([[run[b] for b in job] for job in jobs], on_result)
        return [results[b] for b in range(len(configs))]

    def tell(info, r):
        smac.tell(info, TrialValue(cost=float(r["cost"]), time=float(r["seconds"]),
                                   status=status_map.get(r["status"], StatusType.CRASHED)))
        history.append(r)

    for r in prior:   # an earlier phase's trials: SMAC's model starts from them
        try:
            conf = Configuration(cs, values=_complete(cs, r["config"]))
        except Exception:  # noqa: BLE001 - a record outside this space tells nothing here
            continue
        smac.tell(TrialInfo(conf, seed=0), TrialValue(cost=float(r["cost"]), time=float(r["seconds"]),
                                                        status=status_map.get(r["status"], StatusType.CRASHED)))
    stopped = False

    def late() -> bool:
        nonlocal stopped
        if deadline is not None and deadline["new"] > 0 and time.perf_counter() >= deadline["at"]:
            if not stopped:
                _log.warning("%s phase: the walltime is up after %d of its %d trials; the run keeps them and "
                             "resuming it goes on", phase.name, len(history), n_trials)
            stopped = True
        return stopped

    try:
        i, since = 0, 0
        while i < n_trials:
            B = min(ex.batch, n_trials - i)
            infos = ask_batch(smac, B, 1 if size else ex.batch_pool)   # a finite space: no pool to spend
            if not infos:   # SMAC finds no configuration it has not asked: draw unseen ones at random
                infos = [TrialInfo(c, seed=0) for c in unseen(cs, [r["config"] for r in history], B)]
                if not infos:   # every configuration of the space has been tried: the phase is done
                    _log.info("%s phase: every configuration of the space was tried (%d trials)", phase.name, i)
                    break
                _log.info("%s phase: SMAC proposed nothing new at trial %d; %d unseen configuration(s) drawn at random",
                          phase.name, phase.offset + i, len(infos))
            B = len(infos)
            configs = [plain(info.config) for info in infos]
            results: dict = {}
            for b in range(B):
                r = recorded.get(phase.offset + i + b)
                if r is not None:
                    if r["config"] != configs[b]:
                        _log.warning("resume: trial %d differs from the replayed ask; using the record", phase.offset + i + b)
                        infos[b] = TrialInfo(Configuration(cs, values=_complete(cs, r["config"])), seed=infos[b].seed)
                        configs[b] = r["config"]
                    results[b] = r
            todo = [b for b in range(B) if b not in results]
            if todo and late():   # a new trial would start past the deadline: stop here
                for b in sorted(results):   # the batch's replayed trials stay in the run
                    tell(infos[b], results[b])
                break
            if todo:
                for b, rec in zip(todo, evaluate([configs[b] for b in todo], [phase.offset + i + b for b in todo])):
                    results[b] = rec
            for b in range(B):
                tell(infos[b], results[b])
            i, since = i + B, since + B
            if refine.every and since >= refine.every and i < n_trials and kept["best"] is not None:
                since = 0
                r = _refined_trial(phase, refine, recorded.get(phase.offset + i), kept, cs, history)
                if r is None:
                    continue
                if "status" not in r:    # a new refined configuration: score it like any trial
                    if late():
                        break
                    r = evaluate([r.pop("config")], [phase.offset + i], r)[0]
                    _log.info("refinement trial %d: %s", r["index"], r["status"])
                tell(TrialInfo(Configuration(cs, values=_complete(cs, r["config"])), seed=0), r)
                i += 1
    finally:
        if backend is not None and shared is None:
            backend.close()
        if bar is not None:
            bar.close()
    best = best_record(history)
    params = kept["params"] if (best is not None and kept["best"] is not None
                                and kept["best"]["index"] == best["index"]) else None
    return PhaseResult(history, best, params, stopped)
