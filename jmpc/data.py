"""Datasets of trajectories: validation, loading (.npz, CSV), splits and bootstrap by trajectory."""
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
