"""The chapter's needle models (thesis §3.4, §3.5.2): rigid forward kinematics, ARXk-NDA and the
hybrids of Table 3.1, built from the general :func:`jmpc.sysid.hybrid.hybrid` combinator.

State (n_x, n_y, n_p, a_x, a_y, d); controls (u_x, u_y, u_p) = rigid-tip increments.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jmpc.sysid.arx import arx
from jmpc.sysid.base import ModelTraits, markov_model
from jmpc.sysid.hybrid import Part, hybrid

ALL = (0, 1, 2, 3, 4, 5)
N, A, D = (0, 1, 2), (3, 4), (5,)

#: rigid forward kinematics: the needle moves with the rigid tip, apex and depth stay put
RIGID_B = np.vstack([np.eye(3), np.zeros((3, 3))])


def _rigid_step(params, x, u):
    return x + params["B"] @ u.astype(x.dtype)


def rigid(B=RIGID_B):
    """Rigid model x' = x + B u (forward kinematics, §3.4.1: u is the rigid tip's increment).

    ``B`` (n, m), default :data:`RIGID_B` (needle dims follow u, apex and depth constant). ``fit``
    ignores the data.
    """
    Bj = jnp.asarray(B)
    return markov_model("rigid", lambda dataset, key: {"B": Bj.astype(jnp.asarray(dataset.x).dtype)}, _rigid_step,
                        ModelTraits(linear=True, jittable_fit=True))


def arx_nda(k: int):
    """ARXk-NDA: ARX of order k on all six features, orders 1..k-1 for the first steps (eq. 3.1)."""
    return arx(history=k)


def arx4_da_rn():
    """ARX4-DA-RN: ARX4 for apex and depth, the rigid model for the needle."""
    return hybrid([Part(arx(4), ALL, A + D), Part(rigid(), ALL, N)], 6, "ARX4-DA-RN")


def arx4_nd_ra():
    """ARX4-ND-RA: ARX4 for needle and depth, the rigid model (apex held) for the apex."""
    return hybrid([Part(arx(4), ALL, N + D), Part(rigid(), ALL, A)], 6, "ARX4-ND-RA")


def arx4_na():
    """ARX4-NA: ARX4 on needle and apex only; depth is not modelled (held; its costs are zeroed)."""
    return hybrid([Part(arx(4), N + A, N + A)], 6, "ARX4-NA")


def all_models() -> dict:
    """Name -> Model for every model of the chapter built here."""
    out = {"rigid": rigid()}
    out.update({f"ARX{k}-NDA": arx_nda(k) for k in range(1, 6)})
    out.update({"ARX4-DA-RN": arx4_da_rn(), "ARX4-ND-RA": arx4_nd_ra(), "ARX4-NA": arx4_na()})
    return out
