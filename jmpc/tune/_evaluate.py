"""Scoring configurations: build the pipeline, fit SysID, and roll every (surrogate member x task x
initial state) out in ONE jitted, vmapped call (thesis Alg. 4.1 lines 7-12, Alg. 6.1 lines 12-26).

Compiled evaluators are cached by static structure (the controller's functions and the surrogate),
so configurations that differ only in numbers (cost weights, learning rate, MPPI noise, ...) never
recompile. Configurations of the same structure are evaluated together: their traced parameters are
stacked on the configuration axis.
"""
from __future__ import annotations

import functools
import time
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jmpc import components
from jmpc.data import Dataset
from jmpc.errors import JmpcError
from jmpc.sysid.base import Model, rollout
from jmpc.tasks import task_from_dict, task_to_dict
from jmpc.tune._space import split_config
from jmpc.types import Controller, Plant, System, Task

STATUS_OK = "success"


# ----------------------------------------------------------------------------------------------
# controller assembly (uses jmpc.control when present)

def structure_key(config: dict) -> tuple:
    """What fixes a configuration's compiled structure: its classes and every non-float value.

    Float hyperparameters are traced (cost weights, learning rates, MPPI noise: STYLE.md rule 3,
    the component contract in :mod:`jmpc.components`); ints, bools and strings fix shapes and
    branches. Configurations with equal keys share one compiled evaluator, whatever objects
    their builders return.
    """
    return tuple((k, v) for k, v in sorted(dict(config).items()) if not isinstance(v, float))


def make_controller(model: Model, cost, solver) -> Controller:
    """``jmpc.control.mpc(model, cost, solver)``."""
    from jmpc.control import mpc
    return mpc(model, cost, solver)


def controller_params(model_params, cost_params, task: Task, solver_params):
    """``jmpc.control.mpc_params(...)``: the traced controller parameters for one task."""
    from jmpc.control import mpc_params
    return mpc_params(model_params, cost_params, task, solver_params)


class Pipeline(NamedTuple):
    """One configuration built: static parts (hashable) and traced numbers."""

    model: Model
    model_params: Any
    transformer: Any
    solver: Any
    solver_params: Any
    controller: Controller


def build_model(name: str, cfg: dict, system: System) -> Model:
    return components.get("model", name).build(cfg, system)


def build_pipeline(config: dict, system: System, train: Dataset, key, fixed_model=None) -> Pipeline:
    """Build and fit the controller of a flat configuration (Alg. 4.1 lines 7-10).

    ``fixed_model = (Model, params)`` skips SysID (decoupled tuning, phase 2).
    """
    parts = split_config(config)
    if fixed_model is not None:
        model, mparams = fixed_model
    else:
        mname, mcfg = parts["model"]
        model = build_model(mname, mcfg, system)
        mparams = model.fit(train, key)
    oname, ocfg = parts["objective"]
    tr = components.get("objective", oname).build(ocfg, system)
    sname, scfg = parts["optimizer"]
    solver, sparams = components.get("optimizer", sname).build(scfg, system)
    ctrl = make_controller(model, tr.cost, solver)
    return Pipeline(model, mparams, tr, solver, sparams, ctrl)


# ----------------------------------------------------------------------------------------------
# scores

def shaped_distance(spec: dict):
    """A smooth distance-to-goal s(xs, goal) in [0, 1), the tie-breaking secondary score.

    threshold metric (delta, dims, norm): d_t = ||x_t[dims] - goal[dims]|| / delta and
    s = mean_t d_t / (1 + d_t); goal_region: the distance to the box in box widths, same map.
    s is 0 only at the goal, grows monotonically with distance, and is < 1, so
    ``J + eps * s`` with eps below J's resolution orders configurations by J first.
    Returns None for metrics without such a distance (no tie-breaking).
    """
    kind = spec.get("kind")
    if kind == "threshold":
        idx = np.asarray(spec["dims"], dtype=np.int64)
        delta, norm = float(spec["delta"]), spec.get("norm", "inf")

        def fn(xs, goal):
            e = (xs[:, idx] - goal[idx]) / delta
            d = jnp.max(jnp.abs(e), -1) if norm == "inf" else jnp.sqrt(jnp.sum(e * e, -1))
            return jnp.mean(d / (1.0 + d))

        return fn
    if kind == "goal_region":
        idx = np.asarray(spec["dims"], dtype=np.int64)
        lo, hi = np.asarray(spec["low"], float), np.asarray(spec["high"], float)
        w = np.maximum(hi - lo, 1e-12)

        def fn(xs, goal):
            v = xs[:, idx]
            d = jnp.max(jnp.maximum(jnp.maximum(lo - v, v - hi), 0.0) / w, -1)
            return jnp.mean(d / (1.0 + d))

        return fn
    return None


def integer_valued(spec: dict) -> bool:
    return spec.get("kind") in ("threshold", "goal_region")


def aggregate(values: np.ndarray, how: str) -> float:
    """Aggregate scores over surrogate members x tasks x initial states (thesis 6.1-6.2).

    ``how``: ``mean``, ``median``, ``worst`` (max) or ``pXX`` (the XX-th percentile, nearest
    rank, so integer-valued metrics stay on their lattice).
    """
    v = np.asarray(values, dtype=float).reshape(-1)
    if how == "mean":
        return float(v.mean())
    if how == "median":
        return float(np.median(v))
    if how == "worst":
        return float(v.max())
    if how.startswith("p"):
        return float(np.percentile(v, float(how[1:]), method="nearest"))
    raise JmpcError(f"unknown aggregate {how!r} (mean, median, worst, pXX)")


def check_aggregate(how: str) -> str:
    if how in ("mean", "median", "worst"):
        return how
    if how.startswith("p"):
        try:
            q = float(how[1:])
        except ValueError:
            q = -1
        if 0 <= q <= 100:
            return how
    raise JmpcError(f"unknown aggregate {how!r}; use mean, median, worst or pXX with 0 <= XX <= 100")


def kstep_rmse(model: Model, params, data: Dataset, k: int) -> float:
    """RMSE of k-step open-loop predictions from every k-th state of every trajectory (thesis 4.1.3).

    Windows [s, s+k] with s = 0, k, 2k, ... inside each trajectory's valid length; one vmapped call.
    """
    T = data.horizon
    k = int(min(k, T))
    starts = np.arange(0, T - k + 1, k)
    x = jnp.asarray(data.x)
    u = jnp.asarray(data.u)

    def one(xi, ui, s):
        us = jax.lax.dynamic_slice_in_dim(ui, s, k)
        pred = rollout(model, params, xi[s], us)
        true = jax.lax.dynamic_slice_in_dim(xi, s, k + 1)
        return jnp.sum((pred[1:] - true[1:]) ** 2)

    f = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, None, 0)), in_axes=(0, 0, None)))
    se = np.asarray(f(x, u, jnp.asarray(starts)))
    valid = (starts[None, :] + k) <= data.lengths[:, None]
    count = valid.sum() * k * data.n
    if count == 0:
        raise JmpcError(f"no trajectory is long enough for {k}-step validation")
    return float(np.sqrt(np.sum(np.where(valid, se, 0.0)) / count))


# ----------------------------------------------------------------------------------------------
# the problem a worker holds (picklable) and the evaluator built from it

class ProblemSpec(NamedTuple):
    """Everything a worker needs, sent (or scattered) once; picklable (no closures)."""

    system: System
    task_dicts: tuple
    train: Dataset                  # D_I
    holdout: Dataset                # D_H
    surrogate: tuple | None         # (model name, config) or None for SysID tuning
    surrogate_params: Any           # pytree, leading axis M (NumPy)
    plant: Plant | None             # true dynamics, when known
    mode: str                       # "end-to-end" | "sysid" | "control" (decoupled phase 2)
    aggregate: str
    crash_cost: float
    plausible: tuple | None         # (low, high) for the surrogate score, else None
    tie_break: bool
    seed: int
    kstep: int
    fixed_model: tuple | None       # (name, config, params) for mode "control"
    imports: tuple = ()
    sys_path: tuple = ()
    x64: bool = False               # the tuner's jax_enable_x64: workers compute in the same precision


class TrialResult(NamedTuple):
    status: str                     # success | crashed | timeout | nonfinite | implausible
    cost: float                     # what SMAC sees (finite)
    score: float | None             # aggregated surrogate J (or RMSE in SysID mode)
    shaped: float | None            # aggregated tie-breaking score in [0, 1)
    true_score: float | None
    band: tuple | None              # (p20, p80) over members x tasks x x0
    seconds: float
    message: str = ""


def failed(spec_crash_cost: float, status: str, seconds: float, message: str) -> TrialResult:
    return TrialResult(status, float(spec_crash_cost), None, None, None, None, float(seconds), message[:500])


def batch_map(fn, in_axes):
    """``jax.vmap`` on one device; :func:`jmpc.parallel.sharded_vmap` over several."""
    if jax.device_count() > 1:
        from jmpc.parallel import sharded_vmap
        return sharded_vmap(fn, in_axes=in_axes)
    return jax.vmap(fn, in_axes=in_axes)


def match_precision(spec: ProblemSpec) -> None:
    """In a worker process: compute in the tuner's precision (``spec.x64``).

    Only worker entry points call this; an in-process evaluator never changes the caller's
    global JAX configuration.
    """
    if bool(jax.config.jax_enable_x64) != spec.x64:
        jax.config.update("jax_enable_x64", spec.x64)


class Evaluator:
    """Worker-side state: tasks, surrogate, compile cache. ``evaluate(configs) -> [TrialResult]``."""

    def __init__(self, spec: ProblemSpec):
        import importlib
        import sys

        for p in spec.sys_path:
            if p not in sys.path:
                sys.path.append(p)
        for mod in spec.imports:
            importlib.import_module(mod)
        self.spec = spec
        self.tasks = [task_from_dict(d) for d in spec.task_dicts]
        self.stats = spec.train.statistics()
        self.key = jax.random.key(spec.seed)
        self.surrogate = build_model(*spec.surrogate, spec.system) if spec.surrogate is not None else None
        self.fixed = None
        if spec.fixed_model is not None:
            name, cfg, params = spec.fixed_model
            self.fixed = (build_model(name, cfg, spec.system), jax.tree_util.tree_map(jnp.asarray, params))
        if self.tasks:
            t0 = self.tasks[0]
            for t in self.tasks[1:]:
                if t.steps != t0.steps or t.metric.spec != t0.metric.spec or t.init_states.shape != t0.init_states.shape:
                    raise JmpcError("tuning tasks must share steps, metric and the number of initial states")
            self.metric = t0.metric
            self.shaped = shaped_distance(t0.metric.spec) if spec.tie_break else None
            self.x0s = np.stack([t.init_states for t in self.tasks])     # (N, S, n)
            self.goals = np.stack([t.goal for t in self.tasks])          # (N, n)
            self.steps = t0.steps
            self.eps = 0.0
        self._cache: dict = {}
        self._member_params = None

    # --- compiled evaluator per static structure
    def _rollout_fn(self, ctrl: Controller, key):
        if key in self._cache:
            return self._cache[key]
        sur, plant, steps, metric_fn, shaped = self.surrogate, self.spec.plant, self.steps, self.metric.fn, self.shaped

        def run(step, observe, init, mp, cp, x0, goal, k):
            z0 = init(mp, x0)
            s0 = ctrl.init(x0, cp, k)

            def body(carry, _):
                z, s = carry
                x = observe(mp, z)
                u, s, _info = ctrl.step(s, x, cp)
                z = step(mp, z, u)
                return (z, s), (observe(mp, z), u)

            _, (xs, us) = jax.lax.scan(body, (z0, s0), None, length=steps)
            xs = jnp.concatenate([x0[None], xs])
            J = metric_fn(xs, us, goal)
            sh = shaped(xs, goal) if shaped is not None else jnp.zeros((), xs.dtype)
            fin = jnp.all(jnp.isfinite(xs)) & jnp.all(jnp.isfinite(us))
            return J, sh, fin, xs

        def per_x0(step, observe, init):
            f = lambda mp, cp, x0s, goal, ks: jax.vmap(
                lambda x0, k: run(step, observe, init, mp, cp, x0, goal, k))(x0s, ks)
            f = jax.vmap(f, in_axes=(None, 0, 0, 0, None))          # configurations x tasks
            return f

        # surrogate members: one vmapped call, its member axis split over every visible device
        # (identical results to one device; jmpc.parallel pads M to a multiple of the devices)
        sur_f = batch_map(per_x0(sur.step, sur.observe, sur.init), in_axes=(0, None, None, None, None))

        def evaluate(member_params, cparams, x0s, goals, keys, plant_params):
            Js, shs, fins, _ = sur_f(member_params, cparams, x0s, goals, keys)   # (M, K, S)
            out = {"J": Js, "shaped": shs, "finite": fins}
            if plant is not None:
                ident = lambda p, z: z
                Jt, sht, fint, xst = per_x0(plant.step, ident, ident)(plant_params, cparams, x0s, goals, keys)
                out.update(J_true=Jt, finite_true=fint)
            return out

        fn = jax.jit(evaluate)
        self._cache[key] = fn
        return fn

    def compiled_count(self) -> int:
        return len(self._cache)

    # --- public
    def evaluate(self, configs: Sequence[dict]) -> list[TrialResult]:
        """Score configurations; those sharing static structure go through one vmapped call."""
        if self.spec.mode == "sysid":
            return [self._evaluate_sysid(c) for c in configs]
        built, results = [], [None] * len(configs)
        t0 = time.perf_counter()
        for i, cfg in enumerate(configs):
            ts = time.perf_counter()
            try:
                pipe = build_pipeline(cfg, self.spec.system, self.spec.train, jax.random.fold_in(self.key, 1),
                                      self.fixed)
                cps = [controller_params(pipe.model_params, pipe.transformer.params(t, self.stats), t,
                                         pipe.solver_params) for t in self.tasks]
                cps = jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *cps)
                built.append((i, structure_key(cfg), pipe.controller, cps, time.perf_counter() - ts))
            except Exception as e:  # Python-level failure of this configuration
                results[i] = failed(self.spec.crash_cost, "crashed", time.perf_counter() - ts,
                                    f"{type(e).__name__}: {e}")
        groups: dict = {}
        for item in built:
            groups.setdefault(item[1], []).append(item)
        for skey, items in groups.items():
            ctrl = items[0][2]
            try:
                stacked = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *[it[3] for it in items])
                ok = [items]
            except Exception:
                ok = [[it] for it in items]   # shapes differ: one call each
                stacked = None
            for batch in ok:
                cps = stacked if stacked is not None else batch[0][3]
                ts = time.perf_counter()
                try:
                    out = self._run(ctrl, skey, cps, len(batch))
                except Exception as e:
                    for it in batch:
                        results[it[0]] = failed(self.spec.crash_cost, "crashed", time.perf_counter() - ts,
                                                f"{type(e).__name__}: {e}")
                    continue
                dt = (time.perf_counter() - ts) / len(batch)
                for c, it in enumerate(batch):
                    results[it[0]] = self._score({k: v[..., c, :, :] for k, v in out.items()}, it[4] + dt)
        return results

    def _run(self, ctrl, skey, cps, C):
        N = len(self.tasks)
        fn = self._rollout_fn(ctrl, skey)
        S = self.x0s.shape[1]
        x0s = jnp.asarray(np.tile(self.x0s, (C, 1, 1)))
        goals = jnp.asarray(np.tile(self.goals, (C, 1)))
        keys = jax.random.split(jax.random.fold_in(self.key, 2), S)
        if self._member_params is None:   # moved to the device once, not per trial
            self._member_params = jax.tree_util.tree_map(jnp.asarray, self.spec.surrogate_params)
        mp = self._member_params
        pp = self.spec.plant.params if self.spec.plant is not None else None
        out = fn(mp, cps, x0s, goals, keys, pp)
        out = {k: np.asarray(v) for k, v in out.items()}
        # reshape configuration x task axis: (..., C*N, S) -> (..., C, N, S)
        return {k: v.reshape(v.shape[:-2] + (C, N, S)) for k, v in out.items()}

    def _score(self, out: dict, seconds: float) -> TrialResult:
        spec = self.spec
        J, sh, fin = out["J"], out["shaped"], out["finite"]
        true = None
        if "J_true" in out:
            true = aggregate(out["J_true"], spec.aggregate) if bool(np.all(out["finite_true"])) else None
        if not bool(np.all(fin)) or not np.all(np.isfinite(J)):
            bad = int(np.size(fin) - np.sum(fin))
            r = failed(spec.crash_cost, "nonfinite", seconds, f"{bad} surrogate rollouts are not finite")
            return r._replace(true_score=true)
        score = aggregate(J, spec.aggregate)
        band = (float(np.percentile(J, 20)), float(np.percentile(J, 80)))
        shaped = float(np.mean(sh)) if self.shaped is not None else 0.0
        if spec.plausible is not None and not (spec.plausible[0] <= score <= spec.plausible[1]):
            return TrialResult("implausible", float(spec.crash_cost), score, shaped, true, band, seconds,
                               f"score {score} outside plausible range {list(spec.plausible)}")
        eps = 1.0 / (J.size + 1) if (self.shaped is not None and integer_valued(self.metric.spec)) else 0.0
        return TrialResult(STATUS_OK, score + eps * shaped, score, shaped, true, band, seconds)

    def _evaluate_sysid(self, cfg: dict) -> TrialResult:
        ts = time.perf_counter()
        try:
            name, mcfg = split_config(cfg)["model"]
            model = build_model(name, mcfg, self.spec.system)
            params = model.fit(self.spec.train, jax.random.fold_in(self.key, 1))
            r = kstep_rmse(model, params, self.spec.holdout, self.spec.kstep)
        except Exception as e:
            return failed(self.spec.crash_cost, "crashed", time.perf_counter() - ts, f"{type(e).__name__}: {e}")
        dt = time.perf_counter() - ts
        if not np.isfinite(r):
            return failed(self.spec.crash_cost, "nonfinite", dt, "validation RMSE is not finite")
        return TrialResult(STATUS_OK, min(r, self.spec.crash_cost), r, 0.0, None, None, dt)


def fit_surrogates(name: str, cfg: dict, system: System, holdout: Dataset, members: int, key) -> Any:
    """Surrogate dynamics (Alg. 6.1 lines 4-7): M = 1 fits D_H itself; M > 1 fits bootstrap
    resamples of D_H (``jmpc.sysid.fit_ensemble``: one vmap when the fit is jittable).
    Returns params stacked on axis 0 (NumPy)."""
    model = build_model(name, cfg, system)
    if members == 1:
        p = model.fit(holdout, key)
        return jax.tree_util.tree_map(lambda a: np.asarray(a)[None], p)
    from jmpc.sysid import fit_ensemble
    return jax.tree_util.tree_map(np.asarray, fit_ensemble(model, holdout, key, members))
