"""Where the half-cheetah surrogate's choice fails: surrogate score against true score, every trial.

Each half-cheetah tuning run (``benchmarks/halfcheetah.py``, ``--true-scores all``) records, per
trial, the score SMAC sees (the MLP surrogate's J) and the true plant's J of the same controller,
which the tuner never sees. This script reads those histories (nothing is re-run) and asks how
well the surrogate ranks controllers overall (Spearman's rank correlation per run) and in its tail:
the trials it scores lowest are the ones SMAC keeps, so the true J of those trials decides the run.

    python benchmarks/halfcheetah_surrogate.py                # the Fig. 5.3 runs (benchmarks/offline_rl.py's list)
    python benchmarks/halfcheetah_surrogate.py H1.jsonl H2.jsonl --out DIR/page.md
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _report import save_figure  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
BIN = 200.0            # surrogate-score bin width (J units)
STANDING = 200.0       # J of standing still
THESIS_BEST = -29.5


def load(path: str) -> tuple[np.ndarray, np.ndarray, int]:
    """(surrogate J, true J) of the successful trials with a true score, and the incumbent's index
    into them (the lowest surrogate J: the run's result)."""
    rows = [json.loads(line) for line in open(path) if line.strip()]
    ok = [r for r in rows if r.get("status") == "success" and r.get("true_score") is not None]
    if not ok:
        raise SystemExit(f"halfcheetah_surrogate.py: {path} has no successful trial with a true score "
                         "(tuned with --true-scores all?)")
    s = np.array([r["cost"] for r in ok], float)
    t = np.array([r["true_score"] for r in ok], float)
    return s, t, int(np.argmin(s))


def binned(s: np.ndarray, t: np.ndarray, width: float = BIN) -> list[dict]:
    """Per surrogate-score bin [lo, lo + width): trials, median true J, share of true J below the
    thesis's best."""
    lo = np.floor(s / width) * width
    out = []
    for b in np.unique(lo):
        m = lo == b
        out.append({"lo": float(b), "hi": float(b + width), "n": int(m.sum()), "true_median": float(np.median(t[m])),
                    "below_thesis": float(np.mean(t[m] <= THESIS_BEST))})
    return out


def default_histories() -> list[str]:
    import offline_rl
    found = [p for pat in offline_rl.JMPC_RUNS["halfcheetah"] for p in glob.glob(os.path.join(ROOT, pat))]
    return sorted(found, key=lambda p: (os.path.basename(p), p))   # history_seedS.jsonl: by seed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("histories", nargs="*", help="history.jsonl files (default: the Fig. 5.3 half-cheetah runs)")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "results", "halfcheetah_surrogate", "halfcheetah_surrogate.md"))
    args = ap.parse_args(argv)
    paths = args.histories or default_histories()
    if not paths:
        ap.error("no history files given or found")
    from scipy import stats

    runs = []
    for p in paths:
        s, t, i = load(p)
        k = max(1, int(round(0.1 * s.size)))
        top = np.argsort(s)[:k]
        runs.append({"path": os.path.relpath(p, ROOT), "s": s, "t": t, "inc": i, "rho": float(stats.spearmanr(s, t)[0]),
                     "top_median": float(np.median(t[top])), "top_min": float(t[top].min()), "top_max": float(t[top].max()),
                     "k": k})
    s_all = np.concatenate([r["s"] for r in runs])
    t_all = np.concatenate([r["t"] for r in runs])
    bins = binned(s_all, t_all)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 5))
    for j, r in enumerate(runs):
        ax.plot(r["s"], r["t"], ".", ms=4, color=f"C{j % 10}", alpha=0.6)
        ax.plot(r["s"][r["inc"]], r["t"][r["inc"]], "*", ms=13, color=f"C{j % 10}", mec="k",
                label=f"{os.path.basename(r['path']).removeprefix('history_').removesuffix('.jsonl')}: its result")
    lim = [min(s_all.min(), t_all.min()) - 20, max(s_all.max(), t_all.max()) + 20]
    ax.plot(lim, lim, "k:", lw=0.8, label="surrogate = true")
    ax.axhline(THESIS_BEST, color="k", ls="--", lw=0.8, label=f"thesis best ({THESIS_BEST})")
    ax.set_xlabel("surrogate J (what SMAC minimises)"); ax.set_ylabel("true J (MJX plant)")
    ax.set_title("half-cheetah: every trial of every run; stars: the runs' results", fontsize=9)
    ax.set_ylim(t_all.min() - 40, t_all.max() + 40)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    out_dir = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(out_dir, exist_ok=True)
    png = save_figure(fig, os.path.join(out_dir, "halfcheetah_surrogate.png"))

    cmd = "python benchmarks/halfcheetah_surrogate.py" + ("" if not args.histories else " " + " ".join(args.histories))
    L = ["# Half-cheetah: where the surrogate's choice fails", "",
         f"Command: `{cmd}` (reads the committed histories; nothing is re-run). Lower J is better; 200 = standing still.",
         "", "Each trial's surrogate J (an MLP fitted to the held-out half of the data; SMAC minimises it) against the "
         "true J of the same controller on the MJX plant, which the tuner never sees. The run's result is the trial "
         "with the lowest surrogate J.", "",
         "| run | trials | Spearman ρ (surrogate, true) | incumbent: surrogate J / true J | the lowest 10 % by surrogate J: true J median [min, max] |",
         "|---|---|---|---|---|"]
    for r in runs:
        L.append(f"| `{r['path']}` | {r['s'].size} | {r['rho']:.2f} | {r['s'][r['inc']]:.1f} / {r['t'][r['inc']]:.1f} | "
                 f"{r['top_median']:.1f} [{r['top_min']:.1f}, {r['top_max']:.1f}] (k = {r['k']}) |")
    L += ["", f"All {len(runs)} runs' trials, binned by surrogate J ({BIN:g} wide):", "",
          "| surrogate J | trials | true J, median | true J at or below the thesis's best (-29.5) |", "|---|---|---|---|"]
    for b in bins:
        L.append(f"| [{b['lo']:.0f}, {b['hi']:.0f}) | {b['n']} | {b['true_median']:.1f} | {100 * b['below_thesis']:.0f} % |")
    best_bin = min(bins, key=lambda b: b["true_median"] if b["n"] >= 10 else np.inf)
    low = [b for b in bins if b["hi"] <= best_bin["lo"]]
    L += ["", f"![surrogate against true J]({os.path.basename(png)})", "",
          f"- The bin with the lowest median true J (of those with 10 trials or more) is [{best_bin['lo']:.0f}, "
          f"{best_bin['hi']:.0f}): {best_bin['true_median']:.1f}."
          + (" Below it, a lower surrogate J no longer means a lower true J: "
             + ", ".join(f"[{b['lo']:.0f}, {b['hi']:.0f}) {b['true_median']:.1f} ({b['n']} trials)" for b in low)
             + ". There the surrogate overrates controllers most, and SMAC's minimum lands there." if low else ""),
          f"- Ranking overall is good (Spearman ρ {min(r['rho'] for r in runs):.2f}-{max(r['rho'] for r in runs):.2f} "
          "per run); the run's result depends on the tail alone.", ""]
    with open(args.out, "w") as fh:
        fh.write("\n".join(L))
    print("wrote", args.out, png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
