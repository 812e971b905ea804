"""What running the focus phase at the incumbent's own sizes buys (issue 11; ``SearchSpace.unpad_focus``).

Auto mode pads every size to a declared maximum so that one program serves a class pair: the
first phase's iLQR plans over ``horizon_max`` = 40 steps whatever its ``horizon``, and its MLP is a
3 x 64 network with masked units and every activation computed. The focus phase fixes the
structure, so it now runs each trial at its own sizes
(``jmpc.tune._pipeline.fixed_structure_config``): the objective's and optimizer's maxima dropped,
as a deployed controller does, and the MLP replaced by the unpadded network that trains to the
same weights (``init_width``), at the cost of one more compile.

Protocol: each committed 100-trial auto-mode history (docs/results/tuning_s14/, cart-pole and
pendulum seeds 5-9) is cut after its 20-trial first phase and resumed twice with
``benchmarks/tuning.py`` and the flags of that run: once with ``--padded-focus`` (the old focus
phase, the first phase's padded program) and once without. Each resume is a cold process (its own
worker pool, no compilation cache), run one after the other on the same core. The first phase is
replayed from the record, not evaluated, so the two arms differ only in their 80 focus trials;
since the plans are the padded ones, SMAC should ask the same configurations in both and get the
same scores to rounding, which the table checks.

    python benchmarks/focus_unpad.py --json docs/results/focus_unpad.json      # all ten, ~2 h of a core
    python benchmarks/focus_unpad.py --histories docs/results/tuning_s14/cartpole_seed6.jsonl  # one run pair
    python benchmarks/focus_unpad.py --render docs/results/focus_unpad_*.json  # the table of saved runs

Prints a Markdown table; ``--json`` keeps every arm's figures.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import re
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FLAGS = ["--iters", "100", "--trajectories", "500", "--affine", "--ensemble", "4", "--aggregate", "median", "--auto",
         "--backend", "process", "--trial-timeout", "120", "--focus", "0.8"]   # tuning.md, session 14


def run_arm(history: str, padded: bool, tmp: str) -> dict:
    bench, seed = re.match(r"(\w+)_seed(\d+)\.jsonl$", os.path.basename(history)).groups()
    records = [json.loads(line) for line in open(history)]
    first = [r for r in records if r["phase"] != "focus"]
    out = os.path.join(tmp, "padded" if padded else "unpadded")
    run_dir = os.path.join(out, "auto", bench, f"seed{seed}")
    os.makedirs(run_dir)
    with open(os.path.join(run_dir, "history.jsonl"), "w") as fh:
        fh.writelines(json.dumps(r) + "\n" for r in first)
    cmd = [sys.executable, os.path.join(ROOT, "benchmarks", "tuning.py"), "--benchmark", bench, "--seeds", seed, *FLAGS,
           "--out", out] + (["--padded-focus"] if padded else [])
    env = dict(os.environ, PYTHONHASHSEED="0", JMPC_COMPILE_CACHE="0")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        sys.stderr.write(r.stderr[-3000:])
        raise SystemExit(f"tuning.py failed (exit {r.returncode}): {' '.join(cmd)}")
    hist = [json.loads(line) for line in open(os.path.join(run_dir, "history.jsonl"))]
    focus = [h for h in hist if h["phase"] == "focus"]
    summary = json.load(open(os.path.join(out, "auto", bench, "summary.json")))["runs"][0]
    return {"history": os.path.relpath(history, ROOT), "arm": "padded" if padded else "unpadded", "wall_s": wall,
            "focus_seconds": sum(h["seconds"] for h in focus),
            "first_focus_trial_s": focus[0]["seconds"] if focus else None,
            "median_focus_trial_s": sorted(h["seconds"] for h in focus)[len(focus) // 2] if focus else None,
            "focus_compiles": sum(h.get("compiles", 0) for h in focus), "true_score": summary["true_score"],
            "surrogate_score": summary["surrogate_score"], "pair": f'{focus[0]["config"]["model"]} + '
                                                                   f'{focus[0]["config"]["optimizer"]}' if focus else "",
            "configs": [h["config"] for h in focus], "costs": [h["cost"] for h in focus],
            "recorded_focus_seconds": sum(r["seconds"] for r in records if r["phase"] == "focus")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--histories", nargs="+", default=sorted(glob.glob(os.path.join(ROOT, "docs", "results",
                                                                                   "tuning_s14", "*_seed*.jsonl"))))
    ap.add_argument("--json", default=None, help="write every arm's figures here")
    ap.add_argument("--render", nargs="+", default=None, metavar="JSON", help="only print the table of saved runs")
    args = ap.parse_args()
    if args.render:
        table([a for path in args.render for a in json.load(open(path))["arms"]])
        return
    rows = []
    for h in args.histories:
        with tempfile.TemporaryDirectory() as tmp:
            pair = [run_arm(h, padded, tmp) for padded in (True, False)]
        same = pair[0]["configs"] == pair[1]["configs"]
        dev = max((abs(a - b) for a, b in zip(pair[0]["costs"], pair[1]["costs"])), default=0.0) if same else None
        for p in pair:
            p.update(same_configs=same, max_cost_difference=dev)
        rows += pair
        print(json.dumps({k: v for k, v in pair[1].items() if k not in ("configs", "costs")}), flush=True)
        if args.json:
            with open(args.json, "w") as fh:
                json.dump({"command": " ".join(["python", *sys.argv]), "flags": FLAGS, "arms": rows}, fh, indent=1)
    table(rows)


def table(rows: list) -> None:
    """The Markdown table of arm pairs (padded, unpadded). "saved in a run": the focus seconds the
    unpadded phase saves in a whole run, where the padded program was compiled in the first phase:
    the padded arm's focus seconds less its first trial's excess over its median, less the
    unpadded arm's (which pays its compile)."""
    print("| history | pair | focus s padded / unpadded (session 14) | ratio | median focus trial s | "
          "same 80 configurations | max cost difference | true padded / unpadded | saved in a run |")
    print("|---|---|---|---|---|---|---|---|---|")
    for a, b in zip(rows[::2], rows[1::2]):
        dev = "-" if a["max_cost_difference"] is None else f'{a["max_cost_difference"]:.1e}'
        saved = a["focus_seconds"] - (a["first_focus_trial_s"] - a["median_focus_trial_s"]) - b["focus_seconds"]
        print(f'| {a["history"]} | {a["pair"]} | {a["focus_seconds"]:.0f} / {b["focus_seconds"]:.0f} '
              f'({a["recorded_focus_seconds"]:.0f}) | {b["focus_seconds"] / a["focus_seconds"]:.2f} | '
              f'{a["median_focus_trial_s"]:.2f} / {b["median_focus_trial_s"]:.2f} | '
              f'{"yes" if a["same_configs"] else "no"} | {dev} | '
              f'{a["true_score"]:.0f} / {b["true_score"]:.0f} | {saved:.0f} s |')


if __name__ == "__main__":
    main()
