"""What a tuning run leaves on disk: the saved controller (``save_controller(dir, ...)`` /
``load_controller(dir)``, pytrees in :mod:`jmpc.io` files), the trial history (JSON, CSV) and the
trajectory plot.

The saved controller is config JSON + model params + tasks; ``load_controller`` rebuilds it through the
one configuration-to-controller path (:func:`jmpc.tune._pipeline.build_pipeline`), so a robot loop needs only NumPy::

    ctrl = jmpc.load_controller("out")
    state = ctrl.init(x0)
    u, state = ctrl.step(state, x)
"""
from __future__ import annotations

import csv
import importlib
import json
import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.errors import JmpcError
from jmpc.io import atomic_open, load_pytree, save_pytree
from jmpc.types import System


# ----------------------------------------------------------------------------------------------
# saved controller

CONTROLLER_DIR = "controller"


def save_controller(directory: str, config: dict, system: System, task_dicts: list, model_params: Any,
                    seed: int, imports=(), extra: dict | None = None) -> str:
    """Write the controller of ``config`` to ``directory/controller`` and return that path."""
    d = os.path.join(directory, CONTROLLER_DIR)
    os.makedirs(d, exist_ok=True)
    meta = {"config": config, "system": {"state_names": list(system.state_names),
                                         "control_names": list(system.control_names), "dt": system.dt},
            "tasks": task_dicts, "seed": int(seed), "imports": list(imports), **(extra or {})}
    with atomic_open(os.path.join(d, "controller.json")) as fh:
        json.dump(meta, fh, indent=1)
    save_pytree(os.path.join(d, "model_params.npz"), model_params)
    return d


class LoadedController:
    """A saved controller for plain-NumPy loops: ``init(x0) -> state``, ``step(state, x) -> (u, state)``.

    Attributes:
      config: the flat configuration; task: the Task it runs; controller: the jmpc Controller;
      params: its traced parameters (for ``jmpc.sim.closed_loop``).
    """

    def __init__(self, controller, params, config, task, seed):
        self.controller, self.params, self.config, self.task = controller, params, config, task
        self._key = jax.random.key(seed)
        self._init = jax.jit(controller.init)
        self._step = jax.jit(controller.step)

    def init(self, x0):
        return self._init(jnp.asarray(x0), self.params, self._key)

    def step(self, state, x):
        u, state, _ = self._step(state, jnp.asarray(x), self.params)
        return np.asarray(u), state


def load_controller(directory: str, task: int = 0) -> LoadedController:
    """Rebuild a saved controller (a tuning ``--out`` directory or its ``controller/``) from its configuration.

    Args:
      directory: path written by the tuner.
      task: index of the saved task whose objective parameters to use (multi-task tuning).
    Raises:
      JmpcError: missing or corrupt files.
    Example::

        ctrl = jmpc.load_controller("runs/cartpole")
        s = ctrl.init(x0); u, s = ctrl.step(s, x0)
    """
    from jmpc.tasks import task_from_dict
    from jmpc.tune._pipeline import build_pipeline, deploy_config

    d = directory
    if not os.path.exists(os.path.join(d, "controller.json")):
        d = os.path.join(directory, CONTROLLER_DIR)
    path = os.path.join(d, "controller.json")
    if not os.path.exists(path):
        raise JmpcError(f"no saved controller in {directory} (controller.json not found)")
    try:
        with open(path) as fh:
            meta = json.load(fh)
        for mod in meta.get("imports", []):
            importlib.import_module(mod)
        system = System(tuple(meta["system"]["state_names"]), tuple(meta["system"]["control_names"]),
                        float(meta["system"]["dt"]))
        tasks = [task_from_dict(t) for t in meta["tasks"]]
        params = jax.tree_util.tree_map(jnp.asarray, load_pytree(os.path.join(d, "model_params.npz")))
        stats = load_pytree(os.path.join(d, "stats.npz")) if os.path.exists(os.path.join(d, "stats.npz")) else None
    except JmpcError:
        raise
    except (OSError, KeyError, ValueError, json.JSONDecodeError) as e:
        raise JmpcError(f"{d}: corrupt saved controller ({type(e).__name__}: {e})") from None
    if not 0 <= task < len(tasks):
        raise JmpcError(f"task index {task} out of range (saved {len(tasks)} tasks)")
    pipe = build_pipeline(deploy_config(meta["config"]), system)   # the tuned sizes, not the padded maxima
    cp = pipe.params(params, tasks[task], tuple(stats) if stats is not None else None)
    return LoadedController(pipe.controller, cp, meta["config"], tasks[task], meta["seed"])


# ----------------------------------------------------------------------------------------------
# trial history and plots

def write_history(out: str, history: list) -> None:
    """``history.json`` (list of records) and ``history.csv`` (one row per trial, config as JSON)."""
    with atomic_open(os.path.join(out, "history.json")) as fh:
        json.dump(history, fh, indent=1)
    cols = ["index", "phase", "status", "cost", "score", "shaped", "true_score", "band_p20", "band_p80",
            "seconds", "config", "message"]
    with atomic_open(os.path.join(out, "history.csv"), newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in history:
            band = r.get("band") or [None, None]
            w.writerow([r["index"], r["phase"], r["status"], r["cost"], r["score"], r["shaped"], r["true_score"],
                        band[0], band[1], r["seconds"], json.dumps(r["config"], sort_keys=True), r["message"]])


def plot_trajectory(out: str, plant, task) -> str | None:
    """``trajectory.png``: the saved controller's closed loop from the task's first initial state,
    on the true plant when known, else on surrogate member 0."""
    from jmpc.plots import plot_rollout
    from jmpc.sim import closed_loop
    from jmpc.tune._pipeline import build_model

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
