"""Koopman: a linear operator on a lifted state (thesis 4.2.1).

z = psi(x) = [x, x^2, ..., x^D (elementwise), sin(w x), cos(w x) for w = 1..F]; the model is
z_{t+1} = A z_t + B u_t + c, fitted by least squares on psi(x_{t+1}); observe(z) = z[:n].

Padded basis (issue 11): with declared maxima ``polydegree_max`` and/or ``trigfreq_max``
(Constants in the tuning space, 0 = off), x is lifted to the maximal basis (powers up to
``polydegree_max``, frequencies up to ``trigfreq_max``) and the features the configuration does not
choose are masked to 0 (``PaddedKoopmanParams.mask``, from the traced degree and frequency). Their
columns of the least-squares fit are then zero, and so are their targets, so the fit
(:func:`jmpc.sysid._common.weighted_lstsq`: zero columns get exactly zero coefficients) gives the
unpadded A, B, c on the chosen block and exact zeros elsewhere: the extra lifted dimensions have
zero dynamics, no control input and no cost (the cost reads ``observe(z) = z[:n]``), so LQR and
iLQR plan the unpadded controls. One compiled fit (``fit_with``, vmappable over bases) and one
compiled controller then serve every basis up to the maxima. Caveat: masking multiplies, so a
masked feature that overflows (x^D of a diverging state) gives 0 * inf = NaN.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jmpc import _memo
from jmpc.sysid._common import transitions, weighted_lstsq
from jmpc.sysid._features import PADDED_BY, basis_space, check_maxima, embedding, flag, fourier, fourier_ids
from jmpc.sysid.base import Model, ModelTraits
from jmpc.types import Component

TRAITS = ModelTraits(markov=False, linear=True, differentiable=True, jittable_fit=True)


class KoopmanParams(NamedTuple):
    A: jax.Array  # (s, s) lifted-state operator
    B: jax.Array  # (s, m) control matrix
    c: jax.Array  # (s,) offset


class PaddedKoopmanParams(NamedTuple):
    A: jax.Array     # (S, S) over the maximal basis, zero rows/columns off the chosen features
    B: jax.Array     # (S, m)
    c: jax.Array     # (S,)
    mask: jax.Array  # (S,) 0/1 (dtype of x): the chosen features of the maximal lift


def feature_ids(n: int, polydegree: int, trigfreq: int) -> list:
    """Hashable ids of the lift's components in order: ``("pow", i, p)`` for x_i^p, then the
    Fourier ids ``("sin" | "cos", i, w)`` (:func:`jmpc.sysid._features.fourier_ids`)."""
    return [("pow", i, p) for p in range(1, polydegree + 1) for i in range(n)] + fourier_ids(n, trigfreq)


def columns(n: int, chosen: tuple, maximal: tuple) -> np.ndarray:
    """Index of each chosen lifted component ((degree, frequency) ``chosen``) in the maximal lift."""
    return embedding(feature_ids(n, *chosen), feature_ids(n, *maximal))


def _lift(x, polydegree: int, trigfreq: int):
    parts = [x] + [x ** p for p in range(2, polydegree + 1)]
    if trigfreq:
        parts.append(fourier(x, trigfreq))
    return jnp.concatenate(parts)


def _fit_lifted(dataset, lift):
    X, U, Xn, w = transitions(dataset)
    Z, Zn = jax.vmap(lift)(X), jax.vmap(lift)(Xn)
    s = Z.shape[1]
    F = jnp.concatenate([Z, U, jnp.ones((Z.shape[0], 1), Z.dtype)], axis=1)
    W = weighted_lstsq(F, Zn, w).T  # (s, s + m + 1)
    return W[:, :s], W[:, s:-1], W[:, -1]


@_memo.programs
def _build(polydegree: int, trigfreq: int):
    def lift(x):
        return _lift(x, polydegree, trigfreq)

    def fit(dataset, key):
        del key
        return KoopmanParams(*_fit_lifted(dataset, lift))

    def init(params, x0):
        return lift(x0)

    def step(params, z, u):
        return params.A @ z + params.B @ u.astype(z.dtype) + params.c

    def observe(params, z):
        return z[: z.shape[0] // (polydegree + 2 * trigfreq)]  # s = n (D + 2 F)

    def update(params, z, u, x_next):
        return lift(x_next)

    return jax.jit(fit), init, step, observe, update


def _mask(n: int, polydegree: int, trigfreq: int, degree, freq, dtype):
    """(S,) 0/1 of the maximal lift: powers p <= ``degree``, frequencies w <= ``freq`` (traced)."""
    ids = feature_ids(n, polydegree, trigfreq)
    p = jnp.asarray([f[2] if f[0] == "pow" else 0 for f in ids])
    w = jnp.asarray([f[2] if f[0] != "pow" else 0 for f in ids])
    return (((p >= 1) & (p <= degree)) | ((w >= 1) & (w <= freq))).astype(dtype)


@_memo.programs
def _build_padded(polydegree: int, trigfreq: int):
    """(fit_with, init, step, observe, update) over the maximal basis (``polydegree``, ``trigfreq``);
    ``fit_with(dataset, key, (degree, freq))`` with the chosen degree and frequency traced."""
    _, _, step, observe, _ = _build(polydegree, trigfreq)   # the same affine step and z[:n]

    def lift(params, x):
        return params.mask * _lift(x, polydegree, trigfreq)

    @jax.jit
    def fit_with(dataset, key, hyper):
        del key
        degree, freq = hyper
        n = dataset.x.shape[-1]
        mask = _mask(n, polydegree, trigfreq, degree, freq, jnp.asarray(dataset.x).dtype)
        A, B, c = _fit_lifted(dataset, lambda x: mask * _lift(x, polydegree, trigfreq))
        return PaddedKoopmanParams(A, B, c, mask)

    def init(params, x0):
        return lift(params, x0)

    def update(params, z, u, x_next):
        return lift(params, x_next)

    return fit_with, init, step, observe, update


def koopman(usepolybasis: bool = False, polydegree: int = 2, usetrigbasis: bool = False,
            trigfreq: int = 1, polydegree_max: int = 0, trigfreq_max: int = 0) -> Model:
    """Koopman operator model with optional polynomial and trigonometric bases (thesis 4.2.1).

    Args:
      usepolybasis: add x^2..x^polydegree (elementwise). polydegree: 2..8.
      usetrigbasis: add sin(w x), cos(w x), w = 1..trigfreq. trigfreq: 1..8.
      polydegree_max, trigfreq_max: 0 (off) or padded maxima (module docstring): lift to powers
        up to ``polydegree_max`` / frequencies up to ``trigfreq_max`` with the unchosen ones masked,
        so every basis up to them shares one compiled fit and controller.
    Returns:
      Model with z (s,) the lifted state; ``linear`` in (z, u); params :class:`KoopmanParams`
      (:class:`PaddedKoopmanParams` when padded, with ``fit_with`` and its traced ``hyper`` =
      (degree, frequency)).
    Raises:
      ValueError: ``polydegree`` or ``trigfreq`` in use beyond its declared maximum.
    Example:
      >>> m = koopman(usetrigbasis=True, trigfreq=2)
      >>> m = koopman(usetrigbasis=True, trigfreq=1, polydegree_max=3, trigfreq_max=2)   # same predictions
    """
    d = int(polydegree) if usepolybasis else 1
    f = int(trigfreq) if usetrigbasis else 0
    pmax, tmax = int(polydegree_max or 0), int(trigfreq_max or 0)
    check_maxima(d, f, pmax, tmax)
    if pmax or tmax:
        D, F = pmax or d, tmax or f
        fit_with, init, step, observe, update = _build_padded(D, F)
        hyper = (jnp.asarray(d, jnp.int32), jnp.asarray(f, jnp.int32))
        fit = lambda dataset, key: fit_with(dataset, key, hyper)   # noqa: E731
        return Model(f"koopman-padded(p{D},t{F})", fit, init, step, observe, update, TRAITS, fit_with, hyper)
    fit, init, step, observe, update = _build(d, f)
    return Model(f"koopman(p{d},t{f})", fit, init, step, observe, update, TRAITS)


def config_space(system=None):
    """Table 4.1: usepolybasis, polydegree (2..8 | usepolybasis), usetrigbasis, trigfreq (1..8 |
    usetrigbasis); the padded maxima ``polydegree_max``, ``trigfreq_max`` (Constants, 0 = off)."""
    return basis_space("koopman")


def build(config, system=None) -> Model:
    """Model for a configuration of :func:`config_space` (a missing maximum reads as 0: unpadded)."""
    return koopman(flag(config.get("usepolybasis", False)), int(config.get("polydegree", 2)),
                   flag(config.get("usetrigbasis", False)), int(config.get("trigfreq", 1)),
                   polydegree_max=int(config.get("polydegree_max") or 0),
                   trigfreq_max=int(config.get("trigfreq_max") or 0))


COMPONENT = Component("model", "koopman", config_space, build, TRAITS,
                      static=("usepolybasis", "polydegree", "usetrigbasis", "trigfreq", "polydegree_max", "trigfreq_max"),
                      padded_by=PADDED_BY)
