"""Thesis Sec. 6.4 on the SYNTHETIC soft arm (issue 14): learned model + binary-valve MPC against
open-loop learned IK and a visual servo, tuned on 10 goal regions, tested on 18 more.

Steps (every number is written to docs/results/softarm.md):
  1. data: ``softarm.generate(key(seed))`` (57 x 200 = 11,400 random-valve steps); coverage PNG.
  2. SysID: an MLP (jmpc.sysid.mlp) on 80 % of the trajectories = the controller's model; a second
     MLP on all data (other init key) = the tuning surrogate (the one every controller is tuned on).
  3. tuning, each controller by a small grid on the surrogate, score = mean seconds outside over
     the 10 tuning goals: jmpc (Bernoulli MPPI through jmpc.control.mpc; explore x costscale x R),
     open-loop IK (deadband), visual servo (deadband x kp x ki).
  4. test on the true (noisy) plant: all 28 goals, ``--repeats`` noise keys each.

Usage::

    python benchmarks/softarm.py --smoke --out /tmp/softarm   # every stage at toy sizes (~1 min; the default suite's test)
    python benchmarks/softarm.py --quick      # about 4-5 min on the shared 2-core CPU of this project
    python benchmarks/softarm.py              # full: longer fit, H 12 / K 96, larger grids, 3 noise repeats
"""
from __future__ import annotations

import argparse
import itertools
import os
import platform
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="small fits and grids (minutes)")
    size.add_argument("--smoke", action="store_true", help="every stage at toy sizes (numbers meaningless); "
                      "writes to a temporary folder unless --out is given")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="report folder (default docs/results; --smoke: a temporary folder)")
    p.add_argument("--repeats", type=int, default=None, help="noise keys per test goal (quick 1, full 3)")
    p.add_argument("--autompc", type=int, default=0, metavar="ITERS",
                   help="also tune jmpc by jmpc.tune.AutoMPC (SMAC, multi-task over the 10 tuning goals, "
                        "2-member bootstrap MLP surrogate) for ITERS trials and test its incumbent")
    return p.parse_args(argv)


def main(argv=None):
    args = parse(argv)
    t_start = time.perf_counter()
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from jmpc.benchmarks import softarm as sa
    from jmpc.control import mpc, mpc_params
    from jmpc.costs import quad_transformer, stack_params
    from jmpc.optim.binary import bernoulli_mppi, bernoulli_mppi_params, exclusive_pairs
    from jmpc.sim import closed_loop
    from jmpc.sysid.base import rollout
    from jmpc.sysid.mlp import mlp

    if args.out is None:
        import tempfile
        args.out = tempfile.mkdtemp(prefix="softarm-smoke-") if args.smoke else os.path.join(ROOT, "docs", "results")
    quick = args.quick or args.smoke
    repeats = args.repeats or (1 if quick else 3)
    epochs = 2 if args.smoke else 20 if quick else 60
    H, K = (4, 8) if args.smoke else (10, 64) if quick else (12, 96)
    log = lambda *a: print(f"[{time.perf_counter() - t_start:7.1f}s]", *a, flush=True)
    os.makedirs(args.out, exist_ok=True)
    key = jax.random.key(args.seed)
    k_data, k_split, k_fit, k_sur, k_tune, k_test = jax.random.split(key, 6)

    # 1. data and coverage ----------------------------------------------------------------------
    data = sa.generate(k_data, 12, 60) if args.smoke else sa.generate(k_data)
    ee_data = data.x[:, :, 20:22].reshape(-1, 2)
    tasks = {s: sa.tasks(s) for s in ("tune", "id", "ood")}
    all_tasks = tasks["tune"] + tasks["id"] + tasks["ood"]
    split = ["tune"] * 10 + ["id"] * 12 + ["ood"] * 6
    centers = np.array([t.props["center"] for t in all_tasks])
    counts = [int(np.sum(np.all(np.abs(ee_data - c) <= 1.0, -1))) for c in centers]
    log(f"data {data.x.shape}, {data.u.shape[0] * data.u.shape[1]} steps")

    # 2. SysID ----------------------------------------------------------------------------------
    train, hold = data.split([0.8, 0.2], k_split)
    model = mlp(2, 64, 64, activation="tanh", learnrate=3e-3, epochs=epochs, batch_size=128, schedule="cosine")
    t0 = time.perf_counter()
    mp = jax.block_until_ready(model.fit(train, k_fit))
    fit_s = time.perf_counter() - t0
    sp_ = jax.block_until_ready(model.fit(data, k_sur))      # the tuning surrogate
    log(f"models fitted ({fit_s:.1f} s per fit)")

    @jax.jit
    def predict(params, x0s, us):
        return jax.vmap(lambda x0, u: rollout(model, params, x0, u))(x0s, us)

    def ee_rmse(params, k):
        """End-effector RMSE of k-step open-loop predictions from every 20th step of the holdout."""
        x, u = jnp.asarray(hold.x), jnp.asarray(hold.u)
        starts = range(0, hold.horizon - k, 20)
        x0s = jnp.concatenate([x[:, s] for s in starts])
        us = jnp.concatenate([u[:, s:s + k] for s in starts])
        target = np.concatenate([np.asarray(x[:, s + k, 20:22]) for s in starts])
        return float(np.sqrt(np.mean((np.asarray(predict(params, x0s, us)[:, -1, 20:22]) - target) ** 2)))

    rmse = {k: ee_rmse(mp, k) for k in (1, 5, 10, 20)}
    ipar = sa.fit_ik(data)

    # controllers -------------------------------------------------------------------------------
    Qv = np.zeros(26)
    Qv[list(sa.EE)] = 1.0
    solver = bernoulli_mppi(horizon=H, numtrajs=K, maxiter=2, pairs=exclusive_pairs(sa.CONTROL_NAMES))
    tt = quad_transformer(Qv, 3 * Qv, np.ones(8))
    mpc_ctrl = mpc(model, tt.cost, solver)
    servo = sa.ik_controller()
    x0 = jnp.asarray(all_tasks[0].init_states[0])

    def mpc_params_of(task, cfg):
        explore, lam, r = cfg
        cp = tt.params(task)
        cp = {**cp, "quad": {**cp["quad"], "R": jnp.full(8, r)}}
        return mpc_params(mp, cp, task, bernoulli_mppi_params(explore, lam, 0.8))

    def servo_params_of(task, cfg):
        db, kp, ki = cfg
        return {"ik": ipar, "goal": jnp.asarray(task.props["center"]), "deadband": jnp.asarray(db),
                "kp": jnp.asarray(kp), "ki": jnp.asarray(ki)}

    def seconds(xs, c):
        return sa.seconds_outside(xs[:, 20:22], c - sa.GOAL_HALF_WIDTH, c + sa.GOAL_HALF_WIDTH, sa.DT)

    def surrogate_scores(ctrl, params, cs):
        """Seconds outside on the surrogate (C configs x N goals) in one vmapped closed loop."""
        def one(p, c):
            return seconds(closed_loop(model, sp_, ctrl, p, x0, sa.TASK_STEPS, k_tune).xs, c)
        return np.asarray(jax.jit(jax.vmap(one))(params, cs))

    def plant_scores(ctrl, params, cs, r):
        def one(p, c, k):
            pp = sa.with_noise_key(sa.DEFAULT_PARAMS, k)
            ro = closed_loop(sa.DYNAMICS, pp, ctrl, p, x0, sa.TASK_STEPS, k)
            return seconds(ro.xs, c), ro.us
        keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.fold_in(k_test, r), i))(jnp.arange(len(cs)))
        J, us = jax.jit(jax.vmap(one))(params, cs, keys)
        return np.asarray(J), np.asarray(us)

    def tune_grid(name, ctrl, params_of, grid):
        t0 = time.perf_counter()
        items = [(cfg, t) for cfg in grid for t in tasks["tune"]]
        params = stack_params([params_of(t, cfg) for cfg, t in items])
        cs = jnp.asarray(np.array([t.props["center"] for _, t in items]))
        J = surrogate_scores(ctrl, params, cs).reshape(len(grid), 10).mean(1)
        best = grid[int(np.argmin(J))]
        log(f"tuned {name}: best {best} (surrogate mean {J.min():.2f} s) over {len(grid)} configs "
            f"in {time.perf_counter() - t0:.1f} s")
        return best, J, time.perf_counter() - t0

    # 3. tuning on the surrogate ----------------------------------------------------------------
    if args.smoke:
        g_mpc, g_ik, g_vs = [(0.25, 1.0, 0.01)], [(2.0, 0.0, 0.0)], [(2.0, 0.1, 0.05), (1.0, 0.0, 0.0)]
    elif quick:
        g_mpc = list(itertools.product([0.1, 0.25], [1.0], [0.01]))
        g_ik = [(d, 0.0, 0.0) for d in (1.0, 2.0, 3.0, 4.0)]
        g_vs = list(itertools.product([1.0, 2.0, 3.0], [0.0, 0.1, 0.3], [0.0, 0.05, 0.2]))
    else:
        g_mpc = list(itertools.product([0.1, 0.25], [0.3, 3.0], [0.003, 0.03]))
        g_ik = [(d, 0.0, 0.0) for d in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)]
        g_vs = list(itertools.product([0.5, 1.0, 2.0, 3.0], [0.0, 0.05, 0.1, 0.2, 0.4], [0.0, 0.02, 0.05, 0.1, 0.2]))
    best, tuning = {}, {}
    for name, ctrl, pof, grid in (("open-loop IK", servo, servo_params_of, g_ik),
                                  ("visual servo", servo, servo_params_of, g_vs),
                                  ("jmpc", mpc_ctrl, mpc_params_of, g_mpc)):
        b, J, secs = tune_grid(name, ctrl, pof, grid)
        best[name], tuning[name] = b, (grid, J, secs)

    # 4. test on the true plant -------------------------------------------------------------------
    results, valid = {}, {}
    cs = jnp.asarray(centers)
    for name, ctrl, pof in (("jmpc", mpc_ctrl, mpc_params_of), ("open-loop IK", servo, servo_params_of),
                            ("visual servo", servo, servo_params_of)):
        t0 = time.perf_counter()
        params = stack_params([pof(t, best[name]) for t in all_tasks])
        Js, uss = zip(*[plant_scores(ctrl, params, cs, r) for r in range(repeats)])
        results[name] = np.stack(Js)                                    # (repeats, 28)
        u = np.concatenate(uss)
        valid[name] = bool(set(np.unique(u)) <= {0.0, 1.0} and not np.any((u[..., 0::2] == 1) & (u[..., 1::2] == 1)))
        log(f"tested {name} on the plant: {time.perf_counter() - t0:.1f} s")

    auto = None
    if args.autompc:
        auto = run_autompc(args, sa, data, tasks["tune"], epochs, H, K, best["jmpc"], log)
        t0 = time.perf_counter()
        lc_params = stack_params([auto["pipe"].params(auto["model_params"], t) for t in all_tasks])
        Js, uss = zip(*[plant_scores(auto["pipe"].controller, lc_params, cs, r) for r in range(repeats)])
        results["jmpc (AutoMPC)"] = np.stack(Js)
        u = np.concatenate(uss)
        valid["jmpc (AutoMPC)"] = bool(set(np.unique(u)) <= {0.0, 1.0}
                                       and not np.any((u[..., 0::2] == 1) & (u[..., 1::2] == 1)))
        log(f"tested the AutoMPC incumbent on the plant: {time.perf_counter() - t0:.1f} s")

    wall = time.perf_counter() - t_start
    write_report(args, sa, data, ee_data, all_tasks, split, centers, counts, rmse, fit_s, best, tuning, results,
                 valid, repeats, H, K, epochs, wall, jax, auto)
    log(f"wrote {os.path.join(args.out, 'softarm.md')}")


def run_autompc(args, sa, data, tune_tasks, epochs, H, K, grid_best, log):
    """Multi-task AutoMPC (thesis 6.1-6.2) over the 10 tuning goals: MLP (fixed structure) +
    quadratic objective on the end-effector (weights fixed) + Bernoulli MPPI (registered as a
    user component: it is not in the built-in catalog); SMAC tunes the MLP learning rate and the
    solver's explore, costscale and step, scored by the mean over a 2-member bootstrap MLP
    surrogate ensemble x 10 goals. Returns the incumbent's pipeline, model params and record."""
    import time as _time

    from jmpc.costs.objectives import quad_config
    from jmpc.optim import binary
    from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace, build_pipeline, register

    register(binary.BMPPI)
    # the objective's weights cannot go below 1e-3 (WEIGHT_RANGE): the grid's cost (end-effector
    # Q 1, F 3, R r, temperature c) is scaled by 100 so that the 1e-3 floor on the other 24 dims
    # (pressures ~50 kPa: 1e-3 x 2500 per chamber) stays small beside it
    Qv = np.full(26, 1e-3)
    Qv[list(sa.EE)] = 100.0
    mlp_fixed = {"mlp:numhiddenlayers": 2, "mlp:hiddensize1": 64, "mlp:hiddensize2": 64, "mlp:activation": "tanh",
                 "mlp:controlaffine": "no"}
    fixed = {**mlp_fixed, **quad_config(Qv, 3 * Qv, np.full(8, 100 * grid_best[2])),
             "bmppi:horizon": H, "bmppi:numtrajs": K, "bmppi:maxiter": 2}
    initial = [{"model": "mlp", "objective": "quad", "optimizer": "bmppi", **fixed, "mlp:learnrate": 3e-3,
                "bmppi:explore": grid_best[0], "bmppi:costscale": 100 * grid_best[1], "bmppi:step": 0.8}]
    out = os.path.join("/tmp", f"softarm_autompc_seed{args.seed}_{os.getpid()}")
    tuner = AutoMPC(sa.SYSTEM, [sa.shared_metric(t) for t in tune_tasks], data,
                    space=SearchSpace(models=["mlp"], objectives=["quad"], optimizers=["bmppi"], fixed=fixed,
                                      bounds={"mlp:learnrate": (1e-3, 1e-2)}, initial=initial),
                    scoring=Scoring(surrogate="mlp", surrogate_config={**{k[4:]: v for k, v in mlp_fixed.items()},
                                                                       "learnrate": 3e-3, "numhiddenlayers_max": 0,
                                                                       "hiddensize_max": 0, "epochs": epochs},
                                    ensemble=2, aggregate="mean", holdout=0.3),
                    execution=Execution(backend="inprocess"), plant=sa.PLANT, seed=args.seed, out=out)
    t0 = _time.perf_counter()
    res = tuner.tune(args.autompc)
    secs = _time.perf_counter() - t0
    log(f"AutoMPC: {res.iterations} trials in {secs:.0f} s, incumbent surrogate score {res.surrogate_score}")
    pipe = build_pipeline(res.best_config, sa.SYSTEM)
    trials = [(h["index"], h["status"], h["score"], h.get("true_score")) for h in res.history]
    return {"pipe": pipe, "model_params": res.model_params, "config": res.best_config, "seconds": secs,
            "trials": trials, "score": res.surrogate_score}


def write_report(args, sa, data, ee_data, all_tasks, split, centers, counts, rmse, fit_s, best, tuning, results,
                 valid, repeats, H, K, epochs, wall, jax, auto=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    out = args.out
    names = ["jmpc", "open-loop IK", "visual servo"] + (["jmpc (AutoMPC)"] if auto else [])
    med = {n: np.median(results[n], 0) for n in names}       # (28,) median over noise repeats
    split = np.array(split)
    colors = {"tune": "tab:blue", "id": "tab:green", "ood": "tab:red"}

    # coverage (Fig. 6.4)
    Hc, xe, ye = sa.coverage(ee_data)
    fig, ax = plt.subplots(figsize=(8, 5))
    m = ax.pcolormesh(xe, ye, np.where(Hc.T > 0, Hc.T, np.nan), cmap="viridis")
    fig.colorbar(m, ax=ax, label="samples per 2 x 2 cm cell")
    for c, s in zip(centers, split):
        ax.add_patch(Rectangle(c - 1, 2, 2, fill=False, ec=colors[s], lw=2))
    ax.set_title("SYNTHETIC soft arm: end-effector data coverage\n(goal boxes: blue tuning, green ID test, red OOD test)")
    ax.set_xlabel("x (cm)"), ax.set_ylabel("y (cm)"), ax.set_aspect("equal")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "softarm_coverage.png"), dpi=110)
    plt.close(fig)

    # accuracy maps (Fig. 6.5)
    fig, axes = plt.subplots(1, len(names), figsize=(5.3 * len(names) + 0.5, 5.2), sharey=True)
    norm = matplotlib.colors.Normalize(0, sa.TASK_STEPS * sa.DT)
    cmap = plt.get_cmap("magma_r")
    for ax, n in zip(axes, names):
        ax.pcolormesh(xe, ye, np.where(Hc.T > 0, 1.0, np.nan), cmap="Greys", vmin=0, vmax=4, alpha=0.4)
        for c, s, j in zip(centers, split, med[n]):
            ax.add_patch(Rectangle(c - 1, 2, 2, fc=cmap(norm(j)), ec=colors[s], lw=1.5))
        ax.set_title(f"{n}\nseconds outside (median {np.median(med[n]):.1f} of {sa.TASK_STEPS * sa.DT:.0f})")
        ax.set_xlim(xe[0], xe[-1]), ax.set_ylim(ye[0], ye[-1]), ax.set_aspect("equal"), ax.set_xlabel("x (cm)")
    axes[0].set_ylabel("y (cm)")
    fig.colorbar(matplotlib.cm.ScalarMappable(norm, cmap), ax=axes, label="seconds outside (eq. 6.3)", fraction=0.02)
    fig.savefig(os.path.join(out, "softarm_accuracy.png"), dpi=110)
    plt.close(fig)

    L = []
    w = L.append
    w("# Soft arm (thesis Sec. 6.4) on a SYNTHETIC plant: jmpc vs open-loop IK vs visual servo\n")
    w("**The plant is synthetic** (docs/softarm.md): the thesis's robot and data are not public; these numbers "
      "say nothing about the real robot.\n")
    mode = " --smoke" if args.smoke else " --quick" if args.quick else ""
    if args.smoke:
        w("**Smoke run: toy sizes, the numbers mean nothing.**\n")
    w(f"- command: `python benchmarks/softarm.py{mode} --seed {args.seed}"
      f"{f' --repeats {args.repeats}' if args.repeats else ''}{f' --autompc {args.autompc}' if args.autompc else ''}`")
    w(f"- seed {args.seed} (`jax.random.split(key(seed), 6)`: data, split, model fit, surrogate fit, tuning "
      f"rollouts, test noise); {repeats} noise key(s) per test goal (the table shows the median)")
    w(f"- machine: {platform.platform()}, {os.cpu_count()} CPUs ({platform.processor() or 'n/a'}), "
      f"jax {jax.__version__} on {jax.devices()[0].platform}; wall time {wall:.0f} s")
    w(f"- data: {data.u.shape[0]} x {data.u.shape[1]} = {data.u.shape[0] * data.u.shape[1]} steps of random "
      "held valve patterns; coverage: `softarm_coverage.png`")
    w(f"- jmpc: MLP 2 x 64 tanh ({epochs} epochs, {fit_s:.0f} s fit) on 80 % of the trajectories; end-effector "
      "k-step RMSE on the other 20 %: " + ", ".join(f"k={k}: {v:.2f} cm" for k, v in rmse.items()) +
      f"; controller = `jmpc.control.mpc(mlp, quad, bernoulli_mppi(horizon={H}, numtrajs={K}, maxiter=2, "
      "pairs=intake/outtake))`, cost on the end-effector only (Q = 1, F = 3 on its two dims, R on the valves)")
    w("- baselines: learned IK = cubic ridge regression end-effector -> pressures on the quasi-static data; "
      "open-loop IK = bang-bang to the IK pressures (deadband), visual servo = PI on the measured end-effector "
      "error over the IK target (`softarm.ik_controller`)")
    w("- tuning: every controller by a grid on the same surrogate (a second MLP fitted on all data), score = mean "
      "seconds outside over the 10 tuning goals; the jmpc grid is (explore, costscale, R):\n")
    w("| controller | grid size | best configuration | surrogate score (s) | tuning time (s) |")
    w("|---|---|---|---|---|")
    for n in names[:3]:
        grid, J, secs = tuning[n]
        w(f"| {n} | {len(grid)} | {best[n]} | {J.min():.2f} | {secs:.0f} |")
    w("")
    w("## Seconds outside the 2 x 2 cm goal box (eq. 6.3, 10 s per goal, true plant)\n")
    w("| goal | split | centre (cm) | data in box | " + " | ".join(names) + " |")
    w("|---|---|---|---|" + "---|" * len(names))
    for i, t in enumerate(all_tasks):
        row = [f"{med[n][i]:.1f}" for n in names]
        bestv = min(med[n][i] for n in names)
        row = [f"**{r}**" if med[n][i] == bestv else r for r, n in zip(row, names)]
        w(f"| {t.name} | {split[i]} | ({centers[i][0]:.1f}, {centers[i][1]:.1f}) | {counts[i]} | " + " | ".join(row) + " |")
    w("")
    w("## Summaries\n")
    w("| split | goals | " + " | ".join(f"{n} median / mean" for n in names) + " | jmpc strictly best on |")
    w("|---|---|" + "---|" * len(names) + "---|")
    for s, label in (("tune", "tuning"), ("id", "test, in-distribution"), ("ood", "test, peripheral (OOD)")):
        idx = split == s
        wins = int(np.sum((med["jmpc"][idx] < med["open-loop IK"][idx]) & (med["jmpc"][idx] < med["visual servo"][idx])))
        cells = [f"{np.median(med[n][idx]):.2f} / {np.mean(med[n][idx]):.2f}" for n in names]
        w(f"| {label} | {int(idx.sum())} | " + " | ".join(cells) + f" | {wins} of {int(idx.sum())} |")
    w("")
    lose = [(all_tasks[i].name, split[i]) for i in range(len(all_tasks))
            if med["jmpc"][i] >= min(med["open-loop IK"][i], med["visual servo"][i])]
    w("Goals where jmpc is not strictly better than both baselines: " +
      (", ".join(f"{a} ({b})" for a, b in lose) if lose else "none") + ".\n")
    w("Valve patterns applied on the plant are 0/1 with never intake and outtake of one actuator open together: " +
      ", ".join(f"{n}: {'yes' if valid[n] else 'NO'}" for n in names) + ".\n")
    if auto:
        w("## Multi-task AutoMPC (thesis 6.1-6.2)\n")
        w(f"`jmpc.tune.AutoMPC` over the 10 tuning goals, {len(auto['trials'])} SMAC trials in {auto['seconds']:.0f} s "
          "(in-process), surrogate = 2-member bootstrap ensemble of MLPs on a 30 % holdout, aggregate = mean; "
          "MLP structure, quadratic weights and solver sizes fixed; tuned: mlp:learnrate, bmppi:explore, "
          "bmppi:costscale, bmppi:step; the first trial is the grid incumbent (cost and temperature x 100, "
          "see `run_autompc`). Incumbent: " +
          ", ".join(f"`{k}={v:.3g}`" for k, v in auto["config"].items()
                    if k in ("mlp:learnrate", "bmppi:explore", "bmppi:costscale", "bmppi:step")) +
          f"; surrogate score {auto['score']:.2f} (steps outside, mean over members x goals).\n")
        w("| trial | status | surrogate score (steps) | true-plant score (steps, mean over the 10 goals) |")
        w("|---|---|---|---|")
        for i, st, sc, tr in auto["trials"]:
            w(f"| {i} | {st} | {sc:.2f} | {tr if tr is None else f'{tr:.1f}'} |")
        w("")
    w("Accuracy maps (Fig. 6.5 analogue; box colour = seconds outside, edge colour = split): `softarm_accuracy.png`.\n")
    w("![coverage](softarm_coverage.png)\n")
    w("![accuracy](softarm_accuracy.png)\n")
    with open(os.path.join(out, "softarm.md"), "w") as fh:
        fh.write("\n".join(L))


if __name__ == "__main__":
    main()
