"""How much of a saved controller's true score is float rounding: the noise floor of a per-task J.

A swing-up closed loop is chaotic: two float32 programs that compute the same controller (one task
at a time, or all tasks batched in one vmapped call, as the tuner scores them) agree bit for bit
for some tens of steps and then part, and the threshold metric's count of steps outside the goal
region parts with them. This script scores each saved controller (a tuner ``--out`` directory or
its ``controller/``, every task it holds) on the benchmark's true plant

- in float32, one task per call (``jmpc.sim.closed_loop``, what a deployment loop runs),
- in float32, every task in one batched call (``jmpc.sim.batched_closed_loop``, the tuner's form),
- in float64 (the same controller and plant cast, ``JAX_ENABLE_X64=1`` in a child process),
- in float32 from ``--draws`` initial states perturbed by ``--eps`` (uniform per coordinate),

and writes a Markdown table per directory: the J of each, and the range over all of them. A
difference between two tuned controllers that is smaller than that range is rounding, not a
better controller. Used on Fig. 6.2's multi-task controllers (``benchmarks/ensemble_tasks.py``).

    python benchmarks/closed_loop_rounding.py DIR [DIR ...] --benchmark cartpole-multitask --out FILE.md
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _controllers(directory: str):
    """Every task's saved controller in ``directory`` (``jmpc.tune.load_controller``)."""
    from jmpc.tune import load_controller

    first = load_controller(directory, 0)
    d = directory if os.path.exists(os.path.join(directory, "controller.json")) else os.path.join(directory, "controller")
    with open(os.path.join(d, "controller.json")) as fh:
        n = len(json.load(fh)["tasks"])
    return [first] + [load_controller(directory, i) for i in range(1, n)]


def scores(directory: str, benchmark: str, x64: bool, draws: int, eps: float, seed: int) -> dict:
    """J per task of the saved controllers in ``directory`` on the true plant, in each variant."""
    import jax
    import jax.numpy as jnp

    from jmpc import benchmarks
    from jmpc.sim import batched_closed_loop, closed_loop

    bm = benchmarks.get(benchmark)
    ctrls = _controllers(directory)
    dtype = jnp.float64 if x64 else jnp.float32
    cast = lambda t: jax.tree_util.tree_map(   # noqa: E731
        lambda a: jnp.asarray(a, dtype) if jnp.issubdtype(jnp.asarray(a).dtype, jnp.floating) else jnp.asarray(a), t)
    plant = cast(bm.plant.params)
    key = jax.random.key(seed)

    # every task's controller has the same structure (only its params differ): one program for all
    run = jax.jit(lambda p, x: closed_loop(bm.plant.step, plant, ctrls[0].controller, p, x, ctrls[0].task.steps, key))

    def one(c, x0):
        ro = run(cast(c.params), jnp.asarray(x0, dtype))
        return float(c.task.score(ro.xs, ro.us))

    out = {"per_task": [one(c, c.task.init_states[0]) for c in ctrls], "tasks": [c.task.name for c in ctrls]}
    if x64:
        return out
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[cast(c.params) for c in ctrls])
    x0s = jnp.asarray(np.stack([c.task.init_states[:1] for c in ctrls]), dtype)
    ro = jax.jit(lambda pp, cp, x: batched_closed_loop(bm.plant.step, pp, ctrls[0].controller, cp, x,
                                                        ctrls[0].task.steps, key))(
        jax.tree_util.tree_map(lambda a: a[None], plant), stacked, x0s)
    out["batched"] = [float(c.task.score(ro.xs[0, i, 0], ro.us[0, i, 0])) for i, c in enumerate(ctrls)]
    rng = np.random.default_rng(seed)
    out["perturbed"] = [[one(c, c.task.init_states[0] + rng.uniform(-eps, eps, c.task.init_states[0].shape))
                         for _ in range(draws)] for c in ctrls]
    return out


def _x64_child(directory: str, args) -> list:
    cmd = [sys.executable, os.path.abspath(__file__), directory, "--benchmark", args.benchmark, "--child-x64",
           "--seed", str(args.seed)]
    p = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, JAX_ENABLE_X64="1"), cwd=ROOT)
    if p.returncode != 0:
        raise RuntimeError(f"float64 child failed: {p.stderr.strip().splitlines()[-1:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])["per_task"]


def _fmt(v) -> str:
    return f"{v:g}"


def write_markdown(path: str, rep: dict) -> None:
    L = ["# The rounding floor of a saved controller's true score", "",
         f"Command: `{rep['command']}`  ",
         f"Machine: {rep['machine']}; wall time {rep['wall_s']:.0f} s.", "",
         "Each saved controller (every task it holds) on the true plant: float32 one task per call (a deployment "
         "loop), float32 with every task in one batched call (the tuner's form), float64 (controller and plant cast), "
         f"and float32 from {rep['draws']} initial states perturbed by up to {rep['eps']:g} per coordinate. "
         "The range column spans all of them: a difference between two controllers smaller than it is rounding "
         "and chaos, not a better controller.", ""]
    for d in rep["dirs"]:
        L += [f"## `{d['dir']}`", "", "| task | float32 | float32 batched | float64 | perturbed starts (min - max) | "
              "range of all |", "|---|---|---|---|---|---|"]
        for i, t in enumerate(d["tasks"]):
            allv = [d["per_task"][i], d["batched"][i], d["float64"][i], *d["perturbed"][i]]
            L.append(f"| {t} | {_fmt(d['per_task'][i])} | {_fmt(d['batched'][i])} | {_fmt(d['float64'][i])} | "
                     f"{_fmt(min(d['perturbed'][i]))} - {_fmt(max(d['perturbed'][i]))} | "
                     f"**{_fmt(max(allv) - min(allv))}** |")
        L.append("")
    spans = [max(v) - min(v) for d in rep["dirs"] for v in
             ([a, b, c, *p] for a, b, c, p in zip(d["per_task"], d["batched"], d["float64"], d["perturbed"]))]
    if spans:
        L += [f"Over the {len(spans)} controller x task pairs the range is {_fmt(min(spans))} - {_fmt(max(spans))} "
              f"(median {_fmt(float(np.median(spans)))}).", ""]
    with open(path, "w") as fh:
        fh.write("\n".join(L))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="+", help="tuner --out directories (or their controller/)")
    ap.add_argument("--benchmark", default="cartpole-multitask")
    ap.add_argument("--draws", type=int, default=8, help="perturbed initial states per task")
    ap.add_argument("--eps", type=float, default=1e-6, help="the perturbation's half-width per coordinate")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="Markdown file (and a .json beside it)")
    ap.add_argument("--child-x64", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    import jax

    if args.child_x64:
        print(json.dumps(scores(args.dirs[0], args.benchmark, True, 0, 0.0, args.seed)))
        return {}
    t0 = time.perf_counter()
    argv_s = sys.argv[1:] if argv is None else list(argv)
    rep = {"command": "python benchmarks/closed_loop_rounding.py " + shlex.join(argv_s), "draws": args.draws,
           "eps": args.eps, "machine": f"{platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} on "
                                       f"{jax.default_backend()}", "dirs": []}
    for d in args.dirs:
        r = scores(d, args.benchmark, False, args.draws, args.eps, args.seed)
        r["float64"] = _x64_child(d, args)
        rep["dirs"].append({"dir": os.path.relpath(d, ROOT), **r})
        print(json.dumps({"dir": d, "float32": r["per_task"], "batched": r["batched"], "float64": r["float64"]}),
              flush=True)
    rep["wall_s"] = time.perf_counter() - t0
    if args.out:
        with open(os.path.splitext(args.out)[0] + ".json", "w") as fh:
            json.dump(rep, fh, indent=1)
        write_markdown(args.out, rep)
    return rep


if __name__ == "__main__":
    main()
