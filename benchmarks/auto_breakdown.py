"""Where an auto-mode tuning run's wall time went, from its trial history (issue 11).

For each ``history.jsonl`` (``benchmarks/tuning.py --auto`` writes ``OUT/auto/<benchmark>/seed<k>/``;
session histories are kept in ``docs/results/tuning_s*/``) prints one Markdown row: the incumbent
(trial, classes, whether it came from the portfolio's first ``--portfolio`` trials or from SMAC),
its surrogate and true score, timeouts and the seconds they cost, programs compiled + loaded from
the compilation cache against the class pairs tried, and the seconds of the trials that compiled,
of those that only loaded, and the median trial of a fitted MLP + iLQR that did neither.
``--by-optimizer`` adds a second table: per history, the seconds of the trials that neither
compiled nor loaded (warm trials), summed by optimizer class, with their counts, and the warm
trials' total against the run's trial seconds. ``--by-phase`` adds a third: the first phase's
incumbent against the run's after the focus phase (auto mode's last trials on the incumbent's
structure), the focus trials that swung up (J below ``--solved``) of those with a true score (every
trial with ``--true-scores all``, new incumbents by default), and each phase's trial seconds. A
trial that compiled the true plant's own program (``true_compiles``) counts as compiling.

    .venv/bin/python benchmarks/auto_breakdown.py docs/results/tuning_s10/auto_*_seed*.jsonl
"""
from __future__ import annotations

import argparse
import json
import statistics


def row(path: str, portfolio: int) -> str:
    with open(path) as fh:
        rows = [json.loads(line) for line in fh]
    ok = [r for r in rows if r["status"] == "success"]
    inc = min(ok, key=lambda r: (r["cost"], r["index"]))
    c = inc["config"]
    timeouts = [r for r in rows if r["status"] == "timeout"]
    pairs = {(r["config"]["model"], r["config"]["optimizer"]) for r in rows}
    compiling = sum(r["seconds"] for r in rows if r.get("compiles") or r.get("true_compiles"))
    loading = sum(r["seconds"] for r in rows if r.get("loaded") and not r.get("compiles"))
    mlp = [r["seconds"] for r in rows if r["status"] == "success" and r["config"]["model"] == "mlp"
           and r["config"]["optimizer"] == "ilqr" and not r.get("compiles") and not r.get("true_compiles")
           and not r.get("loaded")]
    origin = "refinement" if inc.get("origin") == "refine" else "portfolio" if inc["index"] < portfolio else "SMAC"
    mlp_cell = f"{statistics.median(mlp):.1f} s ({len(mlp)})" if mlp else "-"
    return (f"| {path} | {inc['index']}, {c['model']} + {c['objective']} + {c['optimizer']} ({origin}) | {inc['score']} "
            f"| **{inc['true_score']:g}** | {len(timeouts)} ({sum(r['seconds'] for r in timeouts):.0f} s) "
            f"| {sum(r.get('compiles', 0) for r in rows)} + {sum(r.get('loaded', 0) for r in rows)} loaded / {len(pairs)} "
            f"| {compiling:.0f} s | {loading:.0f} s | {mlp_cell} |")


OPTIMIZERS = ("ilqr", "mppi", "dt", "qp", "lqr")


def warm_by_optimizer(path: str) -> str:
    """Seconds of the warm trials (no compile, no load) summed per optimizer class (count)."""
    with open(path) as fh:
        rows = [json.loads(line) for line in fh]
    warm = [r for r in rows if not r.get("compiles") and not r.get("true_compiles") and not r.get("loaded")]
    cells = []
    for o in OPTIMIZERS:
        mine = [r["seconds"] for r in warm if r["config"]["optimizer"] == o]
        cells.append(f"{sum(mine):.0f} s ({len(mine)})")
    return (f"| {path} | " + " | ".join(cells) + f" | {sum(r['seconds'] for r in warm):.0f} s "
            f"| {sum(r['seconds'] for r in rows):.0f} s |")


def by_phase(path: str, solved: float) -> str:
    """First-phase incumbent vs final incumbent (after the ``focus`` phase) of one history."""
    with open(path) as fh:
        rows = [json.loads(line) for line in fh]
    best = lambda rs: min((r for r in rs if r["status"] == "success"), key=lambda r: (r["cost"], r["index"]),  # noqa: E731
                          default=None)
    first = [r for r in rows if r.get("phase") != "focus"]
    focus = [r for r in rows if r.get("phase") == "focus"]
    b1, b = best(first), best(rows)
    c = b1["config"]
    return (f"| {path} | {c['model']} + {c['optimizer']}, trial {b1['index']} | {b1['true_score']:g} | {len(focus)} "
            f"| {sum(r['status'] == 'success' and r.get('true_score') is not None and r['true_score'] < solved for r in focus)}"
            f" of {sum(r.get('true_score') is not None for r in focus)} "
            f"| {b['index']} ({b.get('phase', '-')}) | **{b['true_score']:g}** "
            f"| {sum(r['seconds'] for r in first):.0f} s | {sum(r['seconds'] for r in focus):.0f} s |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("histories", nargs="+")
    ap.add_argument("--portfolio", type=int, default=8, help="initial trials that are portfolio entries")
    ap.add_argument("--by-optimizer", action="store_true", help="also the warm trials' seconds per optimizer class")
    ap.add_argument("--by-phase", action="store_true", help="also the first phase's incumbent against the final one")
    ap.add_argument("--solved", type=float, default=60.0, help="--by-phase: a true score below this swung up")
    args = ap.parse_args()
    print("| history | incumbent (trial, classes, origin) | surrogate | true | timeouts (s lost) "
          "| compiled + loaded / class pairs | compiling trials | loading trials | median MLP + iLQR trial (n) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for p in args.histories:
        print(row(p, args.portfolio))
    if args.by_optimizer:
        print("\n| history | " + " | ".join(f"warm {o} (n)" for o in OPTIMIZERS) + " | warm trials | all trials |")
        print("|---|" + "---|" * (len(OPTIMIZERS) + 2))
        for p in args.histories:
            print(warm_by_optimizer(p))
    if args.by_phase:
        print("\n| history | first-phase incumbent | its true | focus trials | of them J < solved, of those scored on the plant | final incumbent "
              "(phase) | final true | first-phase trial seconds | focus trial seconds |")
        print("|---|---|---|---|---|---|---|---|---|")
        for p in args.histories:
            print(by_phase(p, args.solved))


if __name__ == "__main__":
    main()
