"""Sparse variational GP (SVGP) of the state change, in pure JAX (thesis 4.2.1).

One independent GP per state dimension d predicts x_{t+1,d} - x_{t,d} from the normalised input
v = [x_t, u_t]; each has its own ARD RBF kernel k(a, b) = s^2 exp(-|(a - b)/l|^2 / 2), noise
and whitened variational posterior q(v_d) = N(mu_d, L_d L_d^T); the M inducing inputs Z are
shared by all outputs and learned. The ELBO (Hensman et al. 2013, whitened) is maximised with
Adam for a fixed number of minibatch ``steps``; the posterior mean is then set to the ELBO
optimum for the learned kernel and Z (closed form, all data). ``step`` uses the posterior mean
k(v, Z) alpha_d, alpha_d = Kzz^{-T/2} mu_d (differentiable, a kernel row and a dot product).

Padded structure (issue 11): with a declared maximum (``inducingcount_max`` in the tuning space,
``gp(M, pad=M_max)``), the count M is traced data. M_max inducing points are allocated and only
the first M are live (mask ``l``, 1 for i < M): Kzz gets identity rows and columns for the masked
points (no cross-covariance), their kernel rows k(Z_i, v) are zeroed, and mu, L and the KL term
are masked, so the ELBO, its gradients (zero for every masked parameter, which Adam therefore never
moves), the closed-form mean (alpha_i = 0 for masked i) and ``step`` equal those of the unpadded
GP of M points, to rounding. The initial Z is the Gumbel top-k draw of ``jax.random.choice``, whose
first M points do not depend on how many are drawn, and the other initial values are constants:
``gp(M)`` and ``gp(M, pad=M_max)`` start from the same point without an extra option. One compiled
fit and one compiled controller then serve every M <= M_max, at the run time of M_max points.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from jmpc import _linalg as _la   # no LAPACK custom calls: see jmpc/_linalg.py
from jmpc import _memo
from jmpc.sysid._common import transitions
from jmpc.sysid.base import Model, ModelTraits, markov_model
from jmpc.types import Component

TRAITS = ModelTraits(markov=True, linear=False, differentiable=True, jittable_fit=True)


class GPParams(NamedTuple):
    Z: jax.Array          # (M, n+m) inducing inputs (normalised)
    log_ls: jax.Array     # (n, n+m) log lengthscales per output
    log_sf: jax.Array     # (n,) log signal std
    alpha: jax.Array      # (n, M) posterior-mean weights
    v_mean: jax.Array     # (n+m,)
    v_std: jax.Array      # (n+m,)
    d_mean: jax.Array     # (n,)
    d_std: jax.Array      # (n,)


class PaddedGPParams(NamedTuple):
    """Parameters of a padded GP (``gp(M, pad=M_max)``): M_max inducing points, the first M live."""

    Z: jax.Array          # (M_max, n+m) inducing inputs (normalised); masked rows keep their initial draw
    log_ls: jax.Array     # (n, n+m)
    log_sf: jax.Array     # (n,)
    alpha: jax.Array      # (n, M_max) posterior-mean weights, 0 for the masked points
    v_mean: jax.Array     # (n+m,)
    v_std: jax.Array      # (n+m,)
    d_mean: jax.Array     # (n,)
    d_std: jax.Array      # (n,)
    live: jax.Array       # (M_max,) 0/1 (dtype of x): the live inducing points (the first M)


def _kernel(a, b, log_ls, log_sf):
    """RBF/ARD kernel matrix (A, B) between a (A, d) and b (B, d)."""
    a, b = a / jnp.exp(log_ls), b / jnp.exp(log_ls)
    d2 = (a ** 2).sum(-1)[:, None] + (b ** 2).sum(-1)[None, :] - 2 * a @ b.T
    return jnp.exp(2 * log_sf) * jnp.exp(-0.5 * jnp.maximum(d2, 0.0))


def gp_step(params: GPParams, x, u):
    """Posterior-mean step x + d_std * (k(v, Z) alpha) + d_mean (one function for every config;
    padded params too: their masked points have alpha = 0)."""
    v = (jnp.concatenate([x, u.astype(x.dtype)]) - params.v_mean) / params.v_std
    kz = jax.vmap(lambda ll, sf: _kernel(v[None], params.Z, ll, sf)[0])(params.log_ls, params.log_sf)
    return x + (kz * params.alpha).sum(-1) * params.d_std + params.d_mean


def _train(dataset, key, M: int, live, steps: int, batch_size: int, learnrate: float):
    """Adam on the negative ELBO, then the closed-form mean (module docstring), inside a jitted fit.

    ``M`` inducing points are allocated; ``live`` (M,) 0/1 masks the unused ones (padded), or is
    None (unpadded: the code path of every point live, unchanged). Returns (theta, alpha, v_mean,
    v_std, d_mean, d_std).
    """
    X, U, Xn, w = transitions(dataset)
    dtype = X.dtype
    V = jnp.concatenate([X, U], axis=1)
    Dl = Xn - X
    wsum = jnp.maximum(w.sum(), 1.0)
    vm = (V * w[:, None]).sum(0) / wsum
    dm = (Dl * w[:, None]).sum(0) / wsum
    vs = jnp.sqrt((((V - vm) ** 2) * w[:, None]).sum(0) / wsum) + 1e-6
    ds = jnp.sqrt((((Dl - dm) ** 2) * w[:, None]).sum(0) / wsum) + 1e-6
    Vn, Dn = (V - vm) / vs, (Dl - dm) / ds
    n, dv, Ntot = X.shape[1], V.shape[1], V.shape[0]
    kz, kb = jax.random.split(key)
    # inducing points initialised at random valid training inputs (Gumbel top-k: the first M of a
    # larger draw are the draw of M, so a padded GP starts where the unpadded one does)
    Z0 = Vn[jax.random.choice(kz, Ntot, (M,), replace=False, p=w / w.sum())]
    eye = jnp.eye(M, dtype=dtype)
    theta = dict(Z=Z0, log_ls=jnp.zeros((n, dv), dtype), log_sf=jnp.zeros((n,), dtype),
                 log_sn=jnp.full((n,), -2.0, dtype), mu=jnp.zeros((n, M), dtype),
                 Lraw=jnp.broadcast_to(eye * 1e-1, (n, M, M)).astype(dtype))
    bs = min(batch_size, Ntot)
    if live is None:
        kzz = lambda Z, ll, sf: _kernel(Z, Z, ll, sf) + 1e-5 * eye                   # noqa: E731
        kzx = _kernel
        live2 = count = None
    else:   # masked points: identity rows/columns of Kzz, zero kernel rows, so they drop out
        live2 = live[:, None] * live[None, :]
        count = live.sum()
        kzz = lambda Z, ll, sf: _kernel(Z, Z, ll, sf) * live2 + jnp.diag(1 - live) + 1e-5 * eye  # noqa: E731
        kzx = lambda Z, x, ll, sf: _kernel(Z, x, ll, sf) * live[:, None]               # noqa: E731

    def neg_elbo(th, idx):
        vb, yb, wb = Vn[idx], Dn[idx], w[idx]

        def one(ll, sf, sn, mu, Lraw, y):
            Kzz = kzz(th["Z"], ll, sf)
            Lz = _la.cholesky(Kzz)
            A = _la.solve_lower(Lz, kzx(th["Z"], vb, ll, sf))  # (M, B)
            Ls = jnp.tril(Lraw)
            if live is not None:
                Ls, mu = Ls * live2, mu * live
            mean = A.T @ mu
            var = jnp.exp(2 * sf) - (A ** 2).sum(0) + ((Ls.T @ A) ** 2).sum(0)
            s2 = jnp.exp(2 * sn)
            ll_term = -0.5 * jnp.log(2 * jnp.pi * s2) - 0.5 * ((y - mean) ** 2 + var) / s2
            data = (ll_term * wb).sum() * (wsum / jnp.maximum(wb.sum(), 1.0))
            diag = jnp.diagonal(Ls)
            if live is None:
                kl = 0.5 * ((Ls ** 2).sum() + mu @ mu - M - jnp.log(diag ** 2 + 1e-12).sum())
            else:
                kl = 0.5 * ((Ls ** 2).sum() + mu @ mu - count - (jnp.log(diag ** 2 + 1e-12) * live).sum())
            return kl - data

        return jax.vmap(one)(th["log_ls"], th["log_sf"], th["log_sn"], th["mu"], th["Lraw"], yb.T).sum() / wsum

    opt = optax.adam(learnrate)

    def body(carry, k):
        th, st = carry
        idx = jax.random.choice(k, Ntot, (bs,), p=w / w.sum())
        g = jax.grad(neg_elbo)(th, idx)
        upd, st = opt.update(g, st, th)
        return (optax.apply_updates(th, upd), st), None

    (th, _), _ = jax.lax.scan(body, (theta, opt.init(theta)), jax.random.split(kb, steps))

    # final q(v) mean: the ELBO optimum for the learned hyperparameters and Z (Gaussian
    # likelihood), mu* = (I + A A^T / s2)^{-1} A y / s2 with A = Lz^{-1} Kzn over all data,
    # accumulated in chunks by a scan (masked points: zero rows of A, so mu*_i = alpha_i = 0)
    chunk = min(4096, Ntot)
    nchunks = -(-Ntot // chunk)
    pad = nchunks * chunk - Ntot
    Vp = jnp.concatenate([Vn, jnp.zeros((pad, dv), dtype)]).reshape(nchunks, chunk, dv)
    Dp = jnp.concatenate([Dn, jnp.zeros((pad, n), dtype)]).reshape(nchunks, chunk, n)
    wp = jnp.concatenate([w, jnp.zeros((pad,), dtype)]).reshape(nchunks, chunk)

    def alpha(ll, sf, sn, d):
        Lz = _la.cholesky(kzz(th["Z"], ll, sf))

        def acc(carry, c):
            G, r = carry
            A = _la.solve_lower(Lz, kzx(th["Z"], c[0], ll, sf)) * c[2]
            return (G + A @ A.T, r + A @ c[1][:, d]), None

        (G, r), _ = jax.lax.scan(acc, (jnp.zeros((M, M), dtype), jnp.zeros((M,), dtype)), (Vp, Dp, wp))
        s2 = jnp.exp(2 * sn)
        mu = _la.spd_solve(eye + G / s2, r / s2)
        return _la.solve_upper(Lz.T, mu)

    al = jax.vmap(alpha)(th["log_ls"], th["log_sf"], th["log_sn"], jnp.arange(n))
    return th, al, vm, vs, dm, ds


@_memo.programs
def _build(inducingcount: int, steps: int, batch_size: int, learnrate: float, padded: bool = False):
    """(step, jitted train) for ``inducingcount`` allocated points; ``padded``: ``train(dataset,
    key, count)`` with the live count traced (one program for every count up to it)."""
    M = inducingcount
    if padded:
        @jax.jit
        def train(dataset, key, count):
            live = (jnp.arange(M) < count).astype(dataset.x.dtype)
            th, al, vm, vs, dm, ds = _train(dataset, key, M, live, steps, batch_size, learnrate)
            return PaddedGPParams(th["Z"], th["log_ls"], th["log_sf"], al, vm, vs, dm, ds, live)
    else:
        @jax.jit
        def train(dataset, key):
            th, al, vm, vs, dm, ds = _train(dataset, key, M, None, steps, batch_size, learnrate)
            return GPParams(th["Z"], th["log_ls"], th["log_sf"], al, vm, vs, dm, ds)

    return gp_step, train


@_memo.programs
def _fit_with(train):
    """``fit_with(dataset, key, hyper)`` of a padded ``train`` (one object per train, shared by
    every count, so :func:`jmpc.sysid.base.fit_population` can vmap them)."""
    return lambda dataset, key, hyper: train(dataset, key, *hyper)


def gp(inducingcount: int = 64, steps: int = 1000, batch_size: int = 256, learnrate: float = 3e-2,
       pad: int | None = None) -> Model:
    """SVGP model with ``inducingcount`` learned inducing points (thesis 4.2.1, Table 4.1).

    Args:
      inducingcount: M, number of inducing points (static unless padded).
      steps, batch_size, learnrate: fixed Adam budget on the ELBO.
      pad: M_max >= M: allocate M_max points and treat M as traced data (masked, module
        docstring): every count up to M_max shares one compiled fit and one compiled controller
        (params :class:`PaddedGPParams`), at the run time of M_max points.
    Returns:
      Markov Model; params :class:`GPParams` (:class:`PaddedGPParams` when padded); jittable ``fit``.
    Example:
      >>> m = gp(inducingcount=32, steps=300); p = m.fit(ds, key)
      >>> m = gp(inducingcount=32, steps=300, pad=128)   # the same fit, the program of 128 points
    """
    if pad:
        M, M_max = int(inducingcount), int(pad)
        if not 1 <= M <= M_max:
            raise ValueError(f"inducingcount {M} does not fit the padded maximum inducingcount_max={M_max}")
        step, train = _build(M_max, int(steps), int(batch_size), float(learnrate), True)
        hyper = (jnp.asarray(M, jnp.int32),)
        return markov_model(f"gp-padded{M_max}", lambda dataset, key: train(dataset, key, *hyper), step, TRAITS,
                            _fit_with(train), hyper)
    step, train = _build(int(inducingcount), int(steps), int(batch_size), float(learnrate))
    return markov_model(f"gp{inducingcount}", train, step, TRAITS)


def config_space(system=None):
    """Table 4.1: ``inducingcount`` in 16..256 (log); ``inducingcount_max`` (a Constant, 0 = off):
    pad to it (one program for every count up to it; ``restrict`` bounds the count by it, and
    fixing ``inducingcount`` fixes it)."""
    from ConfigSpace import ConfigurationSpace, Constant, Integer
    cs = ConfigurationSpace(name="gp")
    cs.add([Integer("inducingcount", (16, 256), default=64, log=True), Constant("inducingcount_max", 0)])
    return cs


def builder(steps: int = 1000, batch_size: int = 256):
    """``build(config, system)`` with a fixed training budget."""
    return lambda config, system=None: gp(int(config["inducingcount"]), steps, batch_size,
                                          pad=int(config.get("inducingcount_max") or 0) or None)


COMPONENT = Component("model", "gp", config_space, builder(), TRAITS, static=("inducingcount", "inducingcount_max"))
