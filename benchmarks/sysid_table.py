"""Reproduce thesis Table 5.1: SysID 1 s open-loop RMSE on held-out trajectories, SMAC-tuned.

For each benchmark (pendulum, cart-pole) and model (ARX, Koopman, SINDy, GP, MLP): generate
random-control data, split 70/15/15 by trajectory, tune the model's hyperparameters with SMAC
(``--iters`` trials) on validation 1 s RMSE, refit the best on train + validation and report the
test 1 s RMSE (``jmpc.sysid.metrics``: all state dims, all 20 steps, disjoint 20-step windows of
every test trajectory, model state filtered from the true data before each window).
Writes ``docs/results/sysid.md``.

Usage::

    python benchmarks/sysid_table.py --quick          # minutes: 200 trajectories, 6 trials
    python benchmarks/sysid_table.py --iters 100      # thesis protocol (hours on 2 CPU cores)
    python benchmarks/sysid_table.py --iters 100 --benchmarks cartpole --models gp --runs runs/sysid \
        --rows cartpole_gp.json                       # one cell, resumable; --merge the rows files after
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

THESIS = {"pendulum": {"arx": 2.08, "koopman": 2.48, "sindy": 0.02, "gp": 1.52, "mlp": 0.21},
          "cartpole": {"arx": 1.87, "koopman": 2.04, "sindy": 0.00, "gp": 3.76, "mlp": 0.17},
          "halfcheetah": {"arx": 5.68, "koopman": 5.62, "sindy": 5.70, "gp": 6.10, "mlp": 5.05}}
TARGETS = {"pendulum": {"sindy": 0.02, "mlp": 0.21}, "cartpole": {"sindy": 0.02, "mlp": 0.17}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=20, help="SMAC trials per model")
    ap.add_argument("--quick", action="store_true", help="minutes-long run (fewer data, trials, epochs)")
    ap.add_argument("--trajectories", type=int, default=None)
    ap.add_argument("--benchmarks", default="pendulum,cartpole,halfcheetah")
    ap.add_argument("--models", default="arx,koopman,sindy,gp,mlp")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "docs", "results", "sysid.md"))
    ap.add_argument("--runs", default=None, metavar="DIR",
                    help="keep each tuning run in DIR/<benchmark>/<model> (trial by trial); a run found there resumes")
    ap.add_argument("--rows", default=None, help="also write this invocation's rows (and settings) to this JSON file")
    ap.add_argument("--merge", nargs="+", default=None, metavar="ROWS.json",
                    help="write --out from the --rows files of several invocations (run apart, e.g. in parallel), "
                         "each listed with its command; runs nothing")
    ap.add_argument("--note", action="append", default=[], help="a line for the page (run conditions, what is missing)")
    args = ap.parse_args(argv)
    if args.merge:
        return merge(args)

    import jax

    from jmpc import benchmarks
    import importlib

    # the modules, not the factory functions jmpc.sysid re-exports under the same names
    gp_mod, mlp_mod = importlib.import_module("jmpc.sysid.gp"), importlib.import_module("jmpc.sysid.mlp")
    from jmpc.tune import register, tune_model

    iters = 6 if args.quick and args.iters == 20 else args.iters
    ntraj = args.trajectories or (200 if args.quick else 500)
    epochs, gp_steps = (20, 600) if args.quick else (50, 1500)
    # this table's training budgets replace the catalog's MLP and GP (in this process; tune_model runs in-process)
    register(mlp_mod.COMPONENT._replace(build=mlp_mod.builder(epochs=epochs, batch_size=256)))
    register(gp_mod.COMPONENT._replace(build=gp_mod.builder(steps=gp_steps, batch_size=256)))
    rows = []
    t_all = time.perf_counter()
    for bname in args.benchmarks.split(","):
        bm = benchmarks.get(bname)
        ds = bm.generate(jax.random.key(args.seed + 100), ntraj, 200)
        for mname in args.models.split(","):
            t0 = time.perf_counter()
            run_dir = os.path.join(args.runs, bname, mname) if args.runs else None
            resume = bool(run_dir) and os.path.exists(os.path.join(run_dir, "history.jsonl"))
            res = tune_model(mname, ds, bm.system, iters=iters, seed=args.seed, out=run_dir, resume=resume)
            dt = time.perf_counter() - t0
            row = dict(benchmark=bname, model=mname, rmse_1s=res.test["rmse"], rmse_1step=res.test["rmse_1step"],
                       val_rmse=res.surrogate_score, trials=len(res.history), seconds=dt, config=res.best_config,
                       thesis=THESIS[bname][mname])
            rows.append(row)
            print(json.dumps(row, default=str), flush=True)
    total = time.perf_counter() - t_all
    if args.rows:
        with open(args.rows, "w") as fh:
            json.dump({"command": "python benchmarks/sysid_table.py " + " ".join(sys.argv[1:]), "iters": iters,
                       "trajectories": ntraj, "epochs": epochs, "gp_steps": gp_steps, "seconds": total,
                       "rows": rows}, fh, indent=1, default=str)
    write_markdown(args, rows, iters, ntraj, epochs, gp_steps, total, notes=_paragraphs(args.note))


def _paragraphs(notes) -> list:
    """Each ``--note`` its own Markdown paragraph."""
    return [line for n in notes for line in ("", n)]


def merge(args):
    """The table from several invocations' ``--rows`` files, in the files' order, with every command."""
    parts = []
    for path in args.merge:
        with open(path) as fh:
            parts.append(json.load(fh))
    rows = [r for p in parts for r in p["rows"]]
    settings = {(p["iters"], p["trajectories"], p["epochs"], p["gp_steps"]) for p in parts}
    iters, ntraj, epochs, gp_steps = (list(settings)[0] if len(settings) == 1 else ("mixed",) * 4)
    cmds = "; ".join(f"`{p['command']}`" for p in parts)
    notes = ["Merged from separate invocations (`python benchmarks/sysid_table.py --merge "
             + " ".join(os.path.basename(p) for p in args.merge) + "`): " + cmds + "."]
    if len(settings) > 1:
        notes.append("The invocations used different settings (trials, trajectories, epochs, GP steps): "
                     + "; ".join(f"{p['command']}: {p['iters']}, {p['trajectories']}, {p['epochs']}, {p['gp_steps']}"
                                 for p in parts) + ".")
    write_markdown(args, rows, iters, ntraj, epochs, gp_steps, sum(p["seconds"] for p in parts),
                   cmd="python benchmarks/sysid_table.py --merge ...", notes=notes + _paragraphs(args.note))


def write_markdown(args, rows, iters, ntraj, epochs, gp_steps, total, cmd=None, notes=()):
    import jax
    cmd = cmd or "python benchmarks/sysid_table.py " + " ".join(sys.argv[1:])
    lines = ["# SysID: thesis Table 5.1 reproduced", "",
             "RMSE of a 1 s (k = 20 steps at dt = 0.05 s) open-loop rollout on held-out test trajectories, in",
             "state units: the square root of the mean squared error over all state dimensions, all 20",
             "predicted steps and all windows, where the windows are the disjoint 20-step segments",
             "(starts 0, 20, 40, ...) of every test trajectory and the model state at a window start is",
             "filtered from the true data before it (Markov models: the true state; ARX: the true history",
             "window; Koopman: the lifted true state). Each model was tuned by SMAC3 (HPO facade) on",
             "validation 1 s RMSE with a 70/15/15 trajectory split; the best configuration was refitted on",
             "train + validation and scored on test. Lower is better.", "",
             f"Command: `{cmd}`  ", f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores (shared), "
             f"{platform.system()}, Python {platform.python_version()}, jax {jax.__version__} "
             f"({jax.default_backend()}, float{'64' if jax.config.jax_enable_x64 else '32'}).  ",
             f"Data: {ntraj} random-control trajectories x 200 steps per benchmark (BENCHMARKS.md generators; "
             f"half-cheetah through C MuJoCo, `jmpc.benchmarks.halfcheetah.generate_c`), "
             f"SMAC trials per model: {iters}; MLP {epochs} epochs (batch 256), GP {gp_steps} Adam steps "
             f"(batch 256). Total wall time {total / 60:.1f} min.", "",
             "| benchmark | model | jmpc 1 s RMSE | thesis | target | met | 1-step RMSE | trials | tune time (s) | best config |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        target = TARGETS.get(r["benchmark"], {}).get(r["model"], r["thesis"])
        met = "yes" if r["rmse_1s"] <= target else "no"
        cfg = ", ".join(f"{k}={_fmt(v)}" for k, v in sorted(r["config"].items()))
        lines.append(f"| {r['benchmark']} | {r['model']} | {r['rmse_1s']:.4g} | {r['thesis']:.2f} | {target:.2f} | {met} "
                     f"| {r['rmse_1step']:.3g} | {r['trials']} | {r['seconds']:.0f} | {cfg} |")
    lines += ["", "Thesis figures: Table 5.1 (100 SMAC iterations each, AutoMPC with gPyTorch GP, PyTorch MLP,",
              "pysindy SINDy). Targets: SINDy <= 0.02, MLP <= 0.21 (pendulum) / 0.17 (cart-pole), the others",
              "at or below the thesis figure. jmpc's RMSE is in raw state units (no normalisation; the thesis",
              "does not say whether its figures are normalised), so the half-cheetah's 18 dims mix positions",
              "(m, rad) and velocities (m/s, rad/s).", "", *notes]
    with open(args.out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("wrote", args.out)


def _fmt(v):
    return f"{v:.3g}" if isinstance(v, float) else str(v)


if __name__ == "__main__":
    main()
