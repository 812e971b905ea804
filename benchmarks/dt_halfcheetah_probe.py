"""Direct transcription on the half-cheetah MLP: the first MPC step and the closed loop (issue 12).

(The tune's all-zero plans on the GPU were TF32 products, ``benchmarks/dt_gpu_precision.py``; what
this probe shows is on the CPU: a first-step stall of plain DT and ``rollout_search``.)

Reads a saved tune's run directory (``history.jsonl`` and the fitted model
``sysid_incumbent_model.npz``; the committed one is
``docs/results/optimizer_table_runs/halfcheetah_dt_h100_seed0/``, the first trials of
``optimizer_table.py --benchmarks halfcheetah --rows "Direct transcription"`` on an H100) and, for
each control trial's configuration, solves the first MPC step from the task's first initial state:
the first control, the SQP's result, its plan cost against the zero-control rollout's. Then the
first configuration again with more ADMM iterations per QP (``qp_maxiter``), to show whether the
QP budget is what holds the SQP at its start::

    python benchmarks/dt_halfcheetah_probe.py docs/results/optimizer_table_runs/halfcheetah_dt_h100_seed0 [--swingups]

``--closed-loop`` runs trial 1's controller on the true plant with and without ``rollout_search``;
``--swingups`` first compares DT with and without ``rollout_search`` on the true cart-pole and
pendulum models (the hand-set weights of ``jmpc control``).
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np


def load_run(run: str):
    """(half-cheetah benchmark, the run's history records, its fitted model's params, trial 1's
    pipeline) from a run directory with ``history.jsonl`` and ``sysid_incumbent_model.npz``."""
    from jmpc import benchmarks
    from jmpc.io import load_pytree
    from jmpc.tune._pipeline import build_pipeline

    bm = benchmarks.get("halfcheetah")
    for module in bm.imports:
        importlib.import_module(module)
    with open(os.path.join(run, "history.jsonl")) as fh:
        hist = [json.loads(line) for line in fh]
    mp = jax.tree_util.tree_map(jnp.asarray, load_pytree(os.path.join(run, "sysid_incumbent_model.npz"))["params"])
    return bm, hist, mp, build_pipeline({**hist[0]["config"], **hist[1]["config"]}, bm.system)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="run directory with history.jsonl and sysid_incumbent_model.npz")
    ap.add_argument("--qp-maxiter", type=int, nargs="+", default=[50, 500, 5000])
    ap.add_argument("--swingups", action="store_true",
                    help="also: the true-model swing-ups of cart-pole and pendulum (hand-set weights of "
                         "`jmpc control`) with and without rollout_search")
    ap.add_argument("--closed-loop", action="store_true",
                    help="also: trial 1's controller on the true MJX half-cheetah for the task's steps, "
                         "with and without rollout_search (its true J; the tuner recorded the plain one's)")
    args = ap.parse_args(argv)
    if args.swingups:
        swingups()

    from jmpc.control import mpc
    from jmpc.optim import transcription
    from jmpc.tune._pipeline import build_pipeline

    bm, hist, mp, _ = load_run(args.run)
    model_cfg = hist[0]["config"]
    x0 = jnp.asarray(bm.task.init_states[0])

    def first_step(pl, solver=None):
        ctrl = pl.controller if solver is None else mpc(pl.model, pl.transformer.cost, solver)
        p = pl.params(mp, bm.task)
        u, _, info = jax.jit(ctrl.step)(ctrl.init(x0, p, jax.random.key(0)), x0, p)
        return np.asarray(u), {k: np.asarray(info[k]).item() for k in ("cost", "defect", "converged", "result")}

    print("| trial | horizon | surrogate score | first control | SQP result | plan cost | max defect |")
    print("|---|---|---|---|---|---|---|")
    for r in hist[1:]:
        pl = build_pipeline({**model_cfg, **r["config"]}, bm.system)
        u, info = first_step(pl)
        print(f"| {r['index']} | {r['config'].get('dt:horizon')} | {r['score']:.6g} | {[round(float(v), 3) for v in u]} | "
              f"{info['result']} | {info['cost']:.4g} | {info['defect']:.2e} |")
    cfg = {**model_cfg, **hist[1]["config"]}
    pl = build_pipeline(cfg, bm.system)
    H = int(cfg["dt:horizon_max"])
    variants = [(f"qp_maxiter={k}", dict(qp_maxiter=k)) for k in args.qp_maxiter]
    variants += [("line_search down to 1e-4", dict(line_search=(1.0, 0.5, 0.25, 0.1, 0.025, 1e-2, 1e-3, 1e-4, 0.0))),
                 ("reg=1e-2 (Hessian floor and proximal term)", dict(reg=1e-2)),
                 ("reg=1", dict(reg=1.0)),
                 ("merit_weight=0.1", dict(merit_weight=0.1)),
                 ("rollout_search (each step's controls also rolled out)", dict(rollout_search=True))]
    print("\n| solver (trial 1's configuration; else the defaults) | first control | SQP result | plan cost | max defect |")
    print("|---|---|---|---|---|")
    for name, kw in variants:
        u, info = first_step(pl, transcription(horizon=H, **kw))
        print(f"| {name} | {[round(float(v), 3) for v in u]} | {info['result']} | {info['cost']:.4g} | {info['defect']:.2e} |")
    if args.closed_loop:
        from jmpc.sim import closed_loop

        print("\n| trial 1's configuration on the true MJX half-cheetah | true J (200 - reward) | mean |u| | seconds |")
        print("|---|---|---|---|")
        p = pl.params(mp, bm.task)
        for name, solver in (("DT (the tuner's; it recorded true J "
                              f"{hist[1].get('true_score', float('nan')):.2f})", transcription(horizon=H)),
                             ("DT, rollout_search=True", transcription(horizon=H, rollout_search=True))):
            ctrl = mpc(pl.model, pl.transformer.cost, solver)
            t0 = time.perf_counter()
            ro = jax.jit(lambda p: closed_loop(bm.plant.step, bm.plant.params, ctrl, p, x0, bm.task.steps,
                                               jax.random.key(0)))(p)
            J = float(bm.task.score(ro.xs, ro.us))
            print(f"| {name} | {J:.2f} | {float(jnp.mean(jnp.abs(ro.us))):.3f} | {time.perf_counter() - t0:.0f} |")


def swingups():
    """J of the default DT with and without ``rollout_search`` on the true cart-pole and pendulum
    (known model, the hand-set weights of ``jmpc control``), from each task's first initial state."""
    from jmpc import benchmarks
    from jmpc.control import mpc, mpc_params
    from jmpc.costs import quad_transformer
    from jmpc.optim import transcription
    from jmpc.sim import closed_loop
    from jmpc.sysid.base import known

    weights = {"cartpole": ([100.0, 1.0, 1.0, 0.01], [100.0, 10.0, 0.1, 0.01], [0.001]),
               "pendulum": ([100.0, 1.0], [100.0, 1.0], [0.001])}
    print("| benchmark | DT | rollout_search=True |")
    print("|---|---|---|")
    for name, (Q, F, R) in weights.items():
        bm = benchmarks.get(name)
        tt = quad_transformer(Q, F, R)
        params = mpc_params(bm.plant.params, tt.params(bm.task, None), bm.task)
        x0 = jnp.asarray(bm.task.init_states[0])
        J = []
        for rs in (False, True):
            ctrl = mpc(known(bm.plant.step, bm.plant.params), tt.cost, transcription(horizon=20, rollout_search=rs))
            ro = jax.jit(lambda p: closed_loop(bm.plant.step, bm.plant.params, ctrl, p, x0, bm.task.steps,
                                               jax.random.key(0)))(params)
            J.append(float(bm.task.score(ro.xs, ro.us)))
        print(f"| {name} | {J[0]:.1f} | {J[1]:.1f} |")
    print()


if __name__ == "__main__":
    main()
