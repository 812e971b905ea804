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
