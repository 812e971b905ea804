"""MLP: a feed-forward network predicting the normalised state change (thesis 4.2.1).

x_{t+1} = x_t + s_d * net(([x_t, u_t] - mu_v) / s_v) + mu_d, trained by Adam on the mean squared
error of the normalised change for a fixed budget of ``epochs`` (shuffled minibatches of
``batch_size``; with ``schedule="cosine"``, the tuning component's default, the step size decays from ``learnrate`` to ``learnrate/100`` along a
cosine over the whole budget, so a large initial rate still converges), as one ``lax.scan`` over
epochs and minibatches, so ``jax.vmap(fit)`` over keys
trains an ensemble in one call. The network is a plain tuple of (W, b) arrays; ``step`` is a
few matmuls.

Padded structure (issue 11): with declared maxima (``numhiddenlayers_max``,
``hiddensize{i}_max`` in the tuning space, :func:`mlp_padded`), depth, widths and the activation
(an index, ``lax.switch``) are traced data:
every layer is allocated at its maximum width, units beyond a layer's width are masked to zero
(their weights get zero gradients, so Adam never moves them), and one output head per possible
depth reads the last active layer. One compiled fit and one compiled controller then serve every
size up to the maxima, and a padded network trains to the same weights as the unpadded one drawn
from the same canonical initialisation (``mlp(..., init_max=...)``), to rounding.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from jmpc import _memo
from jmpc.sysid._common import transitions
from jmpc.sysid.base import Model, ModelTraits, markov_model
from jmpc.types import Component

TRAITS = ModelTraits(markov=True, linear=False, differentiable=True, jittable_fit=True, shardable_fit=True)

ACTIVATIONS = {"relu": jax.nn.relu, "selu": jax.nn.selu, "tanh": jnp.tanh, "sigmoid": jax.nn.sigmoid}
_ACT_NAMES = tuple(ACTIVATIONS)   # a padded MLP's activation is an index into this (traced data)


def _activate(index, h):
    """The activation ``_ACT_NAMES[index]`` of ``h``, ``index`` traced (``lax.switch``; under ``vmap``
    a select of the four, so configurations with different activations share one program)."""
    return jax.lax.switch(index, [ACTIVATIONS[a] for a in _ACT_NAMES], h)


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


def _delta(layers, v, act, n: int, affine: bool, net=None):
    """Normalised state change from normalised input v = [x, u] (..., n+m).

    Plain: net(v). Control-affine: f(x) + G(x) u with [f, vec G] = net(x), so the change is exactly
    linear in u (torque/force-driven mechanisms are) and extrapolates to controls larger than any
    in the data, where a plain network saturates.
    """
    net = net or _net
    if not affine:
        return net(layers, v, act)
    x, u = v[..., :n], v[..., n:]
    out = net(layers, x, act)
    G = out[..., n:].reshape(out.shape[:-1] + (n, u.shape[-1]))
    return out[..., :n] + jnp.einsum("...ij,...j->...i", G, u)


def _init_layers(key, sizes, dtype):
    keys = jax.random.split(key, len(sizes) - 1)
    return tuple((jax.random.normal(k, (a, b), dtype) * jnp.sqrt(1.0 / a).astype(dtype), jnp.zeros((b,), dtype))
                 for k, a, b in zip(keys, sizes[:-1], sizes[1:]))


_HEAD = 1000   # fold_in index of the output head's draw (after the hidden layers' 0, 1, ...)


def _canonical_weight(key, i: int, shape: tuple, fan_in, dtype):
    """Weight i of the canonical initialisation: drawn at the maximal ``shape`` (hidden i = 0, 1, ...;
    heads at ``_HEAD + depth``), scaled by the actual fan-in; a smaller layer takes its top-left block."""
    return jax.random.normal(jax.random.fold_in(key, i), shape, dtype) * jnp.sqrt(1.0 / fan_in).astype(dtype)


def _init_canonical(key, d_in: int, d_out: int, hidden: tuple, maxima: tuple, dtype):
    """Unpadded layers with the canonical draw of :func:`_init_padded` (sliced to ``hidden``)."""
    ins, maxin = (d_in, *hidden), (d_in, *maxima)
    layers = [(_canonical_weight(key, i, (maxin[i], maxima[i]), ins[i], dtype)[: ins[i], : hidden[i]],
               jnp.zeros((hidden[i],), dtype)) for i in range(len(hidden))]
    L = len(hidden)
    head = _canonical_weight(key, _HEAD + L, (maxima[L - 1], d_out), hidden[-1], dtype)[: hidden[-1]]
    return tuple(layers) + ((head, jnp.zeros((d_out,), dtype)),)


def _init_padded(key, d_in: int, d_out: int, widths, maxima: tuple, dtype):
    """(hidden layers at their maxima, one head per depth 1..L) of the canonical draw; ``widths``
    (L,) traced actual widths (fan-ins of the scale)."""
    ins = jnp.concatenate([jnp.asarray([d_in]), widths]).astype(dtype)
    maxin = (d_in, *maxima)
    hidden = tuple((_canonical_weight(key, i, (maxin[i], maxima[i]), ins[i], dtype), jnp.zeros((maxima[i],), dtype))
                   for i in range(len(maxima)))
    heads = tuple((_canonical_weight(key, _HEAD + i + 1, (maxima[i], d_out), ins[i + 1], dtype),
                   jnp.zeros((d_out,), dtype)) for i in range(len(maxima)))
    return hidden, heads


def _net_padded(p, v, act=None):
    """The padded network: masked hidden layers with activation ``p.act``, the head of layer
    ``p.depth`` read out."""
    del act   # the activation is p.act (traced)
    if p.act is None:
        raise ValueError("these padded MLP parameters carry no activation (saved by an older jmpc): refit the model")
    h, out = v, None
    for i, ((W, b), (Wo, bo), mask) in enumerate(zip(p.hidden, p.heads, p.units)):
        h = _activate(p.act, h @ W + b) * mask
        y = h @ Wo + bo
        out = y if out is None else jnp.where(p.depth == i + 1, y, out)
    return out


class PaddedMLPParams(NamedTuple):
    """Parameters of a padded MLP (:func:`mlp_padded`): layers at their maximum widths."""

    hidden: tuple      # ((W (d_in, M1), b (M1,)), (W (M1, M2), b (M2,)), ...) up to the maximum depth
    heads: tuple       # ((W (M_i, d_out), b (d_out,)) for depth i = 1..L)
    units: tuple       # (mask (M_i,)) of 0/1: the active units of layer i
    depth: jax.Array   # () int: the active depth
    v_mean: jax.Array
    v_std: jax.Array
    d_mean: jax.Array
    d_std: jax.Array
    act: jax.Array = None   # () int: the activation, an index into ``_ACT_NAMES``


@functools.lru_cache(maxsize=None)
def _step(activation: str, affine: bool = False):
    """The step for one activation (layer sizes come from the params pytree)."""
    act = ACTIVATIONS[activation]

    def step(params, x, u):
        v = (jnp.concatenate([x, u.astype(x.dtype)]) - params.v_mean) / params.v_std
        return x + _delta(params.layers, v, act, x.shape[-1], affine) * params.d_std + params.d_mean

    return step


def _build(hidden: tuple, activation: str, epochs: int, batch_size: int, schedule: str = "constant",
           controlaffine: bool = False, unroll: int = 1, init_width: int | None = None):
    """(step, jitted train) for one static structure, cached (positional/keyword calls share it)."""
    init_max = None if not init_width else (int(init_width),) * len(hidden)
    return _build_cached(tuple(hidden), activation, int(epochs), int(batch_size), schedule, bool(controlaffine),
                         max(int(unroll), 1), init_max)


def _train(dataset, key, learnrate, init, delta, epochs: int, batch_size: int, schedule: str, unroll: int):
    """Adam on the normalised state change (the module docstring's budget), inside a jitted fit.

    ``init(key, n, m, dtype) -> weights`` (a pytree), ``delta(weights, v) -> change``.
    Returns (weights, v_mean, v_std, d_mean, d_std).
    """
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
    weights = init(k_init, X.shape[1], U.shape[1], dtype)
    M = V.shape[0]
    bs = min(batch_size, M)
    nb = M // bs
    if schedule == "cosine":   # learnrate is traced: the schedule is arithmetic on it
        total = max(epochs * nb, 1)
        lr = lambda i: learnrate * (0.01 + 0.99 * 0.5 * (1.0 + jnp.cos(jnp.pi * jnp.minimum(i, total) / total)))
    else:
        lr = learnrate
    opt = optax.adam(lr)

    def loss(weights, v, d, wb):
        err = delta(weights, v) - d
        return (wb * (err ** 2).sum(-1)).sum() / jnp.maximum(wb.sum(), 1.0)

    def minibatch(carry, idx):
        weights, st = carry
        g = jax.grad(loss)(weights, Vn[idx], Dn[idx], w[idx])
        upd, st = opt.update(g, st, weights)
        return (optax.apply_updates(weights, upd), st), None

    def epoch(carry, k):
        perm = jax.random.permutation(k, M)[: nb * bs].reshape(nb, bs)
        return jax.lax.scan(minibatch, carry, perm, unroll=min(unroll, nb))[0], None

    (weights, _), _ = jax.lax.scan(epoch, (weights, opt.init(weights)), jax.random.split(k_shuffle, epochs))
    return weights, vm, vs, dm, ds


def _out_size(n: int, m: int, affine: bool) -> tuple[int, int]:
    """(input, output) widths of the network: [x, u] -> change, or x -> [f, vec G] (control-affine)."""
    return (n, n * (1 + m)) if affine else (n + m, n)


@_memo.programs
def _build_cached(hidden: tuple, activation: str, epochs: int, batch_size: int, schedule: str, affine: bool,
                  unroll: int = 1, init_max: tuple | None = None):
    act = ACTIVATIONS[activation]
    step = _step(activation, affine)

    def init(key, n, m, dtype):
        d_in, d_out = _out_size(n, m, affine)
        if init_max is not None:   # the canonical draw that a padded network of these maxima makes
            return _init_canonical(key, d_in, d_out, hidden, init_max, dtype)
        return _init_layers(key, (d_in, *hidden, d_out), dtype)

    @jax.jit
    def train(dataset, key, learnrate):
        n = dataset.x.shape[-1]
        delta = lambda layers, v: _delta(layers, v, act, n, affine)
        return MLPParams(*_train(dataset, key, learnrate, init, delta, epochs, batch_size, schedule, unroll))

    return step, train


@functools.lru_cache(maxsize=None)
def _step_padded(affine: bool = False):
    def step(params, x, u):
        v = (jnp.concatenate([x, u.astype(x.dtype)]) - params.v_mean) / params.v_std
        return x + _delta(params, v, None, x.shape[-1], affine, _net_padded) * params.d_std + params.d_mean

    return step


@_memo.programs
def _build_padded(maxima: tuple, epochs: int, batch_size: int, schedule: str, affine: bool, unroll: int = 1):
    """(step, jitted ``train(dataset, key, learnrate, widths, depth, act)``) for every network up to
    ``maxima`` and every activation (``act``: an index into ``_ACT_NAMES``)."""
    L = len(maxima)

    @jax.jit
    def train(dataset, key, learnrate, widths, depth, act):
        n = dataset.x.shape[-1]
        widths = jnp.asarray(widths, jnp.int32)
        units = tuple((jnp.arange(M) < widths[i]).astype(dataset.x.dtype) for i, M in enumerate(maxima))

        def init(key, n, m, dtype):
            d_in, d_out = _out_size(n, m, affine)
            return _init_padded(key, d_in, d_out, widths, maxima, dtype)

        act = jnp.asarray(act, jnp.int32)

        def delta(weights, v):
            p = PaddedMLPParams(*weights, units, depth, None, None, None, None, act)
            return _delta(p, v, None, n, affine, _net_padded)

        (hidden, heads), vm, vs, dm, ds = _train(dataset, key, learnrate, init, delta, epochs, batch_size,
                                                 schedule, unroll)
        return PaddedMLPParams(hidden, heads, units, jnp.asarray(depth, jnp.int32), vm, vs, dm, ds, act)

    assert L >= 1
    return _step_padded(affine), train


def mlp(numhiddenlayers: int = 2, hiddensize1: int = 128, hiddensize2: int = 128, hiddensize3: int = 128,
        hiddensize4: int = 128, activation: str = "tanh", learnrate: float = 1e-2,
        epochs: int = 30, batch_size: int = 256, schedule: str = "constant", controlaffine: bool = False,
        unroll: int = 1, pad: tuple[int, int] | None = None, init_width: int | None = None) -> Model:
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
      pad: ``(depth_max, width_max)``: allocate ``depth_max`` layers of ``width_max`` units and
        treat ``numhiddenlayers``, the widths and the activation as traced data (masked; the
        activation an index): every size and activation up to the
        maxima shares one compiled fit and one compiled controller (params
        :class:`PaddedMLPParams`). It costs the run time of the maximal network.
      init_width: draw the initial weights as a padded network of this width would (the
        canonical draw of :func:`_init_padded`), so ``mlp(..., init_width=W)`` and
        ``mlp(..., pad=(L, W))`` train to the same network. Default: the plain draw.
    Returns:
      Markov Model; params :class:`MLPParams` (:class:`PaddedMLPParams` when padded); jittable and
      vmappable ``fit``.
    Example:
      >>> m = mlp(numhiddenlayers=1, hiddensize1=64); p = m.fit(ds, key)
      >>> m = mlp(2, 32, 64, pad=(3, 128))      # one program for every net up to 3 x 128
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}")
    if schedule not in ("cosine", "constant"):
        raise ValueError("schedule must be 'cosine' or 'constant'")
    sizes = tuple(int(s) for s in (hiddensize1, hiddensize2, hiddensize3, hiddensize4)[: int(numhiddenlayers)])
    tag = f"{activation}{'-affine' if controlaffine else ''}"
    if pad is not None:
        depth_max, width_max = int(pad[0]), int(pad[1])
        if not 1 <= len(sizes) <= depth_max or max(sizes) > width_max or min(sizes) < 1:
            raise ValueError(f"MLP {sizes} does not fit the padded maxima: {depth_max} layers of {width_max} units")
        step, train = _build_padded((width_max,) * depth_max, int(epochs), int(batch_size), schedule,
                                    bool(controlaffine), max(int(unroll), 1))
        widths = jnp.asarray(sizes + (width_max,) * (depth_max - len(sizes)), jnp.int32)
        hyper = (jnp.asarray(learnrate), widths, jnp.asarray(len(sizes), jnp.int32),
                 jnp.asarray(_ACT_NAMES.index(activation), jnp.int32))
    else:
        step, train = _build(sizes, activation, int(epochs), int(batch_size), schedule, bool(controlaffine), unroll,
                             init_width)
        hyper = (jnp.asarray(learnrate),)

    def fit(dataset, key):
        return train(dataset, key, *hyper)

    # the name is part of the compiled closed loop's key: a padded one leaves the activation out
    affine = "-affine" if controlaffine else ""
    name = f"mlp-padded{pad[0]}x{pad[1]}{affine}" if pad is not None else f"mlp{sizes}{tag}"
    return markov_model(name, fit, step, TRAITS, _fit_with(train), hyper)


@_memo.programs
def _fit_with(train):
    """``fit_with(dataset, key, hyper)`` of a compiled ``train`` (one object per train: shared by
    every model of that structure, so :func:`jmpc.sysid.base.fit_population` can vmap them)."""
    return lambda dataset, key, hyper: train(dataset, key, *hyper)


def config_space(system=None):
    """Table 4.1: numhiddenlayers 1..4, hiddensize1..4 (16..256, active by layer count),
    activation, learnrate (log 1e-5..1e-1; default 1e-2, which the cosine-decayed 30-epoch budget
    trains well, see docs/results/tuning.md); plus jmpc's ``controlaffine`` (no | yes, default
    no: the thesis's plain network)."""
    from ConfigSpace import Categorical, ConfigurationSpace, Constant, Float, GreaterThanCondition, Integer
    cs = ConfigurationSpace(name="mlp")
    nl = Integer("numhiddenlayers", (1, 4), default=2)
    hs = [Integer(f"hiddensize{i}", (16, 256), default=128, log=True) for i in range(1, 5)]
    cs.add([nl, *hs, Categorical("activation", ["relu", "selu", "tanh", "sigmoid"], default="tanh"),
            Float("learnrate", (1e-5, 1e-1), default=1e-2, log=True),
            Categorical("controlaffine", ["no", "yes"], default="no")])
    cs.add([GreaterThanCondition(hs[i], nl, i) for i in range(1, 4)])
    # padded maxima (0 = off: each size its own program). Set both, e.g. --fix mlp:numhiddenlayers_max=2
    # --fix mlp:hiddensize_max=128, for one program over every size up to them (the sizes' ranges
    # shrink to the maxima); off by default: on this CPU a padded 4 x 256 fit costs 9x a 2 x 64 one.
    cs.add([Constant("numhiddenlayers_max", 0), Constant("hiddensize_max", 0)])
    return cs


def builder(epochs: int = 30, batch_size: int = 256, schedule: str = "cosine"):
    """``build(config, system)`` with a fixed training budget.

    The budget is not tuned (it is not in Table 4.1); a config dict given directly (e.g. a
    surrogate's) may override it with ``epochs``,
    ``batch_size`` and ``schedule`` keys.
    """
    def build(config, system=None) -> Model:
        c = dict(config)
        depth_max, width_max = int(c.get("numhiddenlayers_max") or 0), int(c.get("hiddensize_max") or 0)
        if bool(depth_max) != bool(width_max):
            raise ValueError("a padded MLP needs both numhiddenlayers_max and hiddensize_max (0 = unpadded)")
        return mlp(int(c["numhiddenlayers"]), *(int(c.get(f"hiddensize{i}", 128)) for i in range(1, 5)),
                   pad=(depth_max, width_max) if depth_max else None, init_width=int(c.get("init_width") or 0) or None,
                   activation=c["activation"], learnrate=float(c["learnrate"]), epochs=int(c.get("epochs", epochs)),
                   batch_size=int(c.get("batch_size", batch_size)), schedule=str(c.get("schedule", schedule)),
                   controlaffine=str(c.get("controlaffine", False)).lower() in ("true", "yes", "1"))
    return build


def unpadded_config(config: dict) -> dict:
    """The unpadded MLP that trains to the same network as a padded one (``init_width``: the padded
    draw, :func:`mlp`), its maxima dropped; an unpadded configuration is returned unchanged."""
    c = dict(config)
    depth_max, width_max = c.pop("numhiddenlayers_max", 0), c.pop("hiddensize_max", 0)
    if not (depth_max and width_max):
        return dict(config)
    return {**c, "init_width": int(width_max)}


COMPONENT = Component("model", "mlp", config_space, builder(), TRAITS,
                      static=("numhiddenlayers", "hiddensize1", "hiddensize2", "hiddensize3", "hiddensize4",
                              "numhiddenlayers_max", "hiddensize_max", "activation", "controlaffine", "init_width"),
                      padded_by={"activation": "hiddensize_max"},   # padded: the activation is an index
                      unpadded=unpadded_config)
