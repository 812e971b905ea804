"""Hybrid models: some state dimensions predicted by one model, others by another (thesis §3.5.2).

A hybrid is a list of :class:`Part` (model, inputs, outputs): each part's model is fitted on the
data restricted to its ``inputs`` dims and predicts them; the hybrid's prediction takes each
part's ``outputs`` (a subset of its inputs) and holds every dim no part outputs (zero-order
hold). After a step every part is advanced with the *combined* prediction (``update``), so a
history model sees the other parts' predictions in its window, as in a planner that rolls the
hybrid out:

    x_{t+1}[O_j] = observe_j(step_j(z_j, u_t))[O_j],   x_{t+1}[rest] = x_t[rest],
    z_j <- update_j(z_j, u_t, x_{t+1}[I_j]).

Examples (thesis Table 3.1): ARX4-DA-RN = ``hybrid([Part(arx(4), ALL, DA), Part(rigid, ALL, N)], 6)``;
ARX4-NA = ``hybrid([Part(arx(4), NA, NA)], 6)`` (the depth held). Affine parts give an affine
hybrid, so QP-MPC stays exact.
"""
from __future__ import annotations

from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.errors import JmpcError
from jmpc.sysid.base import Model, ModelTraits


class Part(NamedTuple):
    """One part of a hybrid: ``model`` sees and predicts ``inputs``; ``outputs`` (subset) are used."""

    model: Model
    inputs: tuple
    outputs: tuple


class HybridState(NamedTuple):
    parts: tuple   # each part's model state, in order
    x: Any         # (n,) the combined current state


def _slice_dataset(dataset, dims):
    return dataset._replace(x=dataset.x[..., np.asarray(dims)])


def hybrid(parts: Sequence[Part], n: int, name: str = "hybrid") -> Model:
    """A :class:`~jmpc.sysid.base.Model` combining ``parts`` (module docstring) on an n-dim state.

    Args:
      parts: :class:`Part` list; every output dim in exactly one part; outputs within inputs.
      n: state dimension.
      name: the model's name.
    Returns:
      Model with params = tuple of the parts' params, state :class:`HybridState`.
    Example:
      >>> m = hybrid([Part(arx(4), tuple(range(6)), (3, 4, 5)), Part(rigid, tuple(range(6)), (0, 1, 2))], 6)
    """
    parts = tuple(Part(p.model, tuple(int(i) for i in p.inputs), tuple(int(i) for i in p.outputs)) for p in parts)
    if not parts:
        raise JmpcError("hybrid needs at least one part")
    seen: set = set()
    for p in parts:
        bad = [i for i in p.inputs + p.outputs if not 0 <= i < n]
        if bad:
            raise JmpcError(f"hybrid part {p.model.name!r} names dims {bad} outside 0..{n - 1}")
        if not set(p.outputs) <= set(p.inputs):
            raise JmpcError(f"hybrid part {p.model.name!r}: outputs {p.outputs} must be among its inputs {p.inputs}")
        if seen & set(p.outputs):
            raise JmpcError(f"hybrid dims {sorted(seen & set(p.outputs))} are output by two parts")
        seen |= set(p.outputs)
    ins = [np.asarray(p.inputs) for p in parts]
    outs = [np.asarray(p.outputs) for p in parts]
    pos = [np.asarray([p.inputs.index(o) for o in p.outputs]) for p in parts]   # outputs within inputs

    def fit(dataset, key):
        keys = jax.random.split(key, len(parts))
        return tuple(p.model.fit(_slice_dataset(dataset, p.inputs), k) for p, k in zip(parts, keys))

    def init(params, x0):
        return HybridState(tuple(p.model.init(pp, x0[i]) for p, pp, i in zip(parts, params, ins)), x0)

    def update(params, z, u, x_next):
        zs = tuple(p.model.update(pp, zp, u, x_next[i]) for p, pp, zp, i in zip(parts, params, z.parts, ins))
        return HybridState(zs, x_next)

    def step(params, z, u):
        x_next = z.x
        for p, pp, zp, o, k in zip(parts, params, z.parts, outs, pos):
            pred = p.model.observe(pp, p.model.step(pp, zp, u))
            x_next = x_next.at[o].set(pred[k].astype(x_next.dtype))
        return update(params, z, u, x_next)

    def observe(params, z):
        return z.x

    tr = [p.model.traits for p in parts]
    traits = ModelTraits(markov=False, linear=all(t.linear for t in tr), differentiable=all(t.differentiable for t in tr),
                         jittable_fit=all(t.jittable_fit for t in tr), shardable_fit=False)
    return Model(name, fit, init, step, observe, update, traits)
