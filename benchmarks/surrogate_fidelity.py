"""Thesis Fig. 5.1: surrogate score J^ against true score J for MLP-iLQR-quadratic configurations on
the cart-pole, with the spread of J^ over 10 draws of the holdout data D_H, and the rank correlation.

Protocol:

1. Data: the benchmark's random-control trajectories, split 50/50 by trajectory into D_I (SysID)
   and D_H (surrogate), as ``jmpc tune`` does (``key_schedule(seed).split``).
2. Configurations: those a short SMAC run of the fixed protocol actually evaluates (MLP 2x64 tanh,
   iLQR horizon 20, quadratic weights and learning rate free; ``AutoMPC``, ``--configs`` trials), so
   they span what tuning meets: failures, partial swing-ups and good controllers.
3. Each configuration's SysID model is fitted on D_I once (the tuner's fit key), giving one
   controller. Its true score J is its closed loop on the true plant; its surrogate scores J^_r
   are its closed loops on ``--draws`` MLP surrogates (the tuner's surrogate configuration), each
   fitted on a bootstrap resample of D_H, all members in one vmapped call.
4. The plot: J (x) against the median J^ (y), bars from the 25th to the 75th percentile of J^ over
   the draws, the line J^ = J dotted; Spearman's and Kendall's rank correlation of J and median J^.

Usage::

    python benchmarks/surrogate_fidelity.py --smoke             # a test's budget
    python benchmarks/surrogate_fidelity.py --quick --doc       # minutes: 200 trajectories, 20 configurations
    python benchmarks/surrogate_fidelity.py --doc               # 500 trajectories, 60 configurations, 10 draws

Writes ``OUT/surrogate_fidelity.json`` and, with ``--doc``, ``docs/results/surrogate_fidelity.md``
and ``docs/results/surrogate_fidelity.png``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _report import machine, mode_config, save_figure  # noqa: E402
MODES = {"smoke": dict(trajectories=40, configs=3, draws=3),
         "quick": dict(trajectories=200, configs=20, draws=10),
         "full": dict(trajectories=500, configs=60, draws=10)}
FIXED = {"mlp:numhiddenlayers": 2, "mlp:hiddensize1": 64, "mlp:hiddensize2": 64, "mlp:activation": "tanh",
         "ilqr:horizon": 20}


def configurations(bm, data, n: int, seed: int, out: str, smoke: bool) -> list:
    """The configurations (and the tuner's true scores) of a short fixed-protocol SMAC run."""
    from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace

    fixed = dict(FIXED, **({"mlp:numhiddenlayers": 1, "mlp:hiddensize1": 16, "ilqr:horizon": 5} if smoke else {}))
    res = AutoMPC(bm.system, bm.task, data, space=SearchSpace(["mlp"], ["quad"], ["ilqr"], fixed=fixed),
                  scoring=Scoring("mlp", _surrogate_cfg(smoke), true_scores="all"), execution=Execution("inprocess", progress=False),
                  plant=bm.plant, seed=seed, out=os.path.join(out, "tuning")).tune(n, resume=os.path.exists(
                      os.path.join(out, "tuning", "history.jsonl")))
    return [r for r in res.history if r["status"] == "success"]


def _surrogate_cfg(smoke: bool) -> dict:
    from jmpc.sysid.mlp import config_space

    cfg = dict(config_space().get_default_configuration())
    if smoke:
        cfg.update(numhiddenlayers=1, hiddensize1=16)
    return cfg


def scores(bm, data, records: list, draws: int, seed: int, smoke: bool) -> list:
    """Per configuration: J on the true plant and J^ on each of ``draws`` bootstrap surrogates."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jmpc.sim import batched_closed_loop, closed_loop
    from jmpc.tune import build_pipeline, key_schedule
    from jmpc.tune._evaluate import fit_surrogates

    keys = key_schedule(seed)
    d_i, d_h = data.split((0.5, 0.5), keys.split)
    members = fit_surrogates("mlp", _surrogate_cfg(smoke), bm.system, d_h, draws, jax.random.fold_in(keys.surrogate, 7))
    members = jax.tree_util.tree_map(jnp.asarray, members)
    stats, task = d_i.statistics(), bm.task
    x0s = jnp.asarray(task.init_states)
    programs = {}
    out = []
    for rec in records:
        pipe = build_pipeline(rec["config"], bm.system)
        mp = pipe.model.fit(d_i, keys.fit)
        cp = pipe.params(mp, task, stats)
        if pipe.key not in programs:   # one compiled pair of closed loops per structure
            from jmpc.tune import build_model
            sur = build_model("mlp", _surrogate_cfg(smoke), bm.system)

            def on_surrogates(members, cp, x0s, key, pipe=pipe, sur=sur):
                cps = jax.tree_util.tree_map(lambda a: a[None], cp)
                ro = batched_closed_loop(sur, members, pipe.controller, cps, x0s, task.steps, key)
                return jax.vmap(jax.vmap(jax.vmap(task.score)))(ro.xs, ro.us)[:, 0]   # (M, S)

            def on_plant(cp, x0, key, pipe=pipe):
                ro = closed_loop(bm.plant.step, bm.plant.params, pipe.controller, cp, x0, task.steps, key)
                return task.score(ro.xs, ro.us)

            programs[pipe.key] = (jax.jit(on_surrogates), jax.jit(on_plant))
        f_sur, f_true = programs[pipe.key]
        J_hat = np.asarray(f_sur(members, cp, x0s, keys.rollout)).reshape(-1)
        J = float(f_true(cp, x0s[0], keys.rollout))
        out.append({"index": rec["index"], "J": J, "J_tuner": rec.get("true_score"), "J_hat": J_hat.tolist(),
                    "median": float(np.median(J_hat)), "q25": float(np.percentile(J_hat, 25)),
                    "q75": float(np.percentile(J_hat, 75))})
    return out


def plot(rows: list, path: str, title: str) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    J = np.array([r["J"] for r in rows])
    med = np.array([r["median"] for r in rows])
    lo, hi = med - np.array([r["q25"] for r in rows]), np.array([r["q75"] for r in rows]) - med
    fig, ax = plt.subplots(figsize=(5, 4.6))
    ax.errorbar(J, med, yerr=[lo, hi], fmt="o", ms=4, capsize=2, lw=0.8)
    top = max(J.max(), (med + hi).max()) * 1.05 + 1
    ax.plot([0, top], [0, top], "k:", lw=1, label="J^ = J")
    ax.set_xlabel("true score J")
    ax.set_ylabel("surrogate score J^ (median, 25-75 %)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--smoke", action="store_true")
    g.add_argument("--quick", action="store_true")
    ap.add_argument("--benchmark", default="cartpole")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--configs", type=int, default=None, help="SMAC trials whose configurations are plotted")
    ap.add_argument("--draws", type=int, default=None, help="bootstrap draws of D_H (surrogates)")
    ap.add_argument("--trajectories", type=int, default=None)
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "surrogate_fidelity"))
    ap.add_argument("--doc", action="store_true", help="write docs/results/surrogate_fidelity.md and its PNG")
    ap.add_argument("--render", metavar="JSON", default=None,
                    help="only re-render the page and PNG from a saved surrogate_fidelity.json (with --doc: into docs/results)")
    args = ap.parse_args(argv)
    if args.render:
        with open(args.render) as fh:
            saved = json.load(fh)
        render(saved, os.path.join(ROOT, "docs", "results") if args.doc else args.out,
               saved.get("command", "python benchmarks/surrogate_fidelity.py") + f" (rendered by --render {os.path.basename(args.render)})")
        return 0
    mode = "smoke" if args.smoke else ("quick" if args.quick else "full")
    cfg = mode_config(args, MODES, mode, ("configs", "draws", "trajectories"))

    import jax

    from jmpc import benchmarks

    t0 = time.perf_counter()
    bm = benchmarks.get(args.benchmark)
    data = bm.generate(jax.random.key(1000 + args.seed), cfg["trajectories"], 200)
    os.makedirs(args.out, exist_ok=True)
    records = configurations(bm, data, cfg["configs"], args.seed, args.out, mode == "smoke")
    rows = scores(bm, data, records, cfg["draws"], args.seed, mode == "smoke")
    gap = max((abs(r["J"] - r["J_tuner"]) for r in rows if r["J_tuner"] is not None), default=float("nan"))
    summary = {"mode": mode, **cfg, "benchmark": args.benchmark, "seed": args.seed, "rows": rows,
               "command": "python benchmarks/surrogate_fidelity.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               **correlations(rows), "max_gap_to_tuner_true": float(gap), "wall_s": time.perf_counter() - t0,
               "machine": machine()}
    with open(os.path.join(args.out, "surrogate_fidelity.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    command = "python benchmarks/surrogate_fidelity.py " + " ".join(argv if argv is not None else sys.argv[1:])
    render(summary, os.path.join(ROOT, "docs", "results") if args.doc else args.out, command.strip())
    print(json.dumps({k: v for k, v in summary.items() if k != "rows"}))
    return 0


def correlations(rows: list) -> dict:
    """Spearman's and Kendall's rank correlation of J and median J^: over every configuration, and
    over those that reach the goal on the plant or on the surrogate (leaving out the failures
    scored 201 by both, whose ties would otherwise carry the figure)."""
    import numpy as np
    from scipy import stats

    J, med = np.array([r["J"] for r in rows]), np.array([r["median"] for r in rows])
    out = {}
    for name, keep in (("", np.ones(len(J), bool)), ("_reaching", (J < 201) | (med < 201))):
        a, b = J[keep], med[keep]
        ok = len(a) > 2 and np.ptp(a) > 0 and np.ptp(b) > 0
        out["spearman" + name] = [float(v) for v in stats.spearmanr(a, b)] if ok else [float("nan")] * 2
        out["kendall" + name] = [float(v) for v in stats.kendalltau(a, b)] if ok else [float("nan")] * 2
        out["n" + name] = int(keep.sum())
    return out


def render(summary: dict, base: str, command: str) -> None:
    """The PNG and the Markdown page from a summary (``--render JSON`` re-renders a saved one)."""
    summary.update(correlations(summary["rows"]))
    rho, tau = summary["spearman"][0], summary["kendall"][0]
    png = plot(summary["rows"], os.path.join(base, "surrogate_fidelity.png"),
               f"{summary['benchmark']}, MLP-iLQR-quad: {len(summary['rows'])} configurations, "
               f"{summary['draws']} D_H draws\nSpearman rho = {rho:.2f} (reaching the goal: "
               f"{summary['spearman_reaching'][0]:.2f}), Kendall tau = {tau:.2f}")
    write_doc(summary, os.path.join(base, "surrogate_fidelity.md"), png, command)


def write_doc(s: dict, path: str, png: str, command: str) -> None:
    rows = s["rows"]
    n_same = sum(r["q25"] == r["q75"] for r in rows)
    lines = ["# Surrogate score against true score (thesis Fig. 5.1)", "",
             f"{s['benchmark']}, MLP-iLQR-quadratic configurations (the ones a {s['configs']}-trial SMAC run of the fixed "
             "protocol evaluated: MLP 2 x 64 tanh, iLQR horizon 20). Each configuration's controller is scored on the "
             f"true plant (J) and on {s['draws']} MLP surrogates, each fitted on a bootstrap draw of the holdout data "
             "D_H (J^), all surrogates in one vmapped call. Bars: 25th-75th percentile of J^ over the draws; the dotted "
             "line is J^ = J. Lower is better; 201 = never inside the goal region.", "",
             f"Command: `{command}`  ", f"Machine: {s['machine']}  ",
             f"Data: {s['trajectories']} random-control trajectories x 200 steps, split 50/50 into D_I and D_H "
             f"(seed {s['seed']}). Wall time {s['wall_s'] / 60:.1f} min.", "",
             "| | jmpc | thesis |", "|---|---|---|",
             f"| Spearman rank correlation of J and median J^ | {s['spearman'][0]:.2f} (p = {s['spearman'][1]:.2g}) "
             "| not given; 'mostly monotonic' |",
             f"| Kendall's tau | {s['kendall'][0]:.2f} (p = {s['kendall'][1]:.2g}) | not given |",
             f"| the same over the {s['n_reaching']} configurations that reach the goal on the plant or the surrogate: "
             f"Spearman / Kendall | {s['spearman_reaching'][0]:.2f} (p = {s['spearman_reaching'][1]:.2g}) / "
             f"{s['kendall_reaching'][0]:.2f} (p = {s['kendall_reaching'][1]:.2g}) | - |",
             f"| configurations whose J^ has zero inter-quartile range | {n_same} of {len(rows)} | 'some' |", "",
             f"![surrogate vs true]({os.path.basename(png)})", "",
             f"Check: each configuration's J recomputed here against the J the tuner recorded for it: largest "
             f"difference {s['max_gap_to_tuner_true']:.3g}.", "",
             "| trial | J | J^ median | J^ 25 % | J^ 75 % |", "|---|---|---|---|---|"]
    lines += [f"| {r['index']} | {r['J']:.0f} | {r['median']:.1f} | {r['q25']:.1f} | {r['q75']:.1f} |" for r in rows]
    lines += ["", *s.get("notes", [])]
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
