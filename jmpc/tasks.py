"""Tasks and performance metrics: construction, validation, the JSON task file, and the scoring
helpers the tuner applies to them (a smooth tie-breaking distance, aggregates over rollouts)."""
from __future__ import annotations

import json
import os
from typing import Sequence

import jax.numpy as jnp
import numpy as np

from jmpc.errors import JmpcError
from jmpc.types import Metric, System, Task


def threshold_metric(delta: float, dims: Sequence[int], norm: str = "inf") -> Metric:
    """J = number of visited states x_0..x_T with ||x[dims] - goal[dims]|| > delta (thesis eq. 5.1).

    Args:
      delta: threshold.
      dims: state indices measured.
      norm: ``"inf"`` (max-abs) or ``"2"`` (Euclidean).
    """
    if norm not in ("inf", "2"):
        raise JmpcError(f"threshold metric norm must be 'inf' or '2', got {norm!r}")
    if not delta > 0:
        raise JmpcError(f"threshold metric delta must be positive, got {delta}")
    idx = np.asarray(dims, dtype=np.int64)

    def fn(xs, us, goal):
        e = xs[:, idx] - goal[idx]
        d = jnp.max(jnp.abs(e), axis=-1) if norm == "inf" else jnp.sqrt(jnp.sum(e * e, axis=-1))
        return jnp.sum(jnp.where(d > delta, 1.0, 0.0).astype(xs.dtype))

    return Metric("threshold", fn, {"kind": "threshold", "delta": float(delta), "dims": idx.tolist(), "norm": norm})


def quadratic_metric(Q, R) -> Metric:
    """J = sum_t (x_t - goal)^T Q (x_t - goal) + sum_t u_t^T R u_t; Q, R diagonal vectors or matrices."""
    try:
        Qm, Rm = np.asarray(Q, float), np.asarray(R, float)
    except (TypeError, ValueError):
        raise JmpcError("quadratic metric Q and R must be numeric vectors or square matrices") from None
    Qm = np.diag(Qm) if Qm.ndim == 1 else Qm
    Rm = np.diag(Rm) if Rm.ndim == 1 else Rm
    for name, A in (("Q", Qm), ("R", Rm)):
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] == 0:
            raise JmpcError(f"quadratic metric {name} must be a vector or a square matrix, got shape {A.shape}")
        if not np.all(np.isfinite(A)):
            raise JmpcError(f"quadratic metric {name} contains NaN/inf")

    def fn(xs, us, goal):
        e = xs - goal
        Qd, Rd = jnp.asarray(Qm, xs.dtype), jnp.asarray(Rm, xs.dtype)
        return jnp.sum((e @ Qd) * e) + jnp.sum((us @ Rd) * us)

    return Metric("quadratic", fn, {"kind": "quadratic", "Q": Qm.tolist(), "R": Rm.tolist()})


def goal_region_metric(dims: Sequence[int], low, high) -> Metric:
    """J = number of visited states with x[dims] outside the box [low, high] (thesis eq. 6.3)."""
    idx = np.asarray(dims, dtype=np.int64)
    lo, hi = np.asarray(low, float), np.asarray(high, float)
    if lo.shape != (len(idx),) or hi.shape != (len(idx),):
        raise JmpcError(f"goal_region low/high must each have {len(idx)} entries (one per dim)")
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
        raise JmpcError("goal_region low/high contain NaN")
    if np.any(lo > hi):
        raise JmpcError(f"goal_region low must be <= high, got low={lo.tolist()} high={hi.tolist()}")

    def fn(xs, us, goal):
        v = xs[:, idx]
        out = jnp.any((v < lo) | (v > hi), axis=-1)
        return jnp.sum(out.astype(xs.dtype))

    return Metric("goal_region", fn, {"kind": "goal_region", "dims": idx.tolist(), "low": lo.tolist(), "high": hi.tolist()})


def halfcheetah_metric(dt: float, ctrl_weight: float = 0.1, offset: float = 200.0) -> Metric:
    """J = offset - sum_t [(x_{t+1,0} - x_{t,0})/dt - ctrl_weight ||u_t||^2] (offset minus the Gym reward).

    Args:
      dt: sample time (x0 is the root's forward position).
      ctrl_weight: control-cost weight (Gym: 0.1).
      offset: constant added (the paper: 200, the number of steps).
    """
    if not dt > 0:
        raise JmpcError(f"halfcheetah metric dt must be positive, got {dt}")
    dt, w, c = float(dt), float(ctrl_weight), float(offset)

    def fn(xs, us, goal):
        forward = (xs[-1, 0] - xs[0, 0]) / dt  # telescoped sum of (x0_{t+1} - x0_t)/dt
        return c - (forward - w * jnp.sum(us * us)).astype(xs.dtype)

    return Metric("halfcheetah", fn, {"kind": "halfcheetah", "dt": dt, "ctrl_weight": w, "offset": c})


def metric_from_spec(spec: dict, n: int) -> Metric:
    """Build a Metric from its JSON spec (``{"kind": ...}``)."""
    if not isinstance(spec, dict) or "kind" not in spec:
        raise JmpcError("metric must be an object with a 'kind'")
    kind = spec["kind"]
    try:
        m = _metric_from_spec(spec, kind, n)
    except KeyError as e:
        raise JmpcError(f"metric {kind!r} is missing key {e}") from None
    except (TypeError, ValueError) as e:
        if isinstance(e, JmpcError):
            raise
        raise JmpcError(f"metric {kind!r} has a bad value ({e})") from None
    if m is None:
        raise JmpcError(f"unknown metric kind {kind!r} (threshold, quadratic, goal_region, halfcheetah)")
    if m.kind == "quadratic" and np.asarray(m.spec["Q"]).shape[0] != n:
        raise JmpcError(f"quadratic metric Q must be {n} x {n} (one row per state)")
    return m


def _metric_from_spec(spec: dict, kind, n: int):
    if kind == "threshold":
        dims = spec.get("dims", list(range(n)))
        _check_dims(dims, n)
        return threshold_metric(float(spec["delta"]), dims, str(spec.get("norm", "inf")))
    if kind == "quadratic":
        return quadratic_metric(spec["Q"], spec["R"])
    if kind == "goal_region":
        _check_dims(spec["dims"], n)
        return goal_region_metric(spec["dims"], spec["low"], spec["high"])
    if kind == "halfcheetah":
        return halfcheetah_metric(float(spec["dt"]), float(spec.get("ctrl_weight", 0.1)),
                                  float(spec.get("offset", 200.0)))
    return None


def _check_dims(dims, n):
    if not isinstance(dims, list) or not dims:
        raise JmpcError(f"metric dims must be a non-empty list of state indices, got {dims!r}")
    if not all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d < n for d in dims):
        raise JmpcError(f"metric dims must be state indices in [0, {n}), got {dims}")


def make_task(
    system: System,
    metric: Metric,
    u_min,
    u_max,
    init_states,
    steps: int,
    goal=None,
    x_min=None,
    x_max=None,
    name: str = "task",
    props: dict | None = None,
) -> Task:
    """Validate and build a Task (see :class:`jmpc.types.Task`).

    Raises:
      JmpcError: wrong shapes, inverted or non-finite control bounds, non-positive steps, NaN.
    """
    n, m = system.n, system.m
    u_min = np.asarray(u_min, float).reshape(-1)
    u_max = np.asarray(u_max, float).reshape(-1)
    if u_min.shape != (m,) or u_max.shape != (m,):
        raise JmpcError(f"u_min/u_max must have {m} entries, got {u_min.size} and {u_max.size}")
    if not (np.all(np.isfinite(u_min)) and np.all(np.isfinite(u_max))):
        raise JmpcError("control bounds must be finite")
    if np.any(u_min >= u_max):
        i = int(np.argmax(u_min >= u_max))
        raise JmpcError(f"inverted control bounds for {system.control_names[i]!r}: u_min={u_min[i]} >= u_max={u_max[i]}")
    x_min = np.full(n, -np.inf) if x_min is None else np.asarray(x_min, float).reshape(-1)
    x_max = np.full(n, np.inf) if x_max is None else np.asarray(x_max, float).reshape(-1)
    if x_min.shape != (n,) or x_max.shape != (n,):
        raise JmpcError(f"x_min/x_max must have {n} entries")
    if np.any(np.isnan(x_min)) or np.any(np.isnan(x_max)):
        raise JmpcError("state bounds contain NaN")
    if np.any(x_min >= x_max):
        i = int(np.argmax(x_min >= x_max))
        raise JmpcError(f"inverted state bounds for {system.state_names[i]!r}: x_min={x_min[i]} >= x_max={x_max[i]}")
    x0 = np.asarray(init_states, float)
    if x0.ndim == 1:
        x0 = x0[None]
    if x0.ndim != 2 or x0.shape[1] != n or x0.shape[0] == 0:
        raise JmpcError(f"init_states must be a non-empty list of {n}-dim states, got shape {x0.shape}")
    if not np.all(np.isfinite(x0)):
        raise JmpcError("init_states contain NaN/inf")
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 1:
        raise JmpcError(f"steps must be a positive integer, got {steps!r}")
    goal = np.zeros(n) if goal is None else np.asarray(goal, float).reshape(-1)
    if goal.shape != (n,) or not np.all(np.isfinite(goal)):
        raise JmpcError(f"goal must be {n} finite numbers")
    return Task(str(name), system, metric, u_min, u_max, x_min, x_max, x0, int(steps), goal, dict(props or {}))


def task_from_dict(d: dict, source: str = "task") -> Task:
    """Build a Task from the JSON task-file schema (keys name, dt, state_names, control_names,
    u_min, u_max, optional x_min/x_max, init_states, steps, goal, metric)."""
    if not isinstance(d, dict):
        raise JmpcError(f"{source}: a task must be a JSON object")
    need = ["dt", "state_names", "control_names", "u_min", "u_max", "init_states", "steps", "metric"]
    missing = [k for k in need if k not in d]
    if missing:
        raise JmpcError(f"{source}: task is missing keys {missing}")
    try:
        dt = float(d["dt"])
    except (TypeError, ValueError):
        raise JmpcError(f"{source}: dt must be a number") from None
    if not dt > 0:
        raise JmpcError(f"{source}: dt must be positive, got {dt}")
    sn, cn = d["state_names"], d["control_names"]
    if not (isinstance(sn, list) and sn and all(isinstance(s, str) for s in sn)):
        raise JmpcError(f"{source}: state_names must be a non-empty list of strings")
    if not (isinstance(cn, list) and cn and all(isinstance(s, str) for s in cn)):
        raise JmpcError(f"{source}: control_names must be a non-empty list of strings")
    system = System(tuple(sn), tuple(cn), dt)
    try:
        metric = metric_from_spec(d["metric"], system.n)
        if metric.kind == "quadratic" and np.asarray(metric.spec["R"]).shape[0] != system.m:
            raise JmpcError(f"quadratic metric R must be {system.m} x {system.m} (one row per control)")
        return make_task(
            system, metric, d["u_min"], d["u_max"], d["init_states"], d["steps"], d.get("goal"),
            d.get("x_min"), d.get("x_max"), d.get("name", "task"),
            {k: v for k, v in d.items() if k not in need + ["name", "goal", "x_min", "x_max"]},
        )
    except JmpcError as e:
        raise JmpcError(f"{source}: {e}") from None
    except (TypeError, ValueError) as e:
        raise JmpcError(f"{source}: bad value ({e})") from None


def load_task(path: str) -> Task:
    """Read a task JSON file (schema: :func:`task_from_dict`)."""
    if not os.path.exists(path):
        raise JmpcError(f"task file not found: {path}")
    try:
        with open(path) as fh:
            d = json.load(fh)
    except json.JSONDecodeError as e:
        raise JmpcError(f"{path}: invalid JSON ({e.msg} at line {e.lineno})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise JmpcError(f"{path}: cannot read task file ({type(e).__name__})") from None
    return task_from_dict(d, path)


def task_to_dict(task: Task) -> dict:
    """The JSON-able form of a task (inverse of :func:`task_from_dict`)."""
    fin = lambda a: [float(v) if np.isfinite(v) else (1e308 if v > 0 else -1e308) for v in a]
    d = {
        "name": task.name, "dt": task.system.dt,
        "state_names": list(task.system.state_names), "control_names": list(task.system.control_names),
        "u_min": task.u_min.tolist(), "u_max": task.u_max.tolist(),
        "init_states": task.init_states.tolist(), "steps": task.steps, "goal": task.goal.tolist(),
        "metric": task.metric.spec,
    }
    if np.any(np.isfinite(task.x_min)) or np.any(np.isfinite(task.x_max)):
        d["x_min"], d["x_max"] = fin(task.x_min), fin(task.x_max)
    d.update(task.props)
    return d


# ----------------------------------------------------------------------------------------------
# scoring helpers of the tuner: a smooth secondary score, and aggregates over members x tasks x x0

def goal_distance(spec: dict):
    """The per-step distance to the goal d(xs, goal) -> (T+1,) of a counting metric, in its units.

    threshold metric (delta, dims, norm): d_t = ||x_t[dims] - goal[dims]|| / delta (so d_t > 1 is a
    counted step); goal_region: the distance to the box in box widths. None for other metrics.
    """
    kind = spec.get("kind")
    if kind not in ("threshold", "goal_region"):
        return None
    idx = np.asarray(spec["dims"], dtype=np.int64)
    if kind == "threshold":
        delta, norm = float(spec["delta"]), spec.get("norm", "inf")

        def dist(xs, goal):
            e = (xs[:, idx] - goal[idx]) / delta
            return jnp.max(jnp.abs(e), -1) if norm == "inf" else jnp.sqrt(jnp.sum(e * e, -1))
    else:
        lo, hi = np.asarray(spec["low"], float), np.asarray(spec["high"], float)
        w = np.maximum(hi - lo, 1e-12)

        def dist(xs, goal):
            v = xs[:, idx]
            return jnp.max(jnp.maximum(jnp.maximum(lo - v, v - hi), 0.0) / w, -1)

    return dist


def shaped_distance(spec: dict):
    """A smooth distance-to-goal s(xs, goal) in [0, 1), the tie-breaking secondary score.

    s = mean_t d_t / (1 + d_t) with d_t of :func:`goal_distance`. s is 0 only at the goal, grows
    monotonically with distance, and is < 1, so ``J + eps * s`` with eps below J's resolution
    orders configurations by J first. Returns None for metrics without such a distance (no
    tie-breaking).
    """
    dist = goal_distance(spec)
    if dist is None:
        return None

    def fn(xs, goal):
        d = dist(xs, goal)
        return jnp.mean(d / (1.0 + d))

    return fn


def integer_valued(spec: dict) -> bool:
    return spec.get("kind") in ("threshold", "goal_region")


AGGREGATES = ("mean, median, worst, pXX (percentile) or cvarXX (mean of the worst XX %), 0 < XX <= 100; "
              "or WITHIN/ACROSS (e.g. median/worst: WITHIN over each task's lanes, then ACROSS over the tasks)")


def _level(how: str, prefix: str) -> float | None:
    try:
        q = float(how[len(prefix):])
    except ValueError:
        return None
    return q if (0 <= q <= 100 if prefix == "p" else 0 < q <= 100) else None


def _check_flat(how: str) -> bool:
    if how in ("mean", "median", "worst"):
        return True
    return any(how.startswith(prefix) and _level(how, prefix) is not None for prefix in ("cvar", "p"))


def check_aggregate(how: str) -> str:
    """``how`` if it names an aggregate (:data:`AGGREGATES`), else a one-line JmpcError."""
    parts = str(how).split("/")
    if len(parts) <= 2 and all(_check_flat(p) for p in parts):
        return how
    raise JmpcError(f"unknown aggregate {how!r}; use {AGGREGATES}")


def cvar(values: np.ndarray, q: float) -> float:
    """Conditional value at risk: the mean of the worst ``q`` % of ``values`` (higher is worse).

    The tail holds mass ``q / 100`` exactly: with N samples, the ``floor(qN/100)`` largest count
    fully and the next one with the remaining fraction (Rockafellar & Uryasev 2002), so it is
    continuous in ``q``; ``cvar(v, 100)`` is the mean, and a small ``q`` tends to the worst.
    """
    v = np.sort(np.asarray(values, dtype=float).reshape(-1))[::-1]
    mass = q / 100.0 * v.size
    w = np.clip(mass - np.arange(v.size), 0.0, 1.0)
    return float(np.dot(w, v) / mass)


def aggregate(values: np.ndarray, how: str) -> float:
    """Aggregate scores over surrogate members x tasks x initial states (thesis 6.1-6.2).

    ``how``: ``mean``, ``median``, ``worst`` (max), ``pXX`` (the XX-th percentile, nearest rank,
    so integer-valued metrics stay on their lattice) or ``cvarXX`` (:func:`cvar`: the mean of the
    worst XX %, a risk-aware score between the mean and the worst) over every lane at once; or a
    nested ``WITHIN/ACROSS`` (e.g. ``median/worst``): ``WITHIN`` over each task's lanes (its
    members x initial states), then ``ACROSS`` over the tasks' values, so a task whose lanes are
    bad counts however many other tasks are good. For a nested aggregate ``values`` is laid out
    ``(..., tasks, initial states)`` (the tuner's order: members lead); a 1-D array is one lane per
    task.
    """
    how = check_aggregate(how)
    if "/" in how:
        v = np.asarray(values, dtype=float)
        v = v[:, None] if v.ndim == 1 else v
        return aggregate_tasks(np.moveaxis(v, -2, 0).reshape(v.shape[-2], -1), how)
    v = np.asarray(values, dtype=float).reshape(-1)
    if how == "mean":
        return float(v.mean())
    if how == "median":
        return float(np.median(v))
    if how == "worst":
        return float(v.max())
    if how.startswith("cvar"):
        return cvar(v, _level(how, "cvar"))
    return float(np.percentile(v, float(how[1:]), method="nearest"))


def aggregate_tasks(per_task, how: str) -> float:
    """:func:`aggregate` of scores given per task (a sequence of each task's lane scores, which may
    differ in number): a flat ``how`` pools every lane, a nested ``WITHIN/ACROSS`` reduces each
    task's lanes by ``WITHIN`` and the tasks' values by ``ACROSS``."""
    how = check_aggregate(how)
    rows = [np.asarray(t, dtype=float).reshape(-1) for t in per_task]
    if "/" not in how:
        return aggregate(np.concatenate(rows) if rows else np.zeros(0), how)
    within, across = how.split("/")
    return aggregate(np.array([aggregate(r, within) for r in rows]), across)
