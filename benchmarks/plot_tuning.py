"""Plot the incumbent curves of benchmarks/tuning.py runs: one panel per benchmark summary.

    python benchmarks/plot_tuning.py OUT/cartpole/summary.json OUT/pendulum/summary.json -o curves.png

Solid: the incumbent's true score per trial (one line per seed); dotted: its surrogate score;
dashed: the benchmark's target (thesis best).
"""
from __future__ import annotations

import argparse
import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("summaries", nargs="+")
    ap.add_argument("-o", "--out", required=True)
    ap.add_argument("--title", default="")
    args = ap.parse_args(argv)
    fig, axes = plt.subplots(1, len(args.summaries), figsize=(5.5 * len(args.summaries), 4), squeeze=False)
    for ax, path in zip(axes[0], args.summaries):
        with open(path) as fh:
            summ = json.load(fh)
        for i, run in enumerate(summ["runs"]):
            c = f"C{i}"
            ax.plot(range(1, len(run["curve_true"]) + 1), run["curve_true"], color=c, label=f"seed {run['seed']}")
            ax.plot(range(1, len(run["curve_surrogate"]) + 1), run["curve_surrogate"], color=c, ls=":")
        if summ.get("target") is not None:
            ax.axhline(summ["target"], color="k", ls="--", lw=1, label=f"target {summ['target']:g}")
        ax.set_yscale("log")
        ax.set_xlabel("trial")
        ax.set_ylabel("incumbent J (solid: plant, dotted: surrogate)")
        ax.set_title(f"{summ['benchmark']}: median true {summ.get('median_true_score')}")
        ax.legend(fontsize=8)
    if args.title:
        fig.suptitle(args.title)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
