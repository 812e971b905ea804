"""Multi-device evaluation: shard the batch axis (ensemble x task x configuration) over devices.

:func:`sharded_vmap` turns a single-instance function into one that maps over the leading axis
of its batched arguments with that axis split across every visible device (``jax.shard_map``
over a 1-D mesh named ``"batch"``). The batch is padded to a multiple of the device count by
repeating its last element, and the padding is dropped from the result, so results are
identical to ``jax.vmap`` on one device. Each device runs its slice with no communication.

On CPU, test with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``.
"""
from __future__ import annotations

from functools import partial
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

try:  # jax >= 0.6
    _shard_map = jax.shard_map
except AttributeError:  # pragma: no cover
    from jax.experimental.shard_map import shard_map as _shard_map


def _no_vma_kwargs():
    # Replicated inputs (a shared x0) would make scan carries "varying" only after the first
    # step; turning off the varying-manual-axes check keeps single-instance code unchanged.
    import inspect

    params = inspect.signature(_shard_map).parameters
    for name in ("check_vma", "check_rep"):
        if name in params:
            return {name: False}
    return {}


_NO_VMA = _no_vma_kwargs()


def batch_mesh(devices: Sequence | None = None) -> Mesh:
    """A 1-D mesh named ``"batch"`` over ``devices`` (default: all visible devices)."""
    devs = np.asarray(jax.devices() if devices is None else list(devices))
    return Mesh(devs, ("batch",))


def _pad_leading(tree, multiple: int):
    size = jax.tree_util.tree_leaves(tree)[0].shape[0]
    pad = (-size) % multiple

    def padleaf(a):
        if pad == 0:
            return a
        return jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)], axis=0)

    return jax.tree_util.tree_map(padleaf, tree), size


def chunked_vmap(fn: Callable, in_axes=0, chunk: int | None = None) -> Callable:
    """``jax.vmap(fn, in_axes)`` that runs at most ``chunk`` lanes at a time (not jitted).

    A batch larger than ``chunk`` is mapped by ``jax.lax.map(..., batch_size=chunk)``: a scan over
    chunks, each chunk vmapped, so the working set of a huge batch stays that of ``chunk`` lanes
    (on CPU a 512-lane closed loop otherwise falls out of the cache and runs slower per lane than
    64 lanes). Results equal ``jax.vmap``; ``chunk=None`` is plain ``jax.vmap``.
    """
    vf = jax.vmap(fn, in_axes=in_axes)
    if chunk is None:
        return vf
    chunk = int(chunk)
    if chunk < 1:
        raise ValueError("chunk must be a positive integer")

    def run(*args):
        axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
        mapped = tuple(a for a, ax in zip(args, axes) if ax == 0)
        size = jax.tree_util.tree_leaves(mapped)[0].shape[0]
        if size <= chunk:
            return vf(*args)

        def one(xs):
            it = iter(xs)
            return fn(*[next(it) if ax == 0 else a for a, ax in zip(args, axes)])

        return jax.lax.map(one, mapped, batch_size=chunk)

    return run


def sharded_vmap(fn: Callable, mesh: Mesh | None = None, in_axes=0, chunk: int | None = None) -> Callable:
    """``vmap(fn, in_axes)`` with the mapped axis sharded over ``mesh`` (jitted).

    Args:
      fn: single-instance function.
      mesh: a mesh with axis ``"batch"`` (default :func:`batch_mesh`).
      in_axes: like ``jax.vmap``: 0 or None per positional argument (only 0 and None).
      chunk: at most this many lanes at a time per device (:func:`chunked_vmap`); None: all.
    Returns:
      ``g(*args)`` whose outputs have leading axis = batch size, equal to ``jax.vmap(fn)(*args)``.

    Example::

        g = sharded_vmap(lambda p, x0: closed_loop(step, p, ctrl, cp, x0, 200, key), in_axes=(0, None))
        rollouts = g(stacked_member_params, x0)
    """
    mesh = batch_mesh() if mesh is None else mesh
    ndev = mesh.devices.size
    vf = chunked_vmap(fn, in_axes=in_axes, chunk=chunk)

    def run(*args):
        axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
        batched = [a for a, ax in zip(args, axes) if ax == 0]
        if not batched:
            raise ValueError("sharded_vmap needs at least one argument mapped over axis 0")
        padded, size = _pad_leading(tuple(batched), ndev)
        it = iter(padded)
        full = [next(it) if ax == 0 else a for a, ax in zip(args, axes)]
        specs = tuple(
            jax.tree_util.tree_map(lambda _: P("batch") if ax == 0 else P(), a)
            for a, ax in zip(full, axes)
        )
        out = _shard_map(vf, mesh=mesh, in_specs=specs, out_specs=P("batch"), **_NO_VMA)(*full)
        return jax.tree_util.tree_map(lambda a: a[:size], out)

    return jax.jit(run)


def shard_leading(tree, mesh: Mesh | None = None):
    """Place a pytree with its leading axis split over ``mesh`` (size must divide evenly)."""
    mesh = batch_mesh() if mesh is None else mesh
    return jax.device_put(tree, NamedSharding(mesh, P("batch")))
