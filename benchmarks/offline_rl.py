"""Offline RL baseline (thesis Fig. 5.3): BCQ trained on the random-control data of jmpc's tuning runs.

For each benchmark and seed ``s``, BCQ (d3rlpy's, Fujimoto et al. 2019) learns from exactly the data
that ``benchmarks/tuning.py --seeds s`` tuned on: ``bm.generate(key(1000 + s), 500, 200)``, 500
random-action trajectories of 200 steps. Its reward is the task's own metric, split per step:
``r_t = J([x_t], []) - J([x_t, x_{t+1}], [u_t])`` (cart-pole, pendulum: -1 for every step outside
the goal; half-cheetah: the Gym reward), so the return of a rollout is ``J(x_0) - J`` for the
additive metrics here. The learned policy is run in closed loop on the true plant from the task's
initial state and scored with the task's J, as jmpc's controllers are.

jmpc's side is read from the committed tuning histories (10 runs per task: the incumbent's true
score after each trial, as the thesis plots it); nothing of jmpc is re-run here.

BCQ needs PyTorch and d3rlpy, which jmpc never does: ``pip install -e '.[baselines]'`` (the local
CPU wheel ``torch==2.13.0``; d3rlpy pins gymnasium 1.0.0, so use a separate environment).

Usage::

    python benchmarks/offline_rl.py --quick                       # 1 seed, 1000 steps: minutes
    python benchmarks/offline_rl.py --seeds 0 1 2 3 4 5 6 7 8 9 --steps 10000 --doc
    python benchmarks/offline_rl.py --render a.json b.json        # tables + plot from saved runs, merged
    python benchmarks/offline_rl.py --seeds 0 --checkpoints 5000 10000 50000 --out DIR   # BCQ's J against its steps
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from _report import machine, save_figure  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
DOCS = os.path.join(ROOT, "docs", "results")
#: jmpc's ten 100-trial auto-mode tuning runs per task (focus 0.8; docs/results/tuning.md)
JMPC_RUNS = {
    "cartpole": ["docs/results/tuning_s12/focus80_cartpole_seed[0-4].jsonl", "docs/results/tuning_s14/cartpole_seed[5-9].jsonl"],
    "pendulum": ["docs/results/tuning_s12/focus80_pendulum_seed[0-4].jsonl", "docs/results/tuning_s14/pendulum_seed[5-9].jsonl"],
    # 100-trial runs (docs/results/halfcheetah.md: seeds 0, 4-6, 8, 9 on the CPU, 1-3 on H200s, 7 on an H100 then the CPU);
    # the same data convention: key(1000 + seed)
    "halfcheetah": ["docs/results/halfcheetah_s13/history_seed[0-9].jsonl",
                    "docs/results/halfcheetah_h200_s18/history_seed[0-9].jsonl",
                    "docs/results/halfcheetah_h200_s24/history_seed[0-9].jsonl",
                    "docs/results/halfcheetah_h200_s32/history_seed[0-9].jsonl",
                    "docs/results/halfcheetah_starts_s32/without_starts/history_seed[0-9].jsonl",
                    "docs/results/halfcheetah_s33/seed[0-9]/history_seed[0-9].jsonl"],
}


def step_rewards(task, x, u):
    """(N, T) per-step rewards of trajectories x (N, T+1, n), u (N, T, m) under the task's metric."""
    import jax
    import jax.numpy as jnp

    def one(xs, us):
        def r(t):
            pair = jax.lax.dynamic_slice_in_dim(xs, t, 2)
            return task.score(pair[:1], us[:0]) - task.score(pair, jax.lax.dynamic_slice_in_dim(us, t, 1))
        return jax.vmap(r)(jnp.arange(us.shape[0]))

    return np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(x), jnp.asarray(u)))


def mdp_dataset(data, task):
    """The Dataset as d3rlpy's MDPDataset: every valid transition, a timeout at each trajectory's end."""
    from d3rlpy.dataset import MDPDataset

    rew = step_rewards(task, data.x, data.u)
    obs, act, r, timeouts = [], [], [], []
    for i, L in enumerate(np.asarray(data.lengths)):
        obs.append(data.x[i, :L]); act.append(data.u[i, :L]); r.append(rew[i, :L])
        t = np.zeros(L, np.float32); t[-1] = 1.0; timeouts.append(t)
    obs, act, r, timeouts = map(np.concatenate, (obs, act, r, timeouts))
    return MDPDataset(obs.astype(np.float32), act.astype(np.float32), r.astype(np.float32)[:, None],
                      np.zeros_like(timeouts), timeouts=timeouts)


def train_bcq(dataset, task, steps, seed, action_samples=10, checkpoints=(), on_checkpoint=None):
    """d3rlpy's BCQ with its default networks, observation standardisation and actions scaled to the
    box; ``action_samples`` candidate actions per state (d3rlpy's default 100 costs ~3x the time a step).
    ``on_checkpoint(k, algo)`` is called after the k-th gradient step for every k in ``checkpoints``
    (one training run, paused at epoch ends: epochs of gcd(checkpoints) steps)."""
    import d3rlpy
    import torch

    torch.set_num_threads(1)
    d3rlpy.seed(seed)
    algo = d3rlpy.algos.BCQConfig(
        observation_scaler=d3rlpy.preprocessing.StandardObservationScaler(),
        action_scaler=d3rlpy.preprocessing.MinMaxActionScaler(minimum=np.asarray(task.u_min, np.float32),
                                                              maximum=np.asarray(task.u_max, np.float32)),
        n_action_samples=action_samples,
    ).create(device="cpu:0")
    if not checkpoints:
        algo.fit(dataset, n_steps=steps, n_steps_per_epoch=min(steps, 5000), show_progress=False,
                 logger_adapter=d3rlpy.logging.NoopAdapterFactory(), save_interval=10 ** 9)
        return algo
    every = math.gcd(*checkpoints)
    for epoch, _ in algo.fitter(dataset, n_steps=max(checkpoints), n_steps_per_epoch=every, show_progress=False,
                                logger_adapter=d3rlpy.logging.NoopAdapterFactory(), save_interval=10 ** 9):
        if epoch * every in checkpoints:
            on_checkpoint(epoch * every, algo)
    return algo


def rollout(algo, bm, x0):
    """The policy in closed loop on the true plant from x0; J, states, controls. A Python loop on
    purpose: the torch policy cannot run inside a JAX scan (one jitted plant step per time step)."""
    import jax
    import jax.numpy as jnp

    task, plant = bm.task, bm.plant
    step = jax.jit(plant.step)
    xs, us = [np.asarray(x0, np.float64)], []
    for _ in range(task.steps):
        u = np.clip(algo.predict(xs[-1][None].astype(np.float32))[0], task.u_min, task.u_max)
        us.append(u)
        xs.append(np.asarray(step(plant.params, jnp.asarray(xs[-1], jnp.float32), jnp.asarray(u, jnp.float32))))
    xs, us = np.stack(xs), np.stack(us)
    return float(task.score(jnp.asarray(xs), jnp.asarray(us))), xs, us


def run_bcq(benchmark, seeds, steps, trajectories, checkpoints=()):
    """One row per seed. With ``checkpoints``, BCQ trains once to the largest and is scored in closed
    loop at each (row["checkpoints"]: steps, J, training seconds so far, rollouts excluded)."""
    import jax

    from jmpc import benchmarks

    bm = benchmarks.get(benchmark)
    rows = []
    for seed in seeds:
        t0 = time.perf_counter()
        data = bm.generate(jax.random.key(1000 + seed), trajectories, 200)   # benchmarks/tuning.py's data
        ds = mdp_dataset(data, bm.task)
        t1 = time.perf_counter()
        curve, paused = [], [0.0]

        def scored(k, algo):
            p0 = time.perf_counter()
            J = rollout(algo, bm, bm.task.init_states[0])[0]
            curve.append({"steps": k, "true_score": J, "train_seconds": p0 - t1 - paused[0]})
            paused[0] += time.perf_counter() - p0
            print(f"{benchmark} seed {seed}: BCQ J = {J:g} after {k} steps ({curve[-1]['train_seconds']:.0f} s)",
                  flush=True)

        algo = train_bcq(ds, bm.task, steps, seed, checkpoints=checkpoints, on_checkpoint=scored)
        t2 = time.perf_counter() - paused[0]
        J, xs, us = rollout(algo, bm, bm.task.init_states[0])
        span = np.asarray(bm.task.u_max) - np.asarray(bm.task.u_min)
        rows.append({"seed": seed, "true_score": J, "train_seconds": t2 - t1, "data_seconds": t1 - t0,
                     "u_mean_abs_over_span": float(np.mean(np.abs(us) / span)),
                     "u_at_bounds": float(np.mean((us <= bm.task.u_min + 1e-3 * span) | (us >= bm.task.u_max - 1e-3 * span))),
                     "transitions": int(ds.transition_count), "finite": bool(np.all(np.isfinite(xs)))})
        if curve:
            rows[-1]["checkpoints"] = curve
        print(f"{benchmark} seed {seed}: BCQ J = {J:g} ({steps} steps, {t2 - t1:.0f} s)", flush=True)
    return rows


def jmpc_curves(benchmark):
    """Per run: the incumbent's (lowest surrogate cost so far) true score after every trial."""
    runs = []
    for pattern in JMPC_RUNS.get(benchmark, []):
        for path in sorted(glob.glob(os.path.join(ROOT, pattern))):
            hist = sorted((json.loads(l) for l in open(path)), key=lambda r: r["index"])
            best, curve = float("inf"), []
            inc_true = None
            for r in hist:
                if r["status"] == "success" and r["cost"] < best:
                    best, inc_true = r["cost"], r.get("true_score")
                curve.append(inc_true)
            runs.append({"history": os.path.relpath(path, ROOT), "curve": curve, "final": curve[-1]})
    return runs


def render(res, out_dir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    benches = list(res["bcq"])
    rates = [res["steps"] / r["train_seconds"] for b in benches for r in res["bcq"][b]]
    lo, hi = min(rates), max(rates)
    ntrans = sorted({r.get("transitions") for b in benches for r in res["bcq"][b]} - {None})
    fig, axes = plt.subplots(1, len(benches), figsize=(5.2 * len(benches), 3.8), squeeze=False)
    L = ["# Offline RL baseline: BCQ against full-pipeline tuning (thesis Fig. 5.3)", "",
         "BCQ (d3rlpy's) is trained on the same random-control data as each jmpc tuning run (seed s: "
         "`bm.generate(key(1000 + s), 500, 200)`, "
         f"{', '.join(f'{n:,}' for n in ntrans) or '-'} transitions), with the task's metric split per step as "
         "its reward, and run in closed loop on the true plant from the task's initial state. jmpc's numbers are "
         "the true scores of its tuning runs' incumbents (100-trial auto mode, focus 0.8: `docs/results/tuning.md`), "
         "read from the committed histories. Lower J is better (cart-pole, pendulum: 201 = never at the goal; "
         "half-cheetah: 200 - Gym reward, 200 = standing still; its jmpc run: `docs/results/halfcheetah.md`).", "",
         "The thesis (Fig. 5.3): the tuning median beats BCQ's on all three tasks, BCQ trained 1M iterations.", "",
         f"- command: `{res['command']}`",
         f"- BCQ: d3rlpy {res['d3rlpy']}, torch {res['torch']}, default networks and hyperparameters but 10 sampled actions per state (default 100), "
         f"**{res['steps']} gradient steps** per seed (the thesis: 1,000,000; {lo:.0f}-{hi:.0f} steps/s here on one "
         f"core, so a million would take {1e6 / hi / 3600:.0f}-{1e6 / lo / 3600:.0f} h per seed), one torch thread",
         f"- machine: {res['machine']}; wall time {res['wall_s']:.0f} s", "",
         "| task | jmpc runs | jmpc median | jmpc best | jmpc worst | BCQ seeds | BCQ median | BCQ best | "
         "jmpc median beats BCQ median? |", "|---|---|---|---|---|---|---|---|---|"]
    for ax, b in zip(axes[0], benches):
        runs = res["jmpc"].get(b, [])
        bcq = [r["true_score"] for r in res["bcq"][b]]
        finals = [r["final"] for r in runs if r["final"] is not None]
        jm = float(np.median(finals)) if finals else float("nan")
        bm_ = float(np.median(bcq))
        L.append(f"| {b} | {len(finals)} | {jm:g} | {min(finals):g} | {max(finals):g} | {len(bcq)} | {bm_:g} | "
                 f"{min(bcq):g} | {'**met**' if jm < bm_ else 'not met'} |" if finals else
                 f"| {b} | 0 | - | - | - | {len(bcq)} | {bm_:g} | {min(bcq):g} | - |")
        curves = [r["curve"] for r in runs]
        for c in curves:
            ax.plot(range(1, len(c) + 1), [np.nan if v is None else v for v in c], color="0.75", lw=0.8)
        if curves:
            arr = np.array([[np.nan if v is None else v for v in c] for c in curves], float)
            ax.plot(range(1, arr.shape[1] + 1), np.nanmedian(arr, 0), color="C0", lw=2, label="jmpc median")
            ax.plot(range(1, arr.shape[1] + 1), np.nanmin(arr, 0), color="C2", lw=1.5, label="jmpc best")
        ax.axhline(bm_, color="C3", lw=2, label=f"BCQ median ({len(bcq)} seeds)")
        ax.axhspan(min(bcq), max(bcq), color="C3", alpha=0.12, label="BCQ range")
        ax.set(title=b, xlabel="tuning iteration", ylabel="true J (lower is better)")
        ax.legend(fontsize=8)
    save_figure(fig, os.path.join(out_dir, "offline_rl.png"))
    L += ["", "![offline RL](offline_rl.png)", "", "Per BCQ seed:", "",
          "| task | seed | BCQ J | training s |", "|---|---|---|---|"]
    for b in benches:
        for r in res["bcq"][b]:
            L.append(f"| {b} | {r['seed']} | {r['true_score']:g} | {r['train_seconds']:.0f} |")
    L += ["", "jmpc histories: " + ", ".join(f"`{r['history']}`" for b in benches for r in res["jmpc"].get(b, [])), ""]
    if res.get("note"):
        L += [res["note"], ""]
    with open(os.path.join(out_dir, "offline_rl.md"), "w") as fh:
        fh.write("\n".join(L))


def render_steps(res, out_dir):
    """The training-length page: BCQ's closed-loop J after each checkpoint, beside jmpc's median."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    benches = list(res["bcq"])
    fig, axes = plt.subplots(1, len(benches), figsize=(5.2 * len(benches), 3.8), squeeze=False)
    ks = res["checkpoints"]
    L = ["# BCQ against its training length", "",
         f"Is the offline-RL comparison ([offline_rl.md]({os.path.relpath(os.path.join(DOCS, 'offline_rl.md'), out_dir)})) "
         "decided by BCQ's short training? "
         "BCQ is trained once per task and seed, on the same data and with the same settings as there, "
         "and paused at each checkpoint to run its policy in closed loop on the true plant from the task's "
         "initial state. jmpc's median is that of its ten committed tuning runs per task, as on that page.", "",
         f"- command: `{res['command']}`",
         f"- BCQ: d3rlpy {res['d3rlpy']}, torch {res['torch']}, one torch thread; checkpoints "
         f"{', '.join(f'{k:,}' for k in ks)} gradient steps (the thesis: 1,000,000)",
         f"- machine: {res['machine']}; wall time {res['wall_s']:.0f} s", "",
         "| task | seed | " + " | ".join(f"BCQ J at {k:,}" for k in ks) + " | jmpc median (runs) | "
         "jmpc median below BCQ's every checkpoint? |",
         "|---|---|" + "---|" * len(ks) + "---|---|"]
    for ax, b in zip(axes[0], benches):
        finals = [r["final"] for r in res["jmpc"].get(b, []) if r["final"] is not None]
        jm = float(np.median(finals)) if finals else float("nan")
        for i, r in enumerate(res["bcq"][b]):
            by = {c["steps"]: c["true_score"] for c in r["checkpoints"]}
            cells = [f"{by[k]:g}" if k in by else "-" for k in ks]
            verdict = "-" if not finals else ("**yes**" if all(jm < v for v in by.values()) else "no")
            L.append(f"| {b} | {r['seed']} | " + " | ".join(cells) + f" | {jm:g} ({len(finals)}) | {verdict} |")
            ax.plot([c["steps"] for c in r["checkpoints"]], [c["true_score"] for c in r["checkpoints"]],
                    "o-", color=f"C{3 + i}", label=f"BCQ, seed {r['seed']}")
        if finals:
            ax.axhline(jm, color="C0", lw=2, label=f"jmpc median ({len(finals)} runs)")
        ax.set(title=b, xlabel="BCQ gradient steps", ylabel="true J (lower is better)", xscale="log")
        ax.set_xticks(ks, [f"{k:,}" for k in ks], fontsize=8)
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.legend(fontsize=8)
    save_figure(fig, os.path.join(out_dir, "offline_rl_steps.png"))
    L += ["", "![BCQ against training steps](offline_rl_steps.png)", "",
          "Training seconds at each checkpoint (rollouts excluded):", "",
          "| task | seed | " + " | ".join(f"{k:,}" for k in ks) + " |", "|---|---|" + "---|" * len(ks)]
    for b in benches:
        for r in res["bcq"][b]:
            by = {c["steps"]: c["train_seconds"] for c in r["checkpoints"]}
            L.append(f"| {b} | {r['seed']} | " + " | ".join(f"{by[k]:.0f}" if k in by else "-" for k in ks) + " |")
    if res.get("note"):
        L += ["", res["note"]]
    L.append("")
    with open(os.path.join(out_dir, "offline_rl_steps.md"), "w") as fh:
        fh.write("\n".join(L))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--benchmarks", nargs="+", default=["cartpole", "pendulum"])
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--steps", type=int, default=None, help="BCQ gradient steps per seed")
    ap.add_argument("--trajectories", type=int, default=500)
    ap.add_argument("--quick", action="store_true", help="1 seed, 1000 steps")
    ap.add_argument("--doc", action="store_true", help="write docs/results/offline_rl.{md,png,json}")
    ap.add_argument("--out", default=None, help="folder for the report (default: a temporary one; --doc: docs/results)")
    ap.add_argument("--render", nargs="+", default=None, help="re-render the report from these result JSONs (merged)")
    ap.add_argument("--checkpoints", type=int, nargs="+", default=None,
                    help="score BCQ after each of these step counts of one training run (offline_rl_steps.md)")
    args = ap.parse_args(argv)
    if args.checkpoints is not None and (min(args.checkpoints) < 1 or args.steps is not None or args.quick):
        ap.error("--checkpoints takes positive step counts and sets the steps itself (no --steps, no --quick)")
    out = args.out or (DOCS if args.doc or args.render else os.path.join("benchmarks", "results", "offline_rl"))
    os.makedirs(out, exist_ok=True)
    if args.render:   # BCQ's saved rows (several runs' files merged); jmpc's side read again from the histories
        parts = [json.load(open(f)) for f in args.render]
        res = dict(parts[0], bcq={}, command="; ".join(p["command"] for p in parts),
                   wall_s=sum(p["wall_s"] for p in parts))
        kinds = {"checkpoints" in p for p in parts}
        if len(kinds) > 1:
            print("offline_rl: --render merges checkpoint runs or plain runs, not a mix", file=sys.stderr)
            return 2
        if True in kinds:   # checkpoint runs: every step count any of them scored
            res["checkpoints"] = sorted({k for p in parts for k in p["checkpoints"]})
        for p in parts:
            res["bcq"].update(p["bcq"])
        res["jmpc"] = {b: jmpc_curves(b) for b in res["bcq"]}
        (render_steps if "checkpoints" in res else render)(res, out)
        return 0
    try:
        import d3rlpy
        import torch
    except ImportError as e:
        print(f"offline_rl: needs the baselines extra (pip install -e '.[baselines]'): {e}", file=sys.stderr)
        return 2
    seeds = args.seeds or ([0] if args.quick else list(range(10)))
    ks = sorted(set(args.checkpoints or ()))
    steps = ks[-1] if ks else (args.steps or (1000 if args.quick else 10000))
    t0 = time.perf_counter()
    res = {"command": "python benchmarks/offline_rl.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "d3rlpy": d3rlpy.__version__, "torch": torch.__version__, "steps": steps, "seeds": seeds,
           "machine": machine(), "bcq": {}, "jmpc": {}}
    if ks:
        res["checkpoints"] = ks
    name = "offline_rl_steps.json" if ks else "offline_rl.json"
    for b in args.benchmarks:
        res["bcq"][b] = run_bcq(b, seeds, steps, args.trajectories, checkpoints=ks)
        res["jmpc"][b] = jmpc_curves(b)
        res["wall_s"] = time.perf_counter() - t0
        with open(os.path.join(out, name), "w") as fh:   # after every task: a long run keeps what it has
            json.dump(res, fh, indent=1)
    (render_steps if ks else render)(res, out)
    print(json.dumps({b: {"bcq_median": float(np.median([r["true_score"] for r in res["bcq"][b]]))}
                      for b in res["bcq"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
