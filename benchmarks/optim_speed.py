"""Optimizer speed: iLQR / MPPI / LQR solves and closed loops on cart-pole, vs google/trajax iLQR.

Protocol: float32 (JAX default), jit, one warm-up call (compile time reported separately),
``block_until_ready``, median of ``--repeats`` calls. Problem: cart-pole swing-up with the true
model as the controller's model, horizon 20, hand-set weights Q = diag(100, 1, 1, 0.01),
F = diag(100, 10, 0.1, 0.01), R = 0.001, u in [-20, 20], 200 steps from [3.1, 0, 0, 0].
The batch: 40 closed loops whose plant *and* model parameters (b, L, m) are perturbed by up to
+-20 % (one vmap).

trajax (github.com/google/trajax) is used only when importable (put its checkout on PYTHONPATH;
this repository does not ship or fetch it); its ``ilqr`` has no control bounds, so its dynamics
clip u to the box. A runtime shim restores ``jax.tree_map`` (removed from JAX), which its custom
VJP needs.

Usage::

    python benchmarks/optim_speed.py [--repeats 7] [--quick] [--write docs/results/speed.md]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jmpc import benchmarks
from jmpc.control import mpc, mpc_params
from jmpc.costs import quad_transformer
from jmpc.optim import ilqr, lqr, mppi, mppi_params
from jmpc.sim import closed_loop
from jmpc.sysid.base import known

Q, F, R = [100.0, 1.0, 1.0, 0.01], [100.0, 10.0, 0.1, 0.01], [0.001]
H, STEPS, BATCH = 20, 200, 40


def timed(f, *args, repeats):
    """(compile seconds, median run seconds, output) of jit(f)(*args)."""
    t0 = time.perf_counter()
    compiled = jax.jit(f).lower(*args).compile()
    comp = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(*args))
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        ts.append(time.perf_counter() - t0)
    return comp, statistics.median(ts), out


def perturbed(params, key, n):
    """n plant/model parameter sets with b, L, m scaled by U(0.8, 1.2)."""
    s = jax.random.uniform(key, (n, 3), minval=0.8, maxval=1.2)
    return params._replace(b=params.b * s[:, 0], L=params.L * s[:, 1], m=params.m * s[:, 2],
                           g=jnp.broadcast_to(params.g, (n,)), dt=jnp.broadcast_to(params.dt, (n,)))


def problem():
    """This file's cart-pole problem: (task, plant, quadratic transformer, true model, x0, key)."""
    bm = benchmarks.get("cartpole")
    return (bm.task, bm.plant, quad_transformer(Q, F, R), known(bm.plant.step, bm.plant.params),
            jnp.asarray(bm.task.init_states[0], jnp.float32), jax.random.key(0))


def jmpc_rows(repeats, quick):
    task, plant, tt, model, x0, key = problem()
    rows = []

    def add(name, comp, run, J=None, note=""):
        rows.append({"name": name, "compile_s": comp, "run_s": run, "J": None if J is None else float(J), "note": note})
        print(json.dumps(rows[-1]), flush=True)

    # single solve from a cold (zero) plan
    for iters in (3, 20):
        solver = ilqr(horizon=H, maxiter=iters)
        ctrl = mpc(model, tt.cost, solver)
        p = mpc_params(plant.params, tt.params(task), task)
        f = lambda p, x0, k: ctrl.step(ctrl.init(x0, p, k), x0, p)[2]["cost"]
        c, r, J = timed(f, p, x0, key, repeats=repeats)
        add(f"jmpc iLQR single solve, maxiter={iters}, cold start", c, r, note=f"plan cost {float(J):.1f}")

    configs = [("iLQR", ilqr(horizon=H, maxiter=k), None, f"maxiter={k}") for k in ((1, 2, 3) if not quick else (2,))]
    configs += [("MPPI", mppi(horizon=H, numtrajs=400), mppi_params(0.2, 10.0), "numtrajs=400"),
                ("LQR", lqr(horizon=H, ishorizonfinite=False), None, "infinite horizon (fails swing-up, as in the thesis)")]
    members = perturbed(plant.params, jax.random.key(1), BATCH)
    for name, solver, sp, note in configs:
        ctrl = mpc(model, tt.cost, solver)
        p = mpc_params(plant.params, tt.params(task), task, sp)

        def loop(pp, p, x0, k):
            ro = closed_loop(plant.step, pp, ctrl, p, x0, STEPS, k)
            return task.score(ro.xs, ro.us)

        c, r, J = timed(loop, plant.params, p, x0, key, repeats=repeats)
        add(f"jmpc {name} closed loop, {STEPS} steps, H={H}, {note}", c, r, J)
        if name == "iLQR" or (name == "MPPI" and not quick):
            # 40 perturbed plants, each controlled with its own (perturbed) model parameters
            def batch(mem, p, x0, k):
                def one(pp, kk):
                    return loop(pp, p._replace(model=pp), x0, kk)
                return jax.vmap(one)(mem, jax.random.split(k, BATCH))

            c, r, Js = timed(batch, members, p, x0, key, repeats=max(3, repeats // 2))
            add(f"jmpc {name} {BATCH} closed loops (vmap, perturbed b/L/m), {note}", c, r, np.median(Js),
                note=f"J median {np.median(Js):.0f}, max {np.max(Js):.0f}")
    return rows


def trajax_rows(repeats):
    try:
        if not hasattr(jax, "tree_map"):
            jax.tree_map = jax.tree_util.tree_map  # shim: trajax's custom VJP still calls it
        from trajax import optimizers as tro
    except Exception as e:  # noqa: BLE001
        print(f"trajax not importable ({type(e).__name__}: {e}); skipping its rows", file=sys.stderr)
        return []
    bm = benchmarks.get("cartpole")
    plant, task = bm.plant, bm.task
    lo, hi = jnp.asarray(task.u_min, jnp.float32), jnp.asarray(task.u_max, jnp.float32)
    Qd, Fd, Rd = (jnp.asarray(a, jnp.float32) for a in (Q, F, R))

    def cost(x, u, t):
        stage = jnp.sum(Qd * x * x) + jnp.sum(Rd * u * u)
        return jnp.where(t == H, jnp.sum(Fd * x * x), stage)

    def make_dyn(pp):
        return lambda x, u, t: plant.step(pp, x, jnp.clip(u, lo, hi))

    x0 = jnp.asarray(task.init_states[0], jnp.float32)
    rows = []

    def solve(pp, x0, U, iters):
        X, U, obj, *_ = tro.ilqr(cost, make_dyn(pp), x0, U, maxiter=iters)
        return jnp.clip(U, lo, hi), obj

    for iters in (3, 20):
        c, r, out = timed(lambda x0: solve(plant.params, x0, jnp.zeros((H, 1), jnp.float32), iters)[1], x0,
                          repeats=repeats)
        rows.append({"name": f"trajax iLQR single solve, maxiter={iters}, cold start", "compile_s": c, "run_s": r,
                     "J": None, "note": f"plan cost {float(out):.1f}"})
        print(json.dumps(rows[-1]), flush=True)

    def loop(pp, x0, iters=3):
        def body(carry, _):
            x, U = carry
            Un, _ = solve(pp, x, U, iters)
            xn = plant.step(pp, x, Un[0])
            return (xn, jnp.concatenate([Un[1:], Un[-1:]])), xn
        _, xs = jax.lax.scan(body, (x0, jnp.zeros((H, 1), jnp.float32)), None, length=STEPS)
        xs = jnp.concatenate([x0[None], xs])
        return task.score(xs, jnp.zeros((STEPS, 1), xs.dtype))

    c, r, J = timed(lambda x0: loop(plant.params, x0), x0, repeats=repeats)
    rows.append({"name": f"trajax iLQR closed loop, {STEPS} steps, H={H}, maxiter=3 (own stopping rule)",
                 "compile_s": c, "run_s": r, "J": float(J), "note": "u clipped in its dynamics"})
    print(json.dumps(rows[-1]), flush=True)
    members = perturbed(plant.params, jax.random.key(1), BATCH)
    c, r, Js = timed(lambda m, x0: jax.vmap(lambda pp: loop(pp, x0))(m), members, x0, repeats=3)
    rows.append({"name": f"trajax iLQR {BATCH} closed loops (vmap, perturbed b/L/m), maxiter=3",
                 "compile_s": c, "run_s": r, "J": float(np.median(Js)),
                 "note": f"J median {np.median(Js):.0f}, max {np.max(Js):.0f}"})
    print(json.dumps(rows[-1]), flush=True)
    return rows


REFERENCE = [
    ("original AutoMPC, iLQR closed loop (H=20, 20 iterations), SINDy model", "349 s", "BENCHMARKS.md"),
    ("original AutoMPC, iLQR closed loop (H=20, 20 iterations), MLP model", "24 s", "BENCHMARKS.md"),
    ("trajax iLQR, H=50: single solve / 40 vmapped solves", "0.126 s / 1.5 s", "FACTS.md"),
    ("trajax iLQR, H=50: closed loop / 40 vmapped closed loops", "0.47 s / 14.9 s", "FACTS.md"),
    ("naive fixed-iteration JAX iLQR, 3 warm-started iterations per step, closed loop", "0.12 s", "issue 3"),
]


def markdown(rows, cmd, machine):
    out = ["## Optimizer speed", "",
           f"Command: `{cmd}`  ", f"Machine: {machine}  ",
           "Problem: cart-pole swing-up, true model, H = 20, float32, 200 steps; median of repeats, compile "
           "time apart. Targets (issue 3): closed loop J <= 25 in <= 0.05 s; 40 closed loops <= 0.5 s. "
           "trajax rows need a google/trajax checkout on PYTHONPATH at run time (not part of this repository). "
           "Times on a shared machine are upper bounds (see the load average).", "",
           "| what | compile (s) | run (s) | J | note |", "|---|---|---|---|---|"]
    for r in rows:
        J = "" if r["J"] is None else f"{r['J']:g}"
        out.append(f"| {r['name']} | {r['compile_s']:.2f} | {r['run_s']:.4f} | {J} | {r['note']} |")
    out += ["", "Reference figures (not measured here):", "", "| what | time | source |", "|---|---|---|"]
    out += [f"| {a} | {b} | {c} |" for a, b, c in REFERENCE]
    return "\n".join(out) + "\n"


def write_section(path, text):
    """Replace (or append) the '## Optimizer speed' section of ``path``."""
    old = open(path).read() if os.path.exists(path) else "# Speed\n\n"
    start = old.find("## Optimizer speed")
    if start < 0:
        new = old.rstrip("\n") + "\n\n" + text
    else:
        nxt = old.find("\n## ", start + 1)
        new = old[:start] + text + (old[nxt + 1:] if nxt >= 0 else "")
    with open(path, "w") as fh:
        fh.write(new)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-trajax", action="store_true")
    ap.add_argument("--write", default=None, help="markdown file whose 'Optimizer speed' section is replaced")
    ap.add_argument("--machine", default=None, help="machine description for the table")
    args = ap.parse_args(argv)
    rows = jmpc_rows(args.repeats, args.quick)
    if not args.no_trajax:
        rows += trajax_rows(args.repeats)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    machine = args.machine or f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} " \
                              f"({jax.default_backend()}), load average {load:.1f} at the end"
    text = markdown(rows, "python benchmarks/optim_speed.py " + " ".join(argv if argv is not None else sys.argv[1:]),
                    machine)
    print(text)
    if args.write:
        write_section(args.write, text)


if __name__ == "__main__":
    main()
