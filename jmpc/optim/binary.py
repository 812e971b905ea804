"""Binary (on/off) controls: Bernoulli MPPI over valve patterns, and relax-then-round around any solver.

Every control takes one of two levels, ``u_min`` (off) or ``u_max`` (on); declared pairs
(i, j) are mutually exclusive (an actuator's intake and outtake valve), so a pair is one
three-way unit {both off, i on, j on} and a control outside every pair a two-way unit
{off, on}. Both solvers return only such patterns.

**Bernoulli MPPI** (:func:`bernoulli_mppi`): the plan distribution is a product over steps
t < H and units g of categoricals with logits theta_{t,g} (for a lone valve the categorical is a
Bernoulli: its third option has probability 0). Each solve starts from the warm-start plan U
(shifted by the controller): pi = (1 - explore) onehot(U) + explore uniform. Per iteration it
draws ``numtrajs`` patterns (lane 0 = the mode of pi), rolls them out in parallel, takes the
path-integral weights w_k = softmax(-(J_k - min J) / costscale) and moves the distribution to
the weighted empirical one, pi <- (1 - step) pi + step sum_k w_k onehot(o_k) (the probability
update of cross-entropy / path-integral methods for discrete variables); theta = log pi. The
plan returned is the better of the final mode of pi and the best pattern sampled (elitist).
``explore``, ``costscale``, ``step`` are traced (``params.solver``); ``horizon``,
``numtrajs``, ``maxiter`` and the pairs static.

**Relax and round** (:func:`relax_round`): the wrapped solver (MPPI, iLQR, ...) plans over the
box [u_min, u_max] as if the valves were continuous (the relaxation of the thesis's original
soft-arm controller); the plan is rounded at the output: a lone control is on when its scaled
value s = (u - u_min)/(u_max - u_min) exceeds ``threshold``; in a pair the larger of s_i, s_j is
on when it exceeds ``threshold`` and the other is off. The inner solver keeps its continuous plan
as its own warm start.

Neither is differentiable: the outputs are piecewise constant in every parameter, so gradients
with respect to cost weights are zero almost everywhere (they do not pass the contract's
finite-difference gradient test; every other solver contract is tested in
``tests/softarm/test_binary_solvers.py``). Reference: thesis Sec. 6.4 (binary solenoid valves);
Williams et al. (2017) for the path-integral weights.
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.errors import JmpcError
from jmpc.optim._common import finite_or_inf, flatten, rollout_cost
from jmpc.optim.base import RESULT, Problem, ProblemParams, Requirements, Solver
from jmpc.types import Array, Component, PRNGKey

REQUIREMENTS = Requirements()


class Units(NamedTuple):
    """Static structure of the patterns: unit g switches control ``first[g]`` on in option 1
    and ``second[g]`` (or nothing, -1) in option 2. ``E1``, ``E2``: (G, m) one-hot maps."""

    first: tuple
    second: tuple
    E1: np.ndarray
    E2: np.ndarray


def units(m: int, pairs: tuple = ()) -> Units:
    """The units of ``m`` controls with mutually exclusive ``pairs`` ((i, j), ...)."""
    seen = [c for p in pairs for c in p]
    if any(len(p) != 2 for p in pairs) or len(set(seen)) != len(seen) or any(not 0 <= c < m for c in seen):
        raise JmpcError(f"binary pairs must be disjoint (i, j) control indices in [0, {m}), got {pairs}")
    first = [p[0] for p in pairs] + [c for c in range(m) if c not in seen]
    second = [p[1] for p in pairs] + [-1] * (m - len(seen))
    E1 = np.zeros((len(first), m))
    E2 = np.zeros((len(first), m))
    E1[np.arange(len(first)), first] = 1.0
    for g, c in enumerate(second):
        if c >= 0:
            E2[g, c] = 1.0
    return Units(tuple(first), tuple(second), E1, E2)


def exclusive_pairs(control_names) -> tuple:
    """Pairs (i, j) of controls named ``<prefix>_in`` and ``<prefix>_out`` (one actuator's valves)."""
    names = list(control_names)
    return tuple((i, names.index(n[:-3] + "_out")) for i, n in enumerate(names)
                 if n.endswith("_in") and n[:-3] + "_out" in names)


def pattern(options: Array, un: Units, lo: Array, hi: Array) -> Array:
    """Controls (..., m) of unit options (..., G) in {0, 1, 2}."""
    on = (options[..., None] == 1) * un.E1 + (options[..., None] == 2) * un.E2   # (..., G, m)
    on = jnp.sum(on, axis=-2).astype(lo.dtype)
    return lo + (hi - lo) * on


def options_of(U: Array, un: Units, lo: Array, hi: Array) -> Array:
    """Unit options (..., G) of controls U (..., m): on = above the mid level; a pair with both
    on reads as both off."""
    on = (U - lo) > 0.5 * (hi - lo)
    a = on[..., np.asarray(un.first)]
    second = np.asarray(un.second)
    b = jnp.where(second >= 0, on[..., np.maximum(second, 0)], False)
    return jnp.where(a & ~b, 1, jnp.where(b & ~a, 2, 0)).astype(jnp.int32)


def round_plan(U: Array, un: Units, lo: Array, hi: Array, threshold) -> Array:
    """Round a relaxed plan U (..., m) to a valid pattern (module docstring)."""
    s = (U - lo) / (hi - lo)
    second = np.asarray(un.second)
    a = s[..., np.asarray(un.first)]
    b = jnp.where(second >= 0, s[..., np.maximum(second, 0)], -jnp.inf)
    opt = jnp.where(jnp.maximum(a, b) > threshold, jnp.where(a >= b, 1, 2), 0)
    return pattern(opt, un, lo, hi)


class BinaryMPPIState(NamedTuple):
    U: Array      # (H, m) warm-start pattern (values u_min / u_max), shifted by the controller
    key: PRNGKey  # sampling key, split every solve


@functools.lru_cache(maxsize=None)
def bernoulli_mppi(horizon: int = 15, numtrajs: int = 256, maxiter: int = 2, pairs: tuple = (),
                   explore: float = 0.2, costscale: float = 1.0, step: float = 1.0) -> Solver:
    """Bernoulli (categorical) MPPI over binary patterns (module docstring).

    Args:
      horizon: H (static).
      numtrajs: K sampled patterns per iteration (static).
      maxiter: iterations per solve (static).
      pairs: mutually exclusive control pairs, e.g. ``exclusive_pairs(system.control_names)`` (static).
      explore, costscale, step: defaults of the traced numbers (``params.solver`` keys of the same
        names override them: :func:`bernoulli_mppi_params`).
    Returns:
      Solver ``"bmppi"``; ``info`` adds ``best_sample_cost``.
    Example::

        solver = bernoulli_mppi(horizon=15, numtrajs=256, pairs=((0, 1), (2, 3)))
        params = mpc_params(mp, cp, task, bernoulli_mppi_params(0.2, 0.5))
    """
    H, K, iters = int(horizon), int(numtrajs), int(maxiter)
    if H < 1 or K < 2 or iters < 1:
        raise JmpcError(f"bernoulli_mppi needs horizon >= 1, numtrajs >= 2, maxiter >= 1, got {H}, {K}, {iters}")
    pairs = tuple(tuple(int(c) for c in p) for p in pairs)

    def init(problem: Problem, params: ProblemParams, z0, key) -> BinaryMPPIState:
        zf = jax.flatten_util.ravel_pytree(z0)[0]
        units(params.u_min.shape[0], pairs)   # validates the pairs against m
        return BinaryMPPIState(jnp.broadcast_to(params.u_min.astype(zf.dtype), (H,) + params.u_min.shape), key)

    def solve(problem: Problem, params: ProblemParams, state: BinaryMPPIState, z0):
        z0f, fp = flatten(problem, params, z0)
        dt = z0f.dtype
        lo, hi = params.u_min.astype(dt), params.u_max.astype(dt)
        un = units(lo.shape[0], pairs)
        G = len(un.first)
        valid = jnp.asarray(np.asarray(un.second)[:, None] >= 0) | (jnp.arange(3) < 2)   # (G, 3)
        sp = params.solver if isinstance(params.solver, dict) else {}
        eps = jnp.clip(jnp.asarray(sp.get("explore", explore), dt), 0.0, 1.0)
        lam = jnp.asarray(sp.get("costscale", costscale), dt)
        alpha = jnp.clip(jnp.asarray(sp.get("step", step), dt), 0.0, 1.0)
        key, sub = jax.random.split(state.key)
        cost_of = jax.vmap(lambda U: rollout_cost(fp, z0f, U)[1])
        uniform = valid / jnp.sum(valid, -1, keepdims=True)
        onehot = lambda o: jax.nn.one_hot(o, 3, dtype=dt)
        pi0 = (1 - eps) * onehot(options_of(state.U.astype(dt), un, lo, hi)) + eps * uniform   # (H, G, 3)

        def iteration(carry, k):
            pi, best_o, best_J = carry
            logits = jnp.where(valid, jnp.log(jnp.maximum(pi, 1e-30)), -jnp.inf)
            o = jax.random.categorical(k, logits, axis=-1, shape=(K, H, G))
            o = o.at[0].set(jnp.argmax(logits, -1))
            J = finite_or_inf(cost_of(pattern(o, un, lo, hi)))
            Jmin = jnp.min(J)
            w = jax.nn.softmax(jnp.where(jnp.isfinite(J), -(J - Jmin) / lam, -jnp.inf))
            w = jnp.where(jnp.isfinite(Jmin), w, 0.0)
            emp = jnp.einsum("k,khgc->hgc", w, onehot(o))
            pi = jnp.where(jnp.isfinite(Jmin), (1 - alpha) * pi + alpha * emp, pi)
            better = Jmin < best_J
            i = jnp.argmin(J)
            return (pi, jnp.where(better, o[i], best_o), jnp.where(better, Jmin, best_J)), Jmin

        o_init = jnp.argmax(pi0, -1)
        carry = (pi0, o_init, jnp.asarray(jnp.inf, dt))
        (pi, best_o, best_J), _ = jax.lax.scan(iteration, carry, jax.random.split(sub, iters))
        mode = jnp.argmax(jnp.where(valid, pi, -1.0), -1)
        J_mode = finite_or_inf(rollout_cost(fp, z0f, pattern(mode, un, lo, hi))[1])
        o = jnp.where(J_mode <= best_J, mode, best_o)
        U = pattern(o, un, lo, hi)
        J = jnp.minimum(J_mode, best_J)
        finite = jnp.isfinite(J)
        info = {"cost": J, "converged": finite, "iterations": jnp.asarray(iters, jnp.int32),
                "result": jnp.where(finite, RESULT.MAX_ITERATIONS, RESULT.NONFINITE).astype(jnp.int32),
                "best_sample_cost": best_J}
        return U, BinaryMPPIState(U, key), info

    return Solver("bmppi", init, solve, REQUIREMENTS)


def bernoulli_mppi_params(explore: float, costscale: float, step: float = 1.0) -> dict:
    """Traced numbers of :func:`bernoulli_mppi` for ``ProblemParams.solver``."""
    return {"explore": jnp.asarray(explore), "costscale": jnp.asarray(costscale), "step": jnp.asarray(step)}


class RoundState(NamedTuple):
    U: Array      # (H, m) the rounded plan (shifted by the controller)
    key: PRNGKey  # the inner state's key (mirrored; the inner solver owns it)
    inner: Any    # the wrapped solver's state (its U: the continuous plan, shifted here)


@functools.lru_cache(maxsize=None)
def relax_round(inner: Solver, pairs: tuple = (), threshold: float = 0.5) -> Solver:
    """Continuous optimisation of the relaxation by ``inner``, rounded to a valid pattern.

    Args:
      inner: any :class:`Solver` (``mppi(...)``, ``ilqr(...)``); it plans over [u_min, u_max].
      pairs: mutually exclusive control pairs (static).
      threshold: default rounding threshold in (0, 1); traced key ``"threshold"`` of
        ``params.solver``, whose ``"inner"`` entry holds the inner solver's numbers.
    Returns:
      Solver ``"round-<inner>"`` with :class:`RoundState`.
    Example::

        solver = relax_round(mppi(horizon=15, numtrajs=256), pairs=((0, 1),))
        sp = {"inner": mppi_params(0.3, 0.5), "threshold": jnp.asarray(0.5)}
    """
    pairs = tuple(tuple(int(c) for c in p) for p in pairs)
    from jmpc.optim.base import shift_plan

    def inner_params(params):
        sp = params.solver if isinstance(params.solver, dict) else {}
        return params._replace(solver=sp.get("inner", {}))

    def init(problem, params, z0, key):
        units(params.u_min.shape[0], pairs)
        s = inner.init(problem, inner_params(params), z0, key)
        lo, hi = params.u_min.astype(s.U.dtype), params.u_max.astype(s.U.dtype)
        return RoundState(round_plan(s.U, units(lo.shape[0], pairs), lo, hi, threshold), s.key, s)

    def solve(problem, params, state: RoundState, z0):
        U, s, info = inner.solve(problem, inner_params(params), state.inner, z0)
        lo, hi = params.u_min.astype(U.dtype), params.u_max.astype(U.dtype)
        sp = params.solver if isinstance(params.solver, dict) else {}
        thr = jnp.asarray(sp.get("threshold", threshold), U.dtype)
        R = round_plan(U, units(lo.shape[0], pairs), lo, hi, thr)
        z0f, fp = flatten(problem, params, z0)
        J = rollout_cost(fp, z0f, R.astype(z0f.dtype))[1]
        info = {**info, "cost": J, "relaxed_cost": info["cost"]}
        s = s._replace(U=shift_plan(U))
        return R, RoundState(R, s.key, s), info

    return Solver(f"round-{inner.name}", init, solve, inner.requirements)


# --------------------------------------------------------------------------- tuner components

def bmppi_space(system):
    """ConfigSpace of Bernoulli MPPI: horizon, numtrajs, maxiter (static), explore, costscale, step."""
    import ConfigSpace as CS

    cs = CS.ConfigurationSpace()
    cs.add([CS.Integer("horizon", (5, 30), default=15), CS.Integer("numtrajs", (32, 512), default=128, log=True),
            CS.Integer("maxiter", (1, 4), default=2),
            CS.Float("explore", (0.01, 0.6), default=0.2, log=True),
            CS.Float("costscale", (1e-3, 1e3), default=1.0, log=True),
            CS.Float("step", (0.1, 1.0), default=1.0)])
    return cs


def _build_bmppi(config, system):
    solver = bernoulli_mppi(horizon=int(config["horizon"]), numtrajs=int(config["numtrajs"]),
                            maxiter=int(config.get("maxiter", 2)), pairs=exclusive_pairs(system.control_names))
    return solver, bernoulli_mppi_params(float(config["explore"]), float(config["costscale"]),
                                         float(config.get("step", 1.0)))


def round_mppi_space(system):
    """ConfigSpace of MPPI on the relaxation, rounded: horizon, numtrajs, maxiter (static),
    noisemagn, costscale, noisecorr, threshold."""
    import ConfigSpace as CS

    cs = CS.ConfigurationSpace()
    cs.add([CS.Integer("horizon", (5, 30), default=15), CS.Integer("numtrajs", (32, 512), default=128, log=True),
            CS.Integer("maxiter", (1, 4), default=1),
            CS.Float("noisemagn", (1e-2, 1.0), default=0.5, log=True),
            CS.Float("costscale", (1e-3, 1e3), default=1.0, log=True),
            CS.Float("noisecorr", (0.0, 0.99), default=0.5),
            CS.Float("threshold", (0.2, 0.8), default=0.5)])
    return cs


def _build_round_mppi(config, system):
    from jmpc.optim.mppi import mppi, mppi_params

    inner = mppi(horizon=int(config["horizon"]), numtrajs=int(config["numtrajs"]), maxiter=int(config.get("maxiter", 1)))
    solver = relax_round(inner, exclusive_pairs(system.control_names))
    return solver, {"inner": mppi_params(float(config["noisemagn"]), float(config["costscale"]),
                                         float(config.get("noisecorr", 0.0))),
                    "threshold": jnp.asarray(float(config.get("threshold", 0.5)))}


BMPPI = Component("optimizer", "bmppi", bmppi_space, _build_bmppi, REQUIREMENTS,
                  static=("horizon", "numtrajs", "maxiter"))
ROUND_MPPI = Component("optimizer", "round-mppi", round_mppi_space, _build_round_mppi, REQUIREMENTS,
                       static=("horizon", "numtrajs", "maxiter"))
COMPONENTS = (BMPPI, ROUND_MPPI)
