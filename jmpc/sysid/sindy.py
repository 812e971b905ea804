"""SINDy: sparse regression on a feature library, fitted by pysindy, stepped in pure JAX (thesis 4.2.1).

x_{t+1} = Xi Theta([x_t, u_t]) with Theta the concatenation of
  - polynomial terms of [x, u] up to ``polydegree`` (degree 1 with bias when ``usepolybasis`` is off),
  - Fourier terms sin(w x_i), cos(w x_i), w = 1..``trigfreq`` of the *state* only (``usetrigbasis``),
  - optionally (``triginteraction``) the products of those Fourier terms with each of [x, u]
    (what a swing-up needs, e.g. u cos(theta)),
and Xi found by pysindy's ``DiscreteSINDy`` with sequentially thresholded least squares (STLSQ,
``threshold``). ``fit`` runs pysindy (NumPy, not jittable); ``step`` rebuilds Theta in JAX in
pysindy's feature order, so predictions match pysindy's own ``predict``.
"""
from __future__ import annotations

import functools
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.errors import JmpcError
from jmpc.sysid._features import basis_space, flag, fourier, polynomial, polynomial_powers, tensor
from jmpc.sysid.base import Model, ModelTraits, markov_model
from jmpc.types import Component

TRAITS = ModelTraits(markov=True, linear=False, differentiable=True, jittable_fit=False)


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
          n: int | None = None, m: int | None = None) -> Model:
    """SINDy model (fit by pysindy's DiscreteSINDy + STLSQ; JAX step).

    Args:
      usepolybasis, polydegree (2..8): polynomial library of [x, u] (else degree 1).
      usetrigbasis, trigfreq (1..8): Fourier library of x.
      triginteraction: add Fourier(x) * [x, u] products.
      threshold: STLSQ sparsity threshold.
      n, m: state/control sizes; if None they are read from the data at fit time, and ``step``
        is built for those sizes (the same function object for equal structure).
    Returns:
      Markov Model, params :class:`SINDyParams`.
    Example:
      >>> m = sindy(usetrigbasis=True, trigfreq=1); p = m.fit(ds, key); m.step(p, x, u)
    """
    D = int(polydegree) if usepolybasis else 1
    F = int(trigfreq) if usetrigbasis else 0
    inter = bool(triginteraction) and F > 0
    threshold = float(threshold)

    def fit(dataset, key):
        del key
        import pysindy as ps
        lib = Library(dataset.n, dataset.m, D, F, inter)
        X, U = np.asarray(dataset.x), np.asarray(dataset.u)
        L = np.asarray(dataset.lengths)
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
        return SINDyParams(jnp.asarray(coef, dtype=jnp.asarray(X[:1, :1]).dtype))

    if n is not None and m is not None:
        _, step = _build(Library(int(n), int(m), D, F, inter))
    else:  # dispatch on static shapes to the memoized builder
        step = _dispatch_step(D, F, inter)
    return markov_model(f"sindy(p{D},t{F}{',i' if inter else ''})", fit, step, TRAITS)


@functools.lru_cache(maxsize=None)
def _dispatch_step(D, F, inter):
    def step(params, x, u):
        return _build(Library(x.shape[-1], u.shape[-1], D, F, inter))[1](params, x, u)
    return step


def config_space(system=None):
    """Table 4.1 (usepolybasis, polydegree | usepolybasis, usetrigbasis, trigfreq | usetrigbasis)
    plus ``triginteraction`` (| usetrigbasis) and ``threshold`` (log, 1e-6..1e-1)."""
    from ConfigSpace import Categorical, EqualsCondition, Float
    ti = Categorical("triginteraction", ["false", "true"], default="true")
    th = Float("threshold", (1e-6, 1e-1), default=1e-3, log=True)
    # default: Fourier(x) with interactions (the structure of swing-up mechanics); SMAC's
    # initial design starts from the default configuration
    cs = basis_space("sindy", extra=(ti, th), trig_default="true")
    cs.add(EqualsCondition(cs["triginteraction"], cs["usetrigbasis"], "true"))
    return cs


def build(config, system=None) -> Model:
    """Model for a configuration of :func:`config_space`."""
    return sindy(flag(config.get("usepolybasis", False)), int(config.get("polydegree", 2)),
                 flag(config.get("usetrigbasis", False)), int(config.get("trigfreq", 1)),
                 flag(config.get("triginteraction", False)), float(config.get("threshold", 1e-3)),
                 n=None if system is None else system.n, m=None if system is None else system.m)


COMPONENT = Component("model", "sindy", config_space, build, TRAITS,
                      static=("usepolybasis", "polydegree", "usetrigbasis", "trigfreq", "triginteraction"))
