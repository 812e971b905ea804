"""How far Fig. 6.2's yardstick moves between seeds: single-task baselines against each other.

Fig. 6.2's target asks the multi-task controller to score within 2 of the single-task run's true J
on every goal (``multi - single <= 2``). Each single-task J is itself one tuning run. This script
reads Fig. 6.2 reports (``ensemble_tasks.json`` of ``benchmarks/ensemble_tasks.py``) and asks the
same question of the single-task runs: is seed A's single-task controller within 2 of seed B's,
goal by goal? A baseline that fails its own criterion against another seed of itself sets the
noise floor that any multi-task controller is measured against.

Usage::

    python benchmarks/fig62_noise.py docs/results/ensemble_tasks_horizon_portfolio/ensemble_tasks.json \\
        docs/results/ensemble_tasks_horizon_portfolio_s1/ensemble_tasks.json \\
        --multi docs/results/fig62_aggregates/median_worst_s0/ensemble_tasks.json ... \\
        --out docs/results/fig62_aggregates/noise.md
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import sys

WITHIN = 2.0


def _load(path: str) -> dict:
    with open(path) as fh:
        rep = json.load(fh)
    if "fig62" not in rep:
        sys.exit(f"fig62_noise.py: {path} holds no Fig. 6.2 report")
    return rep


def _per_goal(rep: dict, key: str) -> dict:
    return {float(p["goal_x"]): p[key] for p in rep["fig62"]["per_goal"]}


def within(a: dict, b: dict) -> list:
    """Per goal of ``a``: is ``a``'s J at most ``b``'s + 2 (Fig. 6.2's one-sided criterion)?"""
    return [a[g] is not None and b.get(g) is not None and a[g] - b[g] <= WITHIN for g in sorted(a)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("singles", nargs="+", help="Fig. 6.2 reports whose single-task runs are compared (one per seed)")
    ap.add_argument("--multi", nargs="*", default=[], help="Fig. 6.2 reports whose multi-task controllers are listed too")
    ap.add_argument("--out", default=None, help="write a Markdown page here (default: print it)")
    args = ap.parse_args(argv)

    reps = {p: _load(p) for p in args.singles}
    seeds = {p: r["seed"] for p, r in reps.items()}
    singles = {p: _per_goal(r, "single_true") for p, r in reps.items()}
    goals = sorted(next(iter(singles.values())))
    if any(sorted(s) != goals for s in singles.values()):
        sys.exit("fig62_noise.py: the reports do not share their goals")
    L = ["# Fig. 6.2's yardstick between seeds: single-task runs against each other", "",
         "Command: `python benchmarks/fig62_noise.py " + " ".join(sys.argv[1:] if argv is None else argv) + "`", "",
         "Each single-task J is one 100-trial tuning run's final controller on the true plant (the reports' "
         "`per_goal[].single_true`). Fig. 6.2's criterion is one-sided: a controller meets it on a goal when its J "
         f"is at most the single-task J + {WITHIN:g}.", "",
         "| goal x | " + " | ".join(f"single-task, seed {seeds[p]}" for p in args.singles) + " | spread |",
         "|---|" + "---|" * (len(args.singles) + 1)]
    for g in goals:
        vals = [singles[p][g] for p in args.singles]
        L.append(f"| {g:g} | " + " | ".join(f"{v:g}" for v in vals) + f" | {max(vals) - min(vals):g} |")
    L += ["", "| controller | against the single-task runs of | goals within 2 |", "|---|---|---|"]
    for a, b in itertools.permutations(args.singles, 2):
        w = within(singles[a], singles[b])
        L.append(f"| single-task, seed {seeds[a]} (each goal's own tune) | seed {seeds[b]} | {sum(w)} of {len(w)} |")
    for p in args.multi:
        r = _load(p)
        m = _per_goal(r, "multitask_true")
        for b in args.singles:
            w = within(m, singles[b])
            own = " (its own baselines)" if seeds[b] == r["seed"] else ""
            L.append(f"| multi-task `{r['fig62']['aggregate']}`, seed {r['seed']} (`{os.path.relpath(os.path.dirname(p))}`) "
                     f"| seed {seeds[b]}{own} | {sum(w)} of {len(w)} |")
    L += ["", "A row of single-task runs is each goal's specialist held to another seed's specialists: where it "
          "misses on some goals, the criterion is inside the tuning's own seed-to-seed spread there.", ""]
    text = "\n".join(L)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)
        print("wrote", args.out)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
