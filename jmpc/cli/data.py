"""``jmpc data``: generate a benchmark's random-control dataset to ``.npz``."""
from __future__ import annotations

import json

ENGINES = ("plant", "mujoco-c")


def add_parser(sub):
    p = sub.add_parser("data", help="generate a benchmark dataset (.npz)")
    p.add_argument("--benchmark", required=True, help="benchmark name (pendulum, cartpole, halfcheetah, ...)")
    p.add_argument("--trajectories", type=int, default=500)
    p.add_argument("--length", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--engine", choices=ENGINES, default="plant",
                   help="'plant': the benchmark's JAX plant; 'mujoco-c': C MuJoCo (halfcheetah only, fast on CPU)")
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
    if args.trajectories * args.length > 10**8:
        raise JmpcError(f"--trajectories x --length = {args.trajectories * args.length} exceeds 1e8 steps")
    if not 0 <= args.seed < 2**32:
        raise JmpcError(f"--seed must be in [0, 2**32), got {args.seed}")
    bm = benchmarks.get(args.benchmark)
    generate = bm.generate
    if args.engine == "mujoco-c":
        if bm.name != "halfcheetah":
            raise JmpcError(f"--engine mujoco-c is only available for halfcheetah, not {bm.name!r}")
        from jmpc.benchmarks.halfcheetah import generate_c as generate
    elif bm.name == "halfcheetah":  # its registry entry generates through C MuJoCo; 'plant' means MJX here
        from jmpc.benchmarks.halfcheetah import generate
    ds = generate(jax.random.key(args.seed), args.trajectories, args.length)
    save_npz(args.output, ds)
    out = {"benchmark": bm.name, "file": args.output, "x": list(ds.x.shape), "u": list(ds.u.shape)}
    print(json.dumps(out) if args.json else f"wrote {args.output}: x {ds.x.shape}, u {ds.u.shape}")
