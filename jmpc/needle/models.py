"""The chapter's needle models (thesis §3.4, §3.5.2): rigid forward kinematics, ARXk-NDA, the
hybrids of Table 3.1 (built from the general :func:`jmpc.sysid.hybrid.hybrid` combinator), and
the two other data-driven models of Fig. 3.5b: ARX4-NDAS (with surface points) and the
AutoMPC-tuned MLP.

State (n_x, n_y, n_p, a_x, a_y, d); controls (u_x, u_y, u_p) = rigid-tip increments. ARX4-NDAS
alone runs on the 26 features of :func:`jmpc.benchmarks.needle.surface_dataset` (the six, then
20 surface points); its first six predicted dims are the chapter's.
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


def arx4_ndas():
    """ARX4-NDAS: ARX of order 4 on needle, depth, apex and 2 x 10 surface points (thesis §3.4.2).

    Fit it on :func:`jmpc.benchmarks.needle.surface_dataset` (26 features); ``observe`` gives the
    26, of which dims 0..5 are (n_x, n_y, n_p, a_x, a_y, d). The surface points are predicted too
    (they are in the history window, so a rollout needs them).
    Example::

        m = arx4_ndas(); p = m.fit(nd.surface_dataset(data), key); x6 = m.observe(p, z)[:6]
    """
    return arx(history=4)._replace(name="ARX4-NDAS")


def mlp_autompc(train, iters: int, seed: int, key, kstep: int | None = None):
    """The MLP of Fig. 3.5b: hyperparameters by jmpc's SysID tuner, weights refitted on all of ``train``.

    :func:`jmpc.tune.tune_model` (``"mlp"``, SMAC on k-step open-loop RMSE over a 70/15/15 split of
    ``train``, ``iters`` trials, ``seed``) picks the configuration; the model it builds is then
    fitted on the whole training set with ``key`` (the tuner's own refit leaves its test split out).
    The MLP is Markov: it sees only the latest six features and control (the thesis: "operates
    over the same feature space as the ARXk-NDA models").
    Returns:
      (model, params, tune_result).
    """
    from jmpc.benchmarks.needle import SYSTEM
    from jmpc.tune import build_model, split_config, tune_model

    res = tune_model("mlp", train, SYSTEM, int(iters), int(seed), kstep=kstep)
    model = build_model(*split_config(res.best_config)["model"], SYSTEM)._replace(name="MLP")
    return model, model.fit(train, key), res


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
