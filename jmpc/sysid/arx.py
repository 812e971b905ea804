"""ARX: linear autoregression on a window of k past states and controls (thesis eq. 3.1-3.2, 4.4).

x_{t+1} = A_j [x_t, ..., x_{t-j+1}, u_t, ..., u_{t-j+1}, 1] with j = min(count, k): separate
least-squares models of orders 1..k are fitted, and order j is used while only j states of
history are available (the first steps of a trajectory), order k once the window is full.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jmpc import _memo
from jmpc.sysid._common import weighted_lstsq
from jmpc.sysid.base import Model, ModelTraits
from jmpc.types import Component

TRAITS = ModelTraits(markov=False, linear=True, differentiable=True, jittable_fit=True)


class ARXParams(NamedTuple):
    coef: jax.Array  # (k, n, k*n + k*m + 1): row j-1 = order-j model, zero-padded features


class PaddedARXParams(NamedTuple):
    coef: jax.Array     # (K, n, K*n + K*m + 1): orders 1..K, features padded to K
    history: jax.Array  # () int: the order k in use once the window holds k states


class ARXState(NamedTuple):
    xs: jax.Array     # (k, n) states, newest first (x_t, x_{t-1}, ...)
    us: jax.Array     # (k, m) controls, newest first, u_{t-1}, ... (slot 0 filled at step time)
    count: jax.Array  # () float (dtype of x) holding an integer 1..k: valid states in xs
    #                   (a float so that jax.jacfwd over the whole state works)


def _features(xs, us, u, j, k):
    """Theta of order j padded to order k: window entries beyond j are zeroed."""
    keep = (jnp.arange(k) < j).astype(xs.dtype)[:, None]
    us_now = jnp.concatenate([u[None], us[:-1]], axis=0)  # (k, m): u_t, u_{t-1}, ...
    return jnp.concatenate([(xs * keep).reshape(-1), (us_now * keep).reshape(-1),
                            jnp.ones((1,), xs.dtype)])


@_memo.programs
def _build(history: int, padded: bool = False):
    """(fit, init, step, observe, update) for a window of ``history`` states; ``padded``: the order
    in use is ``params.history`` (traced) instead of the window length."""
    k = history

    def fit_orders(dataset):
        x = jnp.asarray(dataset.x)
        u = jnp.asarray(dataset.u).astype(x.dtype)
        lengths = jnp.asarray(dataset.lengths)
        N, T, m = u.shape
        n = x.shape[-1]
        # windows at every t: x_{t-i}, u_{t-i} for i = 0..k-1 (clipped at 0, masked by order)
        t = jnp.arange(T)
        lag = jnp.arange(k)
        idx = jnp.clip(t[:, None] - lag[None, :], 0, None)  # (T, k)
        X = x[:, idx]  # (N, T, k, n)
        U = u[:, idx]  # (N, T, k, m)
        Y = x[:, 1:].reshape(N * T, n)
        valid = (t[None, :] < lengths[:, None])  # (N, T)
        coefs = []
        for j in range(1, k + 1):
            keep = (lag < j).astype(x.dtype)
            F = jnp.concatenate([(X * keep[:, None]).reshape(N, T, k * n),
                                 (U * keep[:, None]).reshape(N, T, k * m),
                                 jnp.ones((N, T, 1), x.dtype)], axis=-1).reshape(N * T, -1)
            # order j uses transitions with j states of history (t >= j-1); order k all later ones
            w = (valid & (t[None, :] >= j - 1)).reshape(-1).astype(x.dtype)
            coefs.append(weighted_lstsq(F, Y, w).T)
        return jnp.stack(coefs)

    if padded:
        def fit(dataset, key, order):
            del key
            return PaddedARXParams(fit_orders(dataset), jnp.asarray(order, jnp.int32))
    else:
        def fit(dataset, key):
            del key
            return ARXParams(fit_orders(dataset))

    def init(params, x0):
        n = x0.shape[-1]
        m = (params.coef.shape[-1] - 1 - k * n) // k
        return ARXState(jnp.zeros((k, n), x0.dtype).at[0].set(x0), jnp.zeros((k, m), x0.dtype),
                        jnp.ones((), x0.dtype))

    def step(params, z, u):
        top = jnp.minimum(params.history, k) if padded else k
        j = jnp.minimum(z.count, top).astype(jnp.int32)
        theta = _features(z.xs, z.us, u, j, k)
        A = jax.lax.dynamic_index_in_dim(params.coef, j - 1, keepdims=False)
        x_next = (A @ theta).astype(z.xs.dtype)
        return update(params, z, u, x_next)

    def observe(params, z):
        return z.xs[0]

    def update(params, z, u, x_next):
        xs = jnp.concatenate([x_next[None].astype(z.xs.dtype), z.xs[:-1]], axis=0)
        us = jnp.concatenate([u[None].astype(z.us.dtype), z.us[:-1]], axis=0)
        return ARXState(xs, us, jax.lax.stop_gradient(jnp.minimum(z.count + 1, k)).astype(z.xs.dtype))

    return jax.jit(fit), init, step, observe, update


def arx(history: int = 4, pad: int | None = None) -> Model:
    """ARX model with a history window of ``history`` steps (thesis 4.2.1, eq. 4.4).

    Args:
      history: k >= 1, window length (static unless padded).
      pad: K >= k: a window of K with k as traced data (module docstring), so every k <= K shares
        one compiled program; params :class:`PaddedARXParams`.
    Returns:
      Model; ``params.coef`` (k, n, k n + k m + 1), state :class:`ARXState`.
    Example:
      >>> m = arx(history=2); p = m.fit(ds, key); x1 = m.observe(p, m.step(p, m.init(p, x0), u0))
      >>> m = arx(history=2, pad=6)     # the same predictions, the program of arx(6)
    """
    history = int(history)
    if history < 1:
        raise ValueError("history must be >= 1")
    if pad:
        if int(pad) < history:
            raise ValueError(f"history {history} exceeds the padded window {int(pad)}")
        fit_k, init, step, observe, update = _build(int(pad), True)
        fit = lambda dataset, key: fit_k(dataset, key, history)   # noqa: E731
        return Model(f"arx-padded{int(pad)}", fit, init, step, observe, update, TRAITS)
    fit, init, step, observe, update = _build(history)
    return Model(f"arx{history}", fit, init, step, observe, update, TRAITS)


def config_space(system=None):
    """Table 4.1: ``history`` in 1..10; ``history_max`` (a Constant, 0 = off): pad the window to it
    (one program for every history up to it; fixing ``history`` fixes it)."""
    from ConfigSpace import ConfigurationSpace, Constant, Integer
    cs = ConfigurationSpace(name="arx")
    cs.add([Integer("history", (1, 10), default=4), Constant("history_max", 0)])
    return cs


def _build_component(config, system=None):
    return arx(history=int(config["history"]), pad=int(config.get("history_max") or 0) or None)


COMPONENT = Component("model", "arx", config_space, _build_component, TRAITS, static=("history", "history_max"))
