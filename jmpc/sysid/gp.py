"""Sparse variational GP (SVGP) of the state change, in pure JAX (thesis 4.2.1).

One independent GP per state dimension d predicts x_{t+1,d} - x_{t,d} from the normalised input
v = [x_t, u_t]; each has its own ARD RBF kernel k(a, b) = s^2 exp(-|(a - b)/l|^2 / 2), noise
and whitened variational posterior q(v_d) = N(mu_d, L_d L_d^T); the M inducing inputs Z are
shared by all outputs and learned. The ELBO (Hensman et al. 2013, whitened) is maximised with
Adam for a fixed number of minibatch ``steps``; the posterior mean is then set to the ELBO
optimum for the learned kernel and Z (closed form, all data). ``step`` uses the posterior mean
k(v, Z) alpha_d, alpha_d = Kzz^{-T/2} mu_d (differentiable, a kernel row and a dot product).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from jmpc import _linalg as _la   # no LAPACK custom calls: see jmpc/_linalg.py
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


def _kernel(a, b, log_ls, log_sf):
    """RBF/ARD kernel matrix (A, B) between a (A, d) and b (B, d)."""
    a, b = a / jnp.exp(log_ls), b / jnp.exp(log_ls)
    d2 = (a ** 2).sum(-1)[:, None] + (b ** 2).sum(-1)[None, :] - 2 * a @ b.T
    return jnp.exp(2 * log_sf) * jnp.exp(-0.5 * jnp.maximum(d2, 0.0))


def gp_step(params: GPParams, x, u):
    """Posterior-mean step x + d_std * (k(v, Z) alpha) + d_mean (one function for every config)."""
    v = (jnp.concatenate([x, u.astype(x.dtype)]) - params.v_mean) / params.v_std
    kz = jax.vmap(lambda ll, sf: _kernel(v[None], params.Z, ll, sf)[0])(params.log_ls, params.log_sf)
    return x + (kz * params.alpha).sum(-1) * params.d_std + params.d_mean


@functools.lru_cache(maxsize=None)
def _build(inducingcount: int, steps: int, batch_size: int, learnrate: float):
    M = inducingcount
    step = gp_step

    @jax.jit
    def train(dataset, key):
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
        # inducing points initialised at random valid training inputs
        Z0 = Vn[jax.random.choice(kz, Ntot, (M,), replace=False, p=w / w.sum())]
        eye = jnp.eye(M, dtype=dtype)
        theta = dict(Z=Z0, log_ls=jnp.zeros((n, dv), dtype), log_sf=jnp.zeros((n,), dtype),
                     log_sn=jnp.full((n,), -2.0, dtype), mu=jnp.zeros((n, M), dtype),
                     Lraw=jnp.broadcast_to(eye * 1e-1, (n, M, M)).astype(dtype))
        bs = min(batch_size, Ntot)

        def neg_elbo(th, idx):
            vb, yb, wb = Vn[idx], Dn[idx], w[idx]

            def one(ll, sf, sn, mu, Lraw, y):
                Kzz = _kernel(th["Z"], th["Z"], ll, sf) + 1e-5 * eye
                Lz = _la.cholesky(Kzz)
                A = _la.solve_lower(Lz, _kernel(th["Z"], vb, ll, sf))  # (M, B)
                Ls = jnp.tril(Lraw)
                mean = A.T @ mu
                var = jnp.exp(2 * sf) - (A ** 2).sum(0) + ((Ls.T @ A) ** 2).sum(0)
                s2 = jnp.exp(2 * sn)
                ll_term = -0.5 * jnp.log(2 * jnp.pi * s2) - 0.5 * ((y - mean) ** 2 + var) / s2
                data = (ll_term * wb).sum() * (wsum / jnp.maximum(wb.sum(), 1.0))
                diag = jnp.diagonal(Ls)
                kl = 0.5 * ((Ls ** 2).sum() + mu @ mu - M - jnp.log(diag ** 2 + 1e-12).sum())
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
        # accumulated in chunks by a scan
        chunk = min(4096, Ntot)
        nchunks = -(-Ntot // chunk)
        pad = nchunks * chunk - Ntot
        Vp = jnp.concatenate([Vn, jnp.zeros((pad, dv), dtype)]).reshape(nchunks, chunk, dv)
        Dp = jnp.concatenate([Dn, jnp.zeros((pad, n), dtype)]).reshape(nchunks, chunk, n)
        wp = jnp.concatenate([w, jnp.zeros((pad,), dtype)]).reshape(nchunks, chunk)

        def alpha(ll, sf, sn, d):
            Lz = _la.cholesky(_kernel(th["Z"], th["Z"], ll, sf) + 1e-5 * eye)

            def acc(carry, c):
                G, r = carry
                A = _la.solve_lower(Lz, _kernel(th["Z"], c[0], ll, sf)) * c[2]
                return (G + A @ A.T, r + A @ c[1][:, d]), None

            (G, r), _ = jax.lax.scan(acc, (jnp.zeros((M, M), dtype), jnp.zeros((M,), dtype)), (Vp, Dp, wp))
            s2 = jnp.exp(2 * sn)
            mu = _la.spd_solve(eye + G / s2, r / s2)
            return _la.solve_upper(Lz.T, mu)

        al = jax.vmap(alpha)(th["log_ls"], th["log_sf"], th["log_sn"], jnp.arange(n))
        return GPParams(th["Z"], th["log_ls"], th["log_sf"], al, vm, vs, dm, ds)

    return step, train


def gp(inducingcount: int = 64, steps: int = 1000, batch_size: int = 256, learnrate: float = 3e-2) -> Model:
    """SVGP model with ``inducingcount`` learned inducing points (thesis 4.2.1, Table 4.1).

    Args:
      inducingcount: M, number of inducing points (static).
      steps, batch_size, learnrate: fixed Adam budget on the ELBO.
    Returns:
      Markov Model; params :class:`GPParams`; jittable ``fit``.
    Example:
      >>> m = gp(inducingcount=32, steps=300); p = m.fit(ds, key)
    """
    step, train = _build(int(inducingcount), int(steps), int(batch_size), float(learnrate))
    return markov_model(f"gp{inducingcount}", train, step, TRAITS)


def config_space(system=None):
    """Table 4.1: ``inducingcount`` in 16..256 (log)."""
    from ConfigSpace import ConfigurationSpace, Integer
    cs = ConfigurationSpace(name="gp")
    cs.add(Integer("inducingcount", (16, 256), default=64, log=True))
    return cs


def builder(steps: int = 1000, batch_size: int = 256):
    """``build(config, system)`` with a fixed training budget."""
    return lambda config, system=None: gp(int(config["inducingcount"]), steps, batch_size)


COMPONENT = Component("model", "gp", config_space, builder(), TRAITS, static=("inducingcount",))
