"""Sparse-GP fit time by linear-algebra implementation: jmpc's plain-JAX factors against LAPACK.

The SVGP fit (``jmpc.sysid.gp``) is Adam on an ELBO whose every step factors the M x M inducing
kernel and solves against it, per output, in reverse mode. Three implementations of
``jmpc._linalg.cholesky``/``solve_lower``/``solve_upper`` are swapped in at trace time:

- ``jmpc``: what the package runs (above ``LARGE`` rows: blocked, differentiated by JVPs);
- ``scan``: the row/column scans differentiated through their loops (jmpc before this change);
- ``lapack``: ``jnp.linalg.cholesky`` and ``jax.scipy.linalg.solve_triangular`` (the peer; jmpc
  avoids it because batched LAPACK kernels deadlocked jaxlib 0.10's 2-core thread pool, see
  ``jmpc/_linalg.py``; run here on one host device, one fit at a time).

Each fit is compiled ahead of time (compile seconds apart, after a throwaway 8-point fit per
implementation), then run ``--repeats`` times (median, ``block_until_ready``). Cart-pole data: ``--trajectories`` x 200 random-control steps.

Usage::

    python benchmarks/linalg_grad.py --sizes 64,128,256 --steps 100 --json docs/results/linalg_grad.json
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
os.environ.setdefault("JMPC_HOST_DEVICES", "1")
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from jmpc import _linalg as la  # noqa: E402
from jmpc import benchmarks  # noqa: E402

gp_mod = importlib.import_module("jmpc.sysid.gp")   # the module (jmpc.sysid.gp is also the function)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _report import machine  # noqa: E402

IMPLS = ("jmpc", "scan", "lapack")


def _scan_solve(lower):
    def solve(T, B):
        M = T.shape[-1]
        return la._substitute(T, B, jnp.arange(M) if lower else jnp.arange(M - 1, -1, -1))
    return solve


def _lapack_solve(lower):
    return lambda T, B: jax.scipy.linalg.solve_triangular(T, B, lower=lower)


@contextlib.contextmanager
def implementation(name: str):
    """While active (trace time), ``jmpc._linalg``'s factor and substitutions are ``name``'s."""
    saved = la.cholesky, la.solve_lower, la.solve_upper
    if name == "scan":
        la.cholesky, la.solve_lower, la.solve_upper = la._cholesky_scan, _scan_solve(True), _scan_solve(False)
    elif name == "lapack":
        la.cholesky, la.solve_lower, la.solve_upper = jnp.linalg.cholesky, _lapack_solve(True), _lapack_solve(False)
    try:
        yield
    finally:
        la.cholesky, la.solve_lower, la.solve_upper = saved


def time_fit(name: str, M: int, steps: int, data, repeats: int) -> dict:
    train = gp_mod._build.__wrapped__(M, steps, 256, 3e-2)[1]      # a fresh jitted fit, traced below
    key = jax.random.key(0)
    with implementation(name):
        t0 = time.perf_counter()
        compiled = train.lower(data, key).compile()
        compile_s = time.perf_counter() - t0
    runs, out = [], None
    for r in range(repeats + 1):                                     # the first call warms up
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(data, jax.random.key(r)))
        if r:
            runs.append(time.perf_counter() - t0)
    return {"impl": name, "M": M, "steps": steps, "compile_s": compile_s, "run_s": statistics.median(runs),
            "alpha_norm": float(jnp.linalg.norm(out.alpha))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="64,128,256", help="inducing-point counts M")
    ap.add_argument("--steps", type=int, default=100, help="Adam steps per fit")
    ap.add_argument("--trajectories", type=int, default=250)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--impls", default=",".join(IMPLS))
    ap.add_argument("--json", default="", help="write the rows here")
    args = ap.parse_args(argv)
    data = benchmarks.get("cartpole").generate(jax.random.key(0), args.trajectories, 200)
    for name in args.impls.split(","):      # one-time tracing/compiler start-up, kept out of the first row
        time_fit(name, 8, 1, data, 1)
    rows = []
    for M in [int(s) for s in args.sizes.split(",")]:
        for name in args.impls.split(","):
            row = time_fit(name, M, args.steps, data, args.repeats)
            rows.append(row)
            print(f"M={M:4d} {name:7s} compile {row['compile_s']:6.2f} s  run {row['run_s']:7.3f} s  "
                  f"|alpha| {row['alpha_norm']:.4f}", flush=True)
    print("\n| M | " + " | ".join(f"{n} run (compile), s" for n in args.impls.split(",")) + " | scan / jmpc | jmpc / lapack |")
    print("|---|" + "---|" * (len(args.impls.split(",")) + 2))
    for M in sorted({r["M"] for r in rows}):
        by = {r["impl"]: r for r in rows if r["M"] == M}
        cells = [f"{by[n]['run_s']:.2f} ({by[n]['compile_s']:.1f})" for n in args.impls.split(",")]
        ratio = lambda a, b: f"{by[a]['run_s'] / by[b]['run_s']:.2f}" if a in by and b in by else "-"  # noqa: E731
        print(f"| {M} | " + " | ".join(cells) + f" | {ratio('scan', 'jmpc')} | {ratio('jmpc', 'lapack')} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"machine": machine(), "steps": args.steps, "trajectories": args.trajectories,
                       "repeats": args.repeats, "rows": rows,
                       "command": "python benchmarks/linalg_grad.py " + " ".join(argv or sys.argv[1:])}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
