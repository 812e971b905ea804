"""Koopman: a linear operator on a lifted state (thesis 4.2.1).

z = psi(x) = [x, x^2, ..., x^D (elementwise), sin(w x), cos(w x) for w = 1..F]; the model is
z_{t+1} = A z_t + B u_t + c, fitted by least squares on psi(x_{t+1}); observe(z) = z[:n].
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jmpc.sysid._common import transitions, weighted_lstsq
from jmpc.sysid._features import basis_space, flag, fourier
from jmpc.sysid.base import Model, ModelTraits
from jmpc.types import Component

TRAITS = ModelTraits(markov=False, linear=True, differentiable=True, jittable_fit=True)


class KoopmanParams(NamedTuple):
    A: jax.Array  # (s, s) lifted-state operator
    B: jax.Array  # (s, m) control matrix
    c: jax.Array  # (s,) offset


@functools.lru_cache(maxsize=None)
def _build(polydegree: int, trigfreq: int):
    def lift(x):
        parts = [x] + [x ** p for p in range(2, polydegree + 1)]
        if trigfreq:
            parts.append(fourier(x, trigfreq))
        return jnp.concatenate(parts)

    def fit(dataset, key):
        del key
        X, U, Xn, w = transitions(dataset)
        Z, Zn = jax.vmap(lift)(X), jax.vmap(lift)(Xn)
        s = Z.shape[1]
        F = jnp.concatenate([Z, U, jnp.ones((Z.shape[0], 1), Z.dtype)], axis=1)
        W = weighted_lstsq(F, Zn, w).T  # (s, s + m + 1)
        return KoopmanParams(W[:, :s], W[:, s:-1], W[:, -1])

    def init(params, x0):
        return lift(x0)

    def step(params, z, u):
        return params.A @ z + params.B @ u.astype(z.dtype) + params.c

    def observe(params, z):
        return z[: z.shape[0] // (polydegree + 2 * trigfreq)]  # s = n (D + 2 F)

    def update(params, z, u, x_next):
        return lift(x_next)

    return jax.jit(fit), init, step, observe, update


def koopman(usepolybasis: bool = False, polydegree: int = 2, usetrigbasis: bool = False,
            trigfreq: int = 1) -> Model:
    """Koopman operator model with optional polynomial and trigonometric bases (thesis 4.2.1).

    Args:
      usepolybasis: add x^2..x^polydegree (elementwise). polydegree: 2..8.
      usetrigbasis: add sin(w x), cos(w x), w = 1..trigfreq. trigfreq: 1..8.
    Returns:
      Model with z (s,) the lifted state; ``linear`` in (z, u).
    Example:
      >>> m = koopman(usetrigbasis=True, trigfreq=2)
    """
    d = int(polydegree) if usepolybasis else 1
    f = int(trigfreq) if usetrigbasis else 0
    fit, init, step, observe, update = _build(d, f)
    return Model(f"koopman(p{d},t{f})", fit, init, step, observe, update, TRAITS)


def config_space(system=None):
    """Table 4.1: usepolybasis, polydegree (2..8 | usepolybasis), usetrigbasis, trigfreq (1..8 | usetrigbasis)."""
    return basis_space("koopman")


def build(config, system=None) -> Model:
    """Model for a configuration of :func:`config_space`."""
    return koopman(flag(config.get("usepolybasis", False)), int(config.get("polydegree", 2)),
                   flag(config.get("usetrigbasis", False)), int(config.get("trigfreq", 1)))


COMPONENT = Component("model", "koopman", config_space, build, TRAITS,
                      static=("usepolybasis", "polydegree", "usetrigbasis", "trigfreq"))
