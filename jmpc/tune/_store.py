"""Saving pytrees (npz of the flattened leaves + a JSON description of the structure) and the
saved controller: ``save_controller(dir, ...)`` / ``load_controller(dir)``.

The saved controller is config JSON + model params + tasks; ``load_controller`` rebuilds it through the
one configuration-to-controller path (:func:`jmpc.tune._pipeline.build_pipeline`), so a robot loop needs only NumPy::

    ctrl = jmpc.load_controller("out")
    state = ctrl.init(x0)
    u, state = ctrl.step(state, x)
"""
from __future__ import annotations

import importlib
import json
import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.errors import JmpcError
from jmpc.types import System


# ----------------------------------------------------------------------------------------------
# pytrees

def _encode(tree, leaves):
    if tree is None:
        return {"none": True}
    if isinstance(tree, dict):
        return {"dict": {str(k): _encode(v, leaves) for k, v in tree.items()}}
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):
        cls = type(tree)
        return {"namedtuple": f"{cls.__module__}:{cls.__qualname__}",
                "fields": {f: _encode(getattr(tree, f), leaves) for f in tree._fields}}
    if isinstance(tree, (list, tuple)):
        return {"list" if isinstance(tree, list) else "tuple": [_encode(v, leaves) for v in tree]}
    if jax.dtypes.issubdtype(getattr(tree, "dtype", np.float64), jax.dtypes.prng_key):
        leaves.append(np.asarray(jax.random.key_data(tree)))
        return {"key": len(leaves) - 1}
    leaves.append(np.asarray(tree))
    return {"leaf": len(leaves) - 1}


def _decode(d, leaves):
    if "none" in d:
        return None
    if "dict" in d:
        return {k: _decode(v, leaves) for k, v in d["dict"].items()}
    if "namedtuple" in d:
        mod, name = d["namedtuple"].split(":")
        cls = importlib.import_module(mod)
        for part in name.split("."):
            cls = getattr(cls, part)
        return cls(**{f: _decode(v, leaves) for f, v in d["fields"].items()})
    if "list" in d:
        return [_decode(v, leaves) for v in d["list"]]
    if "tuple" in d:
        return tuple(_decode(v, leaves) for v in d["tuple"])
    if "key" in d:
        return jax.random.wrap_key_data(jnp.asarray(leaves[d["key"]]))
    return leaves[d["leaf"]]


def save_pytree(path: str, tree: Any) -> None:
    """Write ``tree`` to ``path`` (.npz with leaves ``leaf_i`` and the structure as JSON)."""
    leaves: list = []
    struct = _encode(tree, leaves)
    np.savez(path, __structure__=np.frombuffer(json.dumps(struct).encode(), dtype=np.uint8),
             **{f"leaf_{i}": a for i, a in enumerate(leaves)})


def load_pytree(path: str) -> Any:
    """Read a pytree written by :func:`save_pytree` (leaves as NumPy arrays)."""
    with np.load(path, allow_pickle=False) as f:
        struct = json.loads(bytes(f["__structure__"]).decode())
        n = sum(1 for k in f.files if k.startswith("leaf_"))
        leaves = [f[f"leaf_{i}"] for i in range(n)]
    return _decode(struct, leaves)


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
    with open(os.path.join(d, "controller.json"), "w") as fh:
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
    from jmpc.tune._pipeline import build_pipeline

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
    pipe = build_pipeline(meta["config"], system)
    cp = pipe.params(params, tasks[task], tuple(stats) if stats is not None else None)
    return LoadedController(pipe.controller, cp, meta["config"], tasks[task], meta["seed"])
