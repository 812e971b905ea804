"""Datasets of trajectories: validation, loading (.npz, CSV), splits and bootstrap by trajectory;
collection from gymnasium envs and Minari datasets (the optional extra ``jmpc[gym]``)."""
from __future__ import annotations

import csv
import os
from typing import NamedTuple, Sequence

import jax
import numpy as np

from jmpc.errors import JmpcError
from jmpc.types import PRNGKey, System


class Dataset(NamedTuple):
    """Trajectories of a system, padded to a common length.

    Attributes:
      x: (N, T+1, n) states; entries past a trajectory's length repeat its last valid state.
      u: (N, T, m) controls; entries past the length are zero.
      lengths: (N,) int, number of valid controls of each trajectory (1 <= lengths <= T).
    """

    x: np.ndarray
    u: np.ndarray
    lengths: np.ndarray

    @property
    def num_trajectories(self) -> int:
        return int(self.x.shape[0])

    @property
    def n(self) -> int:
        return int(self.x.shape[2])

    @property
    def m(self) -> int:
        return int(self.u.shape[2])

    @property
    def horizon(self) -> int:
        return int(self.u.shape[1])

    def mask(self) -> np.ndarray:
        """(N, T) bool, True where the transition (x_t, u_t) -> x_{t+1} is valid."""
        return np.arange(self.horizon)[None, :] < self.lengths[:, None]

    def transitions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All valid transitions flattened: (X (M, n), U (M, m), X_next (M, n))."""
        mk = self.mask()
        return self.x[:, :-1][mk], self.u[mk], self.x[:, 1:][mk]

    def take(self, idx) -> "Dataset":
        """The trajectories at integer indices ``idx`` (repeats allowed)."""
        idx = np.asarray(idx)
        return Dataset(self.x[idx], self.u[idx], self.lengths[idx])

    def split(self, fractions: Sequence[float], key: PRNGKey) -> tuple["Dataset", ...]:
        """Random split by trajectory into len(fractions) parts (fractions sum to 1).

        Example: ``train, val, test = ds.split((0.7, 0.15, 0.15), key)``.
        """
        try:
            fr = np.asarray(fractions, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise JmpcError(f"split fractions must be numbers, got {fractions!r}") from None
        if fr.size == 0 or not np.all(np.isfinite(fr)) or np.any(fr <= 0) or abs(fr.sum() - 1.0) > 1e-6:
            raise JmpcError(f"split fractions must be positive and sum to 1, got {fr.tolist()}")
        N = self.num_trajectories
        if N < len(fr):
            raise JmpcError(f"cannot split {N} trajectories into {len(fr)} parts")
        perm = np.asarray(jax.random.permutation(key, N))
        # largest remainder: counts within 1 of fr * N, at least 1 each
        raw = fr * N
        counts = np.floor(raw).astype(int)
        for i in np.argsort(-(raw - counts), kind="stable")[: N - counts.sum()]:
            counts[i] += 1
        while np.any(counts < 1):
            counts[np.argmin(counts)] += 1
            counts[np.argmax(counts)] -= 1
        bounds = np.concatenate([[0], np.cumsum(counts)])
        return tuple(self.take(perm[a:b]) for a, b in zip(bounds[:-1], bounds[1:]))

    def bootstrap(self, key: PRNGKey) -> "Dataset":
        """A resample of N trajectories drawn with replacement (thesis 6.1)."""
        return self.take(np.asarray(bootstrap_indices(key, self.num_trajectories)))

    def statistics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(mu_x (n,), Sigma_x (n, n), mu_u (m,), Sigma_u (m, m)) over valid transitions (eq. 4.8)."""
        X, U, _ = self.transitions()
        cx = np.atleast_2d(np.cov(X, rowvar=False)) if len(X) > 1 else np.eye(self.n)
        cu = np.atleast_2d(np.cov(U, rowvar=False)) if len(U) > 1 else np.eye(self.m)
        return X.mean(0), cx, U.mean(0), cu


def bootstrap_indices(key: PRNGKey, num: int) -> jax.Array:
    """(num,) trajectory indices drawn uniformly with replacement; vmappable over keys."""
    return jax.random.randint(key, (num,), 0, num)


def make_dataset(x, u, lengths=None, system: System | None = None) -> Dataset:
    """Validate arrays and build a Dataset.

    Args:
      x: (N, T+1, n) states.
      u: (N, T, m) controls.
      lengths: optional (N,) ints in [1, T]; default all T.
      system: optional System whose n, m the data must match.
    Raises:
      JmpcError: wrong ranks/shapes, empty data, NaN/inf in valid entries, lengths out of range.
    """
    try:
        x, u = np.asarray(x), np.asarray(u)
        if np.iscomplexobj(x) or np.iscomplexobj(u):
            raise TypeError("complex values")
        x = x.astype(np.float64)
        u = u.astype(np.float64)
    except (TypeError, ValueError) as e:
        raise JmpcError(f"dataset arrays must be numeric: {e}") from None
    if x.ndim != 3:
        raise JmpcError(f"states x must have shape (N, T+1, n), got {x.shape}")
    if u.ndim != 3:
        raise JmpcError(f"controls u must have shape (N, T, m), got {u.shape}")
    N, T1, n = x.shape
    if N == 0 or T1 < 2 or n == 0 or u.shape[2] == 0:
        raise JmpcError(f"dataset is empty: x {x.shape}, u {u.shape}")
    if u.shape[0] != N or u.shape[1] != T1 - 1:
        raise JmpcError(f"shape mismatch: x {x.shape} needs u (N={N}, T={T1 - 1}, m), got u {u.shape}")
    T = T1 - 1
    if lengths is None:
        lengths = np.full(N, T, dtype=np.int64)
    else:
        lengths = np.asarray(lengths)
        if lengths.shape != (N,):
            raise JmpcError(f"lengths must have shape ({N},), got {lengths.shape}")
        if not np.issubdtype(lengths.dtype, np.number) or np.issubdtype(lengths.dtype, np.complexfloating):
            raise JmpcError(f"lengths must be integers, got dtype {lengths.dtype}")
        if not np.all(np.isfinite(lengths)) or np.any(lengths != np.round(lengths)):
            raise JmpcError("lengths must be integers")
        lengths = lengths.astype(np.int64)
        if np.any(lengths < 1) or np.any(lengths > T):
            bad = int(lengths[(lengths < 1) | (lengths > T)][0])
            raise JmpcError(f"trajectory length {bad} out of range [1, {T}]")
    if system is not None and (n != system.n or u.shape[2] != system.m):
        raise JmpcError(
            f"data has n={n} states and m={u.shape[2]} controls, system expects n={system.n}, m={system.m}"
        )
    mk = np.arange(T)[None, :] < lengths[:, None]
    mkx = np.concatenate([np.ones((N, 1), bool), mk], axis=1)
    if not np.all(np.isfinite(x[mkx])):
        i, t = np.argwhere(~np.isfinite(x) & mkx[..., None])[0][:2]
        raise JmpcError(f"non-finite state (NaN/inf) in trajectory {i} at step {t}")
    if not np.all(np.isfinite(u[mk])):
        i, t = np.argwhere(~np.isfinite(u) & mk[..., None])[0][:2]
        raise JmpcError(f"non-finite control (NaN/inf) in trajectory {i} at step {t}")
    # canonical padding: repeat last valid state, zero controls
    x = x.copy()
    u = np.where(mk[..., None], u, 0.0)
    for i in np.nonzero(lengths < T)[0]:
        x[i, lengths[i] + 1 :] = x[i, lengths[i]]
    return Dataset(x, u, lengths)


def load_npz(path: str, system: System | None = None) -> Dataset:
    """Load a Dataset from ``.npz`` with keys ``x``, ``u`` and optional ``lengths``."""
    if not os.path.exists(path):
        raise JmpcError(f"data file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as f:
            keys = set(f.files)
            if not {"x", "u"} <= keys:
                raise JmpcError(f"{path}: .npz needs keys 'x' and 'u', has {sorted(keys)}")
            return make_dataset(f["x"], f["u"], f["lengths"] if "lengths" in keys else None, system)
    except JmpcError:
        raise
    except Exception as e:  # corrupt zip, pickled arrays, ...
        raise JmpcError(f"{path}: cannot read .npz ({type(e).__name__}: {e})") from None


def save_npz(path: str, ds: Dataset) -> None:
    """Write a Dataset to ``.npz`` (keys x, u, lengths) at exactly ``path``.

    Raises:
      JmpcError: the file cannot be written.
    """
    try:
        with open(path, "wb") as fh:  # a file object: NumPy would append ".npz" to a bare name
            np.savez_compressed(fh, x=ds.x, u=ds.u, lengths=ds.lengths)
    except OSError as e:
        raise JmpcError(f"cannot write {path}: {e.strerror or e}") from None


def save_csv(path: str, ds: Dataset, system: System) -> None:
    """Write a Dataset as CSV (columns traj, t, state names, control names; see :func:`load_csv`).

    Raises:
      JmpcError: data does not match ``system`` or the file cannot be written.
    """
    if ds.n != system.n or ds.m != system.m:
        raise JmpcError(f"data has n={ds.n}, m={ds.m}; system expects n={system.n}, m={system.m}")
    try:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["traj", "t", *system.state_names, *system.control_names])
            for i in range(ds.num_trajectories):
                L = int(ds.lengths[i])
                for t in range(L + 1):
                    us = [repr(float(v)) for v in ds.u[i, t]] if t < L else [""] * ds.m
                    w.writerow([i, t, *(repr(float(v)) for v in ds.x[i, t]), *us])
    except OSError as e:
        raise JmpcError(f"cannot write {path}: {e.strerror or e}") from None


def load_csv(path: str, system: System) -> Dataset:
    """Load trajectories from CSV with columns ``traj``, ``t``, the state names and control names.

    Row ``t`` holds x_t and the control u_t applied at t; the last row of each trajectory holds
    the final state (its controls may be empty).
    """
    if not os.path.exists(path):
        raise JmpcError(f"data file not found: {path}")
    try:
        return _read_csv(path, system)
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise JmpcError(f"{path}: cannot read CSV ({type(e).__name__}: {e})") from None


def _read_csv(path: str, system: System) -> Dataset:
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        cols = reader.fieldnames or []
        need = ["traj", "t", *system.state_names, *system.control_names]
        missing = [c for c in need if c not in cols]
        if missing:
            raise JmpcError(f"{path}: missing CSV columns {missing}")
        rows: dict[str, list] = {}
        for lineno, r in enumerate(reader, start=2):
            try:
                tf = float(r["t"])
                if tf != int(tf):
                    raise ValueError
                t = int(tf)
                xs = [float(r[c]) for c in system.state_names]
                us = [float(r[c]) if r[c] not in ("", None) else np.nan for c in system.control_names]
            except (TypeError, ValueError, OverflowError):
                raise JmpcError(f"{path}: line {lineno}: non-numeric value (or non-integer t)") from None
            rows.setdefault(r["traj"], []).append((t, xs, us))
    if not rows:
        raise JmpcError(f"{path}: dataset is empty")
    trajs = []
    for name, rs in rows.items():
        rs.sort(key=lambda r: r[0])
        ts = [r[0] for r in rs]
        if ts != list(range(ts[0], ts[0] + len(ts))):
            raise JmpcError(f"{path}: trajectory {name!r} has missing or repeated time steps")
        if len(rs) < 2:
            raise JmpcError(f"{path}: trajectory {name!r} has fewer than 2 rows")
        trajs.append((np.array([r[1] for r in rs]), np.array([r[2] for r in rs[:-1]])))
    T = max(len(u) for _, u in trajs)
    N = len(trajs)
    x = np.zeros((N, T + 1, system.n))
    u = np.zeros((N, T, system.m))
    lengths = np.zeros(N, dtype=np.int64)
    for i, (xi, ui) in enumerate(trajs):
        L = len(ui)
        x[i, : L + 1], u[i, :L], lengths[i] = xi, ui, L
        x[i, L + 1 :] = xi[-1]
    return make_dataset(x, u, lengths, system)


def load_dataset(path: str, system: System | None = None) -> Dataset:
    """Load ``.npz`` or ``.csv`` by extension (CSV needs ``system`` for its column names)."""
    if path.endswith(".csv"):
        if system is None:
            raise JmpcError("loading a CSV dataset needs a system (state and control names)")
        return load_csv(path, system)
    return load_npz(path, system)


# ----------------------------------------------------------------------------------------------
# gymnasium and Minari interop (the optional extra ``jmpc[gym]``; imported only when called)

def _import_gym(module: str = "gymnasium"):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise JmpcError(f"{module} is not installed; install the extra: pip install 'jmpc[gym]'") from None


def _make_env(env):
    """``(env, owned)``: a gymnasium Env made from an id string (owned: closed by the caller) or as given."""
    gym = _import_gym()
    if isinstance(env, str):
        try:
            return gym.make(env), True
        except gym.error.Error as e:
            raise JmpcError(f"cannot make gymnasium env {env!r}: {str(e).splitlines()[0]}") from None
    if not all(hasattr(env, f) for f in ("reset", "step", "action_space", "observation_space")):
        raise JmpcError(f"env must be a gymnasium Env or an env id string, got {type(env).__name__}")
    return env, False


def _action_box(env):
    """(low (m,), high (m,), shape, dtype) of a continuous (Box) action space, else a JmpcError."""
    gym = _import_gym()
    sp = env.action_space
    if not isinstance(sp, gym.spaces.Box):
        raise JmpcError(f"only continuous (Box) action spaces are supported, got {type(sp).__name__} {sp}")
    return (np.asarray(sp.low, np.float64).reshape(-1), np.asarray(sp.high, np.float64).reshape(-1),
            sp.shape, sp.dtype)


def _state_of(env, obs, state_fn):
    """The (n,) float64 state of an observation: ``state_fn(env, obs)``, or the flattened observation."""
    if state_fn is not None:
        s = state_fn(env, obs)
    else:
        s = _import_gym().spaces.flatten(env.observation_space, obs)
    return np.asarray(s, np.float64).reshape(-1)


def _to_action(a, low, high, shape, dtype, what: str, where: str):
    """``(u (m,) float64, action)``: a policy's or controller's output checked (finite, m entries),
    clipped to the box and cast to the action space's shape and dtype; ``u`` is that action."""
    try:
        a = np.asarray(a, np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise JmpcError(f"{what} returned a non-numeric action {where}") from None
    if a.shape != low.shape:
        raise JmpcError(f"{what} returned {a.size} action entries {where}, the action space has {low.size}")
    if not np.all(np.isfinite(a)):
        raise JmpcError(f"{what} returned a non-finite action (NaN/inf) {where}")
    act = np.clip(a, low, high).reshape(shape).astype(dtype)
    return np.asarray(act, np.float64).reshape(-1), act      # record exactly what the env is given


def _episodes_to_dataset(trajs) -> Dataset:
    """Pad ``[(x (L+1, n), u (L, m)), ...]`` to the longest episode (lengths record each one's L)."""
    T = max(len(u) for _, u in trajs)
    n, m = trajs[0][0].shape[1], trajs[0][1].shape[1]
    x, u = np.zeros((len(trajs), T + 1, n)), np.zeros((len(trajs), T, m))
    lengths = np.array([len(ui) for _, ui in trajs], dtype=np.int64)
    for i, (xi, ui) in enumerate(trajs):
        x[i, : len(xi)], u[i, : len(ui)] = xi, ui
    return make_dataset(x, u, lengths)


def from_gymnasium(env, policy=None, episodes: int = 10, steps: int = 200, seed: int = 0, state_fn=None) -> Dataset:
    """Collect a Dataset by running ``policy`` in a gymnasium environment (needs ``jmpc[gym]``).

    Episode ``i`` starts from ``env.reset(seed=seed + i)`` and runs for ``steps`` steps or until the
    env terminates or truncates it (then ``lengths[i]`` is its number of steps and the rest is
    padding, see :class:`Dataset`); the last recorded state of an ended episode is the observation
    its final ``env.step`` returned. Actions are clipped to the action box and cast to its dtype
    (float32 for most envs) before ``env.step``, and that action is what the dataset records.

    Args:
      env: a gymnasium env id (made, used and closed here) or a gymnasium ``Env`` (e.g. wrapped in
        Minari's ``DataCollector``; left open). Its action space must be a ``Box``.
      policy: ``policy(obs, rng) -> action`` with ``rng`` a ``numpy.random.Generator`` seeded by
        ``(seed, i)``; default: uniform random in the action box (which must then be finite).
        The env's ``action_space`` is seeded with ``seed + i`` too, so ``env.action_space.sample()``
        in a policy is reproducible.
      episodes: number of episodes N.
      steps: the most steps T an episode runs.
      seed: the first episode's reset seed.
      state_fn: ``state_fn(env, obs) -> state (n,)``; default: the (flattened) observation.
    Returns:
      Dataset with x (N, T', n), u (N, T'-1, m), lengths (N,), T' - 1 the longest episode's length.
    Raises:
      JmpcError: gymnasium missing, a discrete action space, a policy action of the wrong size or
        NaN/inf, non-finite states.
    Example::

        ds = jmpc.data.from_gymnasium("Pendulum-v1", episodes=20, steps=200, seed=0)
        ds.x.shape, ds.u.shape   # (20, 201, 3), (20, 200, 1)
    """
    if not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise JmpcError(f"episodes must be a positive integer, got {episodes!r}")
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise JmpcError(f"steps must be a positive integer, got {steps!r}")
    env, owned = _make_env(env)
    try:
        low, high, shape, dtype = _action_box(env)
        if policy is None:
            if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
                raise JmpcError("the action box is unbounded; pass a policy (the default samples uniformly in the box)")
            policy = lambda obs, rng: rng.uniform(low, high)
        trajs = []
        for i in range(int(episodes)):
            rng = np.random.default_rng([int(seed), i])
            env.action_space.seed(int(seed) + i)
            obs, _ = env.reset(seed=int(seed) + i)
            xs, us = [_state_of(env, obs, state_fn)], []
            for t in range(int(steps)):
                a, act = _to_action(policy(obs, rng), low, high, shape, dtype, "policy", f"in episode {i} at step {t}")
                obs, _, terminated, truncated, _ = env.step(act)
                xs.append(_state_of(env, obs, state_fn))
                us.append(a)
                if terminated or truncated:
                    break
            if len({x.shape for x in xs}) != 1:
                raise JmpcError(f"states of episode {i} change size ({sorted({x.size for x in xs})} entries)")
            trajs.append((np.stack(xs), np.stack(us)))
        if len({x.shape[1] for x, _ in trajs}) != 1:
            raise JmpcError("states differ in size between episodes")
        return _episodes_to_dataset(trajs)
    finally:
        if owned:
            env.close()


class EnvEvaluation(NamedTuple):
    """Episodes of a controller in a gymnasium env (:func:`evaluate_in_env`).

    Attributes:
      returns: (E,) sum of the env's rewards per episode.
      lengths: (E,) steps per episode (fewer than asked where the env terminated or truncated it).
      data: the visited states and applied (clipped) actions as a Dataset.
    """

    returns: np.ndarray
    lengths: np.ndarray
    data: Dataset


def evaluate_in_env(controller, env, episodes: int | None = None, seeds=None, steps: int | None = None,
                    state_fn=None) -> EnvEvaluation:
    """Run a jmpc controller in a gymnasium env and return each episode's return (needs ``jmpc[gym]``).

    Episode ``k`` starts from ``env.reset(seed=seeds[k])``; each step computes
    ``u, s = controller.step(s, state)`` with ``s = controller.init(state_0)`` carried along, clips
    ``u`` to the action box and calls ``env.step``, until the env terminates or truncates the
    episode or ``steps`` steps have run.

    Args:
      controller: anything with ``init(x0) -> state`` and ``step(state, x) -> (u, state)``, such as
        the object :func:`jmpc.tune.load_controller` returns.
      env: a gymnasium env id (made and closed here) or ``Env``; its action space must be a ``Box``.
      episodes: number of episodes E, with seeds ``0..E-1`` unless ``seeds`` is given.
      seeds: the reset seed of each episode (default ``range(episodes)``).
      steps: the most steps an episode runs; None: until the env ends it (its ``TimeLimit``).
      state_fn: ``state_fn(env, obs) -> state``, as used to collect the training data; default: the
        (flattened) observation.
    Returns:
      :class:`EnvEvaluation` ``(returns (E,), lengths (E,), data)``.
    Raises:
      JmpcError: gymnasium missing, a discrete action space, a non-finite control, no episodes, or
        ``steps=None`` with an env that never ends episodes by itself.
    Example::

        ctrl = jmpc.load_controller("runs/pendulum")
        ev = jmpc.evaluate_in_env(ctrl, "Pendulum-v1", episodes=5)
        ev.returns.mean()
    """
    if seeds is None:
        if episodes is None:
            raise JmpcError("evaluate_in_env needs episodes or seeds")
        seeds = range(int(episodes))
    seeds = [int(s) for s in seeds]
    if not seeds or (episodes is not None and len(seeds) != episodes):
        raise JmpcError(f"evaluate_in_env needs at least one episode and one seed per episode, got "
                        f"episodes={episodes}, {len(seeds)} seeds")
    if steps is not None and (not isinstance(steps, (int, np.integer)) or steps < 1):
        raise JmpcError(f"steps must be a positive integer or None, got {steps!r}")
    env, owned = _make_env(env)
    try:
        low, high, shape, dtype = _action_box(env)
        if steps is None and getattr(getattr(env, "spec", None), "max_episode_steps", None) is None:
            raise JmpcError("the env has no time limit (spec.max_episode_steps); pass steps")
        returns, trajs = [], []
        for k, sd in enumerate(seeds):
            obs, _ = env.reset(seed=sd)
            x = _state_of(env, obs, state_fn)
            s = controller.init(x)
            xs, us, ret, t = [x], [], 0.0, 0
            while steps is None or t < steps:
                u, s = controller.step(s, x)
                a, act = _to_action(u, low, high, shape, dtype, "controller", f"in episode {k} at step {t}")
                obs, r, terminated, truncated, _ = env.step(act)
                x = _state_of(env, obs, state_fn)
                xs.append(x)
                us.append(a)
                ret, t = ret + float(r), t + 1
                if terminated or truncated:
                    break
            returns.append(ret)
            trajs.append((np.stack(xs), np.stack(us)))
        data = _episodes_to_dataset(trajs)
        return EnvEvaluation(np.asarray(returns), data.lengths.copy(), data)
    finally:
        if owned:
            env.close()


def task_from_env(env, metric, init_states=5, goal=None, steps: int | None = None, seed: int = 0,
                  state_fn=None, state_names=None, dt: float | None = None, name: str | None = None):
    """A :class:`~jmpc.types.Task` whose control bounds are the env's action box (needs ``jmpc[gym]``).

    Write it as a task file with ``json.dump(jmpc.tasks.task_to_dict(task), fh)``.

    Args:
      env: a gymnasium env id or ``Env`` with a finite ``Box`` action space.
      metric: a :class:`~jmpc.types.Metric` or its JSON spec (``{"kind": "quadratic", "Q": ..., "R": ...}``).
      init_states: (K, n) initial states, or an int K: the states after ``env.reset(seed=seed + k)``,
        k < K (the env's own initial-state distribution).
      goal: (n,) goal state (default zeros).
      steps: closed-loop steps (default the env's ``max_episode_steps``).
      seed: first reset seed when ``init_states`` is an int.
      state_fn: ``state_fn(env, obs) -> state`` (as in :func:`from_gymnasium`).
      state_names: n names (default ``obs0``, ``obs1``, ...); controls are ``act0``, ``act1``, ...
      dt: sample time (default ``env.unwrapped.dt`` where the env defines it, else 1: one env step).
      name: task name (default the env id).
    Raises:
      JmpcError: a discrete or unbounded action space, missing steps, bad metric or shapes.
    Example::

        task = jmpc.data.task_from_env("Pendulum-v1", {"kind": "quadratic", "Q": [1, 1, .1], "R": [.001]},
                                       goal=[1, 0, 0])
    """
    from jmpc.tasks import make_task, metric_from_spec

    env, owned = _make_env(env)
    try:
        low, high, _, _ = _action_box(env)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise JmpcError("the env's action box is unbounded; a task needs finite control bounds")
        spec = getattr(env, "spec", None)
        if steps is None:
            steps = getattr(spec, "max_episode_steps", None)
            if steps is None:
                raise JmpcError("the env has no time limit (spec.max_episode_steps); pass steps")
        if isinstance(init_states, (int, np.integer)) and not isinstance(init_states, bool):
            if init_states < 1:
                raise JmpcError(f"init_states must be a positive count or an array of states, got {init_states}")
            init_states = np.stack([_state_of(env, env.reset(seed=int(seed) + k)[0], state_fn)
                                    for k in range(int(init_states))])
        x0 = np.asarray(init_states, float)
        n = x0.shape[-1] if x0.ndim else 0
        names = tuple(state_names) if state_names is not None else tuple(f"obs{i}" for i in range(n))
        if len(names) != n:
            raise JmpcError(f"state_names has {len(names)} entries, the states have {n}")
        if dt is None:
            dt = float(getattr(env.unwrapped, "dt", 1.0))
        system = System(names, tuple(f"act{j}" for j in range(low.size)), float(dt))
        if isinstance(metric, dict):
            metric = metric_from_spec(metric, n)
        return make_task(system, metric, low, high, x0, steps, goal,
                         name=name or (spec.id if spec is not None else "env"))
    finally:
        if owned:
            env.close()


def from_minari(dataset) -> Dataset:
    """A Dataset from a Minari dataset or the id of one stored locally (no download; needs ``jmpc[gym]``).

    Each Minari episode becomes one trajectory: its observations (flattened per step) are the
    states x (L+1, n) and its actions the controls u (L, m); shorter episodes are padded
    (see :class:`Dataset`).

    Args:
      dataset: a ``minari.MinariDataset`` or a dataset id under ``MINARI_DATASETS_PATH``
        (default ``~/.minari/datasets``).
    Raises:
      JmpcError: minari missing, the id not found locally, a non-Box action space, non-array
        observations, an empty dataset.
    Example::

        ds = jmpc.data.from_minari("mountaincar/random-v0")
    """
    minari = _import_gym("minari")
    gym = _import_gym()
    if isinstance(dataset, str):
        try:
            dataset = minari.load_dataset(dataset, download=False)
        except FileNotFoundError:
            raise JmpcError(f"Minari dataset {dataset!r} not found locally "
                            f"(MINARI_DATASETS_PATH or ~/.minari/datasets); jmpc does not download") from None
    if not isinstance(dataset.action_space, gym.spaces.Box):
        raise JmpcError(f"only continuous (Box) action spaces are supported, got {dataset.action_space}")
    trajs = []
    for ep in dataset.iterate_episodes():
        if not isinstance(ep.observations, np.ndarray) or not isinstance(ep.actions, np.ndarray):
            raise JmpcError(f"Minari episode {ep.id}: only array (Box) observations and actions are supported")
        L = len(ep.actions)
        trajs.append((np.asarray(ep.observations, np.float64).reshape(L + 1, -1),
                      np.asarray(ep.actions, np.float64).reshape(L, -1)))
    if not trajs:
        raise JmpcError("the Minari dataset has no episodes")
    return _episodes_to_dataset(trajs)
