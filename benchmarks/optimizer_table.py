"""Thesis Table 5.2: the optimizers compared with a fixed hand-chosen model (issue 12, item 3).

For each benchmark (pendulum, cart-pole, half-cheetah) and each optimizer row (LQR, iLQR, iLQR +
Gaussian regularisation, direct transcription, MPPI): the model is fixed to a hand-chosen one
(pendulum and cart-pole: the SINDy ``SINDY_HAND`` below; half-cheetah: the MLP of
``benchmarks/halfcheetah.py``, 2 x 200 tanh, learning rate 1e-2 (the component's default); fitted once
on D_I), and the objective + optimizer are tuned by
SMAC for ``--iters`` trials on an MLP surrogate trained on D_H (jmpc's ``decoupled`` mode with a
one-point SysID space: one fit, then ``iters - 1`` control trials on that model). Each row is
tuned ``--tunes`` times (seeds 0..tunes-1; the thesis: best of 3); the table shows the best true
score and every tune's. The half-cheetah's objective is the thesis's custom ``cheetah`` (and
``cheetah+gaussreg`` for the regularised row) instead of the full quadratic ``quad``; it is not in
the default ``--benchmarks``. On one CPU core a 100-trial tune took 2 min (LQR) and 5-9 min (the
iLQR rows); MPPI 14-72 s a trial, and a direct-transcription trial ran past the 300 s timeout::

    python benchmarks/optimizer_table.py --benchmarks halfcheetah --tunes 1 --jobs 1 --out DIR

    python benchmarks/optimizer_table.py                      # full: 100 trials, 3 tunes
    python benchmarks/optimizer_table.py --quick              # 20 trials, 1 tune
    python benchmarks/optimizer_table.py --smoke --out DIR    # the test's: 3 trials, tiny data
    python benchmarks/optimizer_table.py ... --runs DIR       # keep (and resume) each tune's run directory

Rows run as separate processes, ``--jobs`` at a time (each one's trials run in its own
isolated worker, ``--trial-timeout`` seconds each). Writes ``OUT/optimizer_table.md`` and
``OUT/optimizer_table.json``.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time

#: hand-chosen SINDy library (the component's default): linear terms of [x, u] with a bias, sin/cos
#: of each state and their products with [x, u] (u cos(theta) is the cart-pole's coupling), STLSQ
#: threshold 1e-3; the same for both benchmarks
SINDY_HAND = {"usepolybasis": "false", "usetrigbasis": "true", "trigfreq": 1, "triginteraction": "true",
              "threshold": 1e-3}
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from halfcheetah import MLP_FIXED  # noqa: E402  (the half-cheetah's hand-chosen MLP, its end-to-end runs' too)

#: benchmark -> (model class, its fixed hyperparameters (flat names))
HAND = {"pendulum": ("sindy", {"sindy:" + k: v for k, v in SINDY_HAND.items()}),
        "cartpole": ("sindy", {"sindy:" + k: v for k, v in SINDY_HAND.items()}),
        "halfcheetah": ("mlp", {**MLP_FIXED, "mlp:learnrate": 1e-2})}   # learnrate: the component's default
#   (left free, the one SysID trial of decoupled mode draws it from SMAC's initial design: 1.2e-4 on
#   seed 0, an undertrained model)
#: the benchmarks whose objective is their own custom one: row objective -> it
OBJECTIVE = {"halfcheetah": {"quad": "cheetah", "quad+gaussreg": "cheetah+gaussreg"}}
#: row -> (objective, optimizer)
ROWS = {"LQR": ("quad", "lqr"), "iLQR": ("quad", "ilqr"), "iLQR + Gaussian reg.": ("quad+gaussreg", "ilqr"),
        "Direct transcription": ("quad", "dt"), "MPPI": ("quad", "mppi")}
#: thesis Table 5.2 (BENCHMARKS.md)
THESIS = {"LQR": {"pendulum": 31.0, "cartpole": 201.0, "halfcheetah": 261.5},
          "iLQR": {"pendulum": 35.0, "cartpole": 21.0, "halfcheetah": -29.5},
          "iLQR + Gaussian reg.": {"pendulum": 31.0, "cartpole": 21.0, "halfcheetah": 134.1},
          "Direct transcription": {"pendulum": 30.0, "cartpole": 21.0, "halfcheetah": 221.8},
          "MPPI": {"pendulum": 31.0, "cartpole": 21.0, "halfcheetah": 52.2}}
MODES = {"full": dict(iters=100, tunes=3, trajectories=500),
         "quick": dict(iters=20, tunes=1, trajectories=500),
         "smoke": dict(iters=3, tunes=1, trajectories=40)}


def run_one(bench: str, row: str, seed: int, iters: int, trajectories: int, trial_timeout: float | None,
            start: str = "portfolio", runs: str | None = None, walltime: float | None = None) -> dict:
    """One tune of one row: its incumbent, true score and wall time. ``start``: "portfolio" (the
    row's first trial is its components' defaults with the task's weights, as ``jmpc tune`` starts
    a class-free run) or "sobol" (SMAC's own Sobol initial design). ``runs``: a folder for the
    tune's run directory (``BENCH_ROW_SEED``); a stopped tune found there is resumed. ``walltime``:
    seconds after which the tune starts no new trial (``Execution.walltime``; the result is its
    trials so far, ``"stopped": true``, and ``runs`` lets a later call go on)."""
    import jax

    from jmpc import benchmarks
    from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace

    bm = benchmarks.get(bench)
    for module in bm.imports:   # the benchmark's own components (the half-cheetah's objectives)
        importlib.import_module(module)
    objective, optimizer = ROWS[row]
    objective = OBJECTIVE.get(bench, {}).get(objective, objective)
    model, fixed = HAND[bench]
    data = bm.generate(jax.random.key(1000 + seed), trajectories, 200)
    out = None if runs is None else os.path.join(runs, f"{bench}_{_slug(row)}_{seed}")
    resume = out is not None and os.path.exists(os.path.join(out, "history.jsonl"))
    t0 = time.perf_counter()
    res = AutoMPC(bm.system, bm.task, data, mode="decoupled", sysid_iters=1, out=out,
                  space=SearchSpace([model], [objective], [optimizer], fixed=fixed, portfolio=start == "portfolio"),
                  scoring=Scoring("mlp"), plant=bm.plant, seed=seed,
                  execution=Execution("process", trial_timeout=trial_timeout, imports=tuple(bm.imports),
                                      walltime=walltime)).tune(iters, resume=resume)
    control = [r for r in res.history if r["phase"] == "control"]
    return {"benchmark": bench, "row": row, "seed": seed, "iters": iters, "true_score": res.true_score,
            "surrogate_score": res.surrogate_score, "wall_s": time.perf_counter() - t0,
            "failed": sum(r["status"] != "success" for r in control), "trials": len(control), "start": start,
            "first_true": next((r.get("true_score") for r in control), None),
            "sysid_rmse": res.history[0]["score"] if res.history else None, "best_config": res.best_config,
            **({"stopped": True} if res.stopped else {})}


def _slug(row: str) -> str:
    return row.replace(" ", "_").replace("+", "p").replace(".", "")


def _machine() -> str:
    import jax
    dev = jax.devices()[0]
    card = "" if dev.platform == "cpu" else f" ({dev.device_kind})"
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} on {dev.platform}{card}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true")
    size.add_argument("--smoke", action="store_true")
    ap.add_argument("--benchmarks", nargs="+", default=["pendulum", "cartpole"])
    ap.add_argument("--rows", nargs="+", default=list(ROWS), help="row names of ROWS")
    ap.add_argument("--iters", type=int, default=None)
    ap.add_argument("--tunes", type=int, default=None)
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help="the tunes' seeds (default 0..tunes-1); a later run can add seeds to an earlier one's cells")
    ap.add_argument("--jobs", type=int, default=2, help="rows tuned at once (processes)")
    ap.add_argument("--trial-timeout", type=float, default=300.0)
    ap.add_argument("--start", choices=("portfolio", "sobol"), default="portfolio",
                    help="the first trials: the row's defaults with the task's weights, or SMAC's Sobol design")
    ap.add_argument("--out", default="docs/results")
    ap.add_argument("--walltime", type=float, default=None, metavar="SECONDS",
                    help="each tune starts no new trial after SECONDS (with --runs, a later call resumes it); "
                         "for device calls of bounded length")
    ap.add_argument("--runs", default=None, metavar="DIR",
                    help="keep each tune's run directory under DIR (history, incumbent); a stopped tune found there resumes")
    ap.add_argument("--render", default=None, nargs="+", metavar="JSON",
                    help="only render OUT/optimizer_table.md from saved optimizer_table.json files (no tuning); "
                         "several: one page, each benchmark's cells from the runs that tuned it")
    ap.add_argument("--note", action="append", default=None,
                    help="with --render: a paragraph added at the end of the page (repeatable)")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)     # BENCH|ROW|SEED|ITERS|TRAJ -> JSON on stdout
    args = ap.parse_args(argv)
    if args.one:
        b, row, seed, iters, traj = args.one.split("|")
        print("RESULT " + json.dumps(run_one(b, row, int(seed), int(iters), int(traj), args.trial_timeout,
                                             args.start, args.runs, args.walltime)), flush=True)
        return
    if args.render:   # one page from saved runs (e.g. one benchmark's full run beside another's)
        runs = []
        for path in args.render:
            with open(path) as fh:
                saved = json.load(fh)
            saved.setdefault("command", "python benchmarks/optimizer_table.py"
                             + {"full": "", "quick": " --quick", "smoke": " --smoke"}[saved["mode"]])
            words = saved["command"].split()
            saved.setdefault("jobs", int(words[words.index("--jobs") + 1]) if "--jobs" in words else 2)
            runs += saved.get("runs", [saved])
        # runs may share a benchmark when they add tunes (seeds) to the same protocol
        cells = [(r["benchmark"], r["row"], r["seed"]) for run in runs for r in run["results"]]
        twice = sorted({c for c in cells if cells.count(c) > 1})
        if twice:
            raise SystemExit(f"error: {twice[0][0]} {twice[0][1]} seed {twice[0][2]} is in more than one saved run")
        # a cell's tunes share one protocol; cells of one benchmark may differ (a row run on a smaller budget)
        for b, row in sorted({c[:2] for c in cells}):
            protocols = {(run["config"]["iters"], run["config"]["trajectories"], r.get("start", "sobol"))
                         for run in runs for r in run["results"] if (r["benchmark"], r["row"]) == (b, row)}
            if len(protocols) > 1:
                raise SystemExit(f"error: {b} {row} was tuned under different protocols in the saved runs; render them apart")
        write(args.out, runs, notes=args.note or (), rendered="python benchmarks/optimizer_table.py "
              + shlex.join(sys.argv[1:] if argv is None else argv))
        return
    mode = "smoke" if args.smoke else "quick" if args.quick else "full"
    cfg = dict(MODES[mode])
    cfg.update({k: v for k, v in (("iters", args.iters), ("tunes", args.tunes)) if v is not None})
    unknown = [r for r in args.rows if r not in ROWS]
    if unknown:
        raise SystemExit(f"unknown row(s) {unknown}; choose from {list(ROWS)}")
    # every cell's first tune before any cell's second: a run stopped early still has whole tables
    seeds = args.seeds if args.seeds is not None else list(range(cfg["tunes"]))
    cfg["tunes"] = len(seeds)
    jobs = [(b, r, s) for s in seeds for b in args.benchmarks for r in args.rows]
    env = {**os.environ, "PYTHONHASHSEED": os.environ.get("PYTHONHASHSEED", "0")}
    cmd = "python benchmarks/optimizer_table.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    run = {"mode": mode, "config": cfg, "machine": _machine(), "command": cmd, "jobs": args.jobs}
    t0 = time.perf_counter()
    results, running, logs = [], [], tempfile.mkdtemp(prefix="optable_")
    pending = list(jobs)
    while pending or running:
        while pending and len(running) < args.jobs:
            b, r, s = pending.pop(0)
            log = open(os.path.join(logs, f"{b}_{_slug(r)}_{s}.log"), "w+")
            p = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--one",
                                  f"{b}|{r}|{s}|{cfg['iters']}|{cfg['trajectories']}",
                                  "--trial-timeout", str(args.trial_timeout), "--start", args.start]
                                 + (["--runs", os.path.abspath(args.runs)] if args.runs else [])
                                 + (["--walltime", str(args.walltime)] if args.walltime else []), stdout=log, stderr=subprocess.STDOUT, env=env)
            running.append((p, log, (b, r, s)))
        time.sleep(1.0)
        for item in list(running):
            p, log, job = item
            if p.poll() is None:
                continue
            running.remove(item)
            log.seek(0)
            text = log.read()
            line = [ln for ln in text.splitlines() if ln.startswith("RESULT ")]
            if line:
                results.append(json.loads(line[-1][7:]))
                print(f"{job}: true {results[-1]['true_score']} ({results[-1]['wall_s']:.0f} s)", flush=True)
            else:
                results.append({"benchmark": job[0], "row": job[1], "seed": job[2], "true_score": None,
                                "error": text.strip().splitlines()[-1] if text.strip() else f"exit {p.returncode}"})
                print(f"{job}: FAILED {results[-1]['error']}", flush=True)
            # the pages so far, rewritten after every tune (a stopped run keeps what it finished)
            write(args.out, [dict(run, results=results, wall_s=time.perf_counter() - t0,
                                  partial=f"{len(results)} of {len(jobs)} tunes")], quiet=True)
    write(args.out, [dict(run, results=results, wall_s=time.perf_counter() - t0)])


def _short(budget: tuple) -> bool:
    """(trials per tune, tunes) below the thesis's protocol of 100 trials, best of 3."""
    return budget[0] < 100 or budget[1] < 3


def write(out, runs, quiet=False, rendered=None, notes=()):
    """``OUT/optimizer_table.md`` and ``.json`` from ``runs`` (dicts: mode, config, command, machine,
    jobs, wall_s, results); a page of several runs states each one's protocol."""
    os.makedirs(out, exist_ok=True)
    results = [r for run in runs for r in run["results"]]
    best = {}
    for r in results:
        if r.get("true_score") is not None:
            k = (r["benchmark"], r["row"])
            best[k] = min(best.get(k, float("inf")), r["true_score"])
    L = ["# Table 5.2: optimizers with a fixed hand-chosen model", ""]
    if rendered:
        L += [f"This page: `{rendered}`, from the saved runs below (each run's JSON as its `--out` held it).", ""]
    for run in runs:
        cfg, benches_run = run["config"], sorted({r["benchmark"] for r in run["results"]})
        L += [f"- command: `{run['command']}` ({run['mode']} mode: {cfg['iters']} trials per tune, {cfg['tunes']} "
              f"tune(s) per cell, {cfg['trajectories']} trajectories, seeds "
              f"{', '.join(str(x) for x in sorted({r['seed'] for r in run['results']}))}; "
              f"{', '.join(benches_run) or 'no tune finished'})" + (f" **partial: {run['partial']}**" if run.get("partial") else ""),
              f"  - machine: {run['machine']}; {run.get('jobs', 1)} rows at a time; wall time {run['wall_s']:.0f} s"]
    L += ["- model: pendulum and cart-pole, SINDy " + ", ".join(f"{k}={v}" for k, v in SINDY_HAND.items())
          + "; half-cheetah, MLP " + ", ".join(f"{k.split(':')[1]}={v}" for k, v in HAND["halfcheetah"][1].items())
          + " (the rest the component's defaults), objective `cheetah` (`cheetah+gaussreg` for the regularised row); "
          "each fitted once on D_I; objective + optimizer tuned by SMAC on an MLP surrogate "
            "(the component's default configuration, trained on D_H); jmpc's `decoupled` mode with a one-point SysID space",
          "- cell: best true score of the tunes (thesis: best of 3), met when <= the thesis",
          "- start: " + ", ".join(sorted({r.get("start", "sobol") for r in results})) + " (portfolio: each tune's "
          "first trial is its components' defaults with the task's weights, `jmpc.tune._portfolio.task_weights`; "
          "sobol: SMAC's Sobol initial design)", ""]
    budget = {}   # (benchmark, row) -> (trials per tune, tunes): below the thesis's (100, 3) the verdict says so
    for run in runs:
        for r in run["results"]:
            own = r["trials"] + 1 if "trials" in r else run["config"]["iters"]   # + the one SysID trial
            it, n = budget.get((r["benchmark"], r["row"]), (own, 0))
            budget[(r["benchmark"], r["row"])] = (min(it, own), n + 1)
    for b in sorted({r["benchmark"] for r in results}):
        rows_b = {row: v for (bb, row), v in budget.items() if bb == b}
        small = {row: v for row, v in rows_b.items() if _short(v)}
        if not small:
            continue
        if len(small) == len(rows_b) and len(set(small.values())) == 1:
            iters, tunes = next(iter(small.values()))
            L += [f"**{b}: {iters} trials and {tunes} tune(s) per cell**, against the thesis's 100 trials and best "
                  "of 3. A cell that is not met here is not the full protocol's verdict"
                  + (" (a met one is: the best of 3 tunes is at most the best of these)." if iters >= 100 else "."), ""]
        else:
            rows = [f"{row} ({v[0]} trials, {v[1]} tune(s))" for row, v in sorted(small.items())]
            L += [f"**{b}: below the thesis's 100 trials and best of 3 in {', '.join(rows)}**; the verdict of such a "
                  "cell names its budget.", ""]
    benches = [b for b in ("pendulum", "cartpole", "halfcheetah") if any(r["benchmark"] == b for r in results)]
    L.append("| optimizer | " + " | ".join(f"{b} jmpc | {b} thesis | {b}" for b in benches) + " |")
    L.append("|---|" + "---|---|---|" * len(benches))
    for row in ROWS:
        if not any(r["row"] == row for r in results):
            continue
        cells = []
        for b in benches:
            v = best.get((b, row))
            th = THESIS[row][b]
            word = "-" if v is None else ("met" if v <= th else "not met")
            it, n = budget.get((b, row), (100, 3))
            if v is not None and _short((it, n)) and len({x for (bb, _), x in budget.items() if bb == b}) > 1:
                word += f" ({it} trials, {n} tune{'s' * (n > 1)})"
            cells += ["-" if v is None else f"{v:g}", f"{th:g}", word]
        L.append(f"| {row} | " + " | ".join(cells) + " |")
    L += ["", "Every tune (true score, wall time, failed trials):", "",
          "| benchmark | optimizer | seed | start | true | surrogate | first trial, true | wall (s) | failed / trials |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(results, key=lambda r: (r["benchmark"], list(ROWS).index(r["row"]), r["seed"])):
        if r.get("true_score") is None:
            L.append(f"| {r['benchmark']} | {r['row']} | {r['seed']} | | error: {r.get('error')} | | | | |")
            continue
        first = r.get("first_true")
        L.append(f"| {r['benchmark']} | {r['row']} | {r['seed']} | {r.get('start', 'sobol')} | {r['true_score']:g} | "
                 f"{r['surrogate_score']:.4g} | "
                 f"{'-' if first is None else format(first, 'g')} | {r['wall_s']:.0f} | {r['failed']} / {r['trials']} |")
    worse = [r for r in results if r.get("true_score") is not None and r.get("first_true") is not None
             and r["true_score"] > r["first_true"]]
    if worse:   # the tuner sees the surrogate only: its pick can be truly worse than where it started
        L += ["", f"{len(worse)} of {len(results)} tunes ended truly worse than their first trial (the surrogate "
              "ranked their incumbent above it): " + ", ".join(f"{r['benchmark']} {r['row']} seed {r['seed']} "
              f"({r['first_true']:g} -> {r['true_score']:g})" for r in worse) + "."]
    for note in notes:   # --render --note: what the saved runs cannot say (a row left out, and why)
        L += ["", note]
    with open(os.path.join(out, "optimizer_table.md"), "w") as fh:
        fh.write("\n".join(L) + "\n")
    with open(os.path.join(out, "optimizer_table.json"), "w") as fh:
        json.dump(runs[0] if len(runs) == 1 else {"runs": runs}, fh, indent=1)
    if not quiet:
        print("\n".join(L))


if __name__ == "__main__":
    main()
