"""Half-cheetah running forward (BENCHMARKS.md), simulated by MuJoCo MJX.

Model: ``assets/half_cheetah.xml``, the planar Gym/gymnasium half-cheetah (9 joints, 6 motors,
timestep 0.01) written for jmpc from that model's structure (see the file's header for its
provenance); total mass 14 is set on load. State x = concat(qpos (9), qvel (9)) = 18 dims, control
u (6,) in the motors' ctrlrange box [-1, 1]^6. One plant step = ``FRAME_SKIP = 5`` MuJoCo steps of
0.01 s, so dt = 0.05 as Gym's ``env.dt``.

The plant ``step(params, x, u)`` takes ``params = HalfCheetahParams(model)`` holding the
``mjx.Model``; that is a pytree of arrays (static sizes live in its treedef), so it is passed as a
traced argument to ``jit``/``vmap``/``scan`` -- a perturbed copy (``model.replace(...)``) does not
recompile. Each step starts from fresh ``mjx.Data`` (qpos, qvel, ctrl set; solver warm start
zero), so the step is a pure function of (x, u) -- the C MuJoCo reference is run the same way.
The result has the dtype of ``x``.
MJX's dense Cholesky (mass matrix, Newton solver) is traced in plain JAX
(:func:`jmpc._linalg.scipy_cholesky_without_lapack`): its batched LAPACK kernels hung iLQR's
``jacfwd`` linearisation on a 2-core CPU (docs/design.md, "Linear algebra inside batched CPU
programs"). The timings below were measured before that change.

Task metric (200-step task, Gym reward r_t = (x0_{t+1} - x0_t)/dt - 0.1 ||u_t||^2):
J = 200 - sum_t r_t (kind ``"halfcheetah"``, :func:`jmpc.tasks.halfcheetah_metric`).

Measured on the 2-core shared CPU box (jax 0.10.2, mujoco-mjx 3.17, float32,
a one-off timing script): ``jit`` of one plant step 6.7 s, then 0.9 ms per step (≈ 1.1k steps/s, single);
:func:`generate` compiles in 17 s (8 x 20) to 64 s (64 x 200) and runs only ≈ 250 steps/s vmapped
x 64 (the constraint solver's loops run every lane), so 500 x 200 takes ≈ 7 min. C MuJoCo
``mj_step`` ≈ 1e5 frames/s; :func:`generate_c` (the same random inputs from the same key, a NumPy
loop over C MuJoCo) does ≈ 1e4 plant steps/s (500 x 200 in ≈ 10 s) and is for data generation
only: the registry entry's ``generate`` is :func:`generate_c`; closed loops use the MJX plant
(``benchmark().plant``). In float64
one MJX step matches one C step to 1e-5 (tests/benchmarks/test_halfcheetah.py).

Example::

    bm = jmpc.benchmarks.get("halfcheetah")
    x1 = bm.plant.step(bm.plant.params, bm.task.init_states[0], jnp.zeros(6))
"""
from __future__ import annotations

import functools
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jmpc._linalg import scipy_cholesky_without_lapack
from jmpc.benchmarks._datagen import generate_dataset, random_inputs
from jmpc.data import Dataset, make_dataset
from jmpc.tasks import halfcheetah_metric, make_task
from jmpc.types import Plant, PRNGKey, System

MODEL_PATH = os.path.join(os.path.dirname(__file__), "assets", "half_cheetah.xml")
TOTAL_MASS = 14.0
FRAME_SKIP = 5  # MuJoCo steps of opt.timestep = 0.01 per plant step: dt = 0.05
QPOS_NAMES = ("rootx", "rootz", "rooty", "bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot")
SYSTEM = System(tuple(f"q_{q}" for q in QPOS_NAMES) + tuple(f"v_{q}" for q in QPOS_NAMES),
                ("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"), 0.05)
# Data initial states: the model's initial state with root x = 0, plus U(-0.1, 0.1) on every other
# qpos/qvel entry (a uniform stand-in for Gym's reset noise, scale 0.1).
RESET_NOISE = 0.1


class HalfCheetahParams(NamedTuple):
    model: mjx.Model  # MJX model: every physical constant (masses, gears, timestep, ...) as arrays


@functools.lru_cache(maxsize=1)
def mj_model() -> mujoco.MjModel:
    """The C MuJoCo model loaded from :data:`MODEL_PATH`, total mass 14."""
    m = mujoco.MjModel.from_xml_path(MODEL_PATH)
    mujoco.mj_setTotalmass(m, TOTAL_MASS)
    d = mujoco.MjData(m)
    mujoco.mj_setConst(m, d)
    return m


def make_step(frame_skip: int = FRAME_SKIP, lapack: bool = False):
    """Plant step ``step(params, x (18,), u (6,)) -> x_next (18,)``: ``frame_skip`` ``mjx.step`` calls.

    ``lapack=True`` keeps MJX's own (LAPACK) Cholesky: only for ``benchmarks/mjx_cholesky.py``,
    which times the two; batched on a small CPU it can hang (see the module docstring).
    """

    def step(p: HalfCheetahParams, x, u):
        if lapack:
            return _step(p, x, u)
        with scipy_cholesky_without_lapack():   # MJX's Cholesky, LAPACK-free (jmpc._linalg)
            return _step(p, x, u)

    def _step(p: HalfCheetahParams, x, u):
        m = p.model
        d = mjx.make_data(m)
        dtype = d.qpos.dtype
        d = d.replace(qpos=x[: m.nq].astype(dtype), qvel=x[m.nq:].astype(dtype), ctrl=u.astype(dtype))
        d = jax.lax.scan(lambda d, _: (mjx.step(m, d), None), d, None, length=frame_skip)[0]
        return jnp.concatenate([d.qpos, d.qvel]).astype(x.dtype)

    return step


step = make_step()


def initial_state() -> np.ndarray:
    """(18,) the model's initial qpos (root x = 0) and zero qvel."""
    m = mj_model()
    q = np.array(m.qpos0, dtype=float)
    q[0] = 0.0
    return np.concatenate([q, np.zeros(m.nv)])


def ctrl_box() -> tuple[np.ndarray, np.ndarray]:
    """(u_min (6,), u_max (6,)) the actuators' ctrlrange."""
    r = np.asarray(mj_model().actuator_ctrlrange, dtype=float)
    return r[:, 0].copy(), r[:, 1].copy()


def _x0_box():
    x0 = initial_state()
    noise = np.full_like(x0, RESET_NOISE)
    noise[0] = 0.0
    return x0 - noise, x0 + noise


def make_plant() -> Plant:
    """The MJX plant with the default model."""
    return Plant(step, HalfCheetahParams(mjx.put_model(mj_model())))


def make_task_default():
    """The 200-step forward-running task: J = 200 - Gym reward, u in the ctrlrange box."""
    lo, hi = ctrl_box()
    return make_task(SYSTEM, halfcheetah_metric(SYSTEM.dt, 0.1, 200.0), lo, hi, [initial_state()], 200,
                     np.zeros(SYSTEM.n), name="halfcheetah-run")


def generate(key: PRNGKey, num_trajectories: int = 500, length: int = 200) -> Dataset:
    """Random-control data through the MJX plant: u ~ U(ctrlrange), x0 as in :data:`RESET_NOISE`."""
    plant = _plant()
    lo, hi = _x0_box()
    ulo, uhi = ctrl_box()
    return generate_dataset(plant.step, plant.params, key, num_trajectories, length, lo, hi, ulo, uhi)


def generate_c(key: PRNGKey, num_trajectories: int = 500, length: int = 200) -> Dataset:
    """Same random inputs as :func:`generate` (same key), rolled out by C MuJoCo in a NumPy loop.

    For data generation only (fast on CPU, no compile); it is not differentiable or jittable.
    """
    lo, hi = _x0_box()
    ulo, uhi = ctrl_box()
    x0s, uss = random_inputs(key, int(num_trajectories), int(length), lo, hi, ulo, uhi)
    x0s, uss = np.asarray(x0s, dtype=float), np.asarray(uss, dtype=float)
    xs = np.empty((x0s.shape[0], int(length) + 1, x0s.shape[1]))
    m = mj_model()
    d = mujoco.MjData(m)
    for i in range(x0s.shape[0]):
        xs[i, 0] = x0s[i]
        for t in range(int(length)):
            xs[i, t + 1] = c_step(m, d, xs[i, t], uss[i, t])
    return make_dataset(xs, uss)


def c_step(m: mujoco.MjModel, d: mujoco.MjData, x: np.ndarray, u: np.ndarray,
           frame_skip: int = FRAME_SKIP) -> np.ndarray:
    """One plant step with C MuJoCo from a reset MjData (the reference for :func:`step`)."""
    mujoco.mj_resetData(m, d)
    d.qpos[:], d.qvel[:], d.ctrl[:] = x[: m.nq], x[m.nq:], u
    for _ in range(frame_skip):
        mujoco.mj_step(m, d)
    return np.concatenate([d.qpos, d.qvel])


@functools.lru_cache(maxsize=1)
def _plant() -> Plant:
    return make_plant()


#: The thesis's half-cheetah objective (5.4): quadratic weights on the vertical position, the forward
#: velocity and the front thigh, shin and foot angles, and a tuned target forward velocity; R = 0.1 I
#: (the metric's control weight). Registered by importing :mod:`jmpc.tune.halfcheetah_objective`.
OBJECTIVE_DIMS = ("q_rootz", "v_rootx", "q_fthigh", "q_fshin", "q_ffoot")
TARGET_VELOCITY = (0.0, 10.0, 2.0)   # m/s: range and default


def objective_component(gaussreg: bool = False):
    """The ``cheetah`` objective component (:func:`jmpc.costs.selected_quad_component`); with
    ``gaussreg``, ``cheetah+gaussreg``: the same plus the Gaussian data regularisation (eq. 4.8,
    thesis Table 5.2's "iLQR + Gaussian reg." row)."""
    from jmpc.costs.objectives import selected_quad_component

    return selected_quad_component("cheetah+gaussreg" if gaussreg else "cheetah", SYSTEM, OBJECTIVE_DIMS,
                                   {"v_rootx": TARGET_VELOCITY}, R=0.1, gaussreg=gaussreg)


#: hand-set ``jmpc control`` settings for ``cheetah`` (flat tuner names): round values near the
#: 100-trial tuned incumbent of docs/results/halfcheetah.md (run fast, keep the front leg in check)
CONTROL_DEFAULTS = {"cheetah:target_v_rootx": 8.0, "cheetah:w_v_rootx": 0.02, "cheetah:w_q_rootz": 0.03,
                    "cheetah:w_q_fthigh": 0.2, "cheetah:w_q_fshin": 0.01, "cheetah:w_q_ffoot": 0.1}


def benchmark():
    """The registry entry ``"halfcheetah"``."""
    from jmpc.benchmarks._base import Benchmark

    task = make_task_default()
    plant = _plant()
    # data through C MuJoCo (the same random inputs and physics as the MJX `generate`, 1e-5 apart in
    # float64, ~40x faster on a CPU); every closed loop runs on the MJX plant
    return Benchmark("halfcheetah", SYSTEM, plant, task, (task,), generate_c,
                     imports=("jmpc.tune.halfcheetah_objective",), objectives=("cheetah",),
                     defaults=CONTROL_DEFAULTS)
