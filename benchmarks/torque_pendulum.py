"""Auto mode beyond the built-in plants: a torque-limited pendulum from a data file and a task file.

The plant (``jmpc.benchmarks.torque_pendulum``, registered as ``pendulum-torque``): the thesis
pendulum with the torque limited to 4 N m (below m g L = 9.8 N m, so the swing-up must pump
energy), observed as (cos theta, sin theta, omega). The script plays the user:

1. writes random-action logs (``--trajectories`` x 200 steps, torques held 1..5 steps) to
   ``OUT/data.csv`` and the task to ``OUT/task.json``;
2. runs ``jmpc tune --data OUT/data.csv --task OUT/task.json --iters N --out OUT/seedS`` with
   everything on auto (model, objective and optimizer classes and all their hyperparameters);
3. scores the saved controller on the true plant (``jmpc evaluate``'s :func:`true_scores`) and,
   as the reference "written with the true model", MPC with the true dynamics as its model over a
   small grid of the same tuner's iLQR and MPPI settings (the best is reported);
4. writes ``OUT/summary.json`` and, with ``--doc``, ``docs/results/torque_pendulum.md`` and a PNG of
   the tuned controller's and the reference's closed loops on the true plant.

Usage::

    PYTHONHASHSEED=0 .venv/bin/python benchmarks/torque_pendulum.py --seeds 0 --iters 50 --doc
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def write_inputs(out: str, trajectories: int, seed: int):
    from jmpc import benchmarks
    from jmpc.data import save_csv
    from jmpc.tasks import task_to_dict

    bm = benchmarks.get("pendulum-torque")
    os.makedirs(out, exist_ok=True)
    data = bm.generate(jax.random.key(1000 + seed), trajectories, 200)
    save_csv(os.path.join(out, "data.csv"), data, bm.system)
    with open(os.path.join(out, "task.json"), "w") as fh:
        json.dump(task_to_dict(bm.task), fh, indent=1)
    return bm


def true_model_reference(bm):
    """Best J of MPC with the true dynamics as its model, over a small grid of tuner settings."""
    from jmpc.sim import closed_loop
    from jmpc.sysid.base import known
    from jmpc.tune import build_pipeline, default_config

    model = known(bm.plant.step, bm.plant.params)
    x0 = jnp.asarray(bm.task.init_states[0])
    rows = []
    grid = [("ilqr", {"ilqr:horizon": h, "quad:rdiagvals1": r, "quad:qdiagvals3": q, "quad:fdiagvals3": q})
            for h, r, q in itertools.product((30, 40), (0.01, 0.1), (0.1, 1.0))]
    grid += [("mppi", {"mppi:horizon": h, "mppi:numtrajs": 400, "mppi:noisemagn": s, "mppi:costscale": 0.1})
             for h, s in itertools.product((20, 40), (0.5, 1.0))]
    for opt, vals in grid:
        cfg = default_config(bm.system, None, ["quad"], [opt], {**bm.defaults, **vals})
        pipe = build_pipeline(cfg, bm.system, model)
        p = pipe.params(bm.plant.params, bm.task)
        ro = jax.jit(lambda p, pipe=pipe: closed_loop(bm.plant.step, bm.plant.params, pipe.controller, p, x0,
                                                      bm.task.steps, jax.random.key(0)))(p)
        rows.append({"optimizer": opt, **vals, "J": float(bm.task.score(ro.xs, ro.us)),
                     "final_theta_deg": final_angle(ro.xs), "xs": np.asarray(ro.xs).tolist()})
    return rows


def final_angle(xs) -> float:
    """Mean |theta| (degrees from upright) over the last 2 s of a closed loop."""
    xs = np.asarray(xs)[-40:]
    return float(np.degrees(np.mean(np.abs(np.arctan2(xs[:, 1], xs[:, 0])))))


def plot(path, tuned_xs, ref_xs, ref_label, tuned_label):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    t = np.arange(len(tuned_xs)) * 0.05
    for xs, lab, st in ((tuned_xs, tuned_label, "-"), (ref_xs, ref_label, "--")):
        xs = np.asarray(xs)
        ax[0].plot(t, np.degrees(np.arctan2(xs[:, 1], xs[:, 0])), st, label=lab)
        ax[1].plot(t, xs[:, 2], st, label=lab)
    ax[0].set_ylabel("theta [deg] (0 = upright)")
    ax[1].set_ylabel("omega [rad/s]")
    ax[1].set_xlabel("time [s]")
    ax[0].legend(fontsize=8)
    ax[0].set_title("torque-limited pendulum (|u| <= 4 N m < m g L), true plant")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--trajectories", type=int, default=300)
    ap.add_argument("--out", default="benchmarks/results/torque_pendulum")
    ap.add_argument("--trial-timeout", type=float, default=None, help="jmpc tune --trial-timeout (seconds)")
    ap.add_argument("--doc", action="store_true", help="write docs/results/torque_pendulum.md and its PNG")
    ap.add_argument("--note", default="", help="a line on the run's conditions for the doc")
    args = ap.parse_args(argv)

    from jmpc import benchmarks
    from jmpc.cli.evaluate import true_scores
    from jmpc.sim import closed_loop
    from jmpc.tune import load_controller

    bm = benchmarks.get("pendulum-torque")
    ref = true_model_reference(bm)
    best_ref = min(ref, key=lambda r: r["J"])
    runs = []
    for seed in args.seeds:
        out = os.path.join(args.out, f"seed{seed}")
        write_inputs(out, args.trajectories, seed)
        run_dir = os.path.join(out, "run")
        cmd = [sys.executable, "-m", "jmpc", "tune", "--data", os.path.join(out, "data.csv"), "--task",
               os.path.join(out, "task.json"), "--iters", str(args.iters), "--seed", str(seed), "--out", run_dir,
               "--json"] + (["--trial-timeout", str(args.trial_timeout)] if args.trial_timeout else []) + (["--resume"] if os.path.exists(os.path.join(run_dir, "history.jsonl")) else [])
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONHASHSEED="0"))
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            print(r.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"jmpc tune failed (exit {r.returncode})")
        res = json.loads(r.stdout.strip().splitlines()[-1])
        wall_file = os.path.join(out, "wall.json")   # the tuning run's wall time, kept across --resume
        prev = json.load(open(wall_file))["wall_s"] if os.path.exists(wall_file) else 0.0
        wall = prev + (wall if res.get("trials_per_second") else 0.0)
        with open(wall_file, "w") as fh:
            json.dump({"wall_s": wall}, fh)
        J = true_scores(run_dir, bm)[0][0]
        c = load_controller(run_dir, 0)
        ro = closed_loop(bm.plant.step, bm.plant.params, c.controller, c.params, jnp.asarray(bm.task.init_states[0]),
                         bm.task.steps, jax.random.key(seed))
        hist = [json.loads(l) for l in open(os.path.join(run_dir, "history.jsonl"))]
        row = {"seed": seed, "true_score": J, "surrogate_score": res["surrogate_score"], "wall_s": wall,
               "iterations": res["iterations"], "programs_compiled": res["programs_compiled"],
               "best_config": res["best_config"], "failed": sum(h["status"] != "success" for h in hist),
               "class_pairs": sorted({f'{h["config"].get("model")}-{h["config"].get("optimizer")}' for h in hist}),
               "swung_up": bool(J < bm.task.steps + 1), "xs": np.asarray(ro.xs).tolist(),
               "final_theta_deg": final_angle(ro.xs)}
        runs.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "xs"}), flush=True)
    summary = {"plant": "pendulum-torque", "iters": args.iters, "trajectories": args.trajectories,
               "true_model_reference": {k: v for k, v in best_ref.items() if k != "xs"},
               "reference_grid": [{k: v for k, v in r.items() if k != "xs"} for r in ref],
               "runs": [{k: v for k, v in r.items() if k != "xs"} for r in runs],
               "machine": f"{platform.node()} {os.cpu_count()} cores, jax {jax.__version__}"}
    with open(os.path.join(args.out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    if args.doc:
        png = os.path.join(ROOT, "docs", "results", "torque_pendulum.png")
        best = min(runs, key=lambda r: r["true_score"])
        plot(png, best["xs"], best_ref["xs"], f"true-model {best_ref['optimizer']} (J = {best_ref['J']:.0f})",
             f"jmpc tune, auto, seed {best['seed']} (J = {best['true_score']:.0f})")
        command = " ".join(["PYTHONHASHSEED=0 .venv/bin/python benchmarks/torque_pendulum.py",
                            *[a for a in sys.argv[1:] if a not in (args.note,)]])
        write_doc(summary, command, args.note)


def write_doc(summary, command, note=""):
    ref = summary["true_model_reference"]
    lines = ["# Auto mode on a plant that is not built in: the torque-limited pendulum", "",
             "Generated by `benchmarks/torque_pendulum.py` (issue 11). Command:", "", f"    {command}", "",
             f"Machine: {summary['machine']}. Plant, task and data: `jmpc/benchmarks/torque_pendulum.py` "
             "(torque limit 4 N m < m g L = 9.8 N m, observations (cos theta, sin theta, omega), J = steps of 201 "
             "outside 0.1 of upright at rest). The user's path: a CSV of random-action logs and a task JSON, "
             f"`jmpc tune --data data.csv --task task.json --iters {summary['iters']}` with model, objective and "
             "optimizer on auto, then the saved controller scored on the true plant.", "",
             "| seed | true J | surrogate J | J < 201 | mean abs(theta), last 2 s | best classes | programs compiled | failed trials | wall |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in summary["runs"]:
        bc = r["best_config"]
        lines.append(f"| {r['seed']} | **{r['true_score']:.0f}** | {r['surrogate_score']} | {'yes' if r['swung_up'] else 'no'} | "
                     f"{r['final_theta_deg']:.1f} deg | "
                     f"{bc.get('model')} + {bc.get('objective')} + {bc.get('optimizer')} | {r['programs_compiled']} | "
                     f"{r['failed']} | {r['wall_s']:.0f} s |")
    lines += ["", f"Reference written with the true model (MPC with the true dynamics, best of "
              f"{len(summary['reference_grid'])} hand settings of the same iLQR/MPPI): **J = {ref['J']:.0f}** "
              f"({ref['optimizer']}, {', '.join(f'{k}={v}' for k, v in ref.items() if k not in ('optimizer', 'J', 'final_theta_deg'))}; "
              f"mean abs(theta) over the last 2 s {ref['final_theta_deg']:.1f} deg).",
              "", "![closed loops](torque_pendulum.png)", ""] + ([note, ""] if note else [])
    with open(os.path.join(ROOT, "docs", "results", "torque_pendulum.md"), "w") as fh:
        fh.write("\n".join(lines))


if __name__ == "__main__":
    main()
