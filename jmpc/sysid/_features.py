"""Feature libraries as pure JAX functions (shared by Koopman and SINDy).

The orderings follow pysindy 2.x so that SINDy coefficients fitted by pysindy apply unchanged:
polynomial terms in scikit-learn ``PolynomialFeatures`` order (degree 0, 1, ... and within a
degree ``itertools.combinations_with_replacement``); Fourier terms frequency-major, then input,
``sin`` before ``cos``; a tensor product ``a * b`` flattened as ``a_i * b_j`` at ``i * len(b) + j``.

Padded bases (issue 11) map a chosen library into a maximal one by feature *identity*
(:func:`embedding`): every column is named by a hashable id (a polynomial by its power vector, a
Fourier term by (``"sin"``/``"cos"``, input, frequency), a product by the ids of its factors), so
the embedding never depends on numeric values of the features.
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


def polynomial_ids(num_inputs: int, degree: int, include_bias: bool = True) -> list:
    """Ids of :func:`polynomial` over :func:`polynomial_powers`: ``("poly", power vector)``."""
    return [("poly", tuple(int(e) for e in p)) for p in polynomial_powers(num_inputs, degree, include_bias)]


def fourier_ids(inputs: int, frequencies: int) -> list:
    """Ids of :func:`fourier` (v (inputs,)): ``("sin" | "cos", input, frequency)`` in its order."""
    return [(kind, i, w) for w in range(1, frequencies + 1) for i in range(inputs) for kind in ("sin", "cos")]


def tensor_ids(a: list, b: list) -> list:
    """Ids of :func:`tensor` (a, b): ``("prod", a_i, b_j)`` at ``i * len(b) + j``."""
    return [("prod", ai, bj) for ai in a for bj in b]


def embedding(chosen: list, maximal: list) -> np.ndarray:
    """Column of each ``chosen`` feature id in the ``maximal`` library's ids, (len(chosen),) int.

    Raises:
      ValueError: a chosen feature the maximal library lacks (a basis beyond its maxima).
    """
    where = {f: j for j, f in enumerate(maximal)}
    missing = [f for f in chosen if f not in where]
    if missing or len(where) != len(maximal):
        raise ValueError(f"the maximal library lacks {len(missing)} chosen features (e.g. {missing[:1]})"
                         if missing else "the maximal library repeats a feature")
    return np.asarray([where[f] for f in chosen], dtype=np.int64)


def check_maxima(polydegree: int, trigfreq: int, polydegree_max: int, trigfreq_max: int) -> None:
    """ValueError unless the chosen degree/frequency fit under the declared (nonzero) maxima."""
    if polydegree_max and polydegree > polydegree_max:
        raise ValueError(f"polydegree {polydegree} exceeds polydegree_max {polydegree_max}")
    if trigfreq_max and trigfreq > trigfreq_max:
        raise ValueError(f"trigfreq {trigfreq} exceeds trigfreq_max {trigfreq_max}")
    if polydegree_max < 0 or trigfreq_max < 0:
        raise ValueError("polydegree_max and trigfreq_max must be >= 0 (0 = unpadded)")


#: the static basis hyperparameters that a declared maximum makes traced (``Component.padded_by``)
PADDED_BY = {"usepolybasis": "polydegree_max", "polydegree": "polydegree_max",
             "usetrigbasis": "trigfreq_max", "trigfreq": "trigfreq_max"}


def basis_space(name: str, extra=(), trig_default: str = "false"):
    """ConfigSpace of a lifted basis (Koopman, SINDy; Table 4.1): usepolybasis, polydegree
    (2..8, active when usepolybasis), usetrigbasis, trigfreq (1..8, active when usetrigbasis), plus ``extra``;
    and the padded maxima ``polydegree_max``, ``trigfreq_max`` (Constants, 0 = off; a nonzero one
    bounds its size's range in the tuner's space, :func:`jmpc._configspace.restrict`)."""
    from ConfigSpace import Categorical, ConfigurationSpace, Constant, EqualsCondition, Integer
    cs = ConfigurationSpace(name=name)
    up = Categorical("usepolybasis", ["false", "true"], default="false")
    pd = Integer("polydegree", (2, 8), default=3)
    ut = Categorical("usetrigbasis", ["false", "true"], default=trig_default)
    tf = Integer("trigfreq", (1, 8), default=1)
    cs.add([up, pd, ut, tf, *extra, Constant("polydegree_max", 0), Constant("trigfreq_max", 0)])
    cs.add([EqualsCondition(pd, up, "true"), EqualsCondition(tf, ut, "true")])
    return cs


def flag(v) -> bool:
    """A ConfigSpace boolean ("true"/"false" categorical, or a bool) as a Python bool."""
    return v in (True, "true", "True", 1)
