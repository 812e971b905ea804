"""What the LAPACK-free Cholesky costs the MJX half-cheetah step (docs/results/speed.md).

Since e47a9e5 the MJX plants trace ``jax.scipy.linalg.cho_factor``/``cho_solve`` as plain-JAX scans
(``jmpc._linalg.scipy_cholesky_without_lapack``), because MJX's batched LAPACK calls hung iLQR's
``jacfwd`` linearisation on two cores. This times both versions of the same plant step, float32:

- ``step``: one plant step (5 MuJoCo steps);
- ``jacfwd``: the step's Jacobian in (x, u), what iLQR evaluates along its horizon;
- ``vmap64``: 64 steps at once, as data generation and the ensemble evaluation batch them.

Each is jitted, compiled apart (compile time reported), warmed up, then timed as the median of
``--repeats`` calls with ``block_until_ready``. The LAPACK version is the hazard being removed: run
this pinned to one core (``taskset -c 0``), where its batched kernels cannot deadlock.

    taskset -c 1 python benchmarks/mjx_cholesky.py --repeats 20 --json docs/results/mjx_cholesky_cpu.json
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from jmpc.benchmarks import halfcheetah as hc  # noqa: E402


def _programs(step, params, x, u):
    xs, us = jnp.tile(x, (64, 1)), jnp.tile(u, (64, 1))
    return {"step": (step, (params, x, u)),
            "jacfwd": (jax.jacfwd(step, argnums=(1, 2)), (params, x, u)),
            "vmap64": (jax.vmap(step, (None, 0, 0)), (params, xs, us))}


def time_one(fn, args, repeats: int) -> dict:
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        ts.append(time.perf_counter() - t0)
    return {"compile_s": round(compile_s, 3), "run_ms": round(1e3 * float(np.median(ts)), 4),
            "out": jax.tree_util.tree_leaves(compiled(*args))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)

    bm = hc.benchmark()
    params = bm.plant.params
    x = jnp.asarray(bm.task.init_states[0], jnp.float32)
    u = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, 6), jnp.float32)
    versions = {"plain_jax": hc.make_step(), "lapack": hc.make_step(lapack=True)}
    rows, outs = [], {}
    for vname, step in versions.items():
        for pname, (fn, a) in _programs(step, params, x, u).items():
            r = time_one(fn, a, args.repeats)
            outs[(vname, pname)] = r.pop("out")
            rows.append({"version": vname, "program": pname, **r})
            print(json.dumps(rows[-1]), flush=True)
    for pname in ("step", "jacfwd", "vmap64"):
        diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(outs[("plain_jax", pname)], outs[("lapack", pname)]))
        lap = next(r for r in rows if r["version"] == "lapack" and r["program"] == pname)
        pj = next(r for r in rows if r["version"] == "plain_jax" and r["program"] == pname)
        print(f"{pname}: plain-JAX / LAPACK run time {pj['run_ms'] / lap['run_ms']:.2f}x, compile "
              f"{pj['compile_s'] / lap['compile_s']:.2f}x, max |difference| {diff:.2e}")
        pj["ratio_run_vs_lapack"] = round(pj["run_ms"] / lap["run_ms"], 3)
        pj["max_abs_diff_vs_lapack"] = diff
    if args.json:
        meta = {"command": " ".join(["python", "benchmarks/mjx_cholesky.py", *(argv or sys.argv[1:])]),
                "machine": platform.processor() or platform.machine(), "cpus_usable": len(os.sched_getaffinity(0)),
                "jax": jax.__version__, "dtype": "float32", "repeats": args.repeats}
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
