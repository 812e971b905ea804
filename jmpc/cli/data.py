"""``jmpc data``: generate a benchmark's random-control dataset to ``.npz``."""
from __future__ import annotations

import json


def add_parser(sub):
    p = sub.add_parser("data", help="generate a benchmark dataset (.npz)")
    p.add_argument("--benchmark", required=True)
    p.add_argument("--trajectories", type=int, default=500)
    p.add_argument("--length", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args):
    import jax

    from jmpc import benchmarks
    from jmpc.data import save_npz
    from jmpc.errors import JmpcError

    if args.trajectories < 1 or args.length < 1:
        raise JmpcError("--trajectories and --length must be positive")
    bm = benchmarks.get(args.benchmark)
    ds = bm.generate(jax.random.key(args.seed), args.trajectories, args.length)
    try:
        save_npz(args.output, ds)
    except OSError as e:
        raise JmpcError(f"cannot write {args.output}: {e.strerror}") from None
    out = {"benchmark": bm.name, "file": args.output, "x": list(ds.x.shape), "u": list(ds.u.shape)}
    print(json.dumps(out) if args.json else f"wrote {args.output}: x {ds.x.shape}, u {ds.u.shape}")
