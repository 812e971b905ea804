"""``jmpc control``: one closed loop of a benchmark with its hand-set default settings.

The controller is built by the tuner's one configuration-to-controller path
(:func:`jmpc.tune.build_pipeline`) from the default configuration of the chosen classes, with the
benchmark's hand-set values (``Benchmark.defaults``) applied.

Example::

    jmpc control --benchmark cartpole --model true --optimizer ilqr --json
    {"score": 21.0, "steps": 200, "compile_seconds": 4.1, "run_seconds": 0.03, ...}
"""
from __future__ import annotations

import json


def add_parser(sub):
    from jmpc.tune import names

    p = sub.add_parser("control", help="run one closed loop of a benchmark (default settings)")
    p.add_argument("--benchmark", required=True)
    p.add_argument("--model", default="true",
                   help="'true': the benchmark's own dynamics; else a SysID model fitted at its defaults "
                        f"({', '.join(names('model'))}, or one an --import module registers)")
    p.add_argument("--optimizer", default="ilqr", help=f"{', '.join(names('optimizer'))}, or a registered one")
    p.add_argument("--objective", default="auto",
                   help="an objective class; 'auto': the benchmark's own (half-cheetah: cheetah), else quad")
    p.add_argument("--import", dest="imports", action="append", default=[], help="module registering components")
    p.add_argument("--horizon", type=int, default=None)
    p.add_argument("--trajectories", type=int, default=200, help="training trajectories for learned models")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args):
    import time

    import jax
    import jax.numpy as jnp

    from jmpc import benchmarks
    from jmpc.errors import JmpcError
    from jmpc.sim import closed_loop
    from jmpc.sysid.base import known
    from jmpc.tune import build_pipeline, default_config
    from jmpc.tune._pipeline import deploy_config

    if args.horizon is not None and args.horizon < 1:
        raise JmpcError("--horizon must be a positive integer")
    from jmpc.cli import import_modules
    from jmpc.tune import names

    import_modules(args.imports)   # first: a user's module may register the benchmark itself
    bm = benchmarks.get(args.benchmark)
    import_modules(bm.imports)     # the benchmark's own components (half-cheetah: its objective)
    if args.objective == "auto":
        args.objective = bm.objectives[0] if bm.objectives else "quad"
    for kind, name in (("model", args.model), ("objective", args.objective), ("optimizer", args.optimizer)):
        if name not in names(kind) and not (kind == "model" and name == "true"):
            raise JmpcError(f"unknown {kind} {name!r}; choose from {', '.join(names(kind))}")
    system, task = bm.system, bm.task
    k_data, k_fit, k_run = jax.random.split(jax.random.key(args.seed), 3)
    values = dict(bm.defaults)
    if args.horizon is not None:
        values[f"{args.optimizer}:horizon"] = args.horizon
        values["lqr:ishorizonfinite"] = "true"
    learned = args.model != "true"
    config = default_config(system, [args.model] if learned else None, [args.objective], [args.optimizer], values)
    pipe = build_pipeline(deploy_config(config), system, None if learned else known(bm.plant.step, bm.plant.params))
    t0 = time.perf_counter()
    if learned:
        model_params = pipe.model.fit(bm.generate(k_data, args.trajectories, task.steps), k_fit)
    else:
        model_params = bm.plant.params
    fit_seconds = time.perf_counter() - t0
    params = pipe.params(model_params, task)
    x0 = jnp.asarray(task.init_states[0])

    def loop(params, x0, key):
        ro = closed_loop(bm.plant.step, bm.plant.params, pipe.controller, params, x0, task.steps, key)
        return task.score(ro.xs, ro.us), ro

    t0 = time.perf_counter()
    compiled = jax.jit(loop).lower(params, x0, k_run).compile()
    compile_seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    J, ro = jax.block_until_ready(compiled(params, x0, k_run))
    run_seconds = time.perf_counter() - t0
    out = {"score": float(J), "steps": int(task.steps), "compile_seconds": round(compile_seconds, 3),
           "run_seconds": round(run_seconds, 4), "benchmark": bm.name, "model": args.model,
           "optimizer": args.optimizer, "objective": args.objective, "fit_seconds": round(fit_seconds, 3), "config": config,
           "finite": bool(jnp.all(jnp.isfinite(ro.xs)))}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{bm.name} {args.model}/{args.objective}/{args.optimizer}: J = {out['score']:g} over {task.steps} steps "
              f"(compile {compile_seconds:.2f} s, run {run_seconds:.3f} s)")
