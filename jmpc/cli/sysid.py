"""``jmpc sysid``: fit (optionally SMAC-tune) a SysID model and print its held-out 1 s RMSE.

Data: ``--benchmark NAME`` (random-control data generated with ``--seed``, ``--trajectories``)
or ``--data FILE.npz`` (keys x, u, lengths; the sample time comes from ``--dt``, default 0.05 s,
and fixes the 1 s horizon k = round(1 / dt)). The trajectories are split 70/15/15 by trajectory;
with ``--tune-iters 0`` the default configuration is fitted on train + validation. ``--out DIR``
keeps the tuning run's trials there as they finish; ``--resume`` continues a stopped one.
"""
from __future__ import annotations

import json


def add_parser(sub):
    from jmpc.tune import names

    p = sub.add_parser("sysid", help="fit / tune a SysID model and report held-out 1 s RMSE")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--benchmark", help="benchmark name (data generated)")
    src.add_argument("--data", help="dataset .npz (x (N,T+1,n), u (N,T,m), optional lengths)")
    p.add_argument("--model", required=True, choices=names("model"))
    p.add_argument("--tune-iters", type=int, default=0, help="SMAC trials (0: default config)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trajectories", type=int, default=100, help="trajectories to generate (--benchmark)")
    p.add_argument("--length", type=int, default=200, help="steps per generated trajectory")
    p.add_argument("--dt", type=float, default=0.05, help="sample time of --data (s)")
    p.add_argument("--out", default=None, help="keep the tuning run (history.jsonl, tuning curve) in this directory")
    p.add_argument("--resume", action="store_true", help="continue the tuning run saved in --out")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args):
    import math

    import jax

    from jmpc import benchmarks
    from jmpc.data import load_npz
    from jmpc.errors import JmpcError
    from jmpc.tune import tune_model
    from jmpc.types import System

    if args.tune_iters < 0:
        raise JmpcError("--tune-iters must be >= 0")
    if args.resume and not args.out:
        raise JmpcError("--resume needs --out (the directory of the run to continue)")
    if args.benchmark is not None:
        if args.trajectories < 3 or args.length < 1:
            raise JmpcError("--trajectories must be >= 3 and --length >= 1")
        bm = benchmarks.get(args.benchmark)
        system = bm.system
        ds = bm.generate(jax.random.key(args.seed + 1), args.trajectories, args.length)
    else:
        if not (args.dt > 0 and math.isfinite(args.dt)):
            raise JmpcError(f"--dt must be a positive number, got {args.dt}")
        ds = load_npz(args.data)
        if ds.num_trajectories < 3:
            raise JmpcError(f"{args.data}: need at least 3 trajectories for a 70/15/15 split, got {ds.num_trajectories}")
        system = System(tuple(f"x{i}" for i in range(ds.n)), tuple(f"u{i}" for i in range(ds.m)), args.dt)
    res = tune_model(args.model, ds, system, iters=args.tune_iters, seed=args.seed, out=args.out, resume=args.resume)
    t = res.test
    out = {"model": args.model, "rmse_1s": t["rmse"], "rmse_1step": t["rmse_1step"], "fit_seconds": t["fit_seconds"]}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{args.model}: held-out 1 s RMSE {t['rmse']:.4g}, 1-step RMSE {t['rmse_1step']:.4g} "
              f"(fit {t['fit_seconds']:.1f} s, config {res.best_config})")
