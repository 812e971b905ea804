"""Plots people would rather look at than read (matplotlib, Agg backend; nothing here imports JAX)."""
from __future__ import annotations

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


def incumbent_curve(history: list) -> dict:
    """Best-so-far (by reported cost) per iteration: its surrogate score, true score and band."""
    best, rows = None, []
    for r in sorted(history, key=lambda r: r["index"]):
        if r["status"] == "success" and (best is None or r["cost"] < best["cost"]):
            best = r
        rows.append(best)
    get = lambda key: np.array([np.nan if b is None or b.get(key) is None else b[key] for b in rows], float)
    band = np.array([[np.nan, np.nan] if b is None or not b.get("band") else b["band"] for b in rows], float)
    return {"iteration": np.arange(1, len(rows) + 1), "score": get("score"), "true_score": get("true_score"),
            "band": band.reshape(-1, 2)}


def plot_tuning_curve(history: list, label: str, path: str) -> str:
    """Best-so-far surrogate (and true) score of tuning trial records per iteration, with the
    ensemble 20-80 % band (thesis Fig. 6.1); written to ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = incumbent_curve(history)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.step(c["iteration"], c["score"], where="post", label=f"incumbent {label}")
    if np.any(np.isfinite(c["band"])):
        ax.fill_between(c["iteration"], c["band"][:, 0], c["band"][:, 1], step="post", alpha=0.25,
                        label="surrogate 20-80 percentile")
    if np.any(np.isfinite(c["true_score"])):
        ax.step(c["iteration"], c["true_score"], where="post", label="incumbent true score")
    ax.set_xlabel("tuning iteration")
    ax.set_ylabel("score (lower is better)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
