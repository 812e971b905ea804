"""A population of configurations scored in one call (issue 11), against one at a time.

Cart-pole, the tuner's own evaluator (:class:`jmpc.tune.Evaluator`) in its ``control`` mode (the
decoupled phase 2: the SysID model fixed, so no fit per configuration): C configurations of
MLP-iLQR-quadratic that differ in their quadratic weights and their horizon (traced under
``ilqr:horizon_max``), each scored in closed loop on every one of M surrogate members (a
bootstrapped MLP ensemble). ``evaluate(configs)`` groups configurations of one structure into a
single vmapped, jitted call over configurations x members x initial states.

Measured: the batched call on all C (compile apart: a first call of the same shapes), and the
same evaluator scoring configurations one at a time (warm: its program for one configuration
compiled first), as configurations per second; both calls give the same scores (checked).

Usage::

    python benchmarks/population.py [--configs 256] [--members 40] [--single 8] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import jax
import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=int, default=256)
    ap.add_argument("--members", type=int, default=40)
    ap.add_argument("--single", type=int, default=8, help="configurations scored one at a time")
    ap.add_argument("--steps", type=int, default=200, help="closed-loop steps (the task's 200)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from jmpc import benchmarks
    from jmpc.sysid import fit_ensemble, mlp
    from jmpc.tasks import task_to_dict
    from jmpc.tune import Evaluator, ProblemSpec, config_space, default_config

    bm = benchmarks.get("cartpole")
    task = bm.task._replace(steps=args.steps)
    data = bm.generate(jax.random.key(0), 100, 200)
    d_i, d_h = data.split((0.5, 0.5), jax.random.key(1))
    cfg_m = {"numhiddenlayers": 2, "hiddensize1": 64, "hiddensize2": 64, "activation": "tanh", "learnrate": 1e-2,
             "controlaffine": "yes", "epochs": 10}
    model = mlp(2, 64, 64, activation="tanh", learnrate=1e-2, epochs=10, controlaffine=True, schedule="cosine")
    t0 = time.perf_counter()
    sur = jax.block_until_ready(fit_ensemble(model, d_h, jax.random.key(2), args.members))
    fit_s = time.perf_counter() - t0
    mparams = jax.tree_util.tree_map(np.asarray, model.fit(d_i, jax.random.key(3)))
    sur = jax.tree_util.tree_map(np.asarray, sur)
    spec = ProblemSpec(bm.system, (task_to_dict(task),), d_i, d_h, ("mlp", cfg_m), sur, None, "control", "median",
                       202.0, None, True, 0, 1, ("mlp", cfg_m, mparams))
    ev = Evaluator(spec)
    cs = config_space(bm.system, ["mlp"], ["quad"], ["ilqr"], kinds=("objective", "optimizer"),
                      fixed={"ilqr:horizon_max": 40}, seed=0)
    configs = [dict(c) for c in cs.sample_configuration(args.configs)]
    base = default_config(bm.system, None, ["quad"], ["ilqr"])
    configs = [{**base, **c, "model": "mlp"} for c in configs]

    def timed(fn):
        jax.block_until_ready(0)
        t = time.perf_counter()
        out = fn()
        return out, time.perf_counter() - t

    # batched: one call over all C configurations (first call compiles; then repeats)
    first, t_first = timed(lambda: ev.evaluate(configs))
    runs = [timed(lambda: ev.evaluate(configs))[1] for _ in range(args.repeats)]
    batched = statistics.median(runs)
    # one at a time: the same evaluator, a program for one configuration (compiled by a warm-up)
    ones = configs[: args.single]
    _, t_first1 = timed(lambda: ev.evaluate([ones[0]]))
    singles = []
    single_scores = []
    for c in ones:
        (r,), dt = timed(lambda c=c: ev.evaluate([c]))
        singles.append(dt)
        single_scores.append(r.score)
    single = statistics.median(singles)
    agree = all((a.score == b) or (a.score is None and b is None) for a, b in zip(first[: args.single], single_scores))
    out = {"device": str(jax.devices()[0].device_kind), "backend": jax.default_backend(),
           "devices": jax.device_count(), "configs": args.configs, "members": args.members, "steps": args.steps,
           "surrogate_fit_s": fit_s,
           "batched_first_call_s": t_first, "batched_call_s": batched, "batched_configs_per_s": args.configs / batched,
           "single_first_call_s": t_first1, "single_call_s": single, "single_configs_per_s": 1.0 / single,
           "speedup": (args.configs / batched) * single, "scores_agree": agree,
           "programs_compiled": ev.programs_compiled(),
           "ok_configs": sum(r.status == "success" for r in first)}
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
