"""Half-cheetah end to end (thesis 5.4-5.5): random-action data -> MLP SysID -> iLQR on the
thesis's custom objective, tuned by SMAC on an MLP surrogate, scored on the MJX plant.

The true plant is MuJoCo's half-cheetah through MJX (``jmpc.benchmarks.get("halfcheetah")``: state
18, control 6, dt 0.05, J = 200 - Gym reward, 200 steps). Data: uniform random actions, rolled out
by C MuJoCo (same physics). The objective is ``cheetah`` (:func:`jmpc.benchmarks.halfcheetah.objective_component`):
tuned weights on the vertical position, the forward velocity and the front thigh, shin and foot
angles, and a tuned target forward velocity. Each seed is one ``jmpc tune --benchmark halfcheetah``
run (its data, model weights and SMAC seed all follow the seed), then the incumbent's true score.

Usage::

    python benchmarks/halfcheetah.py --smoke            # a test's budget: 20 trajectories, 2 trials
    python benchmarks/halfcheetah.py --quick --doc      # CPU minutes: 200 trajectories, 10 trials, 1 seed
    python benchmarks/halfcheetah.py --doc              # thesis-sized: 1000 trajectories, 100 trials, 3 seeds
    python benchmarks/halfcheetah.py --ensemble 10 --aggregate p80 --seeds 0 --out OUT   # thesis Fig. 6.1
    python benchmarks/halfcheetah.py --starts 8 --seeds 4 --iters 100 --trajectories 500 --out OUT   # robust gaits
    python benchmarks/halfcheetah.py --render OUT       # re-write OUT's page and plots from OUT/summary.json

Writes ``OUT/summary.json`` and, with ``--doc``, ``docs/results/halfcheetah.md`` and
``docs/results/halfcheetah_tuning.png`` (surrogate and true score of every trial, per seed); with
``--ensemble`` > 1 also a Fig. 6.1 section and ``halfcheetah_fig61.png`` (the incumbent's surrogate
20-80 % band and true score per iteration).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _report import finite_or_none as _num, machine, mode_config, save_figure  # noqa: E402

from jmpc.plots import band_coverage  # noqa: E402
THESIS_BEST = -29.5     # Table 5.2, iLQR on a hand-tuned MLP (the thesis's best half-cheetah controller)
THESIS_MLP_RMSE = 5.05  # Table 5.1
#: the MLP structure fixed in --smoke/--quick (the thesis: AutoMPC picked >= 2 layers, one > 150 wide,
#: tanh or SeLU); the full mode keeps it fixed too unless --free-structure
MLP_FIXED = {"mlp:numhiddenlayers": 2, "mlp:hiddensize1": 200, "mlp:hiddensize2": 200,
             "mlp:activation": "tanh", "mlp:controlaffine": "no"}
MODES = {"smoke": dict(trajectories=20, iters=2, seeds=[0]),
         "quick": dict(trajectories=200, iters=10, seeds=[0]),
         "full": dict(trajectories=1000, iters=100, seeds=[0, 1, 2])}


START_NOISE = 0.01   # U(-noise, noise) on every dim but root x: the perturbed starts of tuning and evaluation


def perturbed_starts(x0, count: int, noise: float, rng) -> np.ndarray:
    """``x0`` and ``count - 1`` copies of it perturbed by U(-noise, noise) on every dim but root x (kept)."""
    x0 = np.asarray(x0, dtype=float)
    xs = [x0]
    for _ in range(count - 1):
        x = x0 + rng.uniform(-noise, noise, x0.shape)
        x[0] = x0[0]
        xs.append(x)
    return np.stack(xs)


def starts_task_file(out: str, seed: int, starts: int) -> str:
    """A task file for ``jmpc tune --task``: the benchmark's task with ``starts`` initial states (its own
    and ``starts - 1`` perturbed ones, drawn from ``seed``'s stream 2000 + seed, apart from the evaluation's
    perturbed starts), so every trial is scored from all of them and the aggregate sees a fragile gait."""
    from jmpc.benchmarks import get
    from jmpc.tasks import task_to_dict

    task = get("halfcheetah").task
    d = task_to_dict(task)
    d["init_states"] = perturbed_starts(task.init_states[0], starts, START_NOISE,
                                        np.random.default_rng(2000 + seed)).tolist()
    d["name"] = f"{task.name}-{starts}-starts"
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "task_starts.json")
    with open(path, "w") as fh:
        json.dump(d, fh)
    return path


def tune_one(out: str, seed: int, iters: int, trajectories: int, fixed: dict, timeout: float | None,
             ensemble: int, aggregate: str = "median", starts: int = 1) -> dict:
    """One ``jmpc tune --benchmark halfcheetah`` run in a subprocess (resumes a run in ``out``); with
    ``starts`` > 1 every trial is scored from that many initial states (:func:`starts_task_file`)."""
    cmd = [sys.executable, "-m", "jmpc", "tune", "--benchmark", "halfcheetah", "--model", "mlp",
           "--optimizer", "ilqr", "--iters", str(iters), "--trajectories", str(trajectories), "--seed", str(seed),
           "--ensemble", str(ensemble), "--aggregate", aggregate, "--out", out, "--json",
           "--true-scores", "all"]   # every trial's true J: the plot and the oracle column
    cmd += [a for k, v in fixed.items() for a in ("--fix", f"{k}={v}")]
    cmd += ["--trial-timeout", str(timeout)] if timeout else []
    cmd += ["--task", starts_task_file(out, seed, starts)] if starts > 1 else []
    cmd += ["--resume"] if os.path.exists(os.path.join(out, "history.jsonl")) else []
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONHASHSEED="0"))
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        print(r.stderr[-3000:], file=sys.stderr)
        raise SystemExit(f"jmpc tune failed (exit {r.returncode}): {' '.join(cmd)}")
    res = json.loads(r.stdout.strip().splitlines()[-1])
    hist = [json.loads(line) for line in open(os.path.join(out, "history.jsonl"))]
    res["programs_compiled"] = int(sum(h.get("compiles", 0) for h in hist))   # the whole run's, across resumes
    res["programs_loaded"] = int(sum(h.get("loaded", 0) for h in hist))       # from the persistent compile cache
    ok = [h for h in hist if h["status"] == "success" and h.get("true_score") is not None]
    best_true = min(ok, key=lambda h: h["true_score"]) if ok else None
    cov = band_coverage(hist)
    return {"band": {"iteration": [int(i) for i in cov["iteration"]],
                     "p20": [_num(v) for v in cov["band"][:, 0]], "p80": [_num(v) for v in cov["band"][:, 1]],
                     "score": [_num(v) for v in cov["score"]], "true": [_num(v) for v in cov["true_score"]],
                     "iterations": cov["iterations"], "inside": cov["inside_iterations"], "fraction": cov["fraction"]},
            "seed": seed, "starts": starts, "true_score": res["true_score"], "surrogate_score": res["surrogate_score"],
            "iterations": res["iterations"], "wall_s": wall,
            "trial_seconds": sum(h.get("seconds") or 0.0 for h in hist), "programs_compiled": res["programs_compiled"],
            "programs_loaded": res["programs_loaded"],
            "failed": sum(h["status"] != "success" for h in hist), "best_config": res["best_config"],
            "oracle_true": best_true["true_score"] if best_true else None,
            "oracle_index": best_true["index"] if best_true else None,
            "trials": [{"index": h["index"], "status": h["status"], "surrogate": h.get("score"),
                        "true": h.get("true_score"), "seconds": h.get("seconds")} for h in hist]}


def c_mujoco_score(run_dir: str, starts: int = 10, noise: float = START_NOISE, seed: int = 0) -> dict:
    """The saved controller (``jmpc.load_controller``: the deployed, unpadded build) in a NumPy loop
    against C MuJoCo in float64 (gymnasium's engine) instead of the float32 MJX plant: J from the
    task's initial state and from ``starts`` initial states perturbed by U(-noise, noise) (root x
    kept at 0), and the MJX closed loop of the same build from the task's initial state. The
    half-cheetah's closed loop is chaotic (contacts), so one rollout's J moves with rounding: the
    perturbed starts say by how much."""
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    from jmpc.benchmarks import get
    from jmpc.benchmarks.halfcheetah import c_step, mj_model
    from jmpc.sim import closed_loop
    from jmpc.tune import load_controller

    bm = get("halfcheetah")
    c = load_controller(run_dir, 0)
    m, d = mj_model(), mujoco.MjData(mj_model())

    def rollout(x):
        xs, us, state = [x], [], c.init(x.astype(np.float32))
        for _ in range(bm.task.steps):
            u, state = c.step(state, x.astype(np.float32))
            x = c_step(m, d, x, np.asarray(u, dtype=float))
            xs.append(x)
            us.append(np.asarray(u, dtype=float))
        return float(bm.task.score(jnp.asarray(np.array(xs)), jnp.asarray(np.array(us)))), float(xs[-1][0] - xs[0][0])

    x0 = np.asarray(bm.task.init_states[0], dtype=float)
    J_c, dist = rollout(x0)
    perturbed = [rollout(x)[0] for x in perturbed_starts(x0, starts + 1, noise, np.random.default_rng(seed))[1:]]
    ro = closed_loop(bm.plant.step, bm.plant.params, c.controller, c.params, jnp.asarray(x0, jnp.float32),
                     bm.task.steps, jax.random.key(0))
    return {"J_c_mujoco": J_c, "distance_c_mujoco": dist, "J_mjx_deployed": float(bm.task.score(ro.xs, ro.us)),
            "J_c_perturbed": perturbed, "perturb_noise": noise}


def plot(runs: list, path: str) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(runs), figsize=(5 * len(runs), 3.6), squeeze=False)
    for ax, run in zip(axes[0], runs):
        t = [tr for tr in run["trials"] if tr["status"] == "success"]
        idx = [tr["index"] for tr in t]
        ax.plot(idx, [tr["surrogate"] for tr in t], "o", ms=4, label="surrogate score")
        ax.plot(idx, [tr["true"] for tr in t], "x", ms=5, label="true score (MJX)")
        ax.axhline(THESIS_BEST, color="k", ls="--", lw=0.8, label=f"thesis best ({THESIS_BEST})")
        ax.axhline(200, color="0.6", ls=":", lw=0.8, label="standing still (200)")
        ax.set_xlabel("trial")
        ax.set_ylabel("J = 200 - reward")
        ax.set_title(f"seed {run['seed']}: incumbent true J = {run['true_score']:.1f}")
        inc, best = [], None   # the incumbent (lowest surrogate score so far) and its true score
        for tr in t:
            best = tr if best is None or tr["surrogate"] < best["surrogate"] else best
            inc.append(best["true"])
        ax.plot(idx, inc, drawstyle="steps-post", color="C3", lw=1.2, label="incumbent's true score")
        vals = [v for tr in t for v in (tr["true"], tr["surrogate"]) if v is not None]
        ax.set_ylim(min(THESIS_BEST, *vals) - 20, max(vals) + 20)
        ax.legend(fontsize=7)
    return save_figure(fig, path)


def plot_bands(runs: list, aggregate: str, path: str) -> str:
    """Thesis Fig. 6.1 per seed: the incumbent's surrogate aggregate, its ensemble's 20-80 % band and
    its true score per iteration."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(runs), figsize=(5 * len(runs), 3.6), squeeze=False)
    for ax, run in zip(axes[0], runs):
        b = run["band"]
        f = lambda key: np.array([np.nan if v is None else v for v in b[key]], float)   # noqa: E731
        it = np.array(b["iteration"])
        ax.step(it, f("score"), where="post", label=f"incumbent surrogate {aggregate}")
        ax.fill_between(it, f("p20"), f("p80"), step="post", alpha=0.25, label="surrogate 20-80 percentile")
        ax.step(it, f("true"), where="post", label="incumbent true score (MJX)")
        ax.axhline(THESIS_BEST, color="k", ls="--", lw=0.8, label=f"thesis best ({THESIS_BEST})")
        ax.set_xlabel("tuning iteration")
        ax.set_ylabel("J = 200 - reward")
        frac = "-" if b["fraction"] is None else f"{b['fraction']:.0%}"
        ax.set_title(f"seed {run['seed']}: true score inside the band {b['inside']}/{b['iterations']} ({frac})")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    return save_figure(fig, path)


def fig61_lines(summary: dict) -> list:
    """The Fig. 6.1 section: per seed, the iterations whose incumbent's true score lies inside its
    surrogate band, against the thesis's "consistently within the range of estimates" (read as
    >= 80 % of the iterations, as ``benchmarks/ensemble_tasks.py`` reads it on the cart-pole)."""
    L = [f"## Fig. 6.1: surrogate ensemble of {summary['ensemble']}, aggregate {summary.get('aggregate', 'median')}", "",
         "| seed | true score inside the surrogate 20-80 % band | thesis | verdict | incumbent true J: first -> last iteration |",
         "|---|---|---|---|---|"]
    for r in summary["runs"]:
        b = r["band"]
        true = [v for v in b["true"] if v is not None]
        frac = "-" if b["fraction"] is None else f"{b['fraction']:.0%}"
        met = "met" if b["fraction"] is not None and b["fraction"] >= 0.8 else "not met"
        L.append(f"| {r['seed']} | {b['inside']} of {b['iterations']} iterations ({frac}) | \"consistently falls "
                 f"within the range of estimates\" | {met} (>= 80 %) | "
                 + (f"{true[0]:.1f} -> {true[-1]:.1f}" if true else "-") + " |")
    return L + ["", "![Fig. 6.1](halfcheetah_fig61.png)", ""]


def write_doc(summary: dict, path: str, png: str, command: str) -> None:
    runs = summary["runs"]
    trues = [r["true_score"] for r in runs]
    med = float(np.median(trues))
    met = "met" if min(trues) <= THESIS_BEST else "not met"
    lines = ["# Half-cheetah end to end (thesis 5.4-5.5)", "",
             "MuJoCo half-cheetah through MJX as the true plant (`jmpc.benchmarks.get(\"halfcheetah\")`: state 18, "
             "control 6, dt 0.05, 200 steps, J = 200 - Gym reward; lower is better, 200 = standing still). "
             "Random-action data (C MuJoCo, the same physics), an MLP SysID model, iLQR on the thesis's custom "
             "objective `cheetah` (tuned weights on the vertical position, forward velocity and front thigh, shin "
             "and foot angles, plus a tuned target velocity), tuned end to end by SMAC on an MLP surrogate fitted "
             "to the held-out half of the data. One seed = one `jmpc tune --benchmark halfcheetah` run (data, "
             "weights and SMAC seed follow it).", "",
             f"Command: `{command}`  ",
             f"Machine: {summary['machine']}  ",
             f"Settings: {summary['trajectories']} trajectories x 200 steps, {summary['iters']} trials a seed, "
             f"surrogate ensemble {summary['ensemble']} (aggregate {summary.get('aggregate', 'median')}"
             + (f" over members x {summary['starts']} initial states: the task's and {summary['starts'] - 1} perturbed "
                f"by U(-{START_NOISE:g}, {START_NOISE:g}), so the true J columns as tuned are that aggregate too"
                if summary.get("starts", 1) > 1 else "") + "), MLP structure "
             + ("free" if summary["free_structure"] else ", ".join(f"`{k}={v}`" for k, v in MLP_FIXED.items()))
             + f". Data: {summary['trajectories']} trajectories (the thesis: 1000). This call's wall time "
             f"{summary['wall_s'] / 60:.1f} min (a resumed run's earlier calls are not in it; the trial seconds are "
             "the run's own, summed over its trials).", "",
             "| seed | incumbent true J (MJX, as tuned) | deployed build, MJX | deployed build, C MuJoCo | C MuJoCo, perturbed starts: median [min, max] | distance run (m, C MuJoCo) | its surrogate J | best true J of any trial (not selectable) | trials | failed | programs compiled / loaded from the cache | trial seconds (sum) | wall of this call (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        oracle = "-" if r["oracle_true"] is None else f"{r['oracle_true']:.1f} (trial {r['oracle_index']})"
        pert = r["J_c_perturbed"]
        lines.append(f"| {r['seed']} | {r['true_score']:.1f} | {r['J_mjx_deployed']:.1f} | {r['J_c_mujoco']:.1f} "
                     f"| {float(np.median(pert)):.1f} [{min(pert):.1f}, {max(pert):.1f}] | {r['distance_c_mujoco']:.1f} "
                     f"| {r['surrogate_score']:.1f} | {oracle} | {r['iterations']} "
                     f"| {r['failed']} | {r['programs_compiled']} / {r.get('programs_loaded', 0)} | {r['trial_seconds']:.0f} "
                     f"| {r['wall_s']:.0f} |")
    lines += ["", "| | jmpc | thesis | verdict |", "|---|---|---|---|",
              f"| best tuned controller, true J | {min(trues):.1f} | {THESIS_BEST} (Table 5.2, iLQR) | {met} |",
              f"| median over {len(trues)} seed(s), true J | {med:.1f} | - | - |", "",
              f"![tuning trials]({os.path.basename(png)})", "",
              "The 'best true J of any trial' column reads the true plant, which the tuner never sees; it says how "
              "far the surrogate's choice is from the best controller the run produced. The 'deployed build' columns "
              "run the saved controller (`jmpc.load_controller`: its horizon unpadded, so its plans equal the tuned "
              "ones up to float32 rounding) on MJX and, in a NumPy loop, on C MuJoCo in float64 "
              "(`jmpc.benchmarks.halfcheetah.c_step`, gymnasium's engine): a check that the score is not an "
              "artefact of MJX. The half-cheetah's closed loop is chaotic (contacts), so a single rollout's J "
              "moves with rounding; the perturbed starts (10 initial states, U(-0.01, 0.01) on every dim but "
              "root x) show how far.", ""]
    if summary["ensemble"] > 1:
        lines += fig61_lines(summary)
    lines += summary.get("notes", [])
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--smoke", action="store_true", help="a test's budget (minutes on a CPU)")
    g.add_argument("--quick", action="store_true", help="CPU minutes: 200 trajectories, 10 trials, 1 seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--iters", type=int, default=None)
    ap.add_argument("--trajectories", type=int, default=None)
    ap.add_argument("--ensemble", type=int, default=1, help="surrogate ensemble size")
    ap.add_argument("--aggregate", default="median", help="the ensemble's aggregate (thesis Fig. 6.1: p80)")
    ap.add_argument("--free-structure", action="store_true", help="tune the MLP's sizes and activation too")
    ap.add_argument("--starts", type=int, default=1, metavar="K",
                    help="score every trial from K initial states: the task's and K-1 perturbed by U(-0.01, 0.01) "
                         "(a gait that only works from one start then scores badly); default 1, the thesis's")
    ap.add_argument("--trial-timeout", type=float, default=600.0)
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "halfcheetah"))
    ap.add_argument("--doc", action="store_true", help="write docs/results/halfcheetah.md and its PNG")
    ap.add_argument("--note", action="append", default=[], help="a line on the run's conditions for the doc")
    ap.add_argument("--render", metavar="DIR", default=None,
                    help="run nothing: re-write DIR/halfcheetah.md and its plots from DIR/summary.json with this code")
    args = ap.parse_args(argv)
    if args.render:
        return render(args.render)
    if args.starts < 1:
        ap.error(f"--starts must be at least 1, got {args.starts}")
    mode = "smoke" if args.smoke else ("quick" if args.quick else "full")
    cfg = mode_config(args, MODES, mode, ("seeds", "iters", "trajectories"))
    fixed = {} if args.free_structure else dict(MLP_FIXED)

    command = ("python benchmarks/halfcheetah.py " + " ".join(
        a for a in (argv if argv is not None else sys.argv[1:]) if a not in args.note)).strip()
    t0 = time.perf_counter()
    runs = []
    for seed in cfg["seeds"]:
        row = tune_one(os.path.join(args.out, f"seed{seed}"), seed, cfg["iters"], cfg["trajectories"], fixed,
                       args.trial_timeout, args.ensemble, args.aggregate, args.starts)
        row.update(c_mujoco_score(os.path.join(args.out, f"seed{seed}")))
        runs.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "trials"}), flush=True)
    summary = {"mode": mode, **cfg, "ensemble": args.ensemble, "aggregate": args.aggregate, "starts": args.starts,
               "free_structure": args.free_structure,
               "wall_s": time.perf_counter() - t0, "runs": runs, "notes": args.note,
               "machine": machine(), "command": command}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    png = os.path.join(args.out, "halfcheetah_tuning.png")
    doc = os.path.join(args.out, "halfcheetah.md")
    if args.doc:
        png = os.path.join(ROOT, "docs", "results", "halfcheetah_tuning.png")
        doc = os.path.join(ROOT, "docs", "results", "halfcheetah.md")
    write_pages(summary, doc, png)
    print("wrote", doc, png)
    return 0


def write_pages(summary: dict, doc: str, png: str) -> None:
    """The run's plots and page (``write_doc``) from its summary."""
    plot(summary["runs"], png)
    if summary["ensemble"] > 1:   # thesis Fig. 6.1: the incumbent's surrogate band and true score per iteration
        plot_bands(summary["runs"], summary["aggregate"], os.path.join(os.path.dirname(png), "halfcheetah_fig61.png"))
    write_doc(summary, doc, png, summary["command"])


def render(folder: str) -> int:
    """Re-write ``folder``'s page and plots from its ``summary.json`` (a finished run's; nothing runs).
    A summary from before the command was recorded takes it from the page's ``Command:`` line."""
    path = os.path.join(folder, "summary.json")
    try:
        with open(path) as fh:
            summary = json.load(fh)
    except (OSError, ValueError) as e:
        raise SystemExit(f"halfcheetah.py --render: cannot read {path}: {e}")
    if not isinstance(summary, dict) or "runs" not in summary:
        raise SystemExit(f"halfcheetah.py --render: {path} is not a run summary (no \"runs\"): written by an older script")
    doc = os.path.join(folder, "halfcheetah.md")
    if "command" not in summary:
        line = None
        if os.path.exists(doc):
            with open(doc) as fh:
                line = next((ln for ln in fh if ln.startswith("Command: `")), None)
        if line is None:
            raise SystemExit(f"halfcheetah.py --render: {path} records no command and {doc} has no Command: line")
        summary["command"] = line.split("`")[1]
    summary.setdefault("aggregate", "median")
    write_pages(summary, doc, os.path.join(folder, "halfcheetah_tuning.png"))
    print("wrote", doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
