"""Thesis Fig. 6.1 (ensemble-based tuning, cart-pole) and Fig. 6.2 (multi-task cart-pole) with jmpc's tuner.

The protocol is ``benchmarks/tuning.py``'s fixed-structure one with ``--affine`` (MLP 2 x 64 tanh,
control-affine, quadratic objective, iLQR horizon 20; the surrogate: the MLP component's default
configuration, control-affine; ``--horizon free`` tunes the iLQR horizon too, 5-40 in one padded
program, as the thesis's iLQR space has it): random-control data (``--trajectories`` x 200 steps, key
``1000 + seed``), split 50/50 by trajectory into D_I and D_H, SMAC end-to-end (Sobol initial
design, then model-based; no hand-set hints, as in ``benchmarks/tuning.py`` and ``jmpc tune``).

- Fig. 6.1 (thesis 6.1.1; the thesis plots HalfCheetah, this is the cart-pole swing-up): a
  surrogate ensemble of 10 bootstrap members of D_H, aggregate ``p80``. Per iteration the
  incumbent's p80, its ensemble 20-80 % band and its true score (:func:`jmpc.plots.incumbent_curve`,
  drawn by :func:`jmpc.plots.plot_tuning_curve`); reported: the fraction of iterations whose true
  score lies inside the band (edges included).
- Fig. 6.2 (thesis 6.2.1): ONE controller tuned over the five goals of
  :func:`jmpc.benchmarks.cartpole.multitask_tasks` (cart at x = -6, -3, 0, 3, 6), ensemble of 4,
  aggregate median over members x goals. Trial records hold only the aggregate true score (the
  median over goals), so each distinct incumbent is re-scored per goal on the true plant, its model
  refitted on D_I with the tuner's fit key (what its trial did; the median over goals is checked
  against the recorded true score); the per-goal table scores the saved final controller (its kept
  model). Baselines: the same protocol tuned on each goal alone. The
  issue's target: every goal's multi-task true score within 2 of its single-task one (read as
  multi - single <= 2: being better is no failure).
  Beside the true scores, the per-goal table gives the final multi-task controller's J on the
  run's own surrogate ensemble (median over its members, per goal; the aggregate over members x
  goals is checked against the recorded surrogate score), so a reader sees where the surrogate
  misjudges a goal.

Writes ``OUT/ensemble_tasks.md``, ``OUT/ensemble_tasks.json`` (raw numbers), ``OUT/ensemble_fig61.png``
and ``OUT/ensemble_fig62.png``; the tuner runs go to ``--runs`` (default
``runs/ensemble_tasks/<mode>/seed<k>``; an interrupted run resumes).

    PYTHONHASHSEED=0 .venv/bin/python benchmarks/ensemble_tasks.py            # full: 500 traj., 100 iterations
    PYTHONHASHSEED=0 .venv/bin/python benchmarks/ensemble_tasks.py --quick    # 200 traj., 20 iterations
    PYTHONHASHSEED=0 .venv/bin/python benchmarks/ensemble_tasks.py --only fig62 --start portfolio \
        --out docs/results/ensemble_tasks_portfolio   # Fig. 6.2, each run's first trial at the task's weights
    PYTHONHASHSEED=0 .venv/bin/python benchmarks/ensemble_tasks.py --only fig62 --horizon free \
        --out docs/results/ensemble_tasks_horizon     # Fig. 6.2 with the iLQR horizon tuned (5-40)
    PYTHONHASHSEED=0 .venv/bin/python benchmarks/ensemble_tasks.py --only fig62 --aggregate mean \
        --singles docs/results/ensemble_tasks/ensemble_tasks.json --out /tmp/f62mean
        # the multi-task run's aggregate set to the mean over members x goals (the thesis: median), its
        # single-task baselines read from an earlier report of the same settings instead of re-run

``--aggregate`` changes only the multi-task run's aggregate (``jmpc.tasks.AGGREGATES``): the median
over members x goals leaves every goal above the median without pull on the search, while the mean
or a ``cvarXX`` weighs each goal, and a nested ``median/worst`` scores a configuration by its worst
goal (each goal's median over the members, then the maximum over the goals). The single-task baselines keep the median over their members, so
they are the same runs whatever ``--aggregate`` says, and ``--singles FILE`` takes them from an earlier
report (``ensemble_tasks.json``) whose seed, start, horizon, iterations, trajectories and goals match.
    .venv/bin/python benchmarks/ensemble_tasks.py --smoke --out /tmp/et       # the test's: 40 traj., 3 iterations
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from typing import NamedTuple

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _report import finite_or_none as _num  # noqa: E402

#: per mode: trajectories, iterations, Fig. 6.1 and Fig. 6.2 ensemble sizes, goals (cart x) of Fig. 6.2
MODES = {
    "smoke": dict(trajectories=40, iters=3, ensemble61=2, ensemble62=2, goals=(-6.0, 6.0)),
    "quick": dict(trajectories=200, iters=20, ensemble61=10, ensemble62=4, goals=(-6.0, -3.0, 0.0, 3.0, 6.0)),
    "full": dict(trajectories=500, iters=100, ensemble61=10, ensemble62=4, goals=(-6.0, -3.0, 0.0, 3.0, 6.0)),
}
BAND_TARGET = 0.8     # "consistently falls within the range" read as >= 80 % of the iterations
CEILING = 201.0       # J of a closed loop that never reaches the goal (201 visited states)
WITHIN = 2.0          # the "within 2 of the single-task score"


def protocol(hidden: int = 64, horizon: int | None = 20, start: str = "sobol"):
    """(SearchSpace, Scoring kwargs) of ``benchmarks/tuning.py --affine`` (its non-auto branch).

    ``benchmarks/tuning.py`` builds these inside its ``main``; the same values are spelled here.
    ``horizon=None``: the iLQR horizon is tuned too (Table 4.1's one iLQR hyperparameter, 5-40,
    padded to 40, so every horizon shares one compiled program).
    ``start="portfolio"``: the first trial is the protocol's defaults with the task's weights
    (:func:`jmpc.tune._portfolio.task_weights`, as a class-free ``jmpc tune`` starts) instead of
    SMAC's Sobol design.
    """
    from jmpc.sysid.mlp import config_space as mlp_space
    from jmpc.tune import SearchSpace

    fixed = {"mlp:numhiddenlayers": 2, "mlp:hiddensize1": hidden, "mlp:hiddensize2": hidden,
             "mlp:activation": "tanh", "mlp:controlaffine": "yes"}
    if horizon is not None:
        fixed["ilqr:horizon"] = int(horizon)
    surrogate = dict(mlp_space().get_default_configuration())
    surrogate["controlaffine"] = "yes"
    return (SearchSpace(["mlp"], ["quad"], ["ilqr"], fixed=fixed, portfolio=start == "portfolio"),
            {"surrogate": "mlp", "surrogate_config": surrogate})


def split_data(bm, trajectories: int, seed: int, holdout: float = 0.5):
    """(D_I, D_H) as the tuner splits them (``key_schedule(seed).split``), data key ``1000 + seed``."""
    import jax

    from jmpc.tune import key_schedule

    data = bm.generate(jax.random.key(1000 + seed), trajectories, 200)
    return data.split((1.0 - holdout, holdout), key_schedule(seed).split)


def tune(bm, tasks, data, ensemble: int, how: str, iters: int, seed: int, backend: str, out: str, progress: bool,
         start: str = "sobol", horizon: int | None = 20):
    """(result, wall seconds of this call, trials replayed from ``out``): one end-to-end run of the
    protocol; resumes ``out`` when it holds a history."""
    from jmpc.tune import AutoMPC, Execution, Scoring

    space, scoring = protocol(horizon=horizon, start=start)
    path = os.path.join(out, "history.jsonl")
    resume = os.path.exists(path)
    replayed = 0
    if resume:
        with open(path) as fh:
            replayed = sum(1 for line in fh if line.strip())
    t0 = time.perf_counter()
    res = AutoMPC(bm.system, list(tasks), data, space=space,
                  scoring=Scoring(**scoring, ensemble=ensemble, aggregate=how),
                  execution=Execution(backend, progress=progress), plant=bm.plant, seed=seed, out=out
                  ).tune(iters, resume=resume)
    return res, time.perf_counter() - t0, replayed


def incumbents(history: list) -> list:
    """Per iteration, the incumbent's trial record (:func:`jmpc.plots.incumbent_records`)."""
    from jmpc.plots import incumbent_records

    return incumbent_records(history)


def trial_stats(history: list, wall: float, replayed: int = 0) -> dict:
    s = [r["seconds"] for r in history]
    return {"trials": len(history), "wall_s": wall, "replayed": replayed, "first_trial_s": s[0] if s else None,
            "median_trial_s": float(np.median(s[1:])) if len(s) > 1 else None,
            "failed": sum(r["status"] != "success" for r in history)}


def refitted_params(config: dict, bm, tasks, d_i, seed: int):
    """(pipeline, controller params stacked over ``tasks``) of ``config``, its model refitted on D_I
    with the tuner's fit key (what its trial fitted)."""
    import jax
    import jax.numpy as jnp

    from jmpc.tune import build_pipeline, key_schedule

    pipe = build_pipeline(config, bm.system)
    mp = pipe.model.fit(d_i, key_schedule(seed).fit)
    stats = d_i.statistics()
    cps = [pipe.params(mp, t, stats) for t in tasks]
    return pipe, jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *cps)


class Deployed(NamedTuple):
    """The saved controller as :func:`jmpc.tune.load_controller` rebuilds it (the tuned sizes,
    unpadded), in the place of a pipeline for :func:`true_per_task` and :func:`surrogate_per_task`."""
    controller: object
    key: tuple


def saved_params(directory: str, tasks) -> tuple:
    """(the saved controller in ``directory`` as :class:`Deployed`, its params stacked over ``tasks``).

    Its params belong to that controller only: a padded pipeline's controller reads the tuned
    horizon from ``params.solver["horizon"]``, which the deployed (unpadded) params do not hold, so
    it would plan over ``horizon_max`` instead."""
    import jax
    import jax.numpy as jnp

    from jmpc.tune import load_controller

    loaded = [load_controller(directory, i) for i in range(len(tasks))]
    cps = jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *[c.params for c in loaded])
    return Deployed(loaded[0].controller, ("deployed", os.path.abspath(directory))), cps


def true_per_task(pipe, cps, bm, tasks, seed: int, cache: dict) -> list:
    """True-plant J per task (median over its initial states) of controller params ``cps`` stacked
    over ``tasks``: every task x initial state in one jitted call, with the tuner's rollout key (as
    its evaluator scores the true plant); one program per ``pipe.key``."""
    import jax
    import jax.numpy as jnp

    from jmpc.sim import batched_closed_loop
    from jmpc.tune import key_schedule

    if pipe.key not in cache:
        ctrl, steps, step = pipe.controller, tasks[0].steps, bm.plant.step
        cache[pipe.key] = jax.jit(lambda pp, cp, x0s, k: batched_closed_loop(step, pp, ctrl, cp, x0s, steps, k))
    one = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], bm.plant.params)
    ro = cache[pipe.key](one, cps, jnp.asarray(np.stack([t.init_states for t in tasks])), key_schedule(seed).rollout)
    return [float(np.median(v)) for v in _task_scores(ro, tasks)[0]]


def _task_scores(ro, tasks) -> np.ndarray:
    """(M, K, S) task metric of each member x task x initial state of a batched rollout."""
    xs, us = np.asarray(ro.xs), np.asarray(ro.us)      # to the host once, not per closed loop
    return np.array([[[float(t.score(xs[m, i, j], us[m, i, j])) for j in range(t.init_states.shape[0])]
                      for i, t in enumerate(tasks)] for m in range(xs.shape[0])])


def surrogate_per_task(directory: str, pipe, cps, tasks, seed: int, how: str) -> tuple:
    """(per task, the median over the surrogate members of its J; the run's aggregate ``how`` over
    every member x task) for the controller params ``cps`` stacked over ``tasks``, on the surrogate
    ensemble saved in ``directory`` (``surrogate.npz``) with the tuner's rollout key, as its
    evaluator scores a trial. The aggregate is checked against the run's final surrogate score."""
    import jax
    import jax.numpy as jnp

    from jmpc.sim import batched_closed_loop
    from jmpc.tasks import aggregate
    from jmpc.tune import key_schedule
    from jmpc.tune._pipeline import build_model
    from jmpc.tune._store import load_pytree

    with open(os.path.join(directory, "controller", "controller.json")) as fh:
        name, cfg = json.load(fh)["surrogate"]
    members = jax.tree_util.tree_map(jnp.asarray, load_pytree(os.path.join(directory, "surrogate.npz")))
    dyn = build_model(name, cfg, tasks[0].system)
    run = jax.jit(lambda mp, cp, x0s, k: batched_closed_loop(dyn, mp, pipe.controller, cp, x0s, tasks[0].steps, k))
    ro = run(members, cps, jnp.asarray(np.stack([t.init_states for t in tasks])), key_schedule(seed).rollout)
    J = _task_scores(ro, tasks)      # (M, K, S)
    return [float(np.median(J[:, i])) for i in range(len(tasks))], aggregate(J, how)


# ----------------------------------------------------------------------------------------------

def fig61(bm, data, cfg: dict, args, runs: str) -> dict:
    """Ensemble tuning, p80 of ``ensemble61`` members; per-iteration curves and the band fraction."""
    from jmpc.plots import band_coverage, plot_tuning_curve

    res, wall, replayed = tune(bm, [bm.task], data, cfg["ensemble61"], "p80", cfg["iters"], args.seed, args.backend,
                     os.path.join(runs, "fig61"), args.progress, args.start, args.horizon)
    c = band_coverage(res.history)
    lo, hi, true, defined, inside = c["band"][:, 0], c["band"][:, 1], c["true_score"], c["defined"], c["inside"]
    plot_tuning_curve(res.history, "surrogate p80", os.path.join(args.out, "ensemble_fig61.png"))
    finite_true = true[np.isfinite(true)]
    return {
        "ensemble": cfg["ensemble61"], "aggregate": "p80", "task": bm.task.name,
        "curve": {"iteration": [int(i) for i in c["iteration"]], "score": [_num(v) for v in c["score"]],
                  "band_p20": [_num(v) for v in lo], "band_p80": [_num(v) for v in hi],
                  "true_score": [_num(v) for v in true],
                  "in_band": [bool(v) if d else None for v, d in zip(inside, defined)]},
        "band_iterations": c["iterations"], "inside_iterations": c["inside_iterations"],
        "band_fraction": c["fraction"],
        "first_true": float(finite_true[0]) if finite_true.size else None,
        "final_true": res.true_score, "final_surrogate": res.surrogate_score, "best_config": res.best_config,
        "run": trial_stats(res.history, wall, replayed), "run_dir": res.out,
    }


def _over(how: str) -> str:
    """The aggregate in words: a flat one pools members x goals, a nested one reduces each goal first."""
    if "/" in how:
        within, across = how.split("/")
        return f"{how} ({within} over each goal's members, then {across} over the goals)"
    return f"{how} over members x goals"


def fig62(bm, data, cfg: dict, args, runs: str) -> dict:
    """Multi-task tuning over the goals, median of ``ensemble62`` members x goals, and single-task baselines."""
    from jmpc.benchmarks.cartpole import multitask_tasks

    every = multitask_tasks()
    tasks = [t for t in every if float(t.goal[2]) in cfg["goals"]]
    goals = [float(t.goal[2]) for t in tasks]
    E, how = cfg["ensemble62"], args.aggregate
    res, wall, replayed = tune(bm, tasks, data, E, how, cfg["iters"], args.seed, args.backend,
                     os.path.join(runs, "fig62", "multitask" + ("" if how == "median" else "-" + how.replace("/", "_"))), args.progress, args.start, args.horizon)
    rows, cache, scored, pipe = incumbents(res.history), {}, {}, None
    for r in rows:
        if r is not None and r["index"] not in scored:
            pipe, cps = refitted_params(r["config"], bm, tasks, data[0], args.seed)
            scored[r["index"]] = true_per_task(pipe, cps, bm, tasks, args.seed, cache)
    per_it = [scored[r["index"]] if r is not None else None for r in rows]
    rec_true = [None if r is None else r.get("true_score") for r in rows]
    from jmpc.tasks import aggregate

    # the tuner's recorded true score aggregates the goals as the run does (one initial state per goal)
    agree = [abs(aggregate(np.asarray(p), how) - t) < 1e-4 * max(1.0, abs(t))
             for p, t in zip(per_it, rec_true) if p is not None and t is not None]
    # the table's per-goal scores: the saved controller (its kept model, not a refit), on the true plant
    final_goal, final_sur, sur_agg = [None] * len(goals), [None] * len(goals), None
    if res.best_config and pipe is not None:
        deployed, final_cps = saved_params(res.out, tasks)
        final_goal = true_per_task(deployed, final_cps, bm, tasks, args.seed, cache)
        final_sur, sur_agg = surrogate_per_task(res.out, deployed, final_cps, tasks, args.seed, how)
    curve = {"iteration": [i + 1 for i in range(len(rows))],
             "score": [None if r is None else _num(r.get("score")) for r in rows],
             "true_median": [None if p is None else float(np.median(p)) for p in per_it],
             "true_min": [None if p is None else float(min(p)) for p in per_it],
             "true_max": [None if p is None else float(max(p)) for p in per_it],
             "true_recorded": [_num(v) if v is not None else None for v in rec_true],
             "true_per_goal": per_it}
    single = dict(args.singles["fig62"]["single"]) if args.singles else {}
    for t, gx in zip(tasks, goals):
        if f"{gx:+g}" in single:
            continue
        rs, ws, rp = tune(bm, [t], data, E, "median", cfg["iters"], args.seed, args.backend,
                      os.path.join(runs, "fig62", f"single_x{gx:+g}"), args.progress, args.start, args.horizon)
        single[f"{gx:+g}"] = {"true_score": rs.true_score, "surrogate_score": rs.surrogate_score,
                              "curve_true": [_num(v) for v in _curve_true(rs.history)],
                              "best_config": rs.best_config, "run": trial_stats(rs.history, ws, rp), "run_dir": rs.out}
    per_goal = []
    for gx, m, ms in zip(goals, final_goal, final_sur):
        s = single[f"{gx:+g}"]["true_score"]
        d = None if m is None or s is None else m - s
        per_goal.append({"goal_x": gx, "multitask_true": m, "multitask_surrogate": ms,
                         "single_surrogate": single[f"{gx:+g}"]["surrogate_score"], "single_true": s, "difference": d,
                         "within_2": None if d is None else bool(d <= WITHIN)})
    _plot62(curve, per_goal, os.path.join(args.out, "ensemble_fig62.png"), how)
    return {"ensemble": E, "aggregate": how, "single_aggregate": "median",
            "singles_from": args.singles_path, "goals": goals, "curve": curve, "per_goal": per_goal,
            "all_within_2": all(p["within_2"] for p in per_goal) if per_goal else None,
            "final_true": res.true_score, "final_surrogate": res.surrogate_score,
            "final_surrogate_recomputed": sur_agg,
            "rescore_agrees": [sum(agree), len(agree)],
            "best_config": res.best_config, "run": trial_stats(res.history, wall, replayed), "run_dir": res.out,
            "single": single}


def _curve_true(history):
    from jmpc.plots import incumbent_curve

    return incumbent_curve(history)["true_score"]


def _plot62(curve: dict, per_goal: list, path: str, how: str = "median") -> str:
    """Left: the incumbent's true score per iteration, median over goals (line) and range (shaded),
    and its surrogate aggregate ``how`` (dotted); right: per goal, multi-task vs single-task true score."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # each value holds until the next trial, the last over one more (as plot_tuning_curve draws them)
    f = lambda k: np.array([np.nan if v is None else v for v in curve[k] + curve[k][-1:]], float)   # noqa: E731
    it = np.append(curve["iteration"], curve["iteration"][-1] + 1) if curve["iteration"] else np.array([])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [3, 2]})
    ax.fill_between(it, f("true_min"), f("true_max"), step="post", alpha=0.25, label="true score, range over goals")
    ax.step(it, f("true_median"), where="post", label="true score, median over goals")
    ax.step(it, f("score"), where="post", ls=":", label=f"surrogate {how} (members x goals)")
    ax.set_xlabel("tuning iteration")
    ax.set_ylabel("J (steps outside the goal region)")
    ax.set_title("multi-task cart-pole: incumbent")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    x = np.arange(len(per_goal))
    val = lambda k: [np.nan if p[k] is None else p[k] for p in per_goal]   # noqa: E731
    bx.bar(x - 0.2, val("multitask_true"), 0.4, label="multi-task controller")
    bx.bar(x + 0.2, val("single_true"), 0.4, label="tuned on the goal alone")
    bx.set_xticks(x, [f"x = {p['goal_x']:g}" for p in per_goal])
    bx.set_ylabel("true J")
    bx.set_title("final controllers per goal")
    bx.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    bx.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------------------------

def _fmt(v, spec=".3g"):
    return "-" if v is None else format(v, spec)


def write_markdown(path: str, rep: dict, rendered: str | None = None) -> None:
    L = ["# Thesis Fig. 6.1 and Fig. 6.2 with jmpc: ensemble-based and multi-task tuning (cart-pole)", "",
         f"Command: `{rep['command']}`  ",
         *([f"This page{' and its plot' if '--redraw' in rendered else ''}, from the run's JSON: `{rendered}`  "]
           if rendered else []), f"Mode: {rep['mode']}; seed {rep['seed']}; backend {rep['backend']}; "
         f"{rep['trajectories']} trajectories x 200 steps, {rep['iters']} iterations per run.  ",
         f"Machine: {rep['machine']['platform']}, {rep['machine']['cpus']} CPUs, JAX {rep['machine']['jax']} on "
         f"{rep['machine']['devices']}.  ", f"Wall time: {rep['wall_s']:.0f} s.", "",
         "Protocol: `benchmarks/tuning.py --affine` (MLP 2 x 64 tanh control-affine + quadratic + iLQR "
         + (f"horizon {rep.get('horizon', 20)}" if rep.get("horizon", 20) is not None
            else "with its horizon tuned (5-40, padded to 40: one program)") + ", "
         "surrogate = the MLP component's default configuration, control-affine, on bootstrap resamples of D_H; "
         "50/50 split; " + ("SMAC Sobol initial design then model-based, no hand-set hints" if rep.get("start", "sobol") == "sobol"
                             else "first trial: the protocol's defaults with the task's weights (`--start portfolio`), then SMAC model-based")
         + "). The thesis shows Fig. 6.1 on "
         "HalfCheetah (1000 trajectories, 2 trials); here it is the cart-pole swing-up, one seed.", ""]
    if "fig61" in rep:
        r = rep["fig61"]
        frac, n = r["band_fraction"], r["band_iterations"]
        # a band and a true score both at the ceiling (no trial swung up) say nothing about the band
        swung = any(v is not None and v < CEILING for v in r["curve"]["true_score"])
        met = frac is not None and frac >= BAND_TARGET and swung
        improved = r["first_true"] is not None and r["final_true"] is not None and r["final_true"] < r["first_true"]
        L += [f"## Fig. 6.1: ensemble of {r['ensemble']}, aggregate {r['aggregate']}", "",
              "| | thesis | jmpc | |", "|---|---|---|---|",
              f"| true score inside the surrogate 20-80 % band | \"consistently falls within the range of estimates\" "
              f"| {r['inside_iterations']} of {n} iterations ({_fmt(frac, '.0%') if frac is not None else '-'}) "
              f"| {'met' if met else 'not met'} (>= {BAND_TARGET:.0%}"
              f"{'' if swung else '; no trial swung up, so band and score sit at the ceiling'}) |",
              f"| true score improves over tuning | \"significant improvements in true dynamics performance\" "
              f"| {_fmt(r['first_true'])} -> {_fmt(r['final_true'])} | {'met' if improved else 'not met'} |", "",
              f"Final incumbent: surrogate p80 {_fmt(r['final_surrogate'])}, true {_fmt(r['final_true'])}; "
              f"{r['run']['trials']} trials ({r['run']['failed']} failed) in {r['run']['wall_s']:.0f} s.", "",
              "![Fig. 6.1](ensemble_fig61.png)", "",
              "Iterations where the incumbent changes:", "",
              "| iteration | surrogate p80 | band 20-80 | true | inside |", "|---|---|---|---|---|"]
        c, prev = r["curve"], None
        for i in range(len(c["iteration"])):
            key = (c["score"][i], c["band_p20"][i], c["band_p80"][i], c["true_score"][i])
            if key != prev and c["score"][i] is not None:
                inside = c["in_band"][i]
                L.append(f"| {c['iteration'][i]} | {_fmt(c['score'][i])} | {_fmt(c['band_p20'][i])} - "
                         f"{_fmt(c['band_p80'][i])} | {_fmt(c['true_score'][i])} | "
                         f"{'-' if inside is None else ('yes' if inside else 'no')} |")
            prev = key
        L.append("")
    if "fig62" in rep:
        r = rep["fig62"]
        vals = [p["multitask_true"] for p in r["per_goal"] if p["multitask_true"] is not None]
        spread = (max(vals) - min(vals)) if vals else None
        met = bool(r["all_within_2"])
        med = [v for v in r["curve"]["true_median"] if v is not None]
        progress = len(med) > 1 and med[-1] < med[0]
        sur = any(p.get("multitask_surrogate") is not None for p in r["per_goal"])
        L += [f"## Fig. 6.2: one controller for goals x = {', '.join(f'{g:g}' for g in r['goals'])}; "
              f"ensemble of {r['ensemble']}, aggregate {_over(r['aggregate'])}", "",
              "| | thesis | jmpc | |", "|---|---|---|---|",
              f"| consistent performance on every goal | \"a controller which achieves consistent performance across "
              f"all tasks\" | true J per goal {', '.join(_fmt(v) for v in vals)} (range {_fmt(spread)}) "
              f"| {'met' if met else 'not met'} (issue: every goal within {WITHIN:g} of its single-task score) |",
              f"| the median over goals improves | \"consistent progress in improving the median task performance\" "
              f"| {_fmt(med[0] if med else None)} -> {_fmt(med[-1] if med else None)} "
              f"| {'met' if progress else 'not met'} |", "",
              "| goal x | multi-task true J | single-task true J | multi - single | within 2 |"
              + (" multi-task surrogate J (median of members) | single-task surrogate J |" if sur else ""),
              "|---|---|---|---|---|" + ("---|---|" if sur else "")]
        for p in r["per_goal"]:
            w = p["within_2"]
            L.append(f"| {p['goal_x']:g} | {_fmt(p['multitask_true'])} | {_fmt(p['single_true'])} | "
                     f"{_fmt(p['difference'], '+.3g') if p['difference'] is not None else '-'} | "
                     f"{'-' if w is None else ('yes' if w else 'no')} |"
                     + (f" {_fmt(p.get('multitask_surrogate'))} | {_fmt(p.get('single_surrogate'))} |" if sur else ""))
        if sur:
            L += ["", "The surrogate columns: the same final controllers on the run's surrogate ensemble (the "
                  "single-task runs' own final surrogate scores, the median over their members). Recomputed "
                  f"here, the multi-task run's {_over(r['aggregate'])} is "
                  f"{_fmt(r.get('final_surrogate_recomputed'))}, against its recorded {_fmt(r['final_surrogate'])}."]
        ok, tot = r["rescore_agrees"]
        L += ["", f"Multi-task run: {r['run']['trials']} trials ({r['run']['failed']} failed) in "
              f"{r['run']['wall_s']:.0f} s" + (f" of this call, which replayed {r['run']['replayed']} of them from the "
                                               "run directory (the rest is the re-scoring below)"
                                               if r['run'].get('replayed') else "") + f"; final surrogate {r['aggregate']} {_fmt(r['final_surrogate'])}, true "
              f"{r['aggregate']} {_fmt(r['final_true'])}. Per-goal true scores of each incumbent come from refitting its model "
              f"(their {r['aggregate']} equals the recorded true score for {ok} of {tot} incumbents); the table's come from "
              "the saved controller. Single-task runs: "
              + "; ".join(f"x = {k}: {v['run']['trials']} trials, {v['run']['wall_s']:.0f} s" for k, v in r["single"].items())
              + (f" (aggregate median over their {r['ensemble']} members; read from `{r['singles_from']}`, an earlier "
                 "report of the same seed, start, horizon, iterations, trajectories and goals, not re-run here)"
                 if r.get("singles_from") else "") + ".", "", "![Fig. 6.2](ensemble_fig62.png)", ""]
    L += [*(x for n in rep.get("notes", []) for x in (n, "")), "Raw numbers: `ensemble_tasks.json`.", ""]
    with open(path, "w") as fh:
        fh.write("\n".join(L))


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--smoke", action="store_true", help="tiny (the test's): 40 trajectories, 3 iterations, ensembles of 2, 2 goals")
    g.add_argument("--quick", action="store_true", help="minutes: 200 trajectories, 20 iterations")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "results"))
    ap.add_argument("--runs", default=None, help="tuner output directories (default runs/ensemble_tasks/<mode>/seed<k>, "
                                                 "OUT/runs with --smoke)")
    ap.add_argument("--only", choices=("fig61", "fig62"), default=None)
    ap.add_argument("--start", choices=("sobol", "portfolio"), default="sobol",
                    help="each run's first trials: SMAC's Sobol design, or the defaults with the task's weights")
    ap.add_argument("--horizon", default="20", metavar="N|free",
                    help="the iLQR horizon: fixed at N (default 20, benchmarks/tuning.py --affine's), or 'free': "
                         "tuned 5-40 like the thesis's other iLQR hyperparameters (one padded program)")
    ap.add_argument("--backend", default=None, help="inprocess (default with --smoke) | process (default otherwise)")
    ap.add_argument("--iters", type=int, default=None, help="override the mode's iterations per run")
    ap.add_argument("--trajectories", type=int, default=None, help="override the mode's trajectories")
    ap.add_argument("--goals", type=float, nargs="+", default=None, help="override the mode's goals (cart x)")
    ap.add_argument("--render", default=None, metavar="JSON",
                    help="only rewrite ensemble_tasks.md beside this earlier ensemble_tasks.json (no tuning)")
    ap.add_argument("--redraw", action="store_true", help="with --render: redraw ensemble_fig62.png from the JSON too")
    ap.add_argument("--note", action="append", default=[], metavar="TEXT",
                    help="with --render: a paragraph kept in the JSON and printed after the tables (repeatable)")
    ap.add_argument("--aggregate", default="median", metavar="HOW",
                    help="Fig. 6.2's multi-task aggregate over members x goals (default median, the thesis's; "
                         "mean, worst, pXX, cvarXX, or nested WITHIN/ACROSS such as median/worst: per goal, then over "
                         "goals); the single-task baselines keep the median")
    ap.add_argument("--singles", default=None, metavar="FILE",
                    help="Fig. 6.2's single-task baselines from this earlier ensemble_tasks.json (same seed, start, "
                         "horizon, iterations, trajectories and goals) instead of re-running them")
    args = ap.parse_args(argv)
    args.singles_path, args.singles = args.singles, None
    args.mode = "smoke" if args.smoke else "quick" if args.quick else "full"
    args.backend = args.backend or ("inprocess" if args.smoke else "process")
    args.progress = not args.smoke
    if args.horizon == "free":
        args.horizon = None
    else:
        try:
            args.horizon = int(args.horizon)
        except ValueError:
            ap.error(f"--horizon must be an integer or 'free', got {args.horizon!r}")
        if not 5 <= args.horizon <= 40:
            ap.error(f"--horizon must be in 5..40 (the iLQR space), got {args.horizon}")
    return args


def _singles(path: str, args, cfg: dict) -> dict:
    """The earlier report at ``path``, checked to hold Fig. 6.2 single-task runs of these settings."""
    from jmpc.errors import JmpcError

    try:
        with open(path) as fh:
            old = json.load(fh)
    except (OSError, ValueError) as e:
        raise JmpcError(f"--singles {path}: cannot read it as JSON ({e})") from None
    want = {"seed": args.seed, "start": args.start, "horizon": args.horizon, "iters": cfg["iters"],
            "trajectories": cfg["trajectories"]}
    diff = [f"{k} {old.get(k)!r} (here {v!r})" for k, v in want.items() if old.get(k) != v]
    goals = list(old.get("fig62", {}).get("goals", []))
    if goals != list(cfg["goals"]):
        diff.append(f"goals {goals} (here {list(cfg['goals'])})")
    if diff or not old.get("fig62", {}).get("single"):
        raise JmpcError(f"--singles {path}: not single-task runs of these settings: "
                        + (", ".join(diff) if diff else "it holds no Fig. 6.2 single-task runs"))
    return old


def main(argv=None) -> dict:
    args = parse(argv)
    if args.render:
        with open(args.render) as fh:
            rep = json.load(fh)
        if args.note:
            rep["notes"] = list(args.note)
            with open(args.render, "w") as fh:
                json.dump(rep, fh, indent=1)
        out = os.path.dirname(os.path.abspath(args.render))
        argv_s = sys.argv[1:] if argv is None else list(argv)
        write_markdown(os.path.join(out, "ensemble_tasks.md"), rep,
                       rendered="python benchmarks/ensemble_tasks.py " + shlex.join(argv_s))
        if args.redraw and "fig62" in rep:
            r = rep["fig62"]
            _plot62(r["curve"], r["per_goal"], os.path.join(out, "ensemble_fig62.png"), r["aggregate"])
        return rep
    import jmpc.runtime

    # before JAX starts: one host device; the persistent compilation cache, so the later runs load the
    # programs the first compiled (the MLP fit, the surrogate fit, the single-goal closed loops)
    jmpc.runtime.configure(compile_cache=True, xla_defaults=True)
    import jax

    from jmpc import benchmarks

    cfg = dict(MODES[args.mode])
    for k in ("iters", "trajectories"):
        if getattr(args, k) is not None:
            cfg[k] = getattr(args, k)
    if args.goals is not None:
        cfg["goals"] = tuple(float(g) for g in args.goals)
    from jmpc.tasks import check_aggregate

    check_aggregate(args.aggregate)
    if args.singles_path:
        args.singles = _singles(args.singles_path, args, cfg)
    runs = args.runs or (os.path.join(args.out, "runs") if args.smoke
                         else os.path.join(ROOT, "runs", "ensemble_tasks", args.mode,
                                      f"seed{args.seed}" + ("" if args.start == "sobol" else "-" + args.start)
                                      + ("" if args.horizon == 20 else f"-h{args.horizon or 'free'}")))
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    argv_s = sys.argv[1:] if argv is None else list(argv)
    rep = {"command": "PYTHONHASHSEED=0 .venv/bin/python benchmarks/ensemble_tasks.py " + shlex.join(argv_s),
           "mode": args.mode, "seed": args.seed, "backend": args.backend, "iters": cfg["iters"], "start": args.start,
           "horizon": args.horizon,
           "trajectories": cfg["trajectories"], "pythonhashseed": os.environ.get("PYTHONHASHSEED"),
           "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                       "cpus": os.cpu_count(), "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]},
           "settings": {**{k: list(v) if isinstance(v, tuple) else v for k, v in cfg.items()},
                        "band_target": BAND_TARGET, "within": WITHIN}}
    if args.only in (None, "fig61"):
        bm = benchmarks.get("cartpole")
        rep["fig61"] = fig61(bm, split_data(bm, cfg["trajectories"], args.seed), cfg, args, runs)
    if args.only in (None, "fig62"):
        bm = benchmarks.get("cartpole-multitask")
        rep["fig62"] = fig62(bm, split_data(bm, cfg["trajectories"], args.seed), cfg, args, runs)
    rep["wall_s"] = time.perf_counter() - t0
    with open(os.path.join(args.out, "ensemble_tasks.json"), "w") as fh:
        json.dump(rep, fh, indent=1)
    write_markdown(os.path.join(args.out, "ensemble_tasks.md"), rep)
    print(json.dumps({"wall_s": round(rep["wall_s"], 1),
                      "band_fraction": rep.get("fig61", {}).get("band_fraction"),
                      "all_within_2": rep.get("fig62", {}).get("all_within_2"), "out": args.out}))
    return rep


if __name__ == "__main__":
    if os.environ.get("PYTHONHASHSEED") is None:   # SMAC's model-based asks depend on it (jmpc tune does the same)
        os.execve(sys.executable, [sys.executable, *sys.argv], dict(os.environ, PYTHONHASHSEED="0"))
    from jmpc.errors import JmpcError

    try:
        main()
    except JmpcError as e:     # bad --aggregate or --singles: one line, no traceback
        sys.exit(f"ensemble_tasks.py: {e}")
