"""SINDy: sparse regression on a feature library, fitted by pysindy, stepped in pure JAX (thesis 4.2.1).

x_{t+1} = Xi Theta([x_t, u_t]) with Theta the concatenation of
  - polynomial terms of [x, u] up to ``polydegree`` (degree 1 with bias when ``usepolybasis`` is off),
  - Fourier terms sin(w x_i), cos(w x_i), w = 1..``trigfreq`` of the *state* only (``usetrigbasis``),
  - optionally (``triginteraction``) the products of those Fourier terms with each of [x, u]
    (what a swing-up needs, e.g. u cos(theta)),
and Xi found by pysindy's ``DiscreteSINDy`` with sequentially thresholded least squares (STLSQ,
``threshold``). ``fit`` runs pysindy (NumPy, not jittable); ``step`` rebuilds Theta in JAX in
pysindy's feature order, so predictions match pysindy's own ``predict``.

Padded basis (issue 11): with declared maxima ``polydegree_max`` and/or ``trigfreq_max``
(Constants in the tuning space, 0 = off), the step evaluates the *maximal* library (polynomial
degree ``polydegree_max`` over [x, u]; Fourier up to ``trigfreq_max`` on x with the interaction
products), and the coefficients pysindy fits on the chosen library (unchanged) are scattered into
the maximal library's columns by feature identity (:func:`jmpc.sysid._features.embedding`), zeros
elsewhere. The params' shape then depends only on the maxima, so every basis up to them shares one
step function and one compiled controller; the chosen flags and sizes (``usepolybasis``,
``polydegree``, ``usetrigbasis``, ``trigfreq``, ``triginteraction``) only change the fit.
Predictions, rollouts and Jacobians equal the unpadded model's to rounding. Caveat: an unchosen
feature still gets evaluated, so where it overflows (a high-degree monomial in a diverging
rollout) its zero coefficient gives 0 * inf = NaN where the unpadded model would be finite (or
inf) — such a rollout has diverged anyway.
"""
from __future__ import annotations

import functools
import math
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.errors import JmpcError
from jmpc.sysid._features import (PADDED_BY, basis_space, check_maxima, embedding, flag, fourier, fourier_ids,
                                  polynomial, polynomial_ids, polynomial_powers, tensor, tensor_ids)
from jmpc.sysid.base import Model, ModelTraits, markov_model
from jmpc.types import Component

TRAITS = ModelTraits(markov=True, linear=False, differentiable=True, jittable_fit=False)


#: the largest library pysindy is asked to fit. Its least squares cost about samples x features^2
#: per STLSQ pass: a polynomial of degree 8 on the half-cheetah's 24 inputs has 10.5 million
#: features, and degree 3 (2,925 features on 70,000 samples) ran a sysid-table trial for over 20
#: minutes; such a configuration fails at once with one clear error (its trial costs the crash
#: cost) instead of exhausting memory or time
MAX_FEATURES = 20_000
MAX_LSTSQ_COST = 1e11   # samples x features^2


def library_size(lib: "Library") -> int:
    """Number of columns of Theta for ``lib`` (closed form; equals ``len(feature_ids(lib))``)."""
    d = lib.n + lib.m
    four = 2 * lib.n * lib.trigfreq
    return math.comb(d + lib.polydegree, lib.polydegree) + four + (four * d if lib.interaction else 0)


class SINDyParams(NamedTuple):
    coef: jax.Array  # (n, F) Xi, x_next = Xi @ Theta([x, u])


class Library(NamedTuple):
    """Static description of Theta for n states and m controls."""

    n: int
    m: int
    polydegree: int   # 1 when the polynomial basis is off (bias + linear terms)
    trigfreq: int     # 0 when the Fourier basis is off
    interaction: bool


def pysindy_library(lib: Library):
    """The pysindy feature library equal to :func:`theta` (for fitting)."""
    import pysindy as ps
    d = lib.n + lib.m
    libs = [ps.PolynomialLibrary(degree=lib.polydegree, include_bias=True)]
    inputs = [list(range(d))]
    tensors = None
    if lib.trigfreq:
        libs.append(ps.FourierLibrary(n_frequencies=lib.trigfreq))
        inputs.append(list(range(lib.n)))
        if lib.interaction:
            libs.append(ps.PolynomialLibrary(degree=1, include_bias=False))
            inputs.append(list(range(d)))
            tensors = [[0, 1, 1]]
    if len(libs) == 1:
        return libs[0]
    return ps.GeneralizedLibrary(libs, tensor_array=tensors, inputs_per_library=inputs,
                                 exclude_libraries=[2] if tensors else [])


def feature_ids(lib: Library) -> list:
    """Hashable ids of the columns of :func:`theta` (``_build(lib)[0]``), in its order."""
    d = lib.n + lib.m
    ids = polynomial_ids(d, lib.polydegree, include_bias=True)
    if lib.trigfreq:
        tf = fourier_ids(lib.n, lib.trigfreq)
        ids += tf
        if lib.interaction:
            ids += tensor_ids(tf, [("poly", tuple(int(i == j) for i in range(d))) for j in range(d)])
    return ids


@functools.lru_cache(maxsize=None)
def columns(chosen: Library, maximal: Library) -> np.ndarray:
    """Column of each feature of the ``chosen`` library in the ``maximal`` one (by identity)."""
    return embedding(feature_ids(chosen), feature_ids(maximal))


@functools.lru_cache(maxsize=None)
def _build(lib: Library):
    powers = polynomial_powers(lib.n + lib.m, lib.polydegree, include_bias=True)

    def theta(v):
        parts = [polynomial(v, powers)]
        if lib.trigfreq:
            tf = fourier(v[: lib.n], lib.trigfreq)
            parts.append(tf)
            if lib.interaction:
                parts.append(tensor(tf, v))
        return jnp.concatenate(parts)

    def step(params, x, u):
        v = jnp.concatenate([x, u.astype(x.dtype)])
        return (params.coef.astype(x.dtype) @ theta(v)).astype(x.dtype)

    return theta, step


def sindy(usepolybasis: bool = False, polydegree: int = 2, usetrigbasis: bool = False,
          trigfreq: int = 1, triginteraction: bool = True, threshold: float = 1e-3,
          n: int | None = None, m: int | None = None, polydegree_max: int = 0, trigfreq_max: int = 0) -> Model:
    """SINDy model (fit by pysindy's DiscreteSINDy + STLSQ; JAX step).

    Args:
      usepolybasis, polydegree (2..8): polynomial library of [x, u] (else degree 1).
      usetrigbasis, trigfreq (1..8): Fourier library of x.
      triginteraction: add Fourier(x) * [x, u] products.
      threshold: STLSQ sparsity threshold.
      n, m: state/control sizes; if None they are read from the data at fit time, and ``step``
        is built for those sizes (the same function object for equal structure).
      polydegree_max: 0 (off) or the padded polynomial degree (module docstring): the step
        evaluates polynomials up to it and every ``usepolybasis``/``polydegree`` up to it shares
        one step function.
      trigfreq_max: 0 (off) or the padded Fourier frequency (with interaction products): every
        ``usetrigbasis``/``trigfreq``/``triginteraction`` up to it shares one step function.
    Returns:
      Markov Model, params :class:`SINDyParams` (``coef`` (n, F) over the maximal library when padded).
    Raises:
      ValueError: ``polydegree`` or ``trigfreq`` in use beyond its declared maximum.
    Example:
      >>> m = sindy(usetrigbasis=True, trigfreq=1); p = m.fit(ds, key); m.step(p, x, u)
      >>> m = sindy(usetrigbasis=True, trigfreq=1, polydegree_max=3, trigfreq_max=2)  # one program for all
    """
    D = int(polydegree) if usepolybasis else 1
    F = int(trigfreq) if usetrigbasis else 0
    inter = bool(triginteraction) and F > 0
    threshold = float(threshold)
    pmax, tmax = int(polydegree_max or 0), int(trigfreq_max or 0)
    check_maxima(D, F, pmax, tmax)
    padded = bool(pmax or tmax)
    # the library the step evaluates: a padded part at its maximum, an unpadded part as chosen
    Dm, Fm, im = (pmax or D), (tmax or F), (True if tmax else inter)

    def fit(dataset, key):
        del key
        import pysindy as ps
        lib = Library(dataset.n, dataset.m, D, F, inter)
        X, U = np.asarray(dataset.x), np.asarray(dataset.u)
        L = np.asarray(dataset.lengths)
        size = library_size(lib)
        if size > MAX_FEATURES or int(L.sum()) * size ** 2 > MAX_LSTSQ_COST:
            raise JmpcError(f"SINDy library too large: {size} features x {int(L.sum())} samples (polydegree {D}, "
                            f"trigfreq {F} on {dataset.n + dataset.m} inputs; limits {MAX_FEATURES} features and "
                            f"samples x features^2 <= {MAX_LSTSQ_COST:.0e})")
        xs = [X[i, : L[i] + 1] for i in range(len(L))]
        us = [U[i, : L[i]] for i in range(len(L))]
        # pysindy's discrete fit pairs x[k] -> x[k+1] and needs u with one row per x row
        us = [np.concatenate([ui, ui[-1:]]) for ui in us]
        model = ps.DiscreteSINDy(feature_library=pysindy_library(lib),
                                 optimizer=ps.STLSQ(threshold=threshold))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.fit(xs, t=1.0, u=us)
        coef = np.asarray(model.coefficients())
        if not np.all(np.isfinite(coef)):
            raise JmpcError("SINDy fit produced non-finite coefficients")
        if padded:   # the chosen coefficients in the maximal library's columns, zeros elsewhere
            top = Library(dataset.n, dataset.m, Dm, Fm, im)
            full = np.zeros((coef.shape[0], len(feature_ids(top))), coef.dtype)
            full[:, columns(lib, top)] = coef
            coef = full
        return SINDyParams(jnp.asarray(coef, dtype=jnp.asarray(X[:1, :1]).dtype))

    if n is not None and m is not None:
        _, step = _build(Library(int(n), int(m), Dm, Fm, im))
    else:  # dispatch on static shapes to the memoized builder
        step = _dispatch_step(Dm, Fm, im)
    if padded:
        name = f"sindy-padded(p{pmax or D},t{tmax or F}{',i' if im else ''})"
    else:
        name = f"sindy(p{D},t{F}{',i' if inter else ''})"
    return markov_model(name, fit, step, TRAITS)


@functools.lru_cache(maxsize=None)
def _dispatch_step(D, F, inter):
    def step(params, x, u):
        return _build(Library(x.shape[-1], u.shape[-1], D, F, inter))[1](params, x, u)
    return step


def config_space(system=None):
    """Table 4.1 (usepolybasis, polydegree | usepolybasis, usetrigbasis, trigfreq | usetrigbasis)
    plus ``triginteraction`` (| usetrigbasis), ``threshold`` (log, 1e-6..1e-1) and the padded
    maxima ``polydegree_max``, ``trigfreq_max`` (Constants, 0 = off; e.g. ``--fix
    sindy:polydegree_max=3 --fix sindy:trigfreq_max=2``: one program for every basis up to them,
    polydegree and trigfreq bounded by them)."""
    from ConfigSpace import Categorical, EqualsCondition, Float
    ti = Categorical("triginteraction", ["false", "true"], default="true")
    th = Float("threshold", (1e-6, 1e-1), default=1e-3, log=True)
    # default: Fourier(x) with interactions (the structure of swing-up mechanics); SMAC's
    # initial design starts from the default configuration
    cs = basis_space("sindy", extra=(ti, th), trig_default="true")
    cs.add(EqualsCondition(cs["triginteraction"], cs["usetrigbasis"], "true"))
    return cs


def build(config, system=None) -> Model:
    """Model for a configuration of :func:`config_space` (a missing maximum reads as 0: unpadded)."""
    return sindy(flag(config.get("usepolybasis", False)), int(config.get("polydegree", 2)),
                 flag(config.get("usetrigbasis", False)), int(config.get("trigfreq", 1)),
                 flag(config.get("triginteraction", False)), float(config.get("threshold", 1e-3)),
                 n=None if system is None else system.n, m=None if system is None else system.m,
                 polydegree_max=int(config.get("polydegree_max") or 0), trigfreq_max=int(config.get("trigfreq_max") or 0))


COMPONENT = Component("model", "sindy", config_space, build, TRAITS,
                      static=("usepolybasis", "polydegree", "usetrigbasis", "trigfreq", "triginteraction",
                              "polydegree_max", "trigfreq_max"),
                      padded_by={**PADDED_BY, "triginteraction": "trigfreq_max"})
