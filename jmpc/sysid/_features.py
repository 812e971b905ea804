"""Feature libraries as pure JAX functions (shared by Koopman and SINDy).

The orderings follow pysindy 2.x so that SINDy coefficients fitted by pysindy apply unchanged:
polynomial terms in scikit-learn ``PolynomialFeatures`` order (degree 0, 1, ... and within a
degree ``itertools.combinations_with_replacement``); Fourier terms frequency-major, then input,
``sin`` before ``cos``; a tensor product ``a * b`` flattened as ``a_i * b_j`` at ``i * len(b) + j``.
"""
from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np


def polynomial_powers(num_inputs: int, degree: int, include_bias: bool = True) -> np.ndarray:
    """(F, num_inputs) int exponent matrix of all monomials of total degree <= ``degree``."""
    rows = []
    for d in range(0 if include_bias else 1, degree + 1):
        for combo in itertools.combinations_with_replacement(range(num_inputs), d):
            p = np.zeros(num_inputs, dtype=np.int64)
            for i in combo:
                p[i] += 1
            rows.append(p)
    return np.asarray(rows, dtype=np.int64).reshape(-1, num_inputs)


def polynomial(v, powers: np.ndarray):
    """Monomials prod_j v_j^{p_ij} for each row p_i of ``powers``; v (d,) -> (F,).

    Exact products (a table of v^0..v^D by repeated multiplication, then a gather), so the
    gradient is finite at v = 0.
    """
    powers = np.asarray(powers)
    if powers.shape[0] == 0:
        return jnp.zeros((0,), v.dtype)
    table = [jnp.ones_like(v)]
    for _ in range(int(powers.max())):
        table.append(table[-1] * v)
    table = jnp.stack(table)  # (D+1, d)
    return jnp.prod(table[powers, np.arange(v.shape[0])[None, :]], axis=1)


def fourier(v, frequencies: int):
    """[sin(1 v_0), cos(1 v_0), sin(1 v_1), ..., cos(F v_{d-1})]; v (d,) -> (2 F d,)."""
    k = jnp.arange(1, frequencies + 1, dtype=v.dtype)[:, None] * v[None, :]  # (F, d)
    return jnp.stack([jnp.sin(k), jnp.cos(k)], axis=-1).reshape(-1)


def tensor(a, b):
    """Outer product flattened: a_i b_j at index i * len(b) + j."""
    return (a[:, None] * b[None, :]).reshape(-1)


def basis_space(name: str, extra=(), trig_default: str = "false"):
    """ConfigSpace of a lifted basis (Koopman, SINDy; Table 4.1): usepolybasis, polydegree
    (2..8, active when usepolybasis), usetrigbasis, trigfreq (1..8, active when usetrigbasis), plus ``extra``."""
    from ConfigSpace import Categorical, ConfigurationSpace, EqualsCondition, Integer
    cs = ConfigurationSpace(name=name)
    up = Categorical("usepolybasis", ["false", "true"], default="false")
    pd = Integer("polydegree", (2, 8), default=3)
    ut = Categorical("usetrigbasis", ["false", "true"], default=trig_default)
    tf = Integer("trigfreq", (1, 8), default=1)
    cs.add([up, pd, ut, tf, *extra])
    cs.add([EqualsCondition(pd, up, "true"), EqualsCondition(tf, ut, "true")])
    return cs


def flag(v) -> bool:
    """A ConfigSpace boolean ("true"/"false" categorical, or a bool) as a Python bool."""
    return v in (True, "true", "True", 1)
