"""Where an auto-mode ARX + QP-MPC trial spends its time (issue 11, session 10 diagnosis).

Draws the first ARX + ``OPTIMIZER`` configuration of the auto space (pendulum, 50 random
trajectories), fits it, and times one closed loop of ``--steps`` steps on the true plant: tracing
and lowering, XLA compilation, and the run (one member, one initial state, as
``jmpc.sim.batched_closed_loop`` calls it). ``--vmap-check`` also times the same controller's
closed loop with and without an outer ``vmap`` (size 1), with the ADMM iterations per step: a
solver whose loop holds a ``lax.cond`` pays both branches under ``vmap``.

    PYTHONHASHSEED=0 taskset -c 1 .venv/bin/python benchmarks/arx_qp_trial.py --optimizer qp --steps 20 --vmap-check
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from jmpc import benchmarks
from jmpc.sim import batched_closed_loop, closed_loop
from jmpc.tune import AutoMPC, SearchSpace
from jmpc.tune._pipeline import build_pipeline
from jmpc.tune._space import plain


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--optimizer", default="qp")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--vmap-check", action="store_true")
    ap.add_argument("--qp-tol", type=float, default=None, help="QP-MPC's ADMM tolerance (default: qp()'s)")
    ap.add_argument("--qp-maxiter", type=int, default=None, help="QP-MPC's ADMM iteration cap (default: qp()'s)")
    args = ap.parse_args()
    if args.qp_tol is not None or args.qp_maxiter is not None:   # the QP component builds qp(horizon=H)
        import functools
        import importlib

        qp_module = importlib.import_module("jmpc.optim.qp")   # (jmpc.optim.qp the attribute is the function)

        over = {k: v for k, v in (("tol", args.qp_tol), ("maxiter", args.qp_maxiter)) if v is not None}
        qp_module.qp = functools.lru_cache(maxsize=None)(functools.partial(qp_module.qp.__wrapped__, **over))
    bm = benchmarks.get("pendulum")
    data = bm.generate(jax.random.key(0), 50, 200)
    cs = AutoMPC(bm.system, bm.task, data, space=SearchSpace()).space()
    cfg = next(c for c in map(plain, cs.sample_configuration(3000))
               if c["model"] == "arx" and c["optimizer"] == args.optimizer)
    out = {"config": {k: v for k, v in cfg.items() if k.startswith(("arx", args.optimizer))}, "steps": args.steps,
           "qp_tol": args.qp_tol, "qp_maxiter": args.qp_maxiter}
    pipe = build_pipeline(cfg, bm.system)
    t = time.perf_counter()
    mp = jax.block_until_ready(pipe.model.fit(data, jax.random.key(1)))
    out["fit_s"] = time.perf_counter() - t
    cp = pipe.params(mp, bm.task, data.statistics())
    one = jax.tree_util.tree_map(lambda a: np.asarray(a)[None], bm.plant.params)
    cps = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], cp)
    x0s = jnp.asarray(bm.task.init_states)[None, :1]
    f = jax.jit(lambda c, x: batched_closed_loop(bm.plant.step, one, pipe.controller, c, x, args.steps,
                                                 jax.random.key(2)).us)
    t = time.perf_counter()
    lowered = f.lower(cps, x0s)
    out["trace_lower_s"] = time.perf_counter() - t
    t = time.perf_counter()
    compiled = lowered.compile()
    out["compile_s"] = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(compiled(cps, x0s))
    out["run_s_per_step"] = (time.perf_counter() - t) / args.steps
    if args.vmap_check:
        x0 = x0s[0, 0]
        loop = lambda c: closed_loop(bm.plant.step, bm.plant.params, pipe.controller, c, x0, args.steps,
                                     jax.random.key(2)).info["iterations"]
        for name, g, arg in (("no_vmap", jax.jit(loop), cp), ("vmap1", jax.jit(jax.vmap(loop)), cps)):
            jax.block_until_ready(g(arg))
            t = time.perf_counter()
            it = jax.block_until_ready(g(arg))
            out[name] = {"s_per_step": (time.perf_counter() - t) / args.steps,
                         "admm_iterations": [int(v) for v in np.asarray(it).ravel()]}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
