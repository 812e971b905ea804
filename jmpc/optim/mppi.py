"""MPPI: model predictive path integral control with keyed sampling, clipping and warm start.

Per iteration i = 0..maxiter-1: draw numtrajs perturbed plans U_k = clip(U + eps_k), eps with
standard deviation sigma_i = noisemagn * noisedecay^i * (u_max - u_min) / 2 (lane 0 is the
unperturbed plan), roll them out in parallel (``vmap``), weight
w_k = softmax(-(J_k - min J) / costscale) and set U = sum_k w_k U_k. Non-finite rollouts get
weight 0. The noise is AR(1)-correlated along the horizon with coefficient ``noisecorr``
(0 = white noise, classic MPPI), and ``noisedecay`` < 1 anneals it over the iterations of one
solve, so late iterations refine the plan locally (as in annealed / DIAL-style MPPI). Both remedy
the chatter of white-noise MPPI near an unstable equilibrium: on the pendulum swing-up (true
model, H = 20, 400 samples) white noise with one iteration scores J = 37-50 over three keys, AR(1)
0.9 noise annealed by 0.3 over 3 iterations J = 27-28. ``noisemagn``, ``costscale``,
``noisecorr``, ``noisedecay`` are traced (``params.solver``); ``numtrajs``, ``horizon`` and
``maxiter`` static. Padded sizes: ``params.solver["horizon"]`` (<= H) and
``params.solver["numtrajs"]`` (<= numtrajs) given as traced data plan exactly like the solver
built with those sizes (:func:`jmpc.optim._common.mask_horizon`; samples past the count get
weight 0), because every noise row is drawn from its own key (``fold_in`` of the step and the
sample index), so the first h steps of the first n samples do not depend on the padding.
``params.solver["maxiter"]`` (<= maxiter, traced) runs that many iterations: later ones keep
the plan (they are computed and discarded, so a padded solver costs its maximum), and
iteration i's key is the i-th of ``split(key, maxiter)``, a prefix that does not depend on
the padding (JAX's default partitionable threefry).
Differentiable by unrolling (the noise
is reparameterised, so gradients flow through the weights and the rollouts).
Reference: thesis Sec. 4.2.3; Williams et al. (2017) "Information theoretic MPC".
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jmpc.optim._common import clip_u, finite_or_inf, flatten, hold_after, mask_horizon, rollout_cost, traced_horizon
from jmpc.optim.base import RESULT, Problem, ProblemParams, Requirements, Solver
from jmpc.types import Array, Component, PRNGKey

REQUIREMENTS = Requirements()


class MPPIState(NamedTuple):
    U: Array      # (H, m) warm-start plan (shifted by the controller)
    key: PRNGKey  # sampling key, split every solve


def _noise(key, K: int, H: int, m: int, dtype):
    """Standard normal noise (K, H, m) with row (k, t) drawn from ``fold_in(fold_in(key, t), k)``:
    a prefix of samples and steps is the same for every padded size."""
    def row(t, k):
        return jax.random.normal(jax.random.fold_in(jax.random.fold_in(key, t), k), (m,), dtype)

    return jax.vmap(lambda k: jax.vmap(lambda t: row(t, k))(jnp.arange(H)))(jnp.arange(K))


def _ar1(n, rho):
    """Noise correlated along the horizon (axis 1): e_0 = n_0, e_t = rho e_{t-1} + sqrt(1 - rho^2) n_t.

    Every e_t keeps unit variance; rho = 0 gives white noise (the classic MPPI), rho -> 1 plans
    that are nearly constant over the horizon.
    """
    c = jnp.sqrt(jnp.maximum(1.0 - rho * rho, 0.0))

    def body(e, nt):
        e = rho * e + c * nt
        return e, e

    e0 = n[:, 0]
    _, es = jax.lax.scan(body, e0, jnp.swapaxes(n[:, 1:], 0, 1))
    return jnp.concatenate([e0[:, None], jnp.swapaxes(es, 0, 1)], axis=1)


@functools.lru_cache(maxsize=None)   # same arguments -> the same Solver object: jit caches hit
def mppi(horizon: int = 20, numtrajs: int = 200, maxiter: int = 1, noisemagn: float = 0.2,
         costscale: float = 1.0, noisecorr: float = 0.0, noisedecay: float = 1.0) -> Solver:
    """MPPI solver factory.

    Args:
      horizon: H (static).
      numtrajs: sampled plans per iteration (static).
      maxiter: MPPI iterations per solve (static; with ``params.solver["maxiter"]`` traced, the most).
      noisemagn: default noise magnitude (relative to half the control range), used when
        ``params.solver`` has no ``"noisemagn"``; pass it traced via :func:`mppi_params`.
      costscale: default temperature (same rule, key ``"costscale"``).
    Example::

        solver = mppi(horizon=20, numtrajs=400)
        params = mpc_params(mp, cp, task, mppi_params(noisemagn=0.3, costscale=0.5))
    """
    H, K = int(horizon), int(numtrajs)
    if H < 1 or K < 2 or maxiter < 1:
        raise ValueError("mppi needs horizon >= 1, numtrajs >= 2, maxiter >= 1")

    def init(problem: Problem, params: ProblemParams, z0, key) -> MPPIState:
        zf = jax.flatten_util.ravel_pytree(z0)[0]
        return MPPIState(clip_u(jnp.zeros((H,) + params.u_min.shape, zf.dtype), params), key)

    def solve(problem: Problem, params: ProblemParams, state: MPPIState, z0):
        z0f, fp = flatten(problem, params, z0)
        dt = z0f.dtype
        sp = params.solver if isinstance(params.solver, dict) else {}
        sigma = jnp.asarray(sp.get("noisemagn", noisemagn), dt) * (params.u_max - params.u_min).astype(dt) / 2
        lam = jnp.asarray(sp.get("costscale", costscale), dt)
        rho = jnp.asarray(sp.get("noisecorr", noisecorr), dt)
        decay = jnp.asarray(sp.get("noisedecay", noisedecay), dt)
        h = traced_horizon(params, H)
        if h is not None:
            fp = mask_horizon(fp, h, H)
        n = jnp.clip(jnp.asarray(sp["numtrajs"], jnp.int32), 2, K) if "numtrajs" in sp else None
        nit = jnp.clip(jnp.asarray(sp["maxiter"], jnp.int32), 1, maxiter) if "maxiter" in sp else None
        key, sub = jax.random.split(state.key)
        cost_of = jax.vmap(lambda U: rollout_cost(fp, z0f, U)[1])

        def iteration(U, ik):
            i, k = ik
            eps = _ar1(_noise(k, K, H, U.shape[-1], dt), rho) * (sigma * decay ** i)
            eps = eps.at[0].set(0.0)
            Us = clip_u(U[None] + eps, params)
            J = finite_or_inf(cost_of(Us))
            if n is not None:
                J = jnp.where(jnp.arange(K) < n, J, jnp.inf)
            Jmin = jnp.min(J)
            w = jax.nn.softmax(jnp.where(jnp.isfinite(J), -(J - Jmin) / lam, -jnp.inf))
            w = jnp.where(jnp.isfinite(Jmin), w, 0.0)
            Un = jnp.where(jnp.isfinite(Jmin), jnp.einsum("k,khm->hm", w, Us), U)
            if nit is not None:   # a padded iteration keeps the plan
                Un = jnp.where(i < nit, Un, U)
            return Un, Jmin

        U, Jmins = jax.lax.scan(iteration, clip_u(state.U.astype(dt), params), (jnp.arange(maxiter, dtype=dt), jax.random.split(sub, maxiter)))
        J = rollout_cost(fp, z0f, U)[1]
        finite = jnp.isfinite(J)
        iters = jnp.asarray(maxiter, jnp.int32) if nit is None else nit
        info = {"cost": J, "converged": finite, "iterations": iters,
                "result": jnp.where(finite, RESULT.MAX_ITERATIONS, RESULT.NONFINITE).astype(jnp.int32),
                "best_sample_cost": Jmins[-1] if nit is None else Jmins[nit - 1]}
        if h is not None:
            U = hold_after(U, h)
        return U, MPPIState(U, key), info

    return Solver("mppi", init, solve, REQUIREMENTS)


def mppi_params(noisemagn: float, costscale: float, noisecorr: float = 0.0, noisedecay: float = 1.0) -> dict:
    """Traced MPPI numbers for ``ProblemParams.solver``."""
    return {"noisemagn": jnp.asarray(noisemagn), "costscale": jnp.asarray(costscale),
            "noisecorr": jnp.asarray(noisecorr), "noisedecay": jnp.asarray(noisedecay)}


def mppi_space(system):
    """ConfigSpace of MPPI (Table 4.1): horizon, numtrajs, maxiter, noisemagn, costscale, noisecorr,
    noisedecay. Horizon and sample count are traced under the padded maxima ``horizon_max`` and
    ``numtrajs_max`` (Constants; fixing a size fixes its maximum), so only ``maxiter`` and the
    maxima change the program; ``maxiter_max`` (0 = off: a padded iteration costs as much as a
    real one) pads the iterations too (auto mode declares it)."""
    import ConfigSpace as CS

    cs = CS.ConfigurationSpace()
    hor, num = CS.Integer("horizon", (5, 40), default=20), CS.Integer("numtrajs", (50, 1000), default=200, log=True)
    hmax, nmax = CS.Constant("horizon_max", 40), CS.Constant("numtrajs_max", 1000)
    cs.add([hor, num, hmax, nmax, CS.Integer("maxiter", (1, 5), default=1), CS.Constant("maxiter_max", 0),
            CS.Float("noisemagn", (1e-3, 1.0), default=0.2, log=True),
            CS.Float("costscale", (1e-3, 1e3), default=1.0, log=True),
            CS.Float("noisecorr", (0.0, 0.99), default=0.0),
            CS.Float("noisedecay", (0.05, 1.0), default=1.0, log=True)])
    cs.add([CS.ForbiddenGreaterThanRelation(hor, hmax), CS.ForbiddenGreaterThanRelation(num, nmax)])
    return cs


def _build(config, system):
    import numpy as np

    from jmpc.optim._common import padded_horizon

    H, sp = padded_horizon(config)
    K = int(config["numtrajs"])
    if config.get("numtrajs_max") is not None:
        K, sp = int(config["numtrajs_max"]), {**sp, "numtrajs": np.asarray(int(config["numtrajs"]), np.int32)}
        if sp["numtrajs"] > K:
            raise ValueError(f"numtrajs {int(sp['numtrajs'])} exceeds numtrajs_max {K}")
    it = int(config.get("maxiter", 1))
    if config.get("maxiter_max"):
        top = int(config["maxiter_max"])
        if it > top:
            raise ValueError(f"maxiter {it} exceeds maxiter_max {top}")
        it, sp = top, {**sp, "maxiter": np.asarray(it, np.int32)}
    solver = mppi(horizon=H, numtrajs=K, maxiter=it)
    return solver, {**mppi_params(float(config["noisemagn"]), float(config["costscale"]),
                                  float(config.get("noisecorr", 0.0)), float(config.get("noisedecay", 1.0))), **sp}


COMPONENT = Component("optimizer", "mppi", mppi_space, _build, REQUIREMENTS,
                      static=("horizon_max", "numtrajs_max", "maxiter", "maxiter_max"))
