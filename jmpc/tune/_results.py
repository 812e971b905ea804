"""Tuning outputs: trial history (CSV, JSON), tuning-curve and trajectory plots (matplotlib Agg)."""
from __future__ import annotations

import csv
import json
import os

import numpy as np


def write_history(out: str, history: list) -> None:
    """``history.json`` (list of records) and ``history.csv`` (one row per trial, config as JSON)."""
    with open(os.path.join(out, "history.json"), "w") as fh:
        json.dump(history, fh, indent=1)
    cols = ["index", "phase", "status", "cost", "score", "shaped", "true_score", "band_p20", "band_p80",
            "seconds", "config", "message"]
    with open(os.path.join(out, "history.csv"), "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in history:
            band = r.get("band") or [None, None]
            w.writerow([r["index"], r["phase"], r["status"], r["cost"], r["score"], r["shaped"], r["true_score"],
                        band[0], band[1], r["seconds"], json.dumps(r["config"], sort_keys=True), r["message"]])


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


def plot_curve(out: str, history: list, label: str) -> str:
    """``tuning_curve.png``: best-so-far surrogate (and true) score; ensemble 20-80 % band (Fig. 6.1)."""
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
    path = os.path.join(out, "tuning_curve.png")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_trajectory(out: str, plant, task) -> str | None:
    """``trajectory.png``: the saved controller's closed loop from the task's first initial state,
    on the true plant when known, else on surrogate member 0."""
    import jax
    import jax.numpy as jnp

    from jmpc.io import load_pytree
    from jmpc.plots import plot_rollout
    from jmpc.sim import closed_loop
    from jmpc.tune._pipeline import build_model
    from jmpc.tune._store import load_controller

    ctrl = load_controller(out)
    if plant is not None:
        dyn, pp, where = plant.step, plant.params, "true plant"
    else:
        meta = json.load(open(os.path.join(out, "controller", "controller.json")))
        if not meta.get("surrogate"):
            return None
        dyn, where = build_model(*meta["surrogate"], task.system), "surrogate"
        pp = jax.tree_util.tree_map(lambda a: jnp.asarray(a[0]), load_pytree(os.path.join(out, "surrogate.npz")))
    f = jax.jit(lambda x0: closed_loop(dyn, pp, ctrl.controller, ctrl.params, x0, task.steps, jax.random.key(0)))
    ro = f(jnp.asarray(task.init_states[0]))
    J = float(task.score(ro.xs, ro.us))
    return plot_rollout(ro.xs, ro.us, task.system, f"incumbent closed loop on the {where}: J = {J:g}",
                        os.path.join(out, "trajectory.png"))
