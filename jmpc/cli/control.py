"""``jmpc control``: one closed loop of a benchmark with default (hand-set) weights.

Example::

    jmpc control --benchmark cartpole --model true --optimizer ilqr --json
    {"score": 21.0, "steps": 200, "compile_seconds": 4.1, "run_seconds": 0.03, ...}
"""
from __future__ import annotations

import json

MODELS = ("true", "arx", "koopman", "sindy", "gp", "mlp")
OPTIMIZERS = ("lqr", "ilqr", "mppi", "dt", "qp")

# hand-set quadratic weights (Q, F, R) per benchmark; other benchmarks use the ConfigSpace defaults
DEFAULT_WEIGHTS = {
    "cartpole": ([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001]),
    "cartpole-multitask": ([100, 1, 1, 0.01], [100, 10, 1.0, 0.01], [0.001]),
    "pendulum": ([100, 1], [100, 1], [0.001]),
}
# hand-set optimizer numbers per benchmark (overriding ConfigSpace defaults)
DEFAULT_OPTIMIZER = {
    ("cartpole", "mppi"): {"numtrajs": 400, "noisemagn": 0.2, "costscale": 10.0},
    ("pendulum", "mppi"): {"numtrajs": 400, "maxiter": 3, "noisemagn": 0.2, "costscale": 0.1,
                           "noisecorr": 0.9, "noisedecay": 0.3},
}


def add_parser(sub):
    p = sub.add_parser("control", help="run one closed loop of a benchmark (default weights)")
    p.add_argument("--benchmark", required=True)
    p.add_argument("--model", default="true", choices=MODELS)
    p.add_argument("--optimizer", default="ilqr", choices=OPTIMIZERS)
    p.add_argument("--horizon", type=int, default=None)
    p.add_argument("--trajectories", type=int, default=200, help="training trajectories for learned models")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def _default_config(space, overrides: dict):
    cfg = dict(space.get_default_configuration())
    for k, v in overrides.items():
        if k in space:
            cfg[k] = v
    return cfg


def run(args):
    import time

    import jax
    import jax.numpy as jnp

    from jmpc import benchmarks, components
    from jmpc.control import mpc, mpc_params
    from jmpc.costs import quad_transformer
    from jmpc.errors import JmpcError
    from jmpc.sim import closed_loop
    from jmpc.sysid.base import known

    if args.horizon is not None and args.horizon < 1:
        raise JmpcError("--horizon must be a positive integer")
    bm = benchmarks.get(args.benchmark)
    system, task = bm.system, bm.task
    key = jax.random.key(args.seed)
    k_data, k_fit, k_run = jax.random.split(key, 3)

    t0 = time.perf_counter()
    if args.model == "true":
        model, model_params = known(bm.plant.step, bm.plant.params), bm.plant.params
    else:
        comp = components.get("model", args.model)
        model = comp.build(_default_config(comp.space(system), {}), system)
        ds = bm.generate(k_data, args.trajectories, task.steps)
        model_params = model.fit(ds, k_fit)
    fit_seconds = time.perf_counter() - t0

    if args.benchmark in DEFAULT_WEIGHTS:
        tt = quad_transformer(*DEFAULT_WEIGHTS[args.benchmark])
    else:
        comp = components.get("objective", "quad")
        tt = comp.build(_default_config(comp.space(system), {}), system)

    comp = components.get("optimizer", args.optimizer)
    overrides = dict(DEFAULT_OPTIMIZER.get((args.benchmark, args.optimizer), {}))
    if args.horizon is not None:
        overrides["horizon"] = args.horizon
        if args.optimizer == "lqr":
            overrides["ishorizonfinite"] = "true"
    solver, solver_params = comp.build(_default_config(comp.space(system), overrides), system)

    req = solver.requirements
    if req.linear_model and not model.traits.linear and args.optimizer == "qp":
        raise JmpcError(f"optimizer {args.optimizer!r} needs a linear model; {args.model!r} is not")
    if req.differentiable_model and not model.traits.differentiable:
        raise JmpcError(f"optimizer {args.optimizer!r} needs a differentiable model; {args.model!r} is not")

    ctrl = mpc(model, tt.cost, solver)
    params = mpc_params(model_params, tt.params(task, None), task, solver_params)
    x0 = jnp.asarray(task.init_states[0])
    steps = task.steps

    def loop(params, x0, key):
        ro = closed_loop(bm.plant.step, bm.plant.params, ctrl, params, x0, steps, key)
        return task.score(ro.xs, ro.us), ro

    t0 = time.perf_counter()
    compiled = jax.jit(loop).lower(params, x0, k_run).compile()
    compile_seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    J, ro = jax.block_until_ready(compiled(params, x0, k_run))
    run_seconds = time.perf_counter() - t0

    out = {"score": float(J), "steps": int(steps), "compile_seconds": round(compile_seconds, 3),
           "run_seconds": round(run_seconds, 4), "benchmark": bm.name, "model": args.model,
           "optimizer": args.optimizer, "fit_seconds": round(fit_seconds, 3),
           "finite": bool(jnp.all(jnp.isfinite(ro.xs)))}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{bm.name} {args.model}/{args.optimizer}: J = {out['score']:g} over {steps} steps "
              f"(compile {compile_seconds:.2f} s, run {run_seconds:.3f} s)")
