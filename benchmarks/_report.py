"""Small pieces the result scripts share (imported by a script run as ``python benchmarks/X.py``,
whose folder is first on ``sys.path``)."""
from __future__ import annotations

import os
import platform


def mode_config(args, modes: dict, mode: str, keys) -> dict:
    """The mode's settings with every ``keys`` argument the user gave in its place."""
    cfg = dict(modes[mode])
    for k in keys:
        if getattr(args, k, None) is not None:
            cfg[k] = getattr(args, k)
    return cfg


def machine() -> str:
    """One line on the machine: architecture, cores, OS, jax and its backend (and the card's name
    when the backend is a GPU: an H100's and an H200's figures are not comparable)."""
    import jax

    backend = jax.default_backend()
    if backend == "gpu":
        backend = f"gpu: {jax.devices()[0].device_kind}"
    return (f"{platform.machine()}, {os.cpu_count()} CPU cores, {platform.system()}, "
            f"jax {jax.__version__} ({backend})")


def finite_or_none(v):
    """A number for JSON: ``float(v)``, or None for a missing or non-finite value."""
    import numpy as np

    return None if v is None or not np.isfinite(v) else float(v)


def save_figure(fig, path: str) -> str:
    """Lay out, write at 110 dpi and close a matplotlib figure; returns ``path``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
