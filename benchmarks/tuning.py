"""End-to-end MLP-iLQR-quadratic tuning on cart-pole / pendulum swing-up (thesis ch. 5, BENCHMARKS.md).

For each seed: generate the benchmark's random-control data (500 trajectories x 200 steps by
default, BENCHMARKS.md), split 50/50 by trajectory into D_I (SysID) and D_H (surrogate), tune
``--iters`` trials with SMAC (surrogate: the MLP component's default configuration trained on D_H,
i.e. 2x128 tanh, learnrate 1e-2 with cosine decay, 30 epochs; ``--ensemble M`` bootstrap members
aggregated by ``--aggregate``), and record the incumbent's surrogate and true
score per iteration, wall time, and the compile time of the first trial. Writes
``OUT/<benchmark>/seed<k>/`` (the tuner's outputs) and ``OUT/<benchmark>/summary.json`` (rows of
earlier invocations for other seeds are kept, so seeds can be run one process at a time).

    PYTHONHASHSEED=0 .venv/bin/python benchmarks/tuning.py --benchmark cartpole --seeds 0 1 2 3 4 --iters 100

``--auto``: what ``jmpc tune --model auto --objective auto --optimizer auto`` searches (issue 11):
every model, objective and optimizer class of the catalog with all their hyperparameters free
(sizes, horizons, sample counts; horizons and MPPI samples are padded by default, so each class
pair compiles once per model structure; ``--pad-mlp L W`` pads the MLP too). Each run also
records the distinct class pairs tried and the XLA programs compiled (``programs_compiled``).
Results go to ``OUT/auto/<benchmark>/``. ``--free``: the published protocol's classes (MLP +
quadratic + iLQR) with the MLP's depth and widths and the iLQR horizon free instead of fixed
(``OUT/free/<benchmark>/``); with ``--pad-mlp L W`` one program serves every trial.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

from jmpc import benchmarks
from jmpc.tune import AutoMPC, Execution, Refinement, Scoring, SearchSpace
from jmpc.tune._pipeline import structure_key
from jmpc.plots import incumbent_curve

TARGET = {"cartpole": 21.0, "pendulum": 31.0}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--benchmark", default="cartpole")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--iters", type=int, default=100)
    ap.add_argument("--trajectories", type=int, default=500)
    ap.add_argument("--hidden", type=int, default=64, help="MLP width (structure fixed: one compile)")
    ap.add_argument("--horizon", type=int, default=20, help="iLQR horizon (fixed: one compile)")
    ap.add_argument("--backend", default="inprocess")
    ap.add_argument("--trial-timeout", type=float, default=None,
                    help="seconds per configuration (process/dask backends; a timed-out trial is a failed one)")
    ap.add_argument("--surrogate-lr", type=float, default=None,
                    help="surrogate MLP learning rate (default: the MLP component's default config)")
    ap.add_argument("--ensemble", type=int, default=1, help="surrogate members (bootstrap of D_H)")
    ap.add_argument("--affine", action="store_true",
                    help="control-affine MLPs (mlp:controlaffine=yes) for the SysID model and the surrogate")
    ap.add_argument("--aggregate", default="median", help="aggregate over members x tasks x x0")
    ap.add_argument("--auto", action="store_true", help="every class and structural hyperparameter free")
    ap.add_argument("--free", action="store_true",
                    help="MLP + quadratic + iLQR with the MLP sizes and the horizon free (not fixed)")
    ap.add_argument("--pad-mlp", type=int, nargs=2, default=None, metavar=("L", "W"),
                    help="with --auto/--free: pad the MLP to L layers of W units (one program for every MLP size)")
    ap.add_argument("--refine", type=int, default=0, metavar="EVERY",
                    help="gradient refinement of the incumbent's weights after every EVERY trials (0 = off)")
    ap.add_argument("--refine-steps", type=int, default=3)
    ap.add_argument("--refine-members", type=int, default=1, help="surrogate members in the refinement loss")
    ap.add_argument("--refine-horizon", type=int, default=0, help="closed-loop steps in the loss (0 = the task's)")
    ap.add_argument("--focus", type=float, default=None,
                    help="fraction of the trials spent last on the incumbent's class pair (default: the tuner's, "
                         "0.8 in auto mode; 0 = off)")
    ap.add_argument("--padded-focus", action="store_true",
                    help="run the focus phase in the first phase's padded program (default: the incumbent's sizes)")
    ap.add_argument("--true-scores", default="incumbent", choices=["incumbent", "all"],
                    help="score each new incumbent on the true plant (default) or every trial")
    ap.add_argument("--out", default="benchmarks/results/tuning")
    args = ap.parse_args()
    if args.auto or args.free:
        args.out = os.path.join(args.out, "auto" if args.auto else "free")

    bm = benchmarks.get(args.benchmark)
    fixed = {"mlp:numhiddenlayers": 2, "mlp:hiddensize1": args.hidden, "mlp:hiddensize2": args.hidden,
             "mlp:activation": "tanh", "ilqr:horizon": args.horizon}
    surrogate_cfg = None
    if args.surrogate_lr is not None or args.affine:
        from jmpc.sysid.mlp import config_space as mlp_space

        cfg = dict(mlp_space().get_default_configuration())
        if args.surrogate_lr is not None:
            cfg["learnrate"] = args.surrogate_lr
        if args.affine:
            cfg["controlaffine"] = "yes"
            fixed["mlp:controlaffine"] = "yes"
        surrogate_cfg = cfg
    space = SearchSpace(["mlp"], ["quad"], ["ilqr"], fixed=fixed)
    if args.auto or args.free:
        fixed = {"mlp:controlaffine": "yes"} if args.affine else {}
        if args.pad_mlp:
            fixed.update({"mlp:numhiddenlayers_max": args.pad_mlp[0], "mlp:hiddensize_max": args.pad_mlp[1]})
        space = SearchSpace(fixed=fixed) if args.auto else SearchSpace(["mlp"], ["quad"], ["ilqr"], fixed=fixed)
    space = space._replace(focus=args.focus, unpad_focus=not args.padded_focus)
    rows = []
    for seed in args.seeds:
        out = os.path.join(args.out, args.benchmark, f"seed{seed}")
        resume = os.path.exists(os.path.join(out, "history.jsonl"))
        data = bm.generate(jax.random.key(1000 + seed), args.trajectories, 200)
        t0 = time.perf_counter()
        res = AutoMPC(bm.system, bm.task, data, space=space,
                      scoring=Scoring("mlp", surrogate_cfg, ensemble=args.ensemble, aggregate=args.aggregate,
                                      true_scores=args.true_scores),
                      execution=Execution(args.backend, trial_timeout=args.trial_timeout, progress=True), plant=bm.plant, seed=seed,
                      refine=Refinement(args.refine, args.refine_steps, members=args.refine_members,
                                        horizon=args.refine_horizon),
                      out=out).tune(args.iters, resume=resume)
        wall = time.perf_counter() - t0
        curve = incumbent_curve(res.history)
        first = res.history[0]["seconds"] if res.history else None
        rest = [r["seconds"] for r in res.history[1:]]
        row = {"seed": seed, "surrogate_score": res.surrogate_score, "true_score": res.true_score,
               "iterations": res.iterations, "wall_s": wall, "first_trial_s": first,
               "median_trial_s": float(np.median(rest)) if rest else None,
               "failed": sum(r["status"] != "success" for r in res.history),
               "programs_compiled": int(sum(r.get("compiles", 0) for r in res.history)),
               "programs_loaded": int(sum(r.get("loaded", 0) for r in res.history)),
               "true_programs_compiled": int(sum(r.get("true_compiles", 0) for r in res.history)),
               "structure_keys": len({structure_key(r["config"]) for r in res.history}),
               "refined": [{"index": r["index"], "true_score": r["true_score"], "score": r["score"]}
                           for r in res.history if r.get("origin") == "refine"],
               "focus_trials": sum(r.get("phase") == "focus" for r in res.history),
               "class_pairs": sorted({f'{r["config"].get("model")}-{r["config"].get("optimizer")}'
                                      for r in res.history}),
               "best_config": res.best_config,
               "curve_true": [None if np.isnan(v) else float(v) for v in curve["true_score"]],
               "curve_surrogate": [None if np.isnan(v) else float(v) for v in curve["score"]]}
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if not k.startswith("curve")}), flush=True)
    path = os.path.join(args.out, args.benchmark, "summary.json")
    if os.path.exists(path):
        with open(path) as fh:
            old = json.load(fh).get("runs", [])
        mine = {r["seed"] for r in rows}
        rows = sorted([r for r in old if r["seed"] not in mine] + rows, key=lambda r: r["seed"])
    trues = [r["true_score"] for r in rows if r["true_score"] is not None]
    summary = {"benchmark": args.benchmark, "iters": args.iters, "trajectories": args.trajectories,
               "auto": args.auto, "free": args.free, "pad_mlp": args.pad_mlp, "fixed": fixed,
               "focus": args.focus, "unpad_focus": not args.padded_focus, "refine": [args.refine, args.refine_steps, args.refine_members, args.refine_horizon], "surrogate": ["mlp", surrogate_cfg], "ensemble": args.ensemble, "aggregate": args.aggregate, "median_true_score": float(np.median(trues)) if trues else None,
               "target": TARGET.get(args.benchmark), "runs": rows}
    os.makedirs(os.path.join(args.out, args.benchmark), exist_ok=True)
    with open(path, "w") as fh:
        json.dump(summary, fh, indent=1)
    print(json.dumps({k: summary[k] for k in ("benchmark", "iters", "median_true_score", "target")}))


if __name__ == "__main__":
    main()
