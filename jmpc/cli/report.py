"""``jmpc report DIR``: the plots of a finished tuning run, written into DIR (or ``--out``).

- ``tuning_curve.png``: incumbent score per trial (true score where recorded, ensemble 20-80 %
  band where the history has one) and every trial's own score (:func:`jmpc.plots.plot_tuning_curve`).
- ``importance.png`` / ``importance.json``: each hyperparameter's share of the score variance
  (one-way ANOVA on score ranks, :func:`jmpc.plots.hyperparameter_importance`).
- ``trajectory.png``: the incumbent controller's closed loop (:func:`jmpc.tune._store.plot_trajectory`;
  true plant with a benchmark, else surrogate member 0); not for SysID-only runs.
- ``kstep_heatmap.png``: the incumbent model's k-step prediction RMSE over horizon x start step
  (:func:`jmpc.sysid.metrics.kstep_rmse_grid`) on held-out data: the run's own held-out split
  D_H, rebuilt from ``run.json`` (the benchmark's data regenerated with the run's seed, or its
  ``--data`` file) or ``jmpc demo``'s ``data.json`` and split as the tuner split it; or ``--data
  FILE`` (every trajectory); or, for a run without either (the library), fresh trajectories of
  ``--benchmark``.
"""
from __future__ import annotations

import json
import logging
import os

_log = logging.getLogger("jmpc.report")


def add_parser(sub):
    p = sub.add_parser("report", help="plots of a tuning run: tuning curve, importance, trajectory, k-step heatmap")
    p.add_argument("dir", help="output directory of `jmpc tune --out DIR` / `jmpc demo`")
    p.add_argument("--out", default=None, help="write the plots here (default: DIR)")
    p.add_argument("--benchmark", default=None,
                   help="benchmark for the true plant and, when DIR cannot rebuild its data, fresh held-out data")
    p.add_argument("--data", default=None, help="held-out dataset file (.npz or .csv) for the k-step heatmap")
    p.add_argument("--horizon", type=int, default=None, help="longest prediction horizon K (default: 1 s of steps)")
    p.add_argument("--trajectories", type=int, default=50, help="fresh benchmark trajectories (without run.json)")
    p.add_argument("--length", type=int, default=200, help="their length")
    p.add_argument("--top", type=int, default=20, help="hyperparameters shown in importance.png")
    p.set_defaults(func=run)


def _json(path):
    from jmpc.errors import JmpcError

    if not os.path.exists(path):
        return None
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, json.JSONDecodeError) as e:
        raise JmpcError(f"{path}: unreadable ({type(e).__name__}: {e})") from None


class _Run:
    """What a tuning directory holds (every part but the history optional)."""

    def __init__(self, directory: str):
        from jmpc.errors import JmpcError
        from jmpc.tune._loop import HISTORY, read_history

        if not os.path.isdir(directory):
            raise JmpcError(f"directory not found: {directory}")
        self.dir = directory
        self.history = read_history(os.path.join(directory, HISTORY))
        if not self.history:
            old = _json(os.path.join(directory, "history.json"))
            self.history = old if isinstance(old, list) else []
        if not self.history or not all(isinstance(r, dict) and "config" in r and "cost" in r for r in self.history):
            raise JmpcError(f"{directory} is not a tuning run (no trial history: history.jsonl / history.json)")
        from jmpc.cli.demo import DATA_RECIPE

        self.meta = (_json(os.path.join(directory, "run.json"))                # `jmpc tune`'s arguments
                     or _json(os.path.join(directory, DATA_RECIPE)) or {})     # `jmpc demo`'s data
        self.incumbent = _json(os.path.join(directory, "incumbent.json")) or {}
        self.controller = _json(os.path.join(directory, "controller", "controller.json"))
        self.mode = self.incumbent.get("mode") or self.meta.get("mode") or (self.controller or {}).get("mode")


def _incumbent_model(run: _Run):
    """(name, config, params) of the incumbent's fitted model, or None with the reason."""
    from jmpc.io import load_pytree
    from jmpc.tune import split_config
    from jmpc.tune._loop import INCUMBENT_MODEL, best_record

    best = run.incumbent.get("best_config") or (best_record(run.history) or {}).get("config")
    if not best or "model" not in best:
        return None, "no successful trial with a model"
    path = os.path.join(run.dir, "controller", "model_params.npz")
    if os.path.exists(path):
        params = load_pytree(path)
    else:
        kept = [os.path.join(run.dir, ph + "_" + INCUMBENT_MODEL) for ph in ("sysid", "end-to-end")]
        kept = [p for p in kept if os.path.exists(p)]
        if not kept:
            return None, "no saved incumbent model (controller/model_params.npz, *_incumbent_model.npz)"
        params = load_pytree(kept[0])["params"]
    name, cfg = split_config(best)["model"]
    return (name, cfg, params), ""


def _system(run: _Run, bm):
    from jmpc.tasks import load_task
    from jmpc.types import System

    if run.controller:
        s = run.controller["system"]
        return System(tuple(s["state_names"]), tuple(s["control_names"]), float(s["dt"]))
    if bm is not None:
        return bm.system
    if run.meta.get("task"):
        return load_task(run.meta["task"][0]).system
    return None


def _heldout(run: _Run, args, system, bm):
    """(dataset, description) of the held-out data, or (None, reason)."""
    import jax

    from jmpc import benchmarks
    from jmpc.data import load_dataset
    from jmpc.tune import key_schedule

    if args.data:
        return load_dataset(args.data, system), os.path.basename(args.data)
    m, seed = run.meta, int(run.meta.get("seed", 0))
    full = None
    if m.get("benchmark") and (args.benchmark in (None, m["benchmark"])):
        full = benchmarks.get(m["benchmark"]).generate(jax.random.key(seed + 1000), int(m["trajectories"]),
                                                       int(m["length"]))   # as `jmpc tune` generated it
    elif m.get("data") and not args.benchmark:
        if not os.path.exists(m["data"]):
            return None, f"the run's data file {m['data']} is gone (pass --data FILE)"
        full = load_dataset(m["data"], system)
    if full is not None:
        holdout = float(m.get("holdout", 0.5))
        _, d_h = full.split((1.0 - holdout, holdout), key_schedule(seed).split)
        return d_h, f"the run's held-out split ({d_h.num_trajectories} trajectories)"
    if bm is not None:
        ds = bm.generate(jax.random.key(seed + 2000), args.trajectories, args.length)
        return ds, f"{args.trajectories} fresh {bm.name} trajectories"
    return None, "the run's data cannot be rebuilt (no run.json); pass --benchmark NAME or --data FILE"


def _trajectory(run: _Run, out: str, plant) -> str | None:
    """plot_trajectory of the saved controller, its PNG written to ``out``."""
    import shutil
    import tempfile

    from jmpc.tune import load_controller
    from jmpc.tune._store import plot_trajectory

    task = load_controller(run.dir).task
    if os.path.abspath(out) == os.path.abspath(run.dir):
        return plot_trajectory(run.dir, plant, task)
    # plot_trajectory writes next to the controller it reads: a scratch view of DIR, then move
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("controller", "surrogate.npz"):
            if os.path.exists(os.path.join(run.dir, name)):
                os.symlink(os.path.abspath(os.path.join(run.dir, name)), os.path.join(tmp, name))
        path = plot_trajectory(tmp, plant, task)
        if path is None:
            return None
        return shutil.move(path, os.path.join(out, "trajectory.png"))


def run(args):
    import importlib

    from jmpc import benchmarks
    from jmpc.errors import JmpcError
    from jmpc.plots import hyperparameter_importance, plot_importance, plot_kstep_heatmap, plot_tuning_curve

    rn = _Run(args.dir)
    if args.horizon is not None and args.horizon < 1:
        raise JmpcError(f"--horizon must be positive, got {args.horizon}")
    if args.data and not os.path.exists(args.data):
        raise JmpcError(f"data file not found: {args.data}")
    for mod in list(rn.meta.get("imports") or []) + list((rn.controller or {}).get("imports") or []):
        try:
            importlib.import_module(mod)   # user components (and benchmarks) the run registered
        except ImportError as e:
            raise JmpcError(f"cannot import {mod!r} (the run's --import): {e}") from None
    name = args.benchmark or rn.meta.get("benchmark")
    bm = benchmarks.get(name) if name else None
    out = args.out or args.dir
    os.makedirs(out, exist_ok=True)

    def wrote(path, what):
        print(f"wrote {path}: {what}", flush=True)

    label = "validation RMSE" if rn.mode == "sysid" else "surrogate score"
    wrote(plot_tuning_curve(rn.history, label, os.path.join(out, "tuning_curve.png"), trials=True),
          f"incumbent {label} over {len(rn.history)} trials")

    imp = hyperparameter_importance(rn.history)
    with open(os.path.join(out, "importance.json"), "w") as fh:
        json.dump({"method": "one-way ANOVA eps^2 of cost ranks (jmpc.plots.hyperparameter_importance)",
                   "trials": len(rn.history), "importance": dict(imp)}, fh, indent=1)
    wrote(os.path.join(out, "importance.json"), "hyperparameter importance values")
    top = f"most important: {imp[0][0]} ({imp[0][1]:.2f})" if imp else "too few trials to rank"
    wrote(plot_importance(imp, os.path.join(out, "importance.png"), top=args.top,
                          title=f"hyperparameter importance ({len(rn.history)} trials"
                                + ("; fewer than 20: noisy)" if len(rn.history) < 20 else ")")), top)

    if rn.controller is None:
        _log.warning("no saved controller in %s (a SysID-only run?): trajectory plot skipped", args.dir)
    else:
        try:
            path = _trajectory(rn, out, bm.plant if bm is not None else None)
        except JmpcError:
            raise
        except Exception as e:  # noqa: BLE001 - as the tuner does: one failed plot costs only itself
            path = False
            _log.warning("trajectory plot failed: %s: %s", type(e).__name__, e)
        if path is None:
            _log.warning("no plant (pass --benchmark NAME) and no surrogate: trajectory plot skipped")
        elif path:
            wrote(path, "incumbent closed loop on the " + ("true plant" if bm is not None else "surrogate"))

    model, why = _incumbent_model(rn)
    system = _system(rn, bm)
    if model is not None and system is None:
        model, why = None, "the run's system is unknown; pass --benchmark NAME"
    data, what = _heldout(rn, args, system, bm) if model is not None else (None, why)
    if data is None:
        _log.warning("k-step heatmap skipped: %s", what)
    else:
        import jax.numpy as jnp
        import jax.tree_util as jtu
        import numpy as np

        from jmpc.sysid.metrics import horizon_steps, kstep_rmse_grid
        from jmpc.tune import build_model

        mname, mcfg, params = model
        K = min(args.horizon or horizon_steps(system.dt, 1.0), data.horizon)
        grid = np.asarray(kstep_rmse_grid(build_model(mname, mcfg, system), jtu.tree_map(jnp.asarray, params),
                                          data, K))
        wrote(plot_kstep_heatmap(grid, system.dt, os.path.join(out, "kstep_heatmap.png"),
                                 title=f"{mname} k-step prediction RMSE on {what}"),
              f"{mname} k-step RMSE, horizons 1..{K} x {grid.shape[1]} start steps on {what}")
    return 0
