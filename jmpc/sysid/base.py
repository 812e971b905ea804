"""The SysID model interface.

A model is a :class:`Model` NamedTuple of pure functions made by a factory that closes over its
hyperparameters (``arx(history=3)``, ``mlp(numhiddenlayers=2, ...)``):

- ``fit(dataset, key) -> params``: train on a :class:`~jmpc.data.Dataset` (outside or inside jit).
- ``init(params, x0 (n,)) -> z``: model state from a first measured state (z = x for Markov
  models; ARX carries its history window, Koopman its lifted state).
- ``step(params, z, u (m,)) -> z``: one predicted step; pure, jittable, differentiable where
  ``info.differentiable``.
- ``observe(params, z) -> x (n,)``: the state estimate in z.
- ``update(params, z, u, x_next) -> z``: advance z after applying u and then measuring x_next
  (the controller's measurement update). Markov models return ``x_next``.

``traits`` declares what optimizers may rely on (:class:`ModelTraits`). Jacobians come from JAX
autodiff: :func:`linearize`.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jmpc import _memo
from jmpc.types import Array, Params


class ModelTraits(NamedTuple):
    """What a model guarantees: ``markov`` (z == x), ``linear`` (step affine in (z, u)),
    ``differentiable`` (smooth enough for iLQR / direct transcription), ``jittable_fit``
    (``fit`` can be vmapped over bootstrap keys), ``shardable_fit`` (that vmapped fit may also be
    split over several devices by ``shard_map``; verified for the MLP, whose fit is matmuls only:
    an ARX fit, which calls LAPACK, deadlocked as a 2-host-device program)."""

    markov: bool = True
    linear: bool = False
    differentiable: bool = True
    jittable_fit: bool = False
    shardable_fit: bool = False


class Model(NamedTuple):
    """A SysID model as pure functions (see module docstring).

    ``fit_with`` (optional): ``fit_with(dataset, key, hyper) -> params`` with the model's traced
    hyperparameters ``hyper`` (a pytree of arrays, e.g. the MLP's learning rate and padded sizes)
    as an argument, so that ``fit(dataset, key) == fit_with(dataset, key, hyper)`` and models
    that share ``fit_with`` are fitted together by ``jax.vmap`` over stacked ``hyper``
    (:func:`fit_population`).
    """

    name: str
    fit: Callable[..., Params]
    init: Callable[[Params, Array], Any]
    step: Callable[[Params, Any, Array], Any]
    observe: Callable[[Params, Any], Array]
    update: Callable[[Params, Any, Array, Array], Any]
    traits: ModelTraits
    fit_with: Callable[..., Params] | None = None
    hyper: Any = None


def _markov_init(params, x0):
    return x0


def _markov_observe(params, z):
    return z


def _markov_update(params, z, u, x_next):
    return x_next


@_memo.programs
def population_fit(fit_with):
    """The jitted ``vmap`` of ``fit_with`` over stacked hyperparameters (one program per structure
    and population size)."""
    return jax.jit(jax.vmap(fit_with, in_axes=(None, None, 0)))


def fit_population(models, dataset, key) -> list:
    """Fit models that share one ``fit_with`` (e.g. MLPs of one padded structure with different
    learning rates and sizes) in one vmapped call; returns their params in order. Equal to
    ``[m.fit(dataset, key) for m in models]`` to rounding."""
    fw = models[0].fit_with
    if fw is None or any(m.fit_with is not fw for m in models):
        raise ValueError("fit_population needs models that share one fit_with")
    hyper = jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *[m.hyper for m in models])
    stacked = population_fit(fw)(dataset, key, hyper)
    return [jax.tree_util.tree_map(lambda a, i=i: a[i], stacked) for i in range(len(models))]


def markov_model(name: str, fit, step, traits: ModelTraits = ModelTraits(), fit_with=None, hyper=None) -> Model:
    """Build a Markov :class:`Model` (z = x) from ``fit`` and ``step(params, x, u) -> x_next``.

    ``init``/``observe``/``update`` are shared module-level functions, so two Markov models with
    the same ``step`` object hit the same jit caches.
    """
    return Model(
        name=name,
        fit=fit,
        init=_markov_init,
        step=step,
        observe=_markov_observe,
        update=_markov_update,
        traits=traits._replace(markov=True),
        fit_with=fit_with,
        hyper=hyper,
    )


def known(plant_step, plant_params, name: str = "true") -> Model:
    """A plant's true dynamics used as the controller's model; ``fit`` returns ``plant_params``."""
    return markov_model(name, lambda dataset, key: plant_params, plant_step, ModelTraits(jittable_fit=True))


def linearize(model: Model, params: Params, z, u) -> tuple[Array, Array]:
    """Jacobians (A = d step / dz, B = d step / du) at (z, u), by forward-mode autodiff.

    For an array state z (n,): A (n, n), B (n, m). For a pytree state (ARX's window) the
    Jacobians are taken w.r.t. the flattened state (``jax.flatten_util.ravel_pytree`` order):
    A (s, s), B (s, m).
    """
    if isinstance(z, jax.Array) or hasattr(z, "shape"):
        return jax.jacfwd(model.step, argnums=(1, 2))(params, z, u)
    from jax.flatten_util import ravel_pytree
    flat, unravel = ravel_pytree(z)
    f = lambda zf, u: ravel_pytree(model.step(params, unravel(zf), u))[0]
    return jax.jacfwd(f, argnums=(0, 1))(flat, u)


def rollout(model: Model, params: Params, x0: Array, us: Array) -> Array:
    """Open-loop predicted states (T+1, n) from x0 under controls us (T, m); one ``lax.scan``."""
    z0 = model.init(params, x0)

    def body(z, u):
        zn = model.step(params, z, u)
        return zn, model.observe(params, zn)

    _, xs = jax.lax.scan(body, z0, us)
    return jnp.concatenate([x0[None], xs])
