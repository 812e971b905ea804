"""Plots people would rather look at than read (matplotlib, Agg backend; nothing here imports JAX)."""
from __future__ import annotations

import json

import numpy as np


def plot_rollout(xs, us, system, title: str, path: str) -> str:
    """A closed-loop trajectory: states (T+1, n) over time above controls (T, m); written to ``path``.

    Example::

        ro = jmpc.sim.closed_loop(bm.plant.step, bm.plant.params, ctrl, params, x0, 200, key)
        plot_rollout(ro.xs, ro.us, bm.system, f"J = {bm.task.score(ro.xs, ro.us)}", "run.png")
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs, us = np.asarray(xs), np.asarray(us)
    t = np.arange(xs.shape[0]) * system.dt
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for k, name in enumerate(system.state_names):
        axes[0].plot(t, xs[:, k], label=name)
    axes[0].set_ylabel("state")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title)
    for k, name in enumerate(system.control_names):
        axes[1].step(t[:-1], us[:, k], where="post", label=name)
    axes[1].set_ylabel("control")
    axes[1].set_xlabel("time [s]")
    axes[1].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def incumbent_records(history: list) -> list:
    """Per iteration (trial index order), the incumbent's record so far (lowest reported cost of the
    successful trials; None before the first)."""
    best, rows = None, []
    for r in sorted(history, key=lambda r: r["index"]):
        if r["status"] == "success" and (best is None or r["cost"] < best["cost"]):
            best = r
        rows.append(best)
    return rows


def incumbent_curve(history: list) -> dict:
    """Best-so-far (by reported cost) per iteration: its surrogate score, true score and band."""
    rows = incumbent_records(history)
    get = lambda key: np.array([np.nan if b is None or b.get(key) is None else b[key] for b in rows], float)
    band = np.array([[np.nan, np.nan] if b is None or not b.get("band") else b["band"] for b in rows], float)
    return {"iteration": np.arange(1, len(rows) + 1), "score": get("score"), "true_score": get("true_score"),
            "band": band.reshape(-1, 2)}


def band_coverage(history: list) -> dict:
    """Per iteration, whether the incumbent's true score lies inside its surrogate ensemble's
    20-80 % band (edges included; thesis Fig. 6.1). ``defined``: iterations with a band and a true
    score; ``fraction``: inside / defined (None when none is defined)."""
    c = incumbent_curve(history)
    lo, hi, true = c["band"][:, 0], c["band"][:, 1], c["true_score"]
    defined = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(true)
    inside = defined & (true >= lo) & (true <= hi)
    n = int(defined.sum())
    return {**c, "defined": defined, "inside": inside, "iterations": n, "inside_iterations": int(inside.sum()),
            "fraction": float(inside.sum() / n) if n else None}


def plot_tuning_curve(history: list, label: str, path: str, trials: bool = False) -> str:
    """Best-so-far surrogate (and true) score of tuning trial records per iteration, with the
    ensemble 20-80 % band (thesis Fig. 6.1); written to ``path``. ``trials``: also every
    successful trial's own score (dots)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = incumbent_curve(history)
    fig, ax = plt.subplots(figsize=(6, 4))
    if trials:
        ok = [(r["index"] + 1, r["score"]) for r in history if r["status"] == "success" and r.get("score") is not None]
        if ok:
            ax.plot(*zip(*ok), ".", color="0.6", label="trial score")
    # each value holds until the next trial: the last one is drawn over one more trial, so an
    # improvement at the final trial shows as a level, not only as a vertical drop
    it = np.append(c["iteration"], c["iteration"][-1] + 1) if len(c["iteration"]) else c["iteration"]
    held = lambda a: np.concatenate([a, a[-1:]]) if len(a) else a   # noqa: E731
    ax.step(it, held(c["score"]), where="post", label=f"incumbent {label}")
    if np.any(np.isfinite(c["band"])):
        ax.fill_between(it, held(c["band"][:, 0]), held(c["band"][:, 1]), step="post", alpha=0.25,
                        label="surrogate 20-80 percentile")
    if np.any(np.isfinite(c["true_score"])):
        ax.step(it, held(c["true_score"]), where="post", label="incumbent true score")
    ax.set_xlabel("tuning iteration")
    ax.set_ylabel("score (lower is better)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _average_ranks(y: np.ndarray) -> np.ndarray:
    """Ranks 0..N-1 of ``y``, ties sharing their mean rank."""
    order = np.argsort(y, kind="stable")
    ranks = np.empty(len(y), float)
    ranks[order] = np.arange(len(y), dtype=float)
    for v in np.unique(y):
        tie = y == v
        ranks[tie] = ranks[tie].mean()
    return ranks


def _groups(values: list, bins: int) -> np.ndarray | None:
    """Integer group of each trial for one hyperparameter: its category, its quantile bin (numeric
    values with more than ``bins`` distinct levels), or its own group where the value is absent
    (an inactive conditional hyperparameter); None when everything falls in one group."""
    present = [v for v in values if v is not None]
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present)
    if numeric and len(set(present)) > bins:
        a = np.array(present, float)
        edges = np.quantile(a, np.linspace(0, 1, bins + 1)[1:-1])
        level = iter(np.searchsorted(edges, a, side="right"))
        g = [-1 if v is None else int(next(level)) for v in values]
    else:
        names = {v: i for i, v in enumerate(sorted({json.dumps(v) for v in present}))}
        g = [-1 if v is None else names[json.dumps(v)] for v in values]
    g = np.asarray(g)
    return g if len(np.unique(g)) > 1 else None


def hyperparameter_importance(history: list, key: str = "cost", bins: int = 5) -> list:
    """Score variance explained by each hyperparameter alone (one-way ANOVA), largest first.

    The trials' ``key`` (default the cost SMAC minimised, finite for failed trials too) is
    replaced by its ranks y (robust to crash costs and heavy tails). For a hyperparameter the
    trials are grouped by its value: its category, else (numeric with more than ``bins`` distinct
    values) its quantile bin, ``min(bins, floor(sqrt(count)))`` bins, with trials where it is
    inactive (absent from their configuration) as one more group. With G groups of sizes n_g and
    means y_g over N trials the importance is the bias-corrected explained variance

        eps^2 = (SS_between - (G - 1) MS_within) / SS_total,   clipped to [0, 1],
        SS_between = sum_g n_g (y_g - mean y)^2,  MS_within = (SS_total - SS_between) / (N - G),

    so that a hyperparameter that does not matter scores about 0 however many levels it has
    (plain eta^2 = SS_between / SS_total grows with G by chance). Each hyperparameter is judged
    alone: interactions are not separated (unlike fANOVA), and a conditional one also carries
    the effect of the class that activates it. Constant hyperparameters are left out.

    Args:
      history: trial records (:func:`jmpc.tune._loop.read_history`), each with ``config`` and ``key``.
      key: the record field to explain; records where it is None are skipped.
      bins: the most quantile bins of a numeric hyperparameter.
    Returns:
      [(name, eps^2), ...] sorted by importance, largest first.
    Example::

        hyperparameter_importance(read_history("runs/cp/history.jsonl"))[:3]
    """
    recs = [r for r in history if r.get(key) is not None and np.isfinite(float(r[key]))]
    N = len(recs)
    if N < 3:
        return []
    y = _average_ranks(np.array([float(r[key]) for r in recs]))
    ss_total = float(((y - y.mean()) ** 2).sum())
    names = sorted({k for r in recs for k in r["config"]})
    out = []
    for name in names:
        values = [r["config"].get(name) for r in recs]
        count = sum(v is not None for v in values)
        g = _groups(values, max(2, min(bins, int(np.sqrt(count)))))
        if g is None:
            continue
        levels = np.unique(g)
        G = len(levels)
        ss_between = float(sum((g == lv).sum() * (y[g == lv].mean() - y.mean()) ** 2 for lv in levels))
        if N <= G or ss_total <= 0:
            eps2 = 0.0
        else:
            ms_within = (ss_total - ss_between) / (N - G)
            eps2 = float(np.clip((ss_between - (G - 1) * ms_within) / ss_total, 0.0, 1.0))
        out.append((name, eps2))
    return sorted(out, key=lambda t: (-t[1], t[0]))


def plot_importance(importance: list, path: str, top: int = 20, title: str = "") -> str:
    """Horizontal bars of :func:`hyperparameter_importance` (the ``top`` largest); written to ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    imp = list(importance)[:top]
    fig, ax = plt.subplots(figsize=(7, 1.2 + 0.3 * max(len(imp), 1)))
    if imp:
        names, vals = zip(*imp)
        ax.barh(np.arange(len(imp)), vals, color="C0")
        ax.set_yticks(np.arange(len(imp)), names, fontsize=8)
        ax.invert_yaxis()
    else:
        ax.text(0.5, 0.5, "too few trials or no varied hyperparameter", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_yticks([])
    ax.set_xlim(0, 1)
    ax.set_xlabel("explained variance of the score ranks (one-way ANOVA, eps^2)")
    ax.set_title(title or "hyperparameter importance")
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_kstep_heatmap(grid, dt: float, path: str, title: str = "") -> str:
    """Heatmap of k-step prediction RMSE over start time (x) and prediction horizon (y), log colour
    scale (thesis Fig. 3.5); ``grid`` (K, T) as :func:`jmpc.sysid.metrics.kstep_rmse_grid` returns it.
    NaN cells (no trajectory long enough) are grey, diverged (inf) cells take the colour bar's top
    colour (arrow); written to ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm, Normalize

    E = np.array(grid, float)
    K, T = E.shape
    fin = E[np.isfinite(E)]
    pos = fin[fin > 0]
    diverged = bool(np.isposinf(E).any())
    if pos.size:
        vmin, vmax = float(pos.min()), float(pos.max())
        norm = LogNorm(vmin, vmax if vmax > vmin else vmin * 10)
        E = np.where(np.isfinite(E), np.maximum(E, vmin), E)
    else:
        norm = Normalize(0.0, 1.0)
    E = np.where(np.isposinf(E), norm.vmax * 10, E)   # above the colour range: the "over" colour
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.85", over="red")
    fig, ax = plt.subplots(figsize=(7, 4))
    im = ax.imshow(np.ma.masked_invalid(E), origin="lower", aspect="auto", cmap=cmap, norm=norm,
                   extent=(-0.5 * dt, (T - 0.5) * dt, 0.5, K + 0.5), interpolation="nearest")
    fig.colorbar(im, ax=ax, label="RMSE of the k-step prediction", extend="max" if diverged else "neither")
    ax.set_xlabel("start time [s]")
    ax.set_ylabel("prediction horizon k [steps]")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_title(title or "k-step open-loop prediction error")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
