"""Surrogate-ensemble fit of the Table 6.1 workload (W1's largest phase), compile and run apart.

40 bootstrapped MLPs (3x128 tanh, Adam, 50 epochs, batch 256) on the 100-trajectory holdout half
of a 200 x 200 cart-pole dataset, as one vmapped, jitted call (what ``jmpc.sysid.fit_ensemble``
runs on one device). For each ``--unroll`` value (minibatch steps per iteration of the training
scan) it reports the AOT compile seconds (``lower().compile()``, which includes XLA's GEMM
autotuning on a GPU) and the median run seconds of ``--repeats`` calls, so the per-minibatch cost
and the loop overhead can be read apart. Run it once per XLA flag set to compare flags, e.g.
``XLA_FLAGS=--xla_gpu_autotune_level=0``.

Usage::

    python benchmarks/fit_speed.py --unroll 1,4,13 --json
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
import jax  # noqa: E402
import numpy as np  # noqa: E402

from jmpc import benchmarks  # noqa: E402
from jmpc.sysid import mlp  # noqa: E402
from jmpc.sysid.ensemble import member_fit  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--unroll", default="1,4", help="comma list of scan unroll factors")
    ap.add_argument("--members", type=int, default=40)
    ap.add_argument("--epochs", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    bm = benchmarks.get("cartpole")
    data = bm.generate(jax.random.key(0), 200, 200)
    data = data._replace(x=data.x.astype(np.float32), u=data.u.astype(np.float32))
    _, d_h = data.split((0.5, 0.5), jax.random.key(1))
    keys = jax.random.split(jax.random.key(2), args.members)
    steps = args.epochs * (int(d_h.lengths.sum()) // 256)
    rows = []
    for unroll in [int(v) for v in args.unroll.split(",")]:
        model = mlp(3, 128, 128, 128, activation="tanh", learnrate=1e-3, epochs=args.epochs, batch_size=256,
                    unroll=unroll)
        f = jax.jit(jax.vmap(member_fit(model, d_h)))
        t0 = time.perf_counter()
        exe = f.lower(keys).compile()
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(exe(keys))                        # warm-up
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(exe(keys))
            times.append(time.perf_counter() - t0)
        run_s = statistics.median(times)
        rows.append({"unroll": unroll, "compile_seconds": compile_s, "run_seconds": run_s,
                     "ms_per_minibatch_step": 1e3 * run_s / steps})
        print(f"unroll {unroll:3d}: compile {compile_s:6.2f} s, run {run_s:6.2f} s "
              f"({rows[-1]['ms_per_minibatch_step']:.3f} ms per minibatch step of {args.members} members)",
              flush=True)
    out = {"device": jax.devices()[0].device_kind, "backend": jax.default_backend(),
           "xla_flags": os.environ.get("XLA_FLAGS", ""), "members": args.members, "epochs": args.epochs,
           "minibatch_steps": steps, "rows": rows}
    if args.json:
        print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
