"""``jmpc demo``: cart-pole swing-up, end-to-end MLP-iLQR-quadratic tuning (thesis ch. 5) in a few minutes."""
from __future__ import annotations

import json
import os

#: the demo's data recipe (benchmark, seed, trajectories, length, holdout), which `jmpc report`
#: reads where a run has no ``run.json`` (that file holds `jmpc tune`'s arguments, for --resume)
DATA_RECIPE = "data.json"


def add_parser(sub):
    p = sub.add_parser("demo", help="cart-pole end-to-end tuning demo (MLP + iLQR + quadratic cost)")
    p.add_argument("--iters", type=int, default=50)
    p.add_argument("--trajectories", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="jmpc_demo")
    p.set_defaults(func=run)


def run(args):
    import jax

    from jmpc import benchmarks
    from jmpc.errors import JmpcError
    from jmpc.cli.tune import fixed_hash_seed
    from jmpc.tune import AutoMPC, Execution, SearchSpace

    fixed_hash_seed()

    if os.path.exists(os.path.join(args.out, "history.jsonl")):
        raise JmpcError(f"{args.out} already holds a run; remove it or pass --out")
    bm = benchmarks.get("cartpole")
    data = bm.generate(jax.random.key(args.seed + 1000), args.trajectories, 200)
    print(f"cart-pole swing-up: {args.trajectories} random-control trajectories, {args.iters} tuning trials "
          "(MLP model, iLQR optimizer, quadratic objective; surrogate: an MLP trained on the holdout half)")
    space = SearchSpace(models=["mlp"], objectives=["quad"], optimizers=["ilqr"],
                        fixed={"mlp:numhiddenlayers": 2, "mlp:hiddensize1": 64, "mlp:hiddensize2": 64,
                               "mlp:activation": "tanh", "ilqr:horizon": 20})   # one static structure: one compile
    # surrogate: the MLP component's default (lr 1e-2, cosine decay), docs/results/tuning.md
    tuner = AutoMPC(bm.system, bm.task, data, space=space, plant=bm.plant, seed=args.seed, out=args.out,
                    execution=Execution(backend="process", workers=1, progress=True))
    res = tuner.tune(args.iters)
    with open(os.path.join(args.out, DATA_RECIPE), "w") as fh:   # so `jmpc report` rebuilds D_H
        json.dump({"benchmark": "cartpole", "seed": args.seed, "trajectories": args.trajectories, "length": 200,
                   "holdout": tuner.scoring.holdout, "mode": "end-to-end"}, fh, indent=1)
    print(f"incumbent: surrogate score {res.surrogate_score}, true score {res.true_score} "
          f"(lower is better; 201 = never upright), {res.seconds:.0f} s")
    print(f"plots: {os.path.join(args.out, 'tuning_curve.png')}, {os.path.join(args.out, 'trajectory.png')}")
    print(f"saved controller: {os.path.join(args.out, 'controller')}  "
          f"(jmpc.load_controller({args.out!r}); jmpc evaluate {args.out} --benchmark cartpole)")
    print(f"more plots (k-step accuracy heatmap, hyperparameter importance): jmpc report {args.out}")
    return 0
