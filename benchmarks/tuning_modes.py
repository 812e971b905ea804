"""Thesis Fig. 5.2: tuning procedures against a hand-tuned baseline, MLP-iLQR-quadratic on the cart-pole.

The four procedures of thesis 5.4, each run ``--iters`` trials for each seed (data, fits and SMAC
all follow the seed), true scores on the true plant:

1. ``sysid-accuracy``: the MLP tuned for 1 s open-loop accuracy on D_H (``mode="decoupled"`` with
   every trial but the last in its SysID phase), then the hand-tuned objective and optimizer;
2. ``sysid-surrogate``: the MLP tuned on the surrogate's closed-loop score, objective and
   optimizer fixed at the hand-tuned values (``end-to-end`` with those fixed);
3. ``decoupled``: half the trials tune the MLP for accuracy, the other half the objective and
   optimizer on the surrogate with that model fixed;
4. ``end-to-end``: everything at once.

The MLP's depth, widths, activation and learning rate are free (padded to 3 x 64, one program);
iLQR's horizon is free up to 40. The hand-tuned baseline: the MLP component's default
configuration at 2 x 64, the cart-pole's hand-set quadratic weights (``CONTROL_DEFAULTS``) and
iLQR's defaults (horizon 20), scored once per seed.

Usage::

    python benchmarks/tuning_modes.py --smoke              # a test's budget
    python benchmarks/tuning_modes.py --quick --doc        # 20 trials, 1 seed
    python benchmarks/tuning_modes.py --doc                # the thesis's: 100 trials, 5 seeds (hours on a CPU)
    python benchmarks/tuning_modes.py --seeds 0 1 --out D & python benchmarks/tuning_modes.py --seeds 2 3 --out D
    python benchmarks/tuning_modes.py --render D/a.json D/b.json --doc   # seeds of separate runs, one page

Writes ``OUT/tuning_modes.json`` and, with ``--doc``, ``docs/results/tuning_modes.md`` and
``docs/results/tuning_modes.png`` (median over seeds of the incumbent's true score per trial).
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
MODES = {"smoke": dict(trajectories=40, iters=3, seeds=[0]),
         "quick": dict(trajectories=200, iters=20, seeds=[0]),
         "full": dict(trajectories=500, iters=100, seeds=[0, 1, 2, 3, 4])}
PROCEDURES = ("sysid-accuracy", "sysid-surrogate", "decoupled", "end-to-end")
PAD = {"mlp:numhiddenlayers_max": 3, "mlp:hiddensize_max": 64, "ilqr:horizon_max": 40}


def baseline(bm) -> dict:
    """The hand-tuned configuration (flat tuner names)."""
    from jmpc.tune import get

    def defaults(kind, name):
        cs = get(kind, name).space(bm.system)
        return {f"{name}:{k}": v for k, v in dict(cs.get_default_configuration()).items() if not k.endswith("_max")}

    mlp = {**defaults("model", "mlp"), "mlp:hiddensize1": 64, "mlp:hiddensize2": 64}
    ilqr = defaults("optimizer", "ilqr")
    quad = {k: v for k, v in bm.defaults.items() if k.startswith("quad:")}
    return {"model": "mlp", "objective": "quad", "optimizer": "ilqr", **mlp, **quad, **ilqr}


def run(bm, data, procedure: str, iters: int, seed: int, out: str, smoke: bool) -> dict:
    from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace

    base = baseline(bm)
    control = {k: v for k, v in base.items() if k.startswith(("quad:", "ilqr:"))}
    pad = {} if smoke else dict(PAD)
    small = {"mlp:numhiddenlayers": 1, "mlp:hiddensize1": 16, "ilqr:horizon": 5} if smoke else {}
    kw = dict(mode="end-to-end", sysid_iters=None)
    if procedure == "baseline":
        fixed, iters = {**base, **small}, 1
    elif procedure == "sysid-accuracy":
        fixed, kw = {**pad, **control, **small}, dict(mode="decoupled", sysid_iters=max(1, iters - 1))
    elif procedure == "sysid-surrogate":
        fixed = {**pad, **control, **small}
    elif procedure == "decoupled":
        fixed, kw = {**pad, **small}, dict(mode="decoupled", sysid_iters=max(1, iters // 2))
    else:
        fixed = {**pad, **small}
    if smoke:   # toy sizes: only the learning rate and the weights stay free
        fixed = {**{k: v for k, v in base.items() if k.startswith("mlp:") and k != "mlp:learnrate"}, **fixed}
    space = SearchSpace(["mlp"], ["quad"], ["ilqr"], fixed=fixed)
    t0 = time.perf_counter()
    path = os.path.join(out, procedure, f"seed{seed}")
    res = AutoMPC(bm.system, bm.task, data, space=space, scoring=Scoring("mlp"),
                  execution=Execution("inprocess", progress=False), plant=bm.plant, seed=seed, out=path,
                  **kw).tune(iters, resume=os.path.exists(os.path.join(path, "history.jsonl")))
    curve, best = [], None
    for r in res.history:   # the incumbent's true score after each trial (None before a controller exists)
        if r["status"] == "success" and r.get("true_score") is not None and (best is None or r["cost"] < best["cost"]):
            best = r
        curve.append(None if best is None else best["true_score"])
    return {"procedure": procedure, "seed": seed, "true_score": res.true_score, "surrogate_score": res.surrogate_score,
            "iterations": res.iterations, "seconds": time.perf_counter() - t0, "curve": curve,
            "best_config": res.best_config}


def plot(summary: dict, path: str) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6, 4))
    for proc in PROCEDURES:
        curves = [r["curve"] for r in summary["runs"] if r["procedure"] == proc]
        arr = np.array([[np.nan if v is None else v for v in c] for c in curves], dtype=float)
        med = np.array([np.nanmedian(c) if np.isfinite(c).any() else np.nan for c in arr.T])
        x = np.arange(1, arr.shape[1] + 1)
        ax.plot(x, med, drawstyle="steps-post", label=f"{proc} (final {med[-1]:.0f})", marker="o", markevery=[-1])
    b = [r["true_score"] for r in summary["runs"] if r["procedure"] == "baseline"]
    ax.axhline(float(np.median(b)), color="k", ls="--", lw=1, label="hand-tuned baseline")
    ax.set_xlabel("tuning iteration")
    ax.set_ylabel(f"true J of the incumbent (median of {len(summary['seeds'])} seeds)")
    ax.set_title("cart-pole, MLP-iLQR-quadratic: tuning procedures", fontsize=9)
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def write_doc(summary: dict, path: str, png: str, command: str) -> None:
    import numpy as np

    def med(proc):
        v = [r["true_score"] for r in summary["runs"] if r["procedure"] == proc and r["true_score"] is not None]
        return float(np.median(v)) if v else float("nan")

    base = med("baseline")
    lines = ["# Tuning procedures against a hand-tuned baseline (thesis Fig. 5.2)", "",
             "Cart-pole, MLP-iLQR-quadratic. The thesis's four procedures (5.4), each for "
             f"{summary['iters']} trials and seeds {summary['seeds']}, against the hand-tuned baseline (MLP 2 x 64 "
             "default, the cart-pole's hand-set weights, iLQR defaults). True J on the true plant; lower is better, "
             "201 = never inside the goal region. The MLP's sizes (padded to 3 x 64), activation and learning "
             "rate and iLQR's horizon (up to 40) are free where the procedure tunes them.", "",
             f"Command: `{command}`  ", f"Machine: {summary['machine']}  ",
             f"Data: {summary['trajectories']} random-control trajectories x 200 steps, 50/50 D_I / D_H. "
             f"Wall time {summary['wall_s'] / 60:.1f} min.", "",
             "| procedure | true J per seed | median | beats the baseline (median) | thesis (Fig. 5.2) |",
             "|---|---|---|---|---|"]
    thesis = {"baseline": "the reference line", "sysid-accuracy": "worse than the others",
              "sysid-surrogate": "exceeds the baseline", "decoupled": "exceeds the baseline",
              "end-to-end": "exceeds the baseline"}
    for proc in ("baseline",) + PROCEDURES:
        vals = [r["true_score"] for r in summary["runs"] if r["procedure"] == proc]
        m = med(proc)
        verdict = "-" if proc == "baseline" else ("yes" if m < base else ("tie" if m == base else "no"))
        lines.append(f"| {proc} | {', '.join('-' if v is None else f'{v:.0f}' for v in vals)} | {m:.0f} | {verdict} "
                     f"| {thesis[proc]} |")
    lines += ["", f"![tuning procedures]({os.path.basename(png)})", "",
              "The curve of a procedure starts where its first controller is scored: the SysID-only phases "
              "score no controller.", "", *summary.get("notes", [])]
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def merge_summaries(parts: list[dict]) -> dict:
    """One summary from runs saved by separate invocations (e.g. seeds on two cores at once): runs
    and seeds concatenated in seed order, commands joined, wall times summed (CPU-seconds of the
    invocations, not the elapsed time when they ran side by side). Mode, trials and data must agree."""
    keys = ("mode", "iters", "trajectories")
    for p in parts[1:]:
        if any(p[k] != parts[0][k] for k in keys):
            raise SystemExit(f"tuning_modes: cannot merge runs with different {keys}: "
                             f"{[tuple(q[k] for k in keys) for q in parts]}")
    seeds = [s for p in parts for s in p["seeds"]]
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"tuning_modes: a seed appears in two files: {seeds}")
    if len(parts) == 1:
        return dict(parts[0])
    order = {s: i for i, s in enumerate(sorted(seeds))}
    runs = sorted((r for p in parts for r in p["runs"]), key=lambda r: order[r["seed"]])
    return dict(parts[0], seeds=sorted(seeds), runs=runs, wall_s=sum(p["wall_s"] for p in parts),
                command="; ".join(p["command"] for p in parts),
                notes=[n for p in parts for n in p.get("notes", [])])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--smoke", action="store_true")
    g.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--iters", type=int, default=None)
    ap.add_argument("--trajectories", type=int, default=None)
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "tuning_modes"))
    ap.add_argument("--doc", action="store_true")
    ap.add_argument("--note", action="append", default=[], help="a line on the run's conditions for the page")
    ap.add_argument("--render", metavar="JSON", nargs="+", default=None,
                    help="only re-render saved tuning_modes.json files (several: their seeds merged)")
    args = ap.parse_args(argv)
    if args.render:
        saved = merge_summaries([json.load(open(f)) for f in args.render])
        saved["notes"] = saved.get("notes", []) + args.note
        base = os.path.join(ROOT, "docs", "results") if args.doc else args.out
        names = " ".join(os.path.basename(f) for f in args.render)
        write_doc(saved, os.path.join(base, "tuning_modes.md"), plot(saved, os.path.join(base, "tuning_modes.png")),
                  saved.get("command", "python benchmarks/tuning_modes.py") + f" (rendered by --render {names})")
        return 0
    mode = "smoke" if args.smoke else ("quick" if args.quick else "full")
    cfg = mode_config(args, MODES, mode, ("seeds", "iters", "trajectories"))

    import jax

    from jmpc import benchmarks

    bm = benchmarks.get("cartpole")
    t0 = time.perf_counter()
    runs = []
    for seed in cfg["seeds"]:
        data = bm.generate(jax.random.key(1000 + seed), cfg["trajectories"], 200)
        for proc in ("baseline",) + PROCEDURES:
            row = run(bm, data, proc, cfg["iters"], seed, args.out, mode == "smoke")
            runs.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "curve"}), flush=True)
    command = "python benchmarks/tuning_modes.py " + " ".join(a for a in (argv if argv is not None else sys.argv[1:])
                                                              if a not in args.note)
    summary = {"mode": mode, **cfg, "runs": runs, "wall_s": time.perf_counter() - t0, "notes": args.note,
               "command": command.strip(),
               "machine": machine()}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "tuning_modes.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    base = os.path.join(ROOT, "docs", "results") if args.doc else args.out
    png = plot(summary, os.path.join(base, "tuning_modes.png"))
    write_doc(summary, os.path.join(base, "tuning_modes.md"), png, summary["command"])
    print("wrote", os.path.join(base, "tuning_modes.md"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
