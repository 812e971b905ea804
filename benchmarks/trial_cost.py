"""What one auto-mode trial costs per (model, optimizer) class pair: cold (compiles) and warm.

Draws two configurations of each class pair from the auto space (``jmpc tune --model auto
--optimizer auto``: every size padded to its declared maximum), evaluates them in one in-process
tuning run, in that order, and prints per pair the seconds of the first trial (which compiles the
pair's program) and of the second (same program, warm), with the programs compiled. The settings
are the issue-11 protocol's (control-affine MLP surrogate with ``--ensemble`` members, the task's
200-step closed loops on the surrogate and, by default, on the true plant in the same program:
``--true-scores all``; ``--no-plant`` leaves the plant out, which is what a trial that is not a new
incumbent costs under the tuner's default ``--true-scores incumbent``). ``--maxima name=value`` overrides an
auto maximum (e.g. ``mlp:hiddensize_max=64``), so the cost of a maximum can be measured before it
is chosen; ``XLA_FLAGS`` in the environment applies as usual.

    PYTHONHASHSEED=0 taskset -c 1 .venv/bin/python benchmarks/trial_cost.py --benchmark cartpole \
        --pairs mlp:ilqr mlp:mppi arx:qp --json OUT.json
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from jmpc import benchmarks
from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace
from jmpc.tune import _portfolio
from jmpc.tune._space import plain


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--benchmark", default="cartpole")
    ap.add_argument("--pairs", nargs="+", default=["mlp:ilqr"], help="model:optimizer class pairs")
    ap.add_argument("--trajectories", type=int, default=500)
    ap.add_argument("--ensemble", type=int, default=4)
    ap.add_argument("--maxima", nargs="*", default=[], metavar="NAME=VALUE", help="override auto maxima")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--true-scores", default="all", choices=["all", "incumbent"],
                    help="all: every trial also runs the true plant, in the same program (the protocol "
                         "before session 17); incumbent: only new incumbents, in a program of their own")
    ap.add_argument("--no-plant", action="store_true",
                    help="no true plant: the surrogate's closed loops alone (what a user without one runs)")
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args()
    for kv in args.maxima:
        name, value = kv.split("=", 1)
        _portfolio.AUTO_MAXIMA[name] = int(value)
    bm = benchmarks.get(args.benchmark)
    data = bm.generate(jax.random.key(1000 + args.seed), args.trajectories, 200)
    fixed = {"mlp:controlaffine": "yes"}
    probe = AutoMPC(bm.system, bm.task, data, space=SearchSpace(fixed=fixed))
    cs = probe.space()
    cs.seed(args.seed)
    pool = [plain(c) for c in cs.sample_configuration(4000)]
    initial = []
    for pair in args.pairs:
        model, opt = pair.split(":")
        got = [c for c in pool if c["model"] == model and c["optimizer"] == opt][:2]
        if len(got) < 2:
            raise SystemExit(f"the auto space has fewer than 2 sampled configurations of {pair}")
        initial += got
    from jmpc.sysid.mlp import config_space as mlp_space

    sur = dict(mlp_space().get_default_configuration(), controlaffine="yes")
    t0 = time.perf_counter()
    res = AutoMPC(bm.system, bm.task, data, space=SearchSpace(fixed=fixed, initial=initial),
                  scoring=Scoring("mlp", sur, ensemble=args.ensemble, aggregate="median", true_scores=args.true_scores),
                  execution=Execution("inprocess"), plant=None if args.no_plant else bm.plant, seed=args.seed).tune(len(initial))
    wall = time.perf_counter() - t0
    rows = []
    hist = res.history
    for k, pair in enumerate(args.pairs):
        a, b = hist[2 * k], hist[2 * k + 1]
        rows.append({"pair": pair, "cold_s": round(a["seconds"], 2), "warm_s": round(b["seconds"], 2),
                     "compiles": a.get("compiles", 0) + b.get("compiles", 0),
                     "status": [a["status"], b["status"]], "scores": [a["score"], b["score"]]})
        print(json.dumps(rows[-1]), flush=True)
    out = {"benchmark": args.benchmark, "maxima": args.maxima, "ensemble": args.ensemble,
           "plant": not args.no_plant, "true_scores": args.true_scores,
           "trajectories": args.trajectories, "wall_s": round(wall, 1), "rows": rows,
           "median_warm_s": float(np.median([r["warm_s"] for r in rows]))}
    print(json.dumps({k: out[k] for k in ("wall_s", "median_warm_s")}))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
