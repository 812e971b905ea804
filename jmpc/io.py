"""Pytrees on disk: one ``.npz`` of the flattened leaves plus a JSON description of the structure
(dicts, lists, tuples, NamedTuples by import path, PRNG keys, None). No pickle: safe to load.

Example::

    save_pytree("params.npz", model_params); p = load_pytree("params.npz")
"""
from __future__ import annotations

import contextlib
import importlib
import json
import os
import tempfile
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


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


@contextlib.contextmanager
def atomic_open(path: str, mode: str = "w", **kw):
    """Open a temporary file beside ``path``; on a clean exit it is flushed, fsynced and renamed onto
    ``path``. A process killed mid-write leaves the old file (or none), never a truncated one."""
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, mode, **kw) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def save_pytree(path: str, tree: Any) -> None:
    """Write ``tree`` to ``path`` (.npz with leaves ``leaf_i`` and the structure as JSON), atomically."""
    leaves: list = []
    struct = _encode(tree, leaves)
    with atomic_open(path, "wb") as fh:   # a file object: NumPy would append ".npz" to a bare name
        np.savez(fh, __structure__=np.frombuffer(json.dumps(struct).encode(), dtype=np.uint8),
                 **{f"leaf_{i}": a for i, a in enumerate(leaves)})


def load_pytree(path: str) -> Any:
    """Read a pytree written by :func:`save_pytree` (leaves as NumPy arrays)."""
    with np.load(path, allow_pickle=False) as f:
        struct = json.loads(bytes(f["__structure__"]).decode())
        n = sum(1 for k in f.files if k.startswith("leaf_"))
        leaves = [f[f"leaf_{i}"] for i in range(n)]
    return _decode(struct, leaves)


