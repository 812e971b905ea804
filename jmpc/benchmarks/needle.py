"""SYNTHETIC needle insertion for DALK (thesis ch. 3): a documented stand-in, not the real robot.

The thesis's data (OCT-tracked needle insertions into ex-vivo human corneas) are not public; this
plant reproduces the *kinds* of error the chapter describes (§3.3) with equations written out in
``docs/needle.md``. Nothing here was fitted to real corneas; every number is a stated assumption.

Frame: the 2-D OCT plane, x horizontal toward the apex, y *up*, micrometres; pitch in degrees
(positive = tip up); depth is a ratio (0 at the anterior surface, 1 at the posterior surface).

- Geometry (per cornea): posterior surface ``y_post(x) = a_y - kp (x - a_x)^2`` (apex (a_x, a_y),
  which moves), anterior surface ``y_ant(x) = a0_y + T - ka (x - a0_x)^2`` (fixed; a0 = rest apex,
  T = central thickness). Depth ``d = (y_ant(n_x) - n_y) / (y_ant(n_x) - y_post(n_x))`` along the
  vertical through the tip (the thesis uses the index-corrected surface normal).
- Robot: rigid tip r = (r_x, r_y, r_p) by forward kinematics; the control is its increment,
  ``r' = r + u + e``, e ~ N(0, diag(sa^2, sa^2, sp_act^2)) actuation jitter; a per-insertion
  calibration offset c ~ N(0, sc^2 I_2), sc = 25.4 / sqrt(2) µm (2-D RMS = the 25.4 µm repeatability).
- Needle: tip ``n = (r_x + c_x + dl_x, r_y + c_y + dl_y, r_p + dl_p)``. Deflection dl lags toward
  a rate-dependent target: ``dl* = -s_eff (c_ax u_x, b_adv u_x + c_lat u_y, c_pit u_p)``,
  ``dl' = dl + lam (dl* - dl)``, ``s_eff = s (1 + eta clip(d, 0, 1))`` (deeper stroma is stiffer):
  advancing pushes the bevelled tip down and behind the rigid tip, lateral moves are damped, and
  after the robot stops dl relaxes to 0, so the tip keeps moving (the lag of §3.3).
- Apex deformation: embedded length ``L = max(n_x - x_entry, 0) / 1000`` mm;
  ``da* = (k_shift L, -k_sink s L)``, ``da' = da + lam_a (da* - da)``; the posterior surface
  translates with the apex (it sinks under the inserted shaft).
- Perception (``observe``): tip + N(0, sn^2) per axis (sn = 12 / sqrt(2): 12 µm RMS), pitch +
  N(0, 0.5^2); with probability p_out a tracking outlier adds N(0, so^2) to the tip (x, y);
  apex + N(0, sapex^2); depth computed from the observed tip and apex + N(0, sd^2).
- Surface points (``observe_surfaces``, for ARX4-NDAS only): the segmented anterior and posterior
  surfaces sampled at 10 fixed x positions ``x_j = x0 + o_j``, o_j = :data:`SURFACE_OFFSETS`
  (-3000 to +600 µm every 400 µm), x0 = the initial perceived apex x of the insertion (fixed in
  the OCT frame): ``(y_ant(x_j) + N(0, ss^2), y_post(x_j) + N(0, ss^2))``, j = 1..10 (20 values).
  The six-feature ``observe`` is unchanged; the points are extra data, not state.
- Perforation: the true tip at or below the posterior surface (true d >= 1); sticky.

Per-cornea numbers (:func:`draw_cornea`): T ~ U(500, 650) µm, s ~ LogNormal(0, 0.3),
kp, ka x U(0.9, 1.1), rest apex anywhere in a 1 mm x 0.6 mm box of the OCT volume. Per-insertion
start (:func:`initial_state`): entry 2.3-3.0 mm before the apex, depth U(0.40, 0.60), pitch
U(0, 4) deg, calibration offset, and the noise key.

Randomness is explicit: the plant state carries its PRNG key; ``step`` and ``observe`` are
deterministic functions of (params, state). Everything is pure JAX and vmappable over corneas.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.data import Dataset, make_dataset
from jmpc.errors import JmpcError
from jmpc.tasks import make_task
from jmpc.types import Controller, Metric, Plant, System

SYSTEM = System(("n_x", "n_y", "n_p", "a_x", "a_y", "d"), ("u_x", "u_y", "u_p"), 0.65)
#: (10,) x of the sampled surface points relative to the initial perceived apex, µm (the needle
#: path, entry at most 3 mm before the apex, to 0.6 mm past it; 400 µm apart)
SURFACE_OFFSETS = np.linspace(-3000.0, 600.0, 10)
#: the six features followed by the 20 surface points (ARX4-NDAS's data)
SURFACE_SYSTEM = System(SYSTEM.state_names + tuple(f"ant_{j}" for j in range(10)) + tuple(f"post_{j}" for j in range(10)),
                        SYSTEM.control_names, SYSTEM.dt)
NEEDLE = (0, 1, 2)          # needle dims of the observation
APEX = (3, 4)
DEPTH = (5,)
U_MIN = np.array([0.0, -60.0, -3.0])
U_MAX = np.array([150.0, 60.0, 3.0])


class CorneaParams(NamedTuple):
    """Every constant of the synthetic plant (each a float array, so corneas stack and vmap)."""

    apex0: jax.Array          # (2,) rest apex (a0_x, a0_y) in the OCT frame, µm
    thickness: jax.Array      # () central thickness T, µm
    kappa_post: jax.Array     # () posterior curvature kp, 1/µm (parabola y = a_y - kp (x-a_x)^2)
    kappa_ant: jax.Array      # () anterior curvature ka, 1/µm
    stiffness: jax.Array      # () s, dimensionless (1 = nominal)
    depth_stiffening: jax.Array  # () eta: s_eff = s (1 + eta d)
    lag: jax.Array            # () lam: deflection relaxation per step
    c_axial: jax.Array        # () axial lag per µm advance
    b_adv: jax.Array          # () downward tip deflection per µm advance
    c_lat: jax.Array          # () lateral (y) damping per µm of u_y
    c_pitch: jax.Array        # () pitch damping per degree of u_p
    apex_lag: jax.Array       # () lam_a
    apex_shift: jax.Array     # () k_shift, µm of apex x shift per mm embedded
    apex_sink: jax.Array      # () k_sink, µm of apex sinking per mm embedded (times s)
    sigma_act: jax.Array      # () sa, actuation jitter per axis, µm
    sigma_act_pitch: jax.Array  # () sp_act, degrees
    sigma_calib: jax.Array    # () sc, calibration offset per axis, µm
    sigma_needle: jax.Array   # () sn, tracking noise per axis, µm
    sigma_pitch: jax.Array    # () pitch tracking noise, degrees
    p_outlier: jax.Array      # () probability of a tracking outlier per observation
    sigma_outlier: jax.Array  # () so, outlier size per axis, µm
    sigma_apex: jax.Array     # () sapex, apex tracking noise per axis, µm
    sigma_depth: jax.Array    # () sd, depth-ratio noise from surface segmentation
    sigma_surface: jax.Array  # () ss, segmentation noise of each sampled surface point (y), µm


def _f(v):
    return jnp.asarray(v, jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)


def nominal_params() -> CorneaParams:
    """The nominal cornea (a rest apex at the origin, T = 575 µm, s = 1).

    The surface radii (12 mm posterior, 13 mm anterior) are flatter than anatomical (6.5 / 7.8 mm):
    with anatomical curvature a straight line from 50 % depth at 2.7 mm to 90 % at the apex would
    cross the posterior surface on its way, which the real line planner does not do.
    """
    return CorneaParams(
        apex0=_f([0.0, 0.0]), thickness=_f(575.0), kappa_post=_f(1.0 / (2 * 12000.0)),
        kappa_ant=_f(1.0 / (2 * 13000.0)), stiffness=_f(1.0), depth_stiffening=_f(0.8), lag=_f(0.45),
        c_axial=_f(0.10), b_adv=_f(0.30), c_lat=_f(0.35), c_pitch=_f(0.3), apex_lag=_f(0.3),
        apex_shift=_f(8.0), apex_sink=_f(14.0), sigma_act=_f(2.0), sigma_act_pitch=_f(0.05),
        sigma_calib=_f(25.4 / np.sqrt(2.0)), sigma_needle=_f(12.0 / np.sqrt(2.0)), sigma_pitch=_f(0.5),
        p_outlier=_f(0.03), sigma_outlier=_f(150.0), sigma_apex=_f(5.0), sigma_depth=_f(0.01),
        sigma_surface=_f(5.0))


DEFAULT_PARAMS = nominal_params()


def draw_cornea(key, nominal: CorneaParams = DEFAULT_PARAMS) -> CorneaParams:
    """A random cornea: thickness U(500, 650) µm, stiffness LogNormal(0, 0.3), curvatures x U(0.9, 1.1),
    rest apex uniform in [-500, 500] x [-300, 300] µm. Vmappable over keys."""
    k = jax.random.split(key, 5)
    dt = nominal.thickness.dtype
    apex = jax.random.uniform(k[0], (2,), dt, -1.0, 1.0) * jnp.asarray([500.0, 300.0], dt)
    return nominal._replace(
        apex0=apex,
        thickness=jax.random.uniform(k[1], (), dt, 500.0, 650.0),
        stiffness=jnp.exp(0.3 * jax.random.normal(k[2], (), dt)),
        kappa_post=nominal.kappa_post * jax.random.uniform(k[3], (), dt, 0.9, 1.1),
        kappa_ant=nominal.kappa_ant * jax.random.uniform(k[4], (), dt, 0.9, 1.1))


class NeedleState(NamedTuple):
    """True (hidden) plant state."""

    rigid: jax.Array       # (3,) rigid tip (r_x, r_y, r_p) from forward kinematics, µm, µm, deg
    defl: jax.Array        # (3,) needle deflection (dl_x, dl_y, dl_p)
    apex_disp: jax.Array   # (2,) apex displacement da from the rest apex
    calib: jax.Array       # (2,) calibration offset c (tip minus rigid, x and y)
    x_entry: jax.Array     # () x of the entry point, µm
    perforated: jax.Array  # () bool, sticky
    key: jax.Array         # PRNG key of the next step's noise


# ---------------------------------------------------------------------------------------------
# Geometry

def posterior_y(p: CorneaParams, apex, x):
    """y of the posterior surface at x under the apex (a_x, a_y)."""
    return apex[1] - p.kappa_post * (x - apex[0]) ** 2


def anterior_y(p: CorneaParams, x):
    """y of the (undeformed) anterior surface at x."""
    return p.apex0[1] + p.thickness - p.kappa_ant * (x - p.apex0[0]) ** 2


def depth_ratio(p: CorneaParams, tip, apex):
    """d = (y_ant(n_x) - n_y) / (y_ant(n_x) - y_post(n_x)) (vertical ray through the tip)."""
    ya, yp = anterior_y(p, tip[0]), posterior_y(p, apex, tip[0])
    return (ya - tip[1]) / (ya - yp)


def tip(p: CorneaParams, s: NeedleState):
    """True needle tip (n_x, n_y, n_p)."""
    return s.rigid + jnp.concatenate([s.calib, jnp.zeros((1,), s.calib.dtype)]) + s.defl


def apex(p: CorneaParams, s: NeedleState):
    """True apex (a_x, a_y)."""
    return p.apex0 + s.apex_disp


def true_state(p: CorneaParams, s: NeedleState):
    """(6,) the noise-free features (n_x, n_y, n_p, a_x, a_y, d) in the absolute OCT frame."""
    n, a = tip(p, s), apex(p, s)
    return jnp.concatenate([n, a, depth_ratio(p, n, a)[None]])


# ---------------------------------------------------------------------------------------------
# Dynamics and perception

def initial_state(p: CorneaParams, key) -> NeedleState:
    """The needle embedded after the embedding phase (module docstring): entry 2.3-3.0 mm before
    the apex, depth U(0.40, 0.60), pitch U(0, 4) deg, calibration offset N(0, sc^2 I), noise key."""
    k = jax.random.split(key, 5)
    dt = p.thickness.dtype
    x = p.apex0[0] - jax.random.uniform(k[0], (), dt, 2300.0, 3000.0)
    d0 = jax.random.uniform(k[1], (), dt, 0.40, 0.60)
    ya, yp = anterior_y(p, x), posterior_y(p, p.apex0, x)
    y = ya - d0 * (ya - yp)
    pitch = jax.random.uniform(k[2], (), dt, 0.0, 4.0)
    calib = p.sigma_calib * jax.random.normal(k[3], (2,), dt)
    rigid = jnp.stack([x, y, pitch]) - jnp.concatenate([calib, jnp.zeros((1,), dt)])
    return NeedleState(rigid, jnp.zeros((3,), dt), jnp.zeros((2,), dt), calib, x, jnp.asarray(False), k[4])


def deflection_target(p: CorneaParams, d, u):
    """dl* = -s_eff (c_ax u_x, b_adv u_x + c_lat u_y, c_pit u_p), s_eff = s (1 + eta clip(d, 0, 1))."""
    s_eff = p.stiffness * (1.0 + p.depth_stiffening * jnp.clip(d, 0.0, 1.0))
    return -s_eff * jnp.stack([p.c_axial * u[0], p.b_adv * u[0] + p.c_lat * u[1], p.c_pitch * u[2]])


def step(p: CorneaParams, s: NeedleState, u) -> NeedleState:
    """One control period: actuate the rigid tip, relax deflection and apex, check perforation."""
    k_act, k_next = jax.random.split(jax.random.fold_in(s.key, 1))
    dt = s.rigid.dtype
    u = jnp.asarray(u, dt)
    jitter = jax.random.normal(k_act, (3,), dt) * jnp.stack([p.sigma_act, p.sigma_act, p.sigma_act_pitch])
    n, a = tip(p, s), apex(p, s)
    d = depth_ratio(p, n, a)
    defl = s.defl + p.lag * (deflection_target(p, d, u) - s.defl)
    embedded = jnp.maximum(n[0] - s.x_entry, 0.0) / 1000.0
    da_target = jnp.stack([p.apex_shift * embedded, -p.apex_sink * p.stiffness * embedded])
    apex_disp = s.apex_disp + p.apex_lag * (da_target - s.apex_disp)
    nxt = s._replace(rigid=s.rigid + u + jitter, defl=defl, apex_disp=apex_disp, key=k_next)
    perforated = s.perforated | (depth_ratio(p, tip(p, nxt), apex(p, nxt)) >= 1.0)
    return nxt._replace(perforated=perforated)


def observe(p: CorneaParams, s: NeedleState):
    """(6,) perceived (n_x, n_y, n_p, a_x, a_y, d), absolute OCT frame, noise from ``s.key``."""
    k = jax.random.split(jax.random.fold_in(s.key, 0), 5)
    dt = s.rigid.dtype
    n, a = tip(p, s), apex(p, s)
    outlier = jax.random.bernoulli(k[0], p.p_outlier)
    e_tip = p.sigma_needle * jax.random.normal(k[1], (2,), dt) \
        + jnp.where(outlier, p.sigma_outlier, 0.0) * jax.random.normal(k[2], (2,), dt)
    n_obs = n + jnp.concatenate([e_tip, p.sigma_pitch * jax.random.normal(k[3], (1,), dt)])
    kk = jax.random.split(k[4])
    a_obs = a + p.sigma_apex * jax.random.normal(kk[0], (2,), dt)
    d_obs = depth_ratio(p, n_obs, a_obs) + p.sigma_depth * jax.random.normal(kk[1], (), dt)
    return jnp.concatenate([n_obs, a_obs, d_obs[None]])


def surface_points(p: CorneaParams, s: NeedleState, xq):
    """(2 K,) true surface heights at the K positions ``xq`` (absolute OCT frame):
    ``(y_ant(xq_1..K), y_post(xq_1..K))``, the posterior under the current (displaced) apex."""
    return jnp.concatenate([anterior_y(p, xq), posterior_y(p, apex(p, s), xq)])


def observe_surfaces(p: CorneaParams, s: NeedleState, xq):
    """(2 K,) perceived surface points: :func:`surface_points` + N(0, ss^2) each, noise from
    ``s.key`` (independent of :func:`observe`'s). ``xq`` (K,) absolute x, e.g.
    ``x0 + SURFACE_OFFSETS``. Reference: thesis §3.4.2 (ARX4-NDAS: 10 points per surface at even
    x intervals)."""
    y = surface_points(p, s, jnp.asarray(xq, s.rigid.dtype))
    return y + p.sigma_surface * jax.random.normal(jax.random.fold_in(s.key, 2), y.shape, y.dtype)


#: the registry's plant: ``step(CorneaParams, NeedleState, u) -> NeedleState`` (the state is a
#: pytree with its own PRNG key; :func:`observe` gives the six features)
PLANT = Plant(step, DEFAULT_PARAMS)


# ---------------------------------------------------------------------------------------------
# Insertions: one scan of perception -> controller -> plant

class Insertion(NamedTuple):
    """One insertion (T control periods).

    xs: (T+1, 6) perceived features in the translated frame (initial perceived apex at 0).
    true: (T+1, 6) true features in the same frame.
    us: (T, 3) commanded controls.
    done: (T,) bool, the controller's ``info["done"]`` after each step.
    perforated: (T+1,) bool.
    origin: (6,) the translation subtracted (perceived initial apex in the n and a dims).
    info: the controller's per-step info.
    surfaces: (T+1, 20) perceived surface points (:func:`observe_surfaces` at x = initial perceived
      apex + :data:`SURFACE_OFFSETS`), y in the translated frame; the controller does not see them.
    """

    xs: jax.Array
    true: jax.Array
    us: jax.Array
    done: jax.Array
    perforated: jax.Array
    origin: jax.Array
    info: dict
    surfaces: jax.Array


def frame_origin(x0):
    """(6,) what is subtracted to put the perceived initial apex at the origin (x and y dims)."""
    z = jnp.zeros((), x0.dtype)
    return jnp.stack([x0[3], x0[4], z, x0[3], x0[4], z])


def insert(p: CorneaParams, s0: NeedleState, controller: Controller, ctrl_params, steps: int, key) -> Insertion:
    """Run ``controller`` on the plant for ``steps`` periods (one ``lax.scan``; vmappable over
    corneas ``p``, starts ``s0``, params and keys). The controller sees perceived features in the
    frame translated so that the initial perceived apex is the origin (§3.4.1)."""
    x0_abs = observe(p, s0)
    origin = frame_origin(x0_abs)
    xq = origin[0] + jnp.asarray(SURFACE_OFFSETS, x0_abs.dtype)
    surf = lambda s: observe_surfaces(p, s, xq) - origin[1]   # noqa: E731
    cs0 = controller.init(x0_abs - origin, ctrl_params, key)

    def body(carry, _):
        s, cs = carry
        x = observe(p, s) - origin
        u, cs, info = controller.step(cs, x, ctrl_params)
        return (step(p, s, u), cs), (x, true_state(p, s) - origin, u, info["done"], s.perforated, info, surf(s))

    (sT, _), (xs, tr, us, done, perf, info, sf) = jax.lax.scan(body, (s0, cs0), None, length=steps)
    return Insertion(jnp.concatenate([xs, (observe(p, sT) - origin)[None]]),
                     jnp.concatenate([tr, (true_state(p, sT) - origin)[None]]),
                     us, done, jnp.concatenate([perf, sT.perforated[None]]), origin, info,
                     jnp.concatenate([sf, surf(sT)[None]]))


def final_index(done, settle: int = 0):
    """The index into xs of the insertion's end: the first step after which ``done`` holds, plus
    ``settle`` periods (clipped to T); T when never done."""
    T = done.shape[0]
    first = jnp.where(jnp.any(done), jnp.argmax(done), T - 1) + 1
    return jnp.minimum(first + settle, T)


# ---------------------------------------------------------------------------------------------
# The baseline: the line planner (Draelos et al.), with exploration noise for data

class LinePlannerState(NamedTuple):
    key: jax.Array    # PRNG key of the command noise
    done: jax.Array   # () bool: the goal's x has been reached


def goal_of(x, params):
    """(6,) goal from perceived features x: (a_x + x_off, a_y + y_off, 0, a_x, a_y, g_d)."""
    return jnp.stack([x[3] + params["x_off"], x[4] + params["y_off"], jnp.zeros((), x.dtype), x[3], x[4],
                      params["g_d"]])


def line_planner() -> Controller:
    """Straight line from the perceived tip to the goal at ``v`` µm per period in x (§3.2 baseline).

    params: ``{"v": (), "x_off": (), "y_off": (), "g_d": (), "noise": (3,) command noise std}``;
    u = (v, v (g_y - n_y)/(g_x - n_x), v (0 - n_p)/(g_x - n_x)) + noise, the last step shortened to
    reach g_x; u = 0 once done. info: ``{"done": ()}``.
    """

    def init(x0, params, key):
        return LinePlannerState(key, jnp.asarray(False))

    def stepf(state, x, params):
        g = goal_of(x, params)
        dx = g[0] - x[0]
        ux = jnp.clip(dx, 0.0, params["v"])
        safe = jnp.maximum(dx, 1.0)
        u = jnp.stack([ux, ux * (g[1] - x[1]) / safe, ux * (g[2] - x[2]) / safe])
        k, k_next = jax.random.split(state.key)
        u = u + params["noise"] * jax.random.normal(k, (3,), x.dtype) * (ux > 0)
        u = jnp.clip(u, jnp.asarray(U_MIN, x.dtype), jnp.asarray(U_MAX, x.dtype))
        done = state.done | (dx <= params["v"])
        u = jnp.where(state.done, 0.0, u)
        return u, LinePlannerState(k_next, done), {"done": done}

    return Controller(init, stepf)


LINE_PLANNER = line_planner()


def line_params(v=90.0, y_off=57.5, x_off=0.0, g_d=0.9, noise=(0.0, 0.0, 0.0)):
    """Line-planner params (arrays); ``y_off`` = 10 % of the nominal 575 µm thickness."""
    return {"v": _f(v), "x_off": _f(x_off), "y_off": _f(y_off), "g_d": _f(g_d), "noise": _f(noise)}


# ---------------------------------------------------------------------------------------------
# Data like the chapter's (§3.4.2)

class InsertionData(NamedTuple):
    """Generated insertions: the Dataset (perceived, translated frame) and what the plant knew."""

    dataset: Dataset
    true: np.ndarray        # (N, T+1, 6) true features, same frame and padding
    perforated: np.ndarray  # (N,) bool
    corneas: CorneaParams   # stacked (N,) per-insertion cornea
    surfaces: np.ndarray    # (N, T+1, 20) perceived surface points (Insertion.surfaces), same padding


def _pad_after(a, lengths, controls: bool):
    """Entries past each length: controls zero, states the last valid state (Dataset convention)."""
    t = np.arange(a.shape[1])
    if controls:
        return np.where((t[None, :] < lengths[:, None])[..., None], a, 0.0)
    last = a[np.arange(a.shape[0]), lengths]
    return np.where((t[None, :] <= lengths[:, None])[..., None], a, last[:, None, :])


@functools.lru_cache(maxsize=None)
def batched_insert(controller: Controller, steps: int):
    """The jitted ``vmap`` of :func:`insert` over (corneas, starts, params, keys); one program per
    controller, length and batch size."""
    return jax.jit(jax.vmap(lambda p, s, cp, k: insert(p, s, controller, cp, steps, k)))


#: the batch of :func:`insert_chunked` by default: the data's 43 insertions and any evaluation
#: batch run through one compiled program per controller
CHUNK = 48


def insert_chunked(controller: Controller, steps: int, p: CorneaParams, s0: NeedleState, ctrl_params, keys,
                   chunk: int | None = CHUNK) -> Insertion:
    """:func:`batched_insert` over N insertions in chunks of ``chunk`` (the last one padded by
    repeating its last insertion, the padding dropped): one compiled program for every N.

    Every argument is stacked on axis 0 (N); ``chunk=None`` runs the N in one batch. The results
    are those of ``batched_insert(controller, steps)(p, s0, ctrl_params, keys)``.
    """
    num = jax.tree_util.tree_leaves(s0)[0].shape[0]
    run = batched_insert(controller, int(steps))
    if chunk is None:
        return run(p, s0, ctrl_params, keys)
    parts = []
    for lo in range(0, num, int(chunk)):
        idx = np.minimum(np.arange(lo, lo + int(chunk)), num - 1)
        take = lambda tree: jax.tree_util.tree_map(lambda a: a[idx], tree)   # noqa: E731
        parts.append(run(take(p), take(s0), take(ctrl_params), take(keys)))
    whole = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a)[:num], *parts)
    return whole


@functools.partial(jax.jit, static_argnames=("num", "per_cornea"))
def _data_setup(key, num, per_cornea, speed, noise, y_off):
    """Corneas, starts, line-planner params and run keys of :func:`generate_insertions` (one program)."""
    kc, ks, kv, kr = jax.random.split(key, 4)
    ky = jax.random.fold_in(kv, 1)
    n_corneas = -(-num // per_cornea)
    corneas = jax.vmap(draw_cornea)(jax.random.split(kc, n_corneas))
    idx = jnp.arange(num) // per_cornea
    per = jax.tree_util.tree_map(lambda a: a[idx], corneas)
    s0 = jax.vmap(initial_state)(per, jax.random.split(ks, num))
    v = jax.random.uniform(kv, (num,), DEFAULT_PARAMS.thickness.dtype, speed[0], speed[1])
    yo = jax.random.uniform(ky, (num,), v.dtype, y_off[0], y_off[1])
    params = jax.vmap(lambda vi, yi: line_params(v=vi, y_off=yi, noise=noise))(v, yo)
    return per, s0, params, jax.random.split(kr, num)


def generate_insertions(key, num: int, per_cornea: int = 4, max_steps: int = 48, settle: int = 3,
                        speed=(70.0, 110.0), noise=(4.0, 12.0, 0.4), y_off=(0.0, 120.0)) -> InsertionData:
    """Noisy line-planner insertions (the thesis's training data came from the line planner).

    Insertion i is on cornea i // per_cornea (drawn by :func:`draw_cornea`), speed v ~ U(speed),
    command noise std ``noise`` (exploration), target height above the apex y_off ~ U(y_off)
    (insertions aimed at different depths decorrelate the path from the dynamics). Lengths = periods until the planner is done plus
    ``settle`` periods of zero control (the needle still moves after the robot stops).
    Example: ``data = generate_insertions(jax.random.key(0), 43)``.
    """
    if num < 1 or per_cornea < 1 or max_steps < 2:
        raise JmpcError(f"generate_insertions needs num, per_cornea >= 1 and max_steps >= 2, got {num}, {per_cornea}, {max_steps}")
    f = lambda v: tuple(float(a) for a in v)   # noqa: E731
    per, s0, params, keys = _data_setup(key, int(num), int(per_cornea), f(speed), f(noise), f(y_off))
    ins = insert_chunked(LINE_PLANNER, max_steps, per, s0, params, keys)
    done = np.asarray(ins.done)
    lengths = np.minimum(np.where(done.any(1), done.argmax(1) + 1, max_steps) + settle, max_steps)
    xs = _pad_after(np.asarray(ins.xs), lengths, False)
    tr = _pad_after(np.asarray(ins.true), lengths, False)
    us = _pad_after(np.asarray(ins.us), lengths, True)
    perf = np.asarray(ins.perforated)[np.arange(num), lengths]
    sf = _pad_after(np.asarray(ins.surfaces), lengths, False)
    return InsertionData(make_dataset(xs, us, lengths, SYSTEM), tr, perf, per, sf)


def surface_dataset(data: InsertionData) -> Dataset:
    """The 26-feature Dataset of ARX4-NDAS: ``x = (n_x, n_y, n_p, a_x, a_y, d, ant_0..9, post_0..9)``
    (:data:`SURFACE_SYSTEM`); the first six are ``data.dataset.x``, controls and lengths the same."""
    d = data.dataset
    return make_dataset(np.concatenate([d.x, data.surfaces], -1), d.u, d.lengths, SURFACE_SYSTEM)


def chapter_split(data: InsertionData | Dataset, num_train: int = 24) -> tuple[Dataset, Dataset]:
    """(train, validation): the first ``num_train`` insertions and the rest (thesis: 24 / 19);
    ``data`` an :class:`InsertionData` (its six-feature Dataset) or a Dataset of the same
    insertions (e.g. :func:`surface_dataset`)."""
    d = data.dataset if isinstance(data, InsertionData) else data
    return d.take(np.arange(num_train)), d.take(np.arange(num_train, d.num_trajectories))


def generate(key, num_trajectories: int = 43, length: int = 48) -> Dataset:
    """Registry data generator: :func:`generate_insertions` (its Dataset)."""
    return generate_insertions(key, int(num_trajectories), max_steps=int(length)).dataset


# ---------------------------------------------------------------------------------------------
# Task (for the registry): final depth error of a completed insertion

def _final_depth_metric() -> Metric:
    def fn(xs, us, goal):
        return jnp.abs(xs[-1, 5] - goal[5])

    return Metric("needle-final-depth", fn, {"kind": "needle-final-depth"})


def _task():
    def start(k):
        kc, ks = jax.random.split(k)
        p = draw_cornea(kc)
        x = true_state(p, initial_state(p, ks))
        return x - frame_origin(x)

    x0 = np.asarray(jax.jit(jax.vmap(start))(jax.random.split(jax.random.key(0), 4)))
    return make_task(SYSTEM, _final_depth_metric(), U_MIN.tolist(), U_MAX.tolist(), x0.tolist(),
                     48, goal=[0.0, 57.5, 0.0, 0.0, 0.0, 0.9], name="needle-advance-90",
                     props={"synthetic": True, "goal_depth": 0.9})


def benchmark():
    """The registry's ``needle`` :class:`~jmpc.benchmarks._base.Benchmark` (synthetic)."""
    from jmpc.benchmarks._base import Benchmark

    task = _task()
    return Benchmark("needle", SYSTEM, PLANT, task, (task,), generate, {})
