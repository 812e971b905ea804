"""brax environments (MJX backend) as jmpc plants: ``jmpc.benchmarks.get("brax:NAME")``.

Any environment of ``brax.envs`` (``brax.envs.get_environment(NAME, backend="mjx")``, no training
wrappers) becomes a :class:`~jmpc.benchmarks._base.Benchmark` named ``"brax:NAME"``.

State. The flat state is x = concat(q (nq,), qd (nv,)) = ``concat(state.pipeline_state.q,
state.pipeline_state.qd)`` of the brax ``State``: MuJoCo's qpos and qvel, in the order of the
model's joints (state names ``q_<joint>`` / ``v_<joint>``, ``_<i>`` appended for multi-dof joints).
:func:`from_state` is that concatenation; :func:`to_state` rebuilds a full brax ``State`` from x the
way the env's own ``reset`` does (``env.pipeline_init(q, qd)``, i.e. ``mjx.forward``; obs from the
env's ``_get_obs``; reward, done, metrics and info zero). What the flat state drops: the solver's
warm start (``qacc_warmstart``) and the episode bookkeeping (reward, done, metrics, info), none of
which changes the next (q, qd) beyond the constraint solver's tolerance. (brax's obs after a
``step`` reads body positions/velocities from MJX's last forward pass, one substep old, so for
envs whose obs uses them, e.g. ``reacher``, ``to_state(from_state(s)).obs`` differs from ``s.obs``
after a step; after ``reset`` they agree.)

Step. ``step(params, x, u) = from_state(env.step(to_state(x), u))`` with ``params =
BraxParams(sys)``: the env's own step (its action scaling, ``n_frames`` MJX steps), on a copy of
the env holding the traced ``sys``, so a perturbed ``sys`` (``sys.replace(...)``) does not
recompile. u is the env's action, in brax's action convention [-1, 1]^m (the box of the task);
dt = ``env.dt`` (``sys.opt.timestep * n_frames``). The step is pure, jit/vmap/scan-able, computes in
the dtype of ``sys`` (float32) and returns the dtype of x. The env's ``done`` is ignored: the plant
never terminates or resets.

Tasks (J counts steps, lower is better; :data:`STEPS` closed-loop steps, initial states drawn by
the env's ``reset`` with keys 0, 1, ...):

* ``inverted_pendulum``: J = number of visited states x_0..x_T with |hinge angle| > 0.2 rad
  (``goal_region`` on the hinge, [-0.2, 0.2]), i.e. the states brax's ``done`` flags; brax's reward
  is +1 per state that is not done, so J = (T + 1) - sum of rewards of a non-terminating episode.
  Four initial states from ``reset``, one task.
* ``reacher``: one task per initial state from ``reset`` (each has its own target). J = number of
  visited states whose joint angles (joint0, joint1) are more than 0.1 rad (2-norm) from the goal
  angles that put the fingertip on that task's target (analytic inverse kinematics of the two
  links, 0.1 and 0.11 long; the elbow solution nearer the start; ``threshold`` metric). This is a
  band around brax's ``reward_dist = -|fingertip - target|`` (0.1 rad is <= 2.1 cm at the
  fingertip), not the reward itself, which no saved metric kind can express; brax's ``reward_ctrl``
  is left to the objective's R. The other elbow solution also reaches the target but counts.
* any other env: J = sum_t |x_t - x_reset|^2 + 0.1 sum_t |u_t|^2 (``quadratic``, hold the mean
  reset pose); a placeholder, not the env's reward: pass a task file (``jmpc tune --task``).
  Only ``inverted_pendulum`` and ``reacher`` are tested.

Data: ``generate`` (:func:`make_generate`) draws x0 from the env's ``reset`` (one key per trajectory) and u ~ U[-1, 1]
i.i.d. per step, rolled out by the plant (one scan per trajectory, vmapped).

Measured on the 2-core CPU box shared with other jobs (load 3-5; jax 0.10.2, brax 0.14.2,
mujoco(-mjx) 4.2.0, float32): ``jit`` of the reset's (q, qd) 3-5 s (a cost of the first ``get``),
of one env/plant step 6-10 s; ``jmpc tune --benchmark brax:inverted_pendulum`` with ARX + iLQR, 2
trials of one structure, 8 x 20 data: 100-140 s, of which the first trial's compile 50-90 s and the
second trial 0.9 s (see tests/benchmarks/test_brax_env.py for the test timings). brax prints that it is no longer actively maintained and points to MJX and
MuJoCo Playground; it works on this stack (brax imports only when a ``brax:`` name is resolved).

Example::

    bm = jmpc.benchmarks.get("brax:inverted_pendulum")
    x1 = bm.plant.step(bm.plant.params, bm.task.init_states[0], jnp.zeros(1))
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jmpc._linalg import scipy_cholesky_without_lapack
from jmpc.errors import JmpcError
from jmpc.tasks import goal_region_metric, make_task, quadratic_metric, threshold_metric
from jmpc.types import Plant, PRNGKey, System

PREFIX = "brax:"
STEPS = 100          # closed-loop steps of every default task
CTRL_WEIGHT = 0.1    # R of the generic quadratic task
REACHER_BAND = 0.1   # rad, 2-norm over (joint0, joint1)
REACHER_LINKS = (0.1, 0.11)   # body1 offset and fingertip offset in reacher.xml
REACHER_JOINT1_RANGE = 3.0


class BraxParams(NamedTuple):
    sys: Any  # brax System (an mjx.Model with brax's fields): every physical constant as arrays


def _brax_envs():
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from brax import envs
    except ImportError as e:
        raise JmpcError(f"brax benchmarks need brax (pip install 'jmpc[brax]'): {e}") from None
    return envs


def env_names() -> list[str]:
    """The environment names ``brax.envs`` registers."""
    return sorted(getattr(_brax_envs(), "_envs", {}))


@functools.lru_cache(maxsize=None)
def make_env(name: str):
    """``brax.envs.get_environment(name, backend="mjx")`` (cached), or a one-line JmpcError."""
    envs = _brax_envs()
    known = getattr(envs, "_envs", None)
    if known is not None and name not in known:
        raise JmpcError(f"unknown brax environment {name!r}; choose from {', '.join(sorted(known))}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # brax's "not actively maintained" notice
            return envs.get_environment(name, backend="mjx")
    except KeyError:
        raise JmpcError(f"unknown brax environment {name!r}") from None


def from_state(state) -> jax.Array:
    """Flat state (nq + nv,) = concat(pipeline_state.q, pipeline_state.qd) of a brax ``State``."""
    ps = state.pipeline_state
    return jnp.concatenate([ps.q, ps.qd])


def _zeros_like_shapes(tree):
    return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), tree)


def to_state(env, x, sys=None):
    """A brax ``State`` from the flat state x, as the env's ``reset`` builds one (see module doc).

    Args:
      env: the brax env (:func:`make_env`).
      x: (nq + nv,) flat state.
      sys: optional brax System replacing ``env.sys`` (traced parameters).
    """
    from brax.envs.base import State

    metrics, info = _episode_fields(env)
    env = _with_sys(env, sys)
    s = env.sys
    dtype = jnp.asarray(s.opt.timestep).dtype
    x = jnp.asarray(x).astype(dtype)
    ps = env.pipeline_init(x[: s.nq], x[s.nq:])
    zero = jnp.zeros((), dtype)
    return State(ps, env._get_obs(ps), zero, zero, _zeros_like_shapes(metrics), _zeros_like_shapes(info))


@functools.lru_cache(maxsize=None)
def _episode_fields(env):
    """Shapes of the env's ``metrics`` and ``info`` (from ``reset``, traced once per env)."""
    tmpl = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    return tmpl.metrics, tmpl.info


def _with_sys(env, sys):
    if sys is None:
        return env
    e = copy.copy(env)
    e.sys = sys
    return e


@dataclasses.dataclass(frozen=True)
class BraxStep:
    """The plant step of ``brax:NAME``: ``step(params, x (n,), u (m,)) -> x_next (n,)``.

    A value (the env name), so it hashes equal across calls and pickles by reference to worker
    processes, which rebuild the env from the name.
    """

    name: str

    def __call__(self, params: BraxParams, x, u):
        env = make_env(self.name)
        with scipy_cholesky_without_lapack():   # MJX's Cholesky, LAPACK-free (see jmpc._linalg)
            st = to_state(env, x, params.sys)
            dtype = jnp.asarray(params.sys.opt.timestep).dtype
            nxt = _with_sys(env, params.sys).step(st, jnp.asarray(u).astype(dtype))
        return from_state(nxt).astype(jnp.asarray(x).dtype)


def reset_states(name: str, key: PRNGKey, num: int) -> np.ndarray:
    """(num, n) flat states from the env's ``reset``, one split of ``key`` each."""
    return np.asarray(_jit_reset(name)(jax.random.split(key, int(num))))


@functools.lru_cache(maxsize=None)
def _jit_reset(name: str):
    env = make_env(name)
    def reset(k):
        with scipy_cholesky_without_lapack():
            return from_state(env.reset(k))

    return jax.jit(jax.vmap(reset))


def _default_init_states(name: str, num: int) -> np.ndarray:
    """States from ``reset`` with keys PRNGKey(0), PRNGKey(1), ... (the tasks' initial states)."""
    keys = jnp.stack([jax.random.PRNGKey(i) for i in range(num)])
    return np.asarray(_jit_reset(name)(keys), dtype=float)


def _joint_names(mj) -> tuple[list[str], list[str]]:
    import mujoco

    q, v = [""] * mj.nq, [""] * mj.nv
    for j in range(mj.njnt):
        jn = mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}"
        t = int(mj.jnt_type[j])
        nq = {0: 7, 1: 4, 2: 1, 3: 1}[t]
        nv = {0: 6, 1: 3, 2: 1, 3: 1}[t]
        qa, va = int(mj.jnt_qposadr[j]), int(mj.jnt_dofadr[j])
        for i in range(nq):
            q[qa + i] = jn if nq == 1 else f"{jn}_{i}"
        for i in range(nv):
            v[va + i] = jn if nv == 1 else f"{jn}_{i}"
    return q, v


def make_system(name: str) -> System:
    """States ``q_<joint>`` then ``v_<joint>``; controls the actuator names; dt = ``env.dt``."""
    import mujoco

    env = make_env(name)
    mj = env.sys.mj_model
    q, v = _joint_names(mj)
    ctrl = [mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_ACTUATOR, a) or f"a{a}" for a in range(mj.nu)]
    m = int(env.action_size)
    if len(ctrl) != m:
        ctrl = [f"a{a}" for a in range(m)]
    return System(tuple(f"q_{s}" for s in q) + tuple(f"v_{s}" for s in v), tuple(ctrl),
                  float(str(np.float32(env.dt))))


def reacher_goal(x0) -> np.ndarray:
    """(8,) goal of the reacher task from a reset state: IK angles for the target, target, zero velocity.

    fingertip(q0, q1) = l0 [cos q0, sin q0] + l1 [cos(q0 + q1), sin(q0 + q1)]; of the two elbow
    solutions the one nearer x0's angles (q0 taken within pi of x0's); q1 clipped to the joint range.
    """
    x0 = np.asarray(x0, float)
    l0, l1 = REACHER_LINKS
    tx, ty = x0[2], x0[3]
    r2 = tx * tx + ty * ty
    c1 = np.clip((r2 - l0 * l0 - l1 * l1) / (2 * l0 * l1), -1.0, 1.0)
    best = None
    for q1 in (np.arccos(c1), -np.arccos(c1)):
        q1 = float(np.clip(q1, -REACHER_JOINT1_RANGE, REACHER_JOINT1_RANGE))
        q0 = np.arctan2(ty, tx) - np.arctan2(l1 * np.sin(q1), l0 + l1 * np.cos(q1))
        q0 = x0[0] + (q0 - x0[0] + np.pi) % (2 * np.pi) - np.pi
        d = np.hypot(q0 - x0[0], q1 - x0[1])
        if best is None or d < best[0]:
            best = (d, q0, q1)
    return np.array([best[1], best[2], tx, ty, 0.0, 0.0, 0.0, 0.0])


def make_tasks(name: str, system: System) -> tuple:
    """The default task set of ``brax:NAME`` (module doc)."""
    m = system.m
    lo, hi = -np.ones(m), np.ones(m)
    task_name = f"brax-{name}"
    if name == "inverted_pendulum":
        x0 = _default_init_states(name, 4)
        return (make_task(system, goal_region_metric([1], [-0.2], [0.2]), lo, hi, x0, STEPS,
                          np.zeros(system.n), name=task_name),)
    if name == "reacher":
        x0 = _default_init_states(name, 2)
        metric = threshold_metric(REACHER_BAND, (0, 1), "2")
        return tuple(make_task(system, metric, lo, hi, x0[i:i + 1], STEPS, reacher_goal(x0[i]),
                               name=f"{task_name}-{i}") for i in range(x0.shape[0]))
    x0 = _default_init_states(name, 4)
    goal = x0.mean(0)
    metric = quadratic_metric(np.ones(system.n), np.full(m, CTRL_WEIGHT))
    return (make_task(system, metric, lo, hi, x0, STEPS, goal, name=task_name),)


@functools.partial(jax.jit, static_argnames=("step",))
def _rollouts(step, params, x0s, uss):
    def one(x0, us):
        def body(x, u):
            xn = step(params, x, u)
            return xn, xn

        return jnp.concatenate([x0[None], jax.lax.scan(body, x0, us)[1]])

    return jax.vmap(one)(x0s, uss)


def make_generate(name: str):
    """``generate(key, num_trajectories, length) -> Dataset``: x0 from ``reset``, u ~ U[-1, 1]."""
    from jmpc.data import Dataset, make_dataset

    def generate(key: PRNGKey, num_trajectories: int = 100, length: int = 100) -> Dataset:
        plant = make_plant(name)
        m = int(make_env(name).action_size)
        kx, ku = jax.random.split(key)
        x0s = jnp.asarray(reset_states(name, kx, int(num_trajectories)))
        uss = jax.random.uniform(ku, (int(num_trajectories), int(length), m), x0s.dtype, -1.0, 1.0)
        xs = _rollouts(plant.step, plant.params, x0s, uss)
        return make_dataset(np.asarray(xs), np.asarray(uss))

    return generate


@functools.lru_cache(maxsize=None)
def make_plant(name: str) -> Plant:
    """The plant of ``brax:NAME``: ``Plant(BraxStep(name), BraxParams(env.sys))`` (cached).

    ``sys``'s arrays are copied uncommitted: brax's ``mjx.put_model`` commits them to device 0,
    which a jitted call that also shards over several (host) devices refuses.
    """
    sys = jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a)), make_env(name).sys)
    return Plant(BraxStep(name), BraxParams(sys))


@functools.lru_cache(maxsize=None)
def benchmark(name: str):
    """The Benchmark ``brax:NAME`` (cached, so its plant step is one object per process)."""
    from jmpc.benchmarks._base import Benchmark

    system = make_system(name)
    tasks = make_tasks(name, system)
    return Benchmark(PREFIX + name, system, make_plant(name), tasks[0], tasks, make_generate(name))
