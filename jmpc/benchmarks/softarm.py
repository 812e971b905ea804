"""A SYNTHETIC stand-in for the underwater two-module soft arm of thesis Sec. 6.4 (issue 14).

The physical robot's data are not public; this plant is invented to have the same interface and
the same difficulties (binary valves, slow saturating pressures, dead time, lagged bending,
noisy and dropped markers). It is not a model of the real robot. Every equation and number is
in ``docs/softarm.md``; units are cm, kPa (gauge), s.

- State seen by a controller (the observation, n = 26): 11 markers (x, y) along the spine,
  base first, then 4 chamber pressures. Control (m = 8): binary valves
  ``(a1_in, a1_out, a2_in, a2_out, a3_in, a3_out, a4_in, a4_out)``; a valve is open when
  u > 1/2. Chambers 1, 2 bend module 1 (1 right, 2 left); 3, 4 bend module 2.
- Hidden plant state (:class:`SoftArmState`): pressures, module shapes (curvature, length),
  the valve commands in the dead-time queue, the last measurement, the step counter.
- Controller period ``DT`` = 0.1 s. End-effector = marker 10 (observation dims 20, 21).

The plant is ``SoftArmDynamics(init, step, observe)`` (what :func:`jmpc.sim.closed_loop`
accepts for a partially observed system) with :class:`SoftArmParams` of arrays; measurement
noise is drawn from ``params.noise_key`` folded with the step counter, so a closed loop is a
pure function and vmaps over parameter sets (and noise keys).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.data import Dataset, make_dataset
from jmpc.errors import JmpcError
from jmpc.types import Array, Plant, PRNGKey, System

DT = 0.1              # controller period (s)
NUM_MARKERS = 11
DEAD_STEPS = 1        # valve dead time in controller periods (static: the queue length)
EE = (20, 21)         # observation dims of the end-effector marker

STATE_NAMES = tuple(f"m{i}_{c}" for i in range(NUM_MARKERS) for c in "xy") + tuple(f"p{j}" for j in range(1, 5))
CONTROL_NAMES = tuple(f"a{j}_{v}" for j in range(1, 5) for v in ("in", "out"))
SYSTEM = System(STATE_NAMES, CONTROL_NAMES, DT)


class SoftArmParams(NamedTuple):
    """Every constant of the synthetic plant (docs/softarm.md, table 1), as arrays."""

    dt: Array          # () controller period, s
    p_supply: Array    # () supply pressure the intake drives to, kPa
    a_in: Array        # () intake rate, 1/s
    a_out: Array       # () outtake rate, 1/s
    a_leak: Array      # () leakage rate, 1/s
    length: Array      # (2,) rest length of module 1, 2, cm
    kappa_max: Array   # (2,) saturation curvature of each module, rad/cm
    p_bend: Array      # () pressure difference scale of the bending map, kPa
    elong: Array       # () relative elongation at full mean pressure
    tau: Array         # () viscous lag time constant of the shape, s
    sigma_marker: Array   # () marker noise std, cm
    sigma_pressure: Array  # () pressure-sensor noise std, kPa
    p_drop: Array      # () probability that a marker is dropped in a frame
    noise_key: Array   # PRNG key (raw uint32 data, (2,)) of the measurement noise


DEFAULT_PARAMS = SoftArmParams(
    dt=jnp.asarray(DT), p_supply=jnp.asarray(100.0), a_in=jnp.asarray(0.5), a_out=jnp.asarray(0.6),
    a_leak=jnp.asarray(0.02), length=jnp.asarray([12.0, 12.0]), kappa_max=jnp.asarray([0.11, 0.13]),
    p_bend=jnp.asarray(60.0), elong=jnp.asarray(0.25), tau=jnp.asarray(0.6),
    sigma_marker=jnp.asarray(0.05), sigma_pressure=jnp.asarray(0.5), p_drop=jnp.asarray(0.03),
    noise_key=jax.random.key_data(jax.random.key(0)))


class SoftArmState(NamedTuple):
    p: Array        # (4,) chamber pressures, kPa
    kappa: Array    # (2,) module curvatures, rad/cm
    length: Array   # (2,) module lengths, cm
    queue: Array    # (DEAD_STEPS, 8) valve commands not yet applied, oldest first (0/1)
    y: Array        # (26,) the last measurement (markers with noise/drops, pressures with noise)
    t: Array        # () int32 steps taken


class SoftArmDynamics(NamedTuple):
    """``init(params, x0 (26,)) -> state``, ``step(params, state, u (8,)) -> state``,
    ``observe(params, state) -> x (26,)``: a plant for :func:`jmpc.sim.closed_loop`."""

    init: object
    step: object
    observe: object


# ----------------------------------------------------------------------------------- equations

def valves(u: Array) -> Array:
    """Open (1) / closed (0) of each valve: u > 1/2 (eq. 1)."""
    return (u > 0.5).astype(jnp.result_type(float))


def pressure_step(params: SoftArmParams, p: Array, v: Array) -> Array:
    """Exact step of dp/dt = a_in i (P_s - p) - (a_out o + a_leak) p over dt, valves held (eq. 2).

    Args: p (4,) kPa; v (8,) open valves (in, out per chamber). Returns (4,).
    """
    vi, vo = v[0::2].astype(p.dtype), v[1::2].astype(p.dtype)
    lam = params.a_in * vi + params.a_out * vo + params.a_leak
    p_inf = params.a_in * vi * params.p_supply / lam
    return p_inf + (p - p_inf) * jnp.exp(-lam * params.dt)


def shape_target(params: SoftArmParams, p: Array) -> tuple[Array, Array]:
    """Steady shape of each module from its pressures (eq. 3): curvature and length, each (2,).

    kappa* = kappa_max tanh((p_R - p_L) / p_bend); l* = L (1 + elong (p_R + p_L) / (2 P_s)).
    """
    dp = p[0::2] - p[1::2]
    kappa = params.kappa_max * jnp.tanh(dp / params.p_bend)
    length = params.length * (1.0 + params.elong * (p[0::2] + p[1::2]) / (2.0 * params.p_supply))
    return kappa, length


def _arc(theta0, kappa, s):
    """Displacement along a constant-curvature arc of length s from heading theta0 (eq. 4)."""
    half = 0.5 * kappa * s
    chord = s * jnp.sinc(half / jnp.pi)            # s sin(half) / half, smooth at kappa = 0
    ang = theta0 + half
    return jnp.stack([chord * jnp.sin(ang), chord * jnp.cos(ang)], -1)


def markers(kappa: Array, length: Array) -> Array:
    """Marker positions (11, 2), base at the origin pointing +y (eq. 4): markers 0..5 at arc
    length i l_1 / 5 of module 1, markers 5..10 at l_1 + (i - 5) l_2 / 5 of module 2 (glued to
    the skin, they stretch with it); heading theta(s) = kappa_1 s on module 1 and
    kappa_1 l_1 + kappa_2 (s - l_1) on module 2."""
    h = NUM_MARKERS // 2
    f = jnp.arange(h + 1) / h
    pos1 = _arc(0.0, kappa[0], f * length[0])                               # markers 0..h
    pos2 = pos1[-1] + _arc(kappa[0] * length[0], kappa[1], f[1:] * length[1])  # markers h+1..10
    return jnp.concatenate([pos1, pos2], axis=0)


def measure(params: SoftArmParams, key: PRNGKey, clean_markers: Array, p: Array, y_prev: Array) -> Array:
    """A measurement (26,): markers + N(0, sigma_m^2), each marker dropped with probability
    p_drop (then reported at its previous reported position), pressures + N(0, sigma_p^2) (eq. 5)."""
    k1, k2, k3 = jax.random.split(key, 3)
    noisy = clean_markers + params.sigma_marker * jax.random.normal(k1, clean_markers.shape, clean_markers.dtype)
    drop = jax.random.uniform(k2, (NUM_MARKERS,), clean_markers.dtype) < params.p_drop
    prev = y_prev[: 2 * NUM_MARKERS].reshape(NUM_MARKERS, 2)
    mk = jnp.where(drop[:, None], prev, noisy).reshape(-1)
    pm = p + params.sigma_pressure * jax.random.normal(k3, p.shape, p.dtype)
    return jnp.concatenate([mk, pm])


def _step_key(params: SoftArmParams, t):
    return jax.random.fold_in(jax.random.wrap_key_data(params.noise_key), t)


def step(params: SoftArmParams, s: SoftArmState, u: Array) -> SoftArmState:
    """One controller period: the queued valves act (dead time), pressures move (eq. 2), the
    shape relaxes towards its target with lag tau (eq. 3b), the markers are measured (eq. 5)."""
    applied = valves(s.queue[0]).astype(s.p.dtype)
    queue = jnp.concatenate([s.queue[1:], valves(u).astype(s.queue.dtype)[None]], axis=0)
    p = pressure_step(params, s.p, applied)
    k_star, l_star = shape_target(params, p)
    alpha = jnp.exp(-params.dt / params.tau)
    kappa = k_star + (s.kappa - k_star) * alpha
    length = l_star + (s.length - l_star) * alpha
    y = measure(params, _step_key(params, s.t), markers(kappa, length).astype(s.y.dtype), p, s.y)
    return SoftArmState(p, kappa, length, queue, y, s.t + 1)


def shape_from_markers(mk: Array) -> tuple[Array, Array]:
    """Module curvatures and lengths (2,) from clean markers (11, 2) (inverse of eq. 4: the chord
    of a module of length l and curvature kappa has angle theta0 + kappa l / 2 and length
    l sin(kappa l / 2) / (kappa l / 2)). Marker 5 is the module junction."""
    j = NUM_MARKERS // 2
    c1, c2 = mk[j] - mk[0], mk[-1] - mk[j]
    phi1 = jnp.arctan2(c1[0], c1[1])
    l1 = jnp.linalg.norm(c1) / jnp.sinc(phi1 / jnp.pi)
    k1 = 2.0 * phi1 / l1
    phi2 = jnp.arctan2(c2[0], c2[1]) - k1 * l1
    l2 = jnp.linalg.norm(c2) / jnp.sinc(phi2 / jnp.pi)
    return jnp.stack([k1, 2.0 * phi2 / l2]), jnp.stack([l1, l2])


def init(params: SoftArmParams, x0: Array) -> SoftArmState:
    """Plant state of a (clean) observation x0 (26,): shape recovered from the markers,
    pressures read, no valve commands queued, y = x0."""
    kappa, length = shape_from_markers(x0[: 2 * NUM_MARKERS].reshape(NUM_MARKERS, 2))
    return SoftArmState(x0[2 * NUM_MARKERS:], kappa, length, jnp.zeros((DEAD_STEPS, 8), x0.dtype), x0,
                        jnp.zeros((), jnp.int32))


def observe(params: SoftArmParams, s: SoftArmState) -> Array:
    """The last measurement (26,)."""
    return s.y


def rest_observation(params: SoftArmParams = DEFAULT_PARAMS, p=None) -> Array:
    """Clean observation (26,) of the arm at steady state under pressures p (4,) (default 0: straight)."""
    p = jnp.zeros(4) if p is None else jnp.asarray(p, float)
    kappa, length = shape_target(params, p)
    return jnp.concatenate([markers(kappa, length).reshape(-1), p])


DYNAMICS = SoftArmDynamics(init, step, observe)
PLANT = Plant(DYNAMICS, DEFAULT_PARAMS)


def with_noise_key(params: SoftArmParams, key: PRNGKey) -> SoftArmParams:
    """``params`` with its measurement noise drawn from ``key``."""
    return params._replace(noise_key=jax.random.key_data(key))


# ----------------------------------------------------------------------------------------- data

def random_valve_sequence(key: PRNGKey, length: int, max_hold: int = 12) -> Array:
    """Random valve commands (length, 8) with holds: each actuator independently picks one of
    {closed, intake, outtake} (probabilities 1/3 each), held for U{1..max_hold} steps; intake and
    outtake are never open together."""
    def actuator(k):
        ko, kh = jax.random.split(k)
        modes = jax.random.randint(ko, (length,), 0, 3)
        holds = jax.random.randint(kh, (length,), 1, max_hold + 1)
        seg = jnp.searchsorted(jnp.cumsum(holds), jnp.arange(length), side="right")
        mode = modes[jnp.clip(seg, 0, length - 1)]
        return jnp.stack([mode == 1, mode == 2], -1).astype(float)   # (length, 2)

    per = jax.vmap(actuator)(jax.random.split(key, 4))                # (4, length, 2)
    return jnp.transpose(per, (1, 0, 2)).reshape(length, 8)


def rollout(params: SoftArmParams, x0: Array, us: Array) -> Array:
    """Open-loop observations (T+1, 26) from a clean x0 under valve commands us (T, 8); one scan."""
    def body(s, u):
        s = step(params, s, u)
        return s, s.y

    return jnp.concatenate([x0[None], jax.lax.scan(body, init(params, x0), us)[1]])


def generate(key: PRNGKey, num_trajectories: int = 57, length: int = 200) -> Dataset:
    """Random-valve logs: ``num_trajectories`` x ``length`` steps (default 57 x 200 = 11,400 steps,
    near the thesis's 11,358), each from the steady state of pressures ~ U(0, P_s)^4, under
    :func:`random_valve_sequence`; each trajectory has its own measurement-noise key."""
    if num_trajectories < 1 or length < 1:
        raise JmpcError(f"softarm data needs num_trajectories >= 1 and length >= 1, got {num_trajectories}, {length}")
    kp, ku, kn = jax.random.split(key, 3)
    p0 = jax.random.uniform(kp, (num_trajectories, 4), maxval=float(DEFAULT_PARAMS.p_supply))
    x0 = jax.vmap(lambda p: rest_observation(DEFAULT_PARAMS, p))(p0)
    us = jax.vmap(lambda k: random_valve_sequence(k, length))(jax.random.split(ku, num_trajectories))
    pars = jax.vmap(lambda k: with_noise_key(DEFAULT_PARAMS, k))(jax.random.split(kn, num_trajectories))
    xs = jax.jit(jax.vmap(rollout))(pars, x0, us)
    return make_dataset(np.asarray(xs), np.asarray(us))


# ---------------------------------------------------------------------------------------- tasks

#: steady-state chamber pressures (kPa) whose end-effector positions are the goal centres: drawn at
#: random (seed 1, 20,000 draws, multiples of 5 kPa in [0, 90], below the 96 kPa that intake reaches
#: against leakage) and kept by the data count in their 2 x 2 cm box in ``generate(key(0))``
#: (docs/softarm.md): tuning >= 120 samples, in-distribution test >= 40, peripheral
#: (out-of-distribution) test <= 15, centres at least 2.5 cm apart (max-norm) and 3 cm from the
#: resting tip. Defining goals by pressures makes every goal reachable.
TUNE_PRESSURES = ((35, 60, 50, 40), (25, 60, 80, 30), (10, 15, 70, 35), (65, 30, 10, 45), (45, 0, 25, 40),
                  (60, 65, 80, 60), (30, 45, 30, 85), (15, 55, 30, 65), (80, 50, 75, 25), (30, 70, 60, 40))
TEST_ID_PRESSURES = ((40, 35, 80, 60), (5, 70, 15, 40), (60, 80, 45, 0), (60, 10, 55, 60), (70, 15, 55, 20),
                     (10, 90, 65, 20), (40, 30, 60, 0), (55, 60, 85, 85), (70, 35, 65, 85), (20, 80, 20, 75),
                     (80, 10, 60, 65), (55, 90, 60, 60))
TEST_OOD_PRESSURES = ((40, 90, 70, 85), (90, 5, 75, 10), (65, 5, 80, 10), (5, 85, 25, 90), (15, 40, 0, 80),
                      (5, 5, 0, 90))
GOAL_HALF_WIDTH = 1.0   # cm: goal regions are 2 x 2 cm boxes (thesis Sec. 6.4)
TASK_STEPS = 100        # 10 s per goal


def goal_center(pressures, params: SoftArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """End-effector position (2,) at the steady state of ``pressures`` (4,)."""
    return np.asarray(rest_observation(params, jnp.asarray(pressures, float))[jnp.asarray(EE)])


def seconds_outside(ee: Array, low: Array, high: Array, dt) -> Array:
    """Thesis eq. 6.3: J = dt sum_{j=1}^{T} (1 - 1_G(ee_j)) with G the box [low, high].

    Args: ee (T+1, 2) end-effector positions x_0..x_T (x_0 is not counted); low, high (2,).
    Returns: () seconds outside the goal region.
    """
    inside = jnp.all((ee[1:] >= low) & (ee[1:] <= high), axis=-1)
    return dt * jnp.sum(1.0 - inside.astype(ee.dtype))


def goal_task(center, name: str, split: str, steps: int = TASK_STEPS):
    """The goal-region task of a centre (2,): from the straight resting arm, ``steps`` steps,
    valves in [0, 1]; metric :func:`jmpc.tasks.goal_region_metric` on the end-effector (it counts
    the steps of x_0..x_T outside the box; seconds = DT x count, x_0 is never inside since every
    centre is > 3 cm from the resting tip). ``goal`` = the resting observation with the
    end-effector replaced by the centre (other dims carry no information about the goal)."""
    from jmpc.tasks import goal_region_metric, make_task

    c = np.asarray(center, float)
    x0 = np.asarray(rest_observation())
    goal = x0.copy()
    goal[list(EE)] = c
    metric = goal_region_metric(list(EE), c - GOAL_HALF_WIDTH, c + GOAL_HALF_WIDTH)
    return make_task(SYSTEM, metric, np.zeros(8), np.ones(8), [x0], steps, goal, name=name,
                     props={"split": split, "center": c.tolist()})


def shared_metric(task):
    """``task`` with the equivalent goal-relative metric: ``threshold_metric(1, (20, 21), "inf")``
    counts the states with max |ee - goal_ee| > 1 cm, i.e. outside the 2 x 2 cm box centred on the
    goal, the same count as the task's goal_region metric; being the same for every goal, it lets
    tasks be tuned together (the tuner needs one metric shared by its tasks)."""
    from jmpc.tasks import threshold_metric

    return task._replace(metric=threshold_metric(GOAL_HALF_WIDTH, list(EE), "inf"))


def tasks(split: str):
    """The goal tasks of ``split``: ``"tune"`` (10), ``"id"`` (12 in-distribution test goals),
    ``"ood"`` (6 peripheral test goals) or ``"test"`` (id + ood, 18)."""
    table = {"tune": TUNE_PRESSURES, "id": TEST_ID_PRESSURES, "ood": TEST_OOD_PRESSURES}
    if split == "test":
        return tasks("id") + tasks("ood")
    if split not in table:
        raise JmpcError(f"unknown softarm goal split {split!r}; use tune, id, ood or test")
    return tuple(goal_task(goal_center(p), f"softarm-{split}{i}", split) for i, p in enumerate(table[split]))


def coverage(ee: np.ndarray, cell: float = 2.0, x_range=(-24.0, 24.0), y_range=(0.0, 30.0)):
    """Data-coverage histogram of end-effector positions ee (M, 2) over cell x cell squares (Fig. 6.4).

    Returns (counts (nx, ny), x edges (nx+1,), y edges (ny+1,)).
    """
    xe = np.arange(x_range[0], x_range[1] + cell / 2, cell)
    ye = np.arange(y_range[0], y_range[1] + cell / 2, cell)
    H, _, _ = np.histogram2d(np.asarray(ee)[:, 0], np.asarray(ee)[:, 1], [xe, ye])
    return H, xe, ye


def benchmark():
    """The registered ``softarm`` :class:`~jmpc.benchmarks._base.Benchmark` (task = tuning goal 0,
    tasks = the 10 tuning goals)."""
    from jmpc.benchmarks._base import Benchmark

    tune = tasks("tune")
    return Benchmark("softarm", SYSTEM, PLANT, tune[0], tune, generate, {})


# ------------------------------------------------------------------------------------ baselines

class IKParams(NamedTuple):
    coef: Array    # (F, 4) polynomial coefficients: pressures = features(ee) @ coef
    center: Array  # (2,) end-effector normalisation offset, cm
    scale: Array   # () normalisation scale, cm


def _ik_features(params: IKParams, ee: Array, degree: int) -> Array:
    v = (ee - params.center) / params.scale
    return jnp.stack([v[..., 0] ** i * v[..., 1] ** j for i in range(degree + 1) for j in range(degree + 1 - i)], -1)


IK_DEGREE = 3


def fit_ik(dataset: Dataset, max_speed: float = 0.05, ridge: float = 1e-3) -> IKParams:
    """The learned inverse kinematics of the baselines (thesis Sec. 6.4): ridge regression of the
    measured pressures (4,) on a cubic polynomial of the end-effector position (2,), over the
    quasi-static samples of the data (end-effector speed < ``max_speed`` cm per period)."""
    x = np.asarray(dataset.x)
    ee, p = x[:, 1:, 20:22], x[:, 1:, 22:]
    speed = np.linalg.norm(x[:, 1:, 20:22] - x[:, :-1, 20:22], axis=-1)
    keep = (speed < max_speed) & dataset.mask()
    ee, p = ee[keep], p[keep]
    c, s = ee.mean(0), float(ee.std())
    ip = IKParams(jnp.zeros((1, 4)), jnp.asarray(c), jnp.asarray(s))
    F = np.asarray(_ik_features(ip, jnp.asarray(ee), IK_DEGREE))
    coef = np.linalg.solve(F.T @ F + ridge * len(F) * np.eye(F.shape[1]), F.T @ p)
    return ip._replace(coef=jnp.asarray(coef))


def ik(params: IKParams, ee: Array) -> Array:
    """Pressures (4,) the learned IK predicts for an end-effector target ee (2,), clipped to [0, 100]."""
    return jnp.clip(_ik_features(params, ee, IK_DEGREE) @ params.coef, 0.0, 100.0)


def bang_bang(p_target: Array, p: Array, deadband) -> Array:
    """Valve pattern (8,) driving pressures p (4,) to p_target: intake below the band, outtake above."""
    e = p_target - p
    return jnp.stack([e > deadband, e < -deadband], -1).reshape(-1).astype(p.dtype)


class ServoState(NamedTuple):
    integral: Array  # (2,) integrated end-effector error, cm s
    t: Array         # () int32 steps taken


def ik_controller():
    """Open-loop learned IK + bang-bang pressure control, or, with gains, the visual servo.

    ``Controller(init, step)`` with params ``{"ik": IKParams, "goal": (2,), "deadband": (),
    "kp": (), "ki": ()}``. The IK target is r = goal + kp e + ki int e dt with e = goal - ee (the
    measured end-effector); kp = ki = 0 is the open-loop IK baseline (no marker feedback), kp, ki
    > 0 the visual servo (PI on the end-effector error over the IK target). The integral is
    clipped to +-20 cm s (anti-windup).
    """
    from jmpc.types import Controller

    def init(x0, params, key):
        return ServoState(jnp.zeros(2, x0.dtype), jnp.zeros((), jnp.int32))

    def step(s, x, params):
        e = params["goal"] - x[20:22]
        integral = jnp.clip(s.integral + e * DT, -20.0, 20.0)
        r = params["goal"] + params["kp"] * e + params["ki"] * integral
        u = bang_bang(ik(params["ik"], r), x[22:], params["deadband"])
        return u, ServoState(integral, s.t + 1), {}

    return Controller(init, step)
