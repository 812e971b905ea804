"""``jmpc evaluate DIR --benchmark NAME``: re-score a saved controller on the true plant."""
from __future__ import annotations

import json
import os


def add_parser(sub):
    p = sub.add_parser("evaluate", help="score a saved controller on a benchmark's true dynamics")
    p.add_argument("dir", help="tuning output directory (or its controller/)")
    p.add_argument("--benchmark", required=True)
    p.add_argument("--aggregate", default=None, help="median | mean | worst | pXX | cvarXX | WITHIN/ACROSS (default: the run's)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def true_scores(directory: str, benchmark) -> list:
    """J of every saved task x initial state on ``benchmark.plant``: list (tasks) of lists (x0)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jmpc.sim import closed_loop
    from jmpc.tune import load_controller

    first = load_controller(directory, 0)
    meta_tasks = json.load(open(_controller_json(directory)))["tasks"]
    plant = benchmark.plant
    out = []
    for i in range(len(meta_tasks)):
        c = first if i == 0 else load_controller(directory, i)
        task = c.task

        def one(x0, k, c=c, task=task):
            ro = closed_loop(plant.step, plant.params, c.controller, c.params, x0, task.steps, k)
            return task.score(ro.xs, ro.us)

        S = task.init_states.shape[0]
        keys = jax.random.split(jax.random.key(json.load(open(_controller_json(directory)))["seed"]), S)
        J = jax.jit(jax.vmap(one))(jnp.asarray(task.init_states), keys)
        out.append([float(v) for v in np.asarray(J)])
    return out


def _controller_json(directory):
    p = os.path.join(directory, "controller.json")
    return p if os.path.exists(p) else os.path.join(directory, "controller", "controller.json")


def run(args):
    from jmpc import benchmarks
    from jmpc.errors import JmpcError
    from jmpc.tasks import aggregate, aggregate_tasks

    if not os.path.isdir(args.dir):
        raise JmpcError(f"directory not found: {args.dir}")
    if not os.path.exists(_controller_json(args.dir)):
        raise JmpcError(f"no saved controller in {args.dir}")
    import importlib
    for mod in json.load(open(_controller_json(args.dir))).get("imports", []):
        importlib.import_module(mod)   # user components (and benchmarks) the run registered
    bm = benchmarks.get(args.benchmark)
    how = args.aggregate
    if how is None:
        run_json = os.path.join(args.dir, "run.json")
        how = json.load(open(run_json)).get("aggregate", "median") if os.path.exists(run_json) else "median"
    aggregate([0.0], how)   # an unknown aggregate: one line, before any work
    per = true_scores(args.dir, bm)
    score = aggregate_tasks(per, how)
    out = {"true_score": score, "aggregate": how, "per_task": per, "benchmark": bm.name}
    print(json.dumps(out) if args.json else f"true score ({how}) on {bm.name}: {score}  per task: {per}")
    return 0
