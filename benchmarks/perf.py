"""Speed and scale benchmarks W1-W4 (issue "Speed and scale"), on whatever machine runs it.

W1  the Table 6.1 workload: cart-pole, MLP-iLQR-quad, 200-trajectory dataset, 40-member MLP
    surrogate ensemble, 2 end-to-end tuning iterations; phases and peak RSS.
W2  batched closed-loop throughput (controller-steps/s) for batch 1, 8, 64, 512 (ensemble members x
    initial states), iLQR and MPPI on MLP and SINDy models; PNG of the curve.
W3  latency of one receding-horizon step (iLQR, horizon 20, MLP model): p50, p99 after compile.
W4  compile seconds of a new static structure, and compilations caused by numeric-only changes.
Every timing: jit, warm-up, block_until_ready, median of repeats; compile reported apart.

Usage::

    python benchmarks/perf.py --quick --json          # minutes on 2 cores
    python benchmarks/perf.py --json                  # full W1 and 200-step W2

On CPU the usable cores are exposed as that many XLA host devices
(``--xla_force_host_platform_device_count``, set here before JAX starts unless ``XLA_FLAGS``
already names it; ``JMPC_HOST_DEVICES=1`` keeps one device). XLA runs one small batched matmul on
one thread, so the surrogate-ensemble fit and the closed-loop lanes only use both cores when their
batch axis is split over two devices (``jmpc.parallel.sharded_vmap``). On a GPU the extra host
devices are unused.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
import jmpc.runtime  # noqa: E402  (imports no JAX)

jmpc.runtime.configure(host_devices="auto", xla_defaults=True)   # as the command line does, before JAX starts
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from jmpc import benchmarks  # noqa: E402
from jmpc.control import mpc, mpc_params  # noqa: E402
from jmpc.costs import quad_transformer  # noqa: E402
from jmpc.optim import ilqr, mppi  # noqa: E402
from jmpc.optim.mppi import mppi_params  # noqa: E402
from jmpc.sim import closed_loop  # noqa: E402
from jmpc.sysid import mlp, sindy  # noqa: E402

# hand-set cart-pole weights (state [theta, omega, x, dx])
Q, F, R = [10.0, 1.0, 0.1, 0.1], [10.0, 1.0, 0.1, 0.1], [1e-3]


class CompileCounter:
    """Counts XLA backend compilations through jax.monitoring (a listener on compile events)."""

    def __init__(self):
        self.count = 0
        self.seconds = 0.0
        self.main_seconds = 0.0     # of it on the main thread (the rest: the tuner's compile-ahead)
        jax.monitoring.register_event_duration_secs_listener(self._on)

    def _on(self, event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            self.count += 1
            self.seconds += duration
            if threading.current_thread() is threading.main_thread():
                self.main_seconds += duration


COMPILES = CompileCounter()


def block(tree):
    return jax.tree_util.tree_map(lambda a: a.block_until_ready() if hasattr(a, "block_until_ready") else a, tree)


def timeit(fn, repeats: int, warmup: bool = True):
    """(median seconds, all samples) of ``fn()`` after one warm-up call (unless already warm)."""
    if warmup:
        block(fn())
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        block(fn())
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), ts


def machine_info():
    dev = jax.devices()[0]
    return {
        "platform": dev.platform, "device": getattr(dev, "device_kind", str(dev)), "devices": len(jax.devices()),
        "cpu_count": os.cpu_count(), "python": platform.python_version(), "jax": jax.__version__,
        "host": platform.node(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "compile_cache": jax.config.jax_compilation_cache_dir,
    }


def matmul_rate(quick: bool):
    """Measured float32 matmul rate in FLOP/s (the arithmetic ceiling used for the W1 floor).

    At HIGHEST precision, so that on a GPU it is a float32 rate, not TF32 tensor cores."""
    n = 8192 if jax.devices()[0].platform == "gpu" else (1024 if quick else 2048)
    k1, k2 = jax.random.split(jax.random.key(0))
    a = jax.random.normal(k1, (n, n), jnp.float32)
    b = jax.random.normal(k2, (n, n), jnp.float32)
    f = jax.jit(lambda a, b: jnp.matmul(a, b, precision=jax.lax.Precision.HIGHEST))
    t, _ = timeit(lambda: f(a, b), 5)
    return 2.0 * n**3 / t


def fitted_models(bm, key, quick: bool):
    """An MLP (2x128 tanh) and a SINDy model fitted on a small cart-pole dataset (float32)."""
    ds = bm.generate(key, 60 if quick else 200, 200)
    ds32 = ds._replace(x=ds.x.astype(np.float32), u=ds.u.astype(np.float32))
    m_mlp = mlp(numhiddenlayers=2, hiddensize1=128, hiddensize2=128, activation="tanh",
                epochs=5 if quick else 20)
    p_mlp = m_mlp.fit(ds32, jax.random.key(1))
    m_sindy = sindy(usepolybasis=False, usetrigbasis=True, trigfreq=1, triginteraction=True, n=4, m=1)
    p_sindy = m_sindy.fit(ds32, jax.random.key(2))
    return {"mlp": (m_mlp, p_mlp), "sindy": (m_sindy, p_sindy)}


def controller_for(model, solver_name):
    tt = quad_transformer(Q, F, R)
    if solver_name == "ilqr":
        solver, sp = ilqr(horizon=20, maxiter=3), None
    else:
        solver, sp = mppi(horizon=20, numtrajs=200), mppi_params(0.3, 0.1)
    return mpc(model, tt.cost, solver), tt, sp


def w3_latency(bm, models, repeats: int):
    """p50/p99 of one jitted controller step (iLQR H=20, MLP model) with the state threaded."""
    model, params = models["mlp"]
    ctrl, tt, sp = controller_for(model, "ilqr")
    cp = mpc_params(params, tt.params(bm.task, None), bm.task, sp)
    x = jnp.asarray(bm.task.init_states[0], jnp.float32)
    init = jax.jit(ctrl.init)
    step = jax.jit(ctrl.step)
    s = init(x, cp, jax.random.key(0))
    t0 = time.perf_counter()
    block(step(s, x, cp))
    compile_s = time.perf_counter() - t0
    ts = []
    for i in range(repeats):
        t0 = time.perf_counter()
        u, s, _ = step(s, x, cp)
        u.block_until_ready()
        ts.append(time.perf_counter() - t0)
        x = bm.plant.step(bm.plant.params, x, u)
    ts = np.asarray(ts) * 1e3
    return {"w3_p50_ms": float(np.percentile(ts, 50)), "w3_p99_ms": float(np.percentile(ts, 99)),
            "w3_compile_seconds": compile_s, "w3_repeats": repeats}


# lanes per device at a time on CPU (jmpc.parallel.chunked_vmap); other platforms: all at once.
# An MPPI lane carries numtrajs (200) rollouts, an iLQR lane one plan and its line search, so
# MPPI's chunk is smaller: both keep about the working set of the fastest batch measured.
W2_CHUNK = {"cpu": {"ilqr": 32, "mppi": 4}}


def batched_eval_fn(bm, model, solver_name, steps, chunk="auto"):
    """jit(vmap over lanes) of a closed loop: lane = (plant params, x0, key) with shared controller.

    ``chunk="auto"``: at most ``W2_CHUNK[platform][solver]`` lanes at a time per device (CPU: iLQR
    32, MPPI 4, so a big batch keeps the working set of a small one); None: every lane at once.
    """
    if chunk == "auto":
        chunk = W2_CHUNK.get(jax.default_backend(), {}).get(solver_name)
    ctrl, tt, sp = controller_for(model, solver_name)
    task = bm.task

    def one(pp, cp, x0, key):
        ro = closed_loop(bm.plant.step, pp, ctrl, cp, x0, steps, key)
        return task.metric.fn(ro.xs, ro.us, jnp.asarray(task.goal, ro.xs.dtype))

    if jax.device_count() > 1:   # lanes split over every visible device (jmpc.parallel)
        from jmpc.parallel import sharded_vmap
        f = sharded_vmap(one, in_axes=(0, None, 0, 0), chunk=chunk)
    else:
        from jmpc.parallel import chunked_vmap
        f = jax.jit(chunked_vmap(one, in_axes=(0, None, 0, 0), chunk=chunk))
    return f, tt, sp


def lanes(bm, B, key):
    """B perturbed plants (+-10 % on g, L, b) and B initial states around the task's."""
    k1, k2 = jax.random.split(key)
    scale = 1.0 + 0.1 * jax.random.uniform(k1, (B, 3), jnp.float32, -1.0, 1.0)
    p = bm.plant.params
    pp = p._replace(g=(p.g * scale[:, 0]).astype(jnp.float32), L=(p.L * scale[:, 1]).astype(jnp.float32),
                    b=(p.b * scale[:, 2]).astype(jnp.float32), m=jnp.full((B,), p.m, jnp.float32),
                    dt=jnp.full((B,), p.dt, jnp.float32))
    x0 = jnp.asarray(bm.task.init_states[0], jnp.float32) + 0.05 * jax.random.normal(k2, (B, 4), jnp.float32)
    return pp, x0, jax.random.split(key, B)


def w2_throughput(bm, models, batches, steps, rounds, chunk="auto", min_call_s=0.2):
    """Controller steps/s per (model, optimizer, batch), timed in interleaved rounds.

    Every batch size is compiled and warmed first; then each of ``rounds`` rounds times every batch
    size once (small batches: the mean of as many calls as fill ``min_call_s``), and a batch's
    figure is the median over rounds. Interleaving puts each batch size under the same drift of a
    shared machine, so the curve compares batch sizes rather than moments of the run.
    """
    rows = []
    for mname in ("mlp", "sindy"):
        model, params = models[mname]
        for sname in ("ilqr", "mppi"):
            f, tt, sp = batched_eval_fn(bm, model, sname, steps, chunk)
            cp = mpc_params(params, tt.params(bm.task, None), bm.task, sp)
            setup = {}
            for B in batches:
                pp, x0, keys = lanes(bm, B, jax.random.key(B))
                t0 = time.perf_counter()
                J = np.asarray(block(f(pp, cp, x0, keys)))      # compile + first call
                first = time.perf_counter() - t0
                t, _ = timeit(lambda: f(pp, cp, x0, keys), 1, warmup=False)
                setup[B] = (pp, x0, keys, J, first, max(1, int(min_call_s / max(t, 1e-9))))
            samples = {B: [] for B in batches}
            for _ in range(rounds):
                for B in batches:
                    pp, x0, keys, _, _, calls = setup[B]
                    t0 = time.perf_counter()
                    for _ in range(calls):
                        block(f(pp, cp, x0, keys))
                    samples[B].append((time.perf_counter() - t0) / calls)
            for B in batches:
                t = statistics.median(samples[B])
                J, first = setup[B][3], setup[B][4]
                rows.append({"model": mname, "optimizer": sname, "batch": B, "steps": steps,
                             "seconds": t, "samples": samples[B], "compile_plus_first_seconds": first,
                             "controller_steps_per_s": B * steps / t, "median_J": float(np.median(J))})
                spread = (max(samples[B]) - min(samples[B])) / t
                print(f"  W2 {mname:5s} {sname:4s} B={B:4d}: {t:8.3f} s  {B * steps / t:10.0f} steps/s  "
                      f"(spread {100 * spread:.0f} % over {rounds} rounds)  median J {np.median(J):.0f}", flush=True)
    return rows


def w2_monotone(rows) -> dict:
    """Per model/optimizer: is controller-steps/s non-decreasing in the batch size?"""
    out = {}
    for r in rows:
        out.setdefault(f"{r['model']}_{r['optimizer']}", []).append(r["controller_steps_per_s"])
    return {k: bool(all(b >= a for a, b in zip(v, v[1:]))) for k, v in out.items()}


def w4_compiles(bm, models, steps):
    """Compile time of a new structure; compilations caused by new numbers (weights, model params)."""
    model, params = models["mlp"]
    f, tt, sp = batched_eval_fn(bm, model, "ilqr", steps)
    pp, x0, keys = lanes(bm, 8, jax.random.key(0))
    cp = mpc_params(params, tt.params(bm.task, None), bm.task, sp)
    c0, s0 = COMPILES.count, COMPILES.seconds
    t0 = time.perf_counter()
    block(f(pp, cp, x0, keys))
    first = time.perf_counter() - t0
    compile_s = COMPILES.seconds - s0
    n_first = COMPILES.count - c0
    # new numbers: other cost weights, other model parameters (a perturbed network), other bounds
    # (inputs are built and materialised first, so only the evaluator's own compilations count)
    recompiles, cache0 = 0, f._cache_size()
    rng = np.random.default_rng(0)
    for i in range(5):
        tti = quad_transformer(list(10 ** rng.uniform(-2, 2, 4)), list(10 ** rng.uniform(-2, 2, 4)),
                               [10 ** rng.uniform(-4, 0)])
        pi = jax.tree_util.tree_map(lambda a: a * (1 + 0.01 * i), params)
        cpi = block(mpc_params(pi, tti.params(bm.task, None), bm.task, sp))
        c1 = COMPILES.count
        block(f(pp, cpi, x0, keys))
        recompiles += COMPILES.count - c1
    return {"w4_compile_seconds": compile_s, "w4_first_call_seconds": first,
            "w4_compilations_new_structure": n_first, "w4_recompiles": recompiles,
            "w4_cache_entries_added": f._cache_size() - cache0, "w4_numeric_variants": 5}




def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small budgets (minutes on 2 cores)")
    ap.add_argument("--json", action="store_true", help="print one final JSON line")
    ap.add_argument("--skip-w1", action="store_true")
    ap.add_argument("--w1-pad", action="store_true",
                    help="W1 with the MLP sizes padded to 3 x 128 (one fit and one closed-loop program for both trials)")
    ap.add_argument("--w2-steps", type=int, default=0, help="closed-loop steps per W2 lane (default 200; --quick 50)")
    ap.add_argument("--w2-rounds", type=int, default=0, help="interleaved W2 timing rounds (default 7; --quick 3)")
    ap.add_argument("--no-peers", action="store_true", help="skip the optimizer peer rows (trajax, when importable)")
    ap.add_argument("--only", default="", help="comma list of w1,w2,w3,w4 to run (default all)")
    ap.add_argument("--out", default="", help="write the JSON result to this file")
    ap.add_argument("--plot", default="", help="write the W2 curve PNG here")
    ap.add_argument("--w2-chunk", default="auto",
                    help="W2 lanes per device at a time: auto (CPU: iLQR 32, MPPI 4; GPU: all), none, or an integer")
    args = ap.parse_args(argv)
    only = set(filter(None, args.only.split(","))) or {"w1", "w2", "w3", "w4"}
    if args.skip_w1:
        only.discard("w1")

    bm = benchmarks.get("cartpole")
    res = {"machine": machine_info(), "quick": args.quick}
    print(f"machine: {res['machine']}", flush=True)
    res["matmul_flops"] = matmul_rate(args.quick)
    print(f"float32 matmul: {res['matmul_flops'] / 1e9:.1f} GFLOP/s", flush=True)
    t0 = time.perf_counter()
    models = fitted_models(bm, jax.random.key(0), args.quick)
    res["model_fit_seconds"] = time.perf_counter() - t0
    if "w3" in only:
        res.update(w3_latency(bm, models, 200 if args.quick else 1000))
        print(f"W3: p50 {res['w3_p50_ms']:.3f} ms  p99 {res['w3_p99_ms']:.3f} ms", flush=True)
    if "w4" in only:
        res.update(w4_compiles(bm, models, 50 if args.quick else 200))
        print(f"W4: compile {res['w4_compile_seconds']:.2f} s, recompiles on new numbers: {res['w4_recompiles']}",
              flush=True)
    if "w2" in only:
        steps = args.w2_steps or (50 if args.quick else 200)
        batches = (1, 8, 64, 512)
        chunk = {"auto": "auto", "none": None}.get(args.w2_chunk.lower()) if not args.w2_chunk.isdigit() \
            else int(args.w2_chunk)
        res["w2_chunk"] = W2_CHUNK.get(jax.default_backend()) if chunk == "auto" else chunk
        res["w2"] = w2_throughput(bm, models, batches, steps, args.w2_rounds or (3 if args.quick else 7), chunk)
        res["w2_monotone"] = w2_monotone(res["w2"])
        print(f"W2 monotone in batch size: {res['w2_monotone']}", flush=True)
        if args.plot:
            plot_w2(res["w2"], args.plot, res["machine"])
    if not args.no_peers:
        res.update(peers(args.quick))
    if "w1" in only:
        from perf_w1 import run_w1
        res.update(run_w1(quick=args.quick, matmul_flops=res["matmul_flops"], compile_counter=COMPILES, pad=args.w1_pad))
        ph = res["w1_phases"]
        rest = res["w1_eval_seconds"]
        print(f"W1: {res['w1_seconds']:.1f} s total"
              + (f", {rest:.1f} s without surrogate training" if rest is not None else ", surrogates trained alongside")
              + "; " + ", ".join(f"{k} {v:.1f} s" for k, v in ph.items() if v is not None), flush=True)
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(res, fh, indent=1)
    if args.json:
        print(json.dumps(res))
    return 0


def peers(quick: bool) -> dict:
    """iLQR single solve and 40 vmapped closed loops, jmpc vs google/trajax in this run (when importable)."""
    import optim_speed as osp

    rows = osp.jmpc_rows(3 if quick else 7, quick)
    trajax = osp.trajax_rows(3 if quick else 7)
    rows += trajax
    by = {r["name"]: r for r in rows}
    out = {"peer_rows": rows, "trajax_available": bool(trajax)}
    pairs = {
        "single_solve_ratio_vs_trajax": ("jmpc iLQR single solve, maxiter=3, cold start",
                                         "trajax iLQR single solve, maxiter=3, cold start"),
        "batch40_ratio_vs_trajax": ("jmpc iLQR 40 closed loops (vmap, perturbed b/L/m), maxiter=3",
                                    "trajax iLQR 40 closed loops (vmap, perturbed b/L/m), maxiter=3"),
    }
    for k, (a, b) in pairs.items():
        if a in by and b in by:
            out[k] = by[a]["run_s"] / by[b]["run_s"]   # <= 1.0: jmpc no slower
            print(f"peer: {k} = {out[k]:.3f} (jmpc {by[a]['run_s']:.4f} s, trajax {by[b]['run_s']:.4f} s)", flush=True)
    return out


def plot_w2(rows, path, machine):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for mname in ("mlp", "sindy"):
        for sname in ("ilqr", "mppi"):
            r = [x for x in rows if x["model"] == mname and x["optimizer"] == sname]
            ax.plot([x["batch"] for x in r], [x["controller_steps_per_s"] for x in r], "o-", label=f"{mname}-{sname}")
    ax.set_xscale("log"); ax.set_yscale("log")
    ax.set_xlabel("closed loops in one call (batch)"); ax.set_ylabel("controller steps / s")
    ax.set_title(f"W2 batched closed-loop throughput ({machine['device']})", fontsize=9)
    ax.grid(True, which="both", alpha=0.3); ax.legend(fontsize=8)
    fig.tight_layout(); fig.savefig(path, dpi=120); plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
