"""MLP: a feed-forward network predicting the normalised state change (thesis 4.2.1).

x_{t+1} = x_t + s_d * net(([x_t, u_t] - mu_v) / s_v) + mu_d, trained by Adam on the mean squared
error of the normalised change for a fixed budget of ``epochs`` (shuffled minibatches of
``batch_size``; with ``schedule="cosine"``, the tuning component's default, the step size decays from ``learnrate`` to ``learnrate/100`` along a
cosine over the whole budget, so a large initial rate still converges), as one ``lax.scan`` over
epochs and minibatches, so ``jax.vmap(fit)`` over keys
trains an ensemble in one call. The network is a plain tuple of (W, b) arrays; ``step`` is a
few matmuls.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from jmpc.sysid._common import transitions
from jmpc.sysid.base import Model, ModelTraits, markov_model
from jmpc.types import Component

TRAITS = ModelTraits(markov=True, linear=False, differentiable=True, jittable_fit=True, shardable_fit=True)

ACTIVATIONS = {"relu": jax.nn.relu, "selu": jax.nn.selu, "tanh": jnp.tanh, "sigmoid": jax.nn.sigmoid}


class MLPParams(NamedTuple):
    layers: tuple   # ((W (d_in, h1), b (h1,)), ..., (W (h_L, n), b (n,)))
    v_mean: jax.Array  # (n+m,) input mean
    v_std: jax.Array   # (n+m,) input std
    d_mean: jax.Array  # (n,) state-change mean
    d_std: jax.Array   # (n,) state-change std


def _net(layers, v, act):
    for W, b in layers[:-1]:
        v = act(v @ W + b)
    W, b = layers[-1]
    return v @ W + b


def _delta(layers, v, act, n: int, affine: bool):
    """Normalised state change from normalised input v = [x, u] (..., n+m).

    Plain: net(v). Control-affine: f(x) + G(x) u with [f, vec G] = net(x), so the change is exactly
    linear in u (torque/force-driven mechanisms are) and extrapolates to controls larger than any
    in the data, where a plain network saturates.
    """
    if not affine:
        return _net(layers, v, act)
    x, u = v[..., :n], v[..., n:]
    out = _net(layers, x, act)
    G = out[..., n:].reshape(out.shape[:-1] + (n, u.shape[-1]))
    return out[..., :n] + jnp.einsum("...ij,...j->...i", G, u)


def _init_layers(key, sizes, dtype):
    keys = jax.random.split(key, len(sizes) - 1)
    return tuple((jax.random.normal(k, (a, b), dtype) * jnp.sqrt(1.0 / a).astype(dtype), jnp.zeros((b,), dtype))
                 for k, a, b in zip(keys, sizes[:-1], sizes[1:]))


@functools.lru_cache(maxsize=None)
def _step(activation: str, affine: bool = False):
    """The step for one activation (layer sizes come from the params pytree)."""
    act = ACTIVATIONS[activation]

    def step(params, x, u):
        v = (jnp.concatenate([x, u.astype(x.dtype)]) - params.v_mean) / params.v_std
        return x + _delta(params.layers, v, act, x.shape[-1], affine) * params.d_std + params.d_mean

    return step


def _build(hidden: tuple, activation: str, epochs: int, batch_size: int, schedule: str = "constant",
           controlaffine: bool = False, unroll: int = 1):
    """(step, jitted train) for one static structure, cached (positional/keyword calls share it)."""
    return _build_cached(tuple(hidden), activation, int(epochs), int(batch_size), schedule, bool(controlaffine),
                         max(int(unroll), 1))


@functools.lru_cache(maxsize=None)
def _build_cached(hidden: tuple, activation: str, epochs: int, batch_size: int, schedule: str, affine: bool,
                  unroll: int = 1):
    act = ACTIVATIONS[activation]
    step = _step(activation, affine)

    @jax.jit
    def train(dataset, key, learnrate):
        X, U, Xn, w = transitions(dataset)
        dtype = X.dtype
        V = jnp.concatenate([X, U], axis=1)
        Dl = Xn - X
        wsum = jnp.maximum(w.sum(), 1.0)
        mean = lambda A: (A * w[:, None]).sum(0) / wsum
        std = lambda A, mu: jnp.sqrt((((A - mu) ** 2) * w[:, None]).sum(0) / wsum) + 1e-6
        vm, dm = mean(V), mean(Dl)
        vs, ds = std(V, vm), std(Dl, dm)
        Vn, Dn = (V - vm) / vs, (Dl - dm) / ds
        k_init, k_shuffle = jax.random.split(key)
        n, m = X.shape[1], U.shape[1]
        sizes = (n, *hidden, n * (1 + m)) if affine else (n + m, *hidden, n)
        layers = _init_layers(k_init, sizes, dtype)
        M = V.shape[0]
        bs = min(batch_size, M)
        nb = M // bs
        if schedule == "cosine":   # learnrate is traced: the schedule is arithmetic on it
            total = max(epochs * nb, 1)
            lr = lambda i: learnrate * (0.01 + 0.99 * 0.5 * (1.0 + jnp.cos(jnp.pi * jnp.minimum(i, total) / total)))
        else:
            lr = learnrate
        opt = optax.adam(lr)

        def loss(layers, v, d, wb):
            err = _delta(layers, v, act, n, affine) - d
            return (wb * (err ** 2).sum(-1)).sum() / jnp.maximum(wb.sum(), 1.0)

        def minibatch(carry, idx):
            layers, st = carry
            g = jax.grad(loss)(layers, Vn[idx], Dn[idx], w[idx])
            upd, st = opt.update(g, st, layers)
            return (optax.apply_updates(layers, upd), st), None

        def epoch(carry, k):
            perm = jax.random.permutation(k, M)[: nb * bs].reshape(nb, bs)
            return jax.lax.scan(minibatch, carry, perm, unroll=min(unroll, nb))[0], None

        (layers, _), _ = jax.lax.scan(epoch, (layers, opt.init(layers)), jax.random.split(k_shuffle, epochs))
        return MLPParams(layers, vm, vs, dm, ds)

    return step, train


def mlp(numhiddenlayers: int = 2, hiddensize1: int = 128, hiddensize2: int = 128, hiddensize3: int = 128,
        hiddensize4: int = 128, activation: str = "tanh", learnrate: float = 1e-2,
        epochs: int = 30, batch_size: int = 256, schedule: str = "constant", controlaffine: bool = False,
        unroll: int = 1) -> Model:
    """MLP model of the state change (thesis 4.2.1, Table 4.1).

    Args:
      numhiddenlayers: 1..4; hiddensize1..4: widths of the active layers.
      activation: relu | selu | tanh | sigmoid.  learnrate: Adam step size (traced).
      epochs, batch_size: fixed training budget (static).
      schedule: ``constant`` or ``cosine`` (decay learnrate -> learnrate/100 over the budget; the
        tuning component's default, see :func:`builder`).
      controlaffine: predict the change as f(x) + G(x) u (static; see :func:`_delta`): the right
        structure for force- or torque-driven mechanisms, and it extrapolates in u.
      unroll: minibatch steps per training-loop iteration (static ``lax.scan`` unroll). Changes
        speed only, results equal to rounding; 1 was fastest on CPU and on an H200
        (benchmarks/fit_speed.py, docs/results/speed.md).
    Returns:
      Markov Model; params :class:`MLPParams`; jittable and vmappable ``fit``.
    Example:
      >>> m = mlp(numhiddenlayers=1, hiddensize1=64); p = m.fit(ds, key)
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}")
    if schedule not in ("cosine", "constant"):
        raise ValueError("schedule must be 'cosine' or 'constant'")
    sizes = (hiddensize1, hiddensize2, hiddensize3, hiddensize4)[: int(numhiddenlayers)]
    step, train = _build(tuple(int(s) for s in sizes), activation, int(epochs), int(batch_size), schedule,
                         bool(controlaffine), unroll)

    def fit(dataset, key):
        return train(dataset, key, learnrate)

    return markov_model(f"mlp{sizes}{activation}{'-affine' if controlaffine else ''}", fit, step, TRAITS)


def config_space(system=None):
    """Table 4.1: numhiddenlayers 1..4, hiddensize1..4 (16..256, active by layer count),
    activation, learnrate (log 1e-5..1e-1; default 1e-2, which the cosine-decayed 30-epoch budget
    trains well, see docs/results/tuning.md); plus jmpc's ``controlaffine`` (no | yes, default
    no: the thesis's plain network)."""
    from ConfigSpace import Categorical, ConfigurationSpace, Float, GreaterThanCondition, Integer
    cs = ConfigurationSpace(name="mlp")
    nl = Integer("numhiddenlayers", (1, 4), default=2)
    hs = [Integer(f"hiddensize{i}", (16, 256), default=128, log=True) for i in range(1, 5)]
    cs.add([nl, *hs, Categorical("activation", ["relu", "selu", "tanh", "sigmoid"], default="tanh"),
            Float("learnrate", (1e-5, 1e-1), default=1e-2, log=True),
            Categorical("controlaffine", ["no", "yes"], default="no")])
    cs.add([GreaterThanCondition(hs[i], nl, i) for i in range(1, 4)])
    return cs


def builder(epochs: int = 30, batch_size: int = 256, schedule: str = "cosine"):
    """``build(config, system)`` with a fixed training budget.

    The budget is not tuned (it is not in Table 4.1); a config dict given directly (e.g. a
    surrogate's) may override it with ``epochs``,
    ``batch_size`` and ``schedule`` keys.
    """
    def build(config, system=None) -> Model:
        c = dict(config)
        return mlp(int(c["numhiddenlayers"]), *(int(c.get(f"hiddensize{i}", 128)) for i in range(1, 5)),
                   activation=c["activation"], learnrate=float(c["learnrate"]), epochs=int(c.get("epochs", epochs)),
                   batch_size=int(c.get("batch_size", batch_size)), schedule=str(c.get("schedule", schedule)),
                   controlaffine=str(c.get("controlaffine", False)).lower() in ("true", "yes", "1"))
    return build


COMPONENT = Component("model", "mlp", config_space, builder(), TRAITS,
                      static=("numhiddenlayers", "hiddensize1", "hiddensize2", "hiddensize3", "hiddensize4",
                              "activation", "controlaffine"))
