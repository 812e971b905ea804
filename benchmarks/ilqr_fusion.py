"""Where a 200-step iLQR closed loop spends its time on a GPU, and what fusing its loops buys.

The closed loop (cart-pole, true model, H = 20, 3 iterations, float32) is a scan over MPC steps
around iLQR's iteration scan, whose body holds the backward (Riccati) scan and the forward
rollout scan over the horizon. On a GPU every iteration of a compiled ``while`` loop launches its
body's kernels and reads the loop predicate back, so a step costs launches, not arithmetic.
Variants, each timed (jit, warm-up, ``block_until_ready``, median of ``--repeats``, compile apart):

- ``scan``: jmpc's default (``unroll=1``);
- ``unroll_horizon``: the backward and forward horizon scans unrolled (``unroll=True``), so XLA
  can fuse the 20 steps of each pass into straight-line kernels;
- ``unroll_all``: the iteration loop unrolled as well (``unroll_iterations=True``): one MPC step
  is then loop-free;
- ``scan_x64lanes``: the default over 64 initial states in one vmapped call (the batch the GPU
  is for: if the step is launch-bound, 64 lanes cost about what one does).

Profile: for each variant the optimised HLO's ``while`` loops and fusions (static counts), and,
with ``--trace DIR``, a profiler trace of one call of the default and the unrolled-all variant
(``jax.profiler.trace(..., create_perfetto_trace=True)``); :func:`kernel_summary` reads the
Perfetto JSON: device kernels launched per closed loop, their summed time against the wall time.

    python benchmarks/ilqr_fusion.py --repeats 5 --json out.json [--trace DIR]
"""
from __future__ import annotations

import argparse
import glob
import gzip
import json
import os
import re
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from optim_speed import STEPS, problem  # noqa: E402

from jmpc.control import mpc, mpc_params  # noqa: E402
from jmpc.optim import ilqr  # noqa: E402
from jmpc.sim import closed_loop  # noqa: E402

VARIANTS = {"scan": dict(unroll=1), "unroll_horizon": dict(unroll=True),
            "unroll_all": dict(unroll=True, unroll_iterations=True)}


def hlo_counts(compiled) -> dict:
    """Static counts in the optimised HLO: while loops, fusion instructions, custom calls."""
    text = compiled.as_text()
    return {"while": len(re.findall(r"\bwhile\(", text)), "fusion": len(re.findall(r"\bfusion\(", text)),
            "custom_call": len(re.findall(r"custom-call\(", text))}


def kernel_summary(trace_dir: str) -> dict:
    """Device-side events of the Perfetto trace under ``trace_dir``: count and summed microseconds
    (events on processes whose name mentions a GPU/device stream), and the host events' count."""
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "*.trace.json.gz"), recursive=True))
    if not files:
        return {"error": "no perfetto trace written"}
    with gzip.open(files[-1], "rt") as fh:
        trace = json.load(fh)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    names = {e["pid"]: e.get("args", {}).get("name", "") for e in events
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    device = {pid for pid, n in names.items() if re.search(r"gpu|device|stream|cuda", n, re.I) and "host" not in n.lower()}
    dev = [e for e in events if e.get("ph") == "X" and e.get("pid") in device]
    host = [e for e in events if e.get("ph") == "X" and e.get("pid") not in device]
    return {"device_events": len(dev), "device_busy_us": round(sum(float(e.get("dur", 0)) for e in dev), 1),
            "host_events": len(host), "processes": sorted(set(names.values()))[:12]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--lanes", type=int, default=64)
    ap.add_argument("--json", default=None)
    ap.add_argument("--trace", default=None, help="write profiler traces here and summarise them")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma list of variants (scan is always run)")
    args = ap.parse_args(argv)
    task, plant, tt, model, x0, key = problem()
    p = mpc_params(plant.params, tt.params(task), task)
    rows = {"device": str(jax.devices()[0].device_kind), "backend": jax.default_backend(), "steps": STEPS}

    def loop_of(solver):
        ctrl = mpc(model, tt.cost, solver)

        def loop(p, x0):
            ro = closed_loop(plant.step, plant.params, ctrl, p, x0, STEPS, key)
            return task.score(ro.xs, ro.us), ro.us
        return loop

    def timed(f, *a):
        t0 = time.perf_counter()
        compiled = jax.jit(f).lower(*a).compile()
        comp = time.perf_counter() - t0
        out = jax.block_until_ready(compiled(*a))
        ts = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*a))
            ts.append(time.perf_counter() - t0)
        return compiled, comp, sorted(ts)[len(ts) // 2], out

    x0s = x0 + 0.05 * jax.random.normal(jax.random.key(1), (args.lanes, x0.shape[0]), x0.dtype)
    chosen = {"scan", *args.variants.split(",")}
    cases = [(name, loop_of(ilqr(horizon=20, maxiter=3, **kw)), (p, x0)) for name, kw in VARIANTS.items() if name in chosen]
    cases.append((f"scan_x{args.lanes}lanes", jax.vmap(loop_of(ilqr(horizon=20, maxiter=3)), in_axes=(None, 0)), (p, x0s)))
    outs = {}
    for name, f, a in cases:
        compiled, c, r, (J, us) = timed(f, *a)
        outs[name] = (compiled, a, us)
        rows[name] = {"compile_s": round(c, 3), "run_s": r, "per_step_ms": round(1e3 * r / STEPS, 4),
                      "J": float(jnp.median(J)), **hlo_counts(compiled)}
        print(name, rows[name], flush=True)
    base = outs["scan"][2]
    rows["same_controls"] = {n: bool(jnp.allclose(outs[n][2], base, atol=1e-4)) for n in VARIANTS if n in outs}
    rows["speedup_vs_scan"] = {n: round(rows["scan"]["run_s"] / rows[n]["run_s"], 2) for n in rows
                               if isinstance(rows[n], dict) and "run_s" in rows[n]}
    if args.trace:
        for name in [n for n in ("scan", "unroll_all") if n in outs]:
            compiled, a, _ = outs[name]
            d = os.path.join(args.trace, name)
            try:
                with jax.profiler.trace(d, create_perfetto_trace=True):
                    t0 = time.perf_counter()
                    jax.block_until_ready(compiled(*a))
                    wall = time.perf_counter() - t0
                rows[f"trace_{name}"] = {"wall_s": wall, **kernel_summary(d)}
            except Exception as e:  # noqa: BLE001 - a profiler that cannot start loses the trace, not the timings
                rows[f"trace_{name}"] = {"error": f"{type(e).__name__}: {e}"[:300]}
            print(f"trace_{name}", rows[f"trace_{name}"], flush=True)
    print(json.dumps(rows), flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
