"""Needle-advancement MPC (thesis §3.5.1, eq. 3.3) on jmpc's QP-MPC, with a variable horizon.

At every OCT frame (a control period) the controller

1. rejects a needle-tracking outlier: when the perceived tip (n_x, n_y) is farther than
   ``outlier_thresh`` from the rigid prediction (last accepted needle + last control), the needle
   dims are replaced by that prediction and the depth by the last accepted depth (apex untouched).
   A measurement within ``outlier_thresh`` of the rigid prediction from the previous *raw*
   measurement is accepted all the same: two consecutive measurements that agree with each other
   and not with the estimate mean the estimate is wrong (a first-frame outlier, which has no
   earlier measurement to be rejected against, would otherwise lock the estimate out for the
   whole insertion; ``resync=False`` is the thesis's rule alone);
2. feeds the accepted measurement to the model state (``model.update``);
3. while replanning (until the needle-apex horizontal distance falls below ``stop_dist``):
   start ``s = n + t_lag v`` (v = the commanded velocity, the last control per period), goal
   ``g = (a_x + x_off, a_y + y_off, 0, a_x, a_y, g_d)``, ``m = floor(|s_x - g_x| / v_ref)``,
   the straight-line reference ``x_i^ref = (i/m) g + ((m-i)/m) x_init`` (0 <= i <= m; apex at the
   current apex), reference controls from the rigid model ``u_i^ref = x_{i+1}^ref[N] - x_i^ref[N]``,
   and solves eq. 3.3 over m + l + 1 states, the last l controls zero (where the params carry a
   ``d_max``, also ``d_i <= d_max`` for 1 <= i <= m + l: a ceiling on the planned depth, not in the
   thesis; where that QP is infeasible, the plan is the one without the ceiling):

       min  sum_{i=1}^{m} xb_i' Q xb_i + sum_{i=0}^{m-1} ub_i' R ub_i + xt_m' F xt_m + xt_{m+l}' G xt_{m+l}
       s.t. x_0 = x_init,  x_{i+1} = model(history, x_i, u_i),  u_min <= u_i <= u_max (i < m),  u_i = 0 (i >= m)

   with xb = x - x^ref, ub = u - u^ref, xt = (n_x - g_x, n_y - g_y, d - g_d);
4. after replanning stops, follows the last plan to its end, then applies zero (``done``).

The variable horizon is padded: the QP always has H = ``max_steps + tail + 1`` steps and the
masks (which steps carry Q, R, F, G; which controls are free) are traced arrays built from m, so
one compiled program serves every m. The model's history window at x_0 is the measured one
(the thesis writes h = min(i, k) counting from the plan start; using the measured window is the
same model with more information). Any affine model works (ARX, hybrids, rigid) and the solve is
``jmpc.optim.qp`` (``backend="jax"``: jaxopt BoxOSQP; ``"osqp"``: the OSQP C solver).

Whether there is a ceiling is static, read from the params' structure (``"d_max"`` a key or not):
without one a replanning step is the thesis's single QP solve. With one, the infeasibility
fallback is a ``lax.cond``, which under ``vmap`` with a batched predicate becomes a select, so a
batched replanning step solves the QP twice.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jmpc.costs.base import Cost, CostTraits
from jmpc.errors import JmpcError
from jmpc.optim.base import RESULT, Problem, ProblemParams
from jmpc.optim.qp import QPState, init_qp_state, qp
from jmpc.sysid.base import Model
from jmpc.types import Controller

NEEDLE = np.array([0, 1, 2])
TIP_DEPTH = np.array([0, 1, 5])   # the dims of xt (eq. 3.3)


class NeedleMPCState(NamedTuple):
    """Controller state (one insertion)."""

    z: Any               # model state of the last accepted measurement
    solver: QPState      # QP warm start, U (H, 3)
    plan: jax.Array      # (H, 3) controls of the last plan
    plan_x: jax.Array    # (H+1, 6) states the last plan predicts
    plan_len: jax.Array  # () int32, m of the last plan
    since: jax.Array     # () int32, controls of the last plan applied
    x_prev: jax.Array    # (6,) last accepted measurement
    u_prev: jax.Array    # (3,) last applied control
    replanning: jax.Array  # () bool
    done: jax.Array      # () bool
    t: jax.Array         # () int32
    x_raw: jax.Array     # (6,) last measurement as perceived (accepted or not)


def tracking_cost() -> Cost:
    """The masked cost of eq. 3.3 (module docstring); reads ``p["needle"]`` with xref (H, 6), uref (H, 3),
    goal (6,), masks wq, wr, wf, wg (H,) and Q (6, 6), R (3, 3), F, G (3, 3). Zero terminal (H > m + l)."""

    def stage(p, x, u, t):
        w = p["needle"]
        e = x - w["xref"][t]
        v = u - w["uref"][t]
        xt = (x - w["goal"])[TIP_DEPTH]
        return (w["wq"][t] * (e @ w["Q"] @ e) + w["wr"][t] * (v @ w["R"] @ v)
                + w["wf"][t] * (xt @ w["F"] @ xt) + w["wg"][t] * (xt @ w["G"] @ xt))

    def terminal(p, x):
        return 0.0 * jnp.sum(x * x)

    return Cost(stage, terminal, CostTraits(quadratic=True, twice_differentiable=True))


def goal_state(x, params):
    """(6,) goal (g_x, g_y, 0, a_x, a_y, g_d) from the current features."""
    return jnp.stack([x[3] + params["x_off"], x[4] + params["y_off"], jnp.zeros((), x.dtype), x[3], x[4], params["g_d"]])


def reference(x_init, goal, m, H):
    """Padded straight-line reference: xref (H, 6) (goal after step m), uref (H, 3) (zero from m),
    from the rigid model (u^ref_i = x^ref_{i+1}[N] - x^ref_i[N])."""
    i = jnp.arange(H + 1, dtype=x_init.dtype)
    mf = jnp.maximum(m, 1).astype(x_init.dtype)
    frac = jnp.clip(i / mf, 0.0, 1.0)[:, None]
    X = frac * goal + (1.0 - frac) * x_init
    U = (X[1:] - X[:-1])[:, NEEDLE]
    return X[:H], U


def cost_params(x_init, goal, m, params, H, tail):
    """``{"needle": ...}`` for :func:`tracking_cost` with the masks of an m-step plan."""
    t = jnp.arange(H)
    dt = x_init.dtype
    xref, uref = reference(x_init, goal, m, H)
    return {"needle": {"xref": xref, "uref": uref, "goal": goal,
                       "wq": ((t >= 1) & (t <= m)).astype(dt), "wr": (t < m).astype(dt),
                       "wf": (t == m).astype(dt), "wg": (t == m + tail).astype(dt),
                       "Q": params["Q"], "R": params["R"], "F": params["F"], "G": params["G"]}}


def needle_mpc(model: Model, max_steps: int = 40, tail: int = 5, backend: str = "jax",
               maxiter: int = 4000, tol: float = 1e-6) -> Controller:
    """The needle-advancement MPC (module docstring) as a :class:`~jmpc.types.Controller`.

    Args:
      model: an affine :class:`~jmpc.sysid.base.Model` on (n_x, n_y, n_p, a_x, a_y, d).
      max_steps: M, the longest plan (m is clipped to it; static).
      tail: l, zero-control steps after the plan (static).
      backend, maxiter, tol: of :func:`jmpc.optim.qp.qp`.
    Returns:
      Controller; ``params`` = :func:`needle_params`; info per step: ``done``, ``m``, ``replanned``,
      ``outlier``, ``plan_x`` (H+1, 6), ``result``, ``cost``, ``x_clean`` (6,).
    Example::

        ctrl = needle_mpc(arx(4)); p = needle_params(arx(4).fit(train, key))
        ins = jmpc.benchmarks.needle.insert(cornea, s0, ctrl, p, 48, key)

    Reference: thesis §3.5.1, eq. (3.3).
    """
    if not model.traits.linear:
        raise JmpcError(f"needle_mpc needs an affine model for its QP, got {model.name!r}")
    if int(max_steps) < 1 or int(tail) < 0:
        raise JmpcError(f"needle_mpc needs max_steps >= 1 and tail >= 0, got {max_steps}, {tail}")
    M, L = int(max_steps), int(tail)
    H = M + L + 1
    solver = qp(horizon=H, backend=backend, maxiter=maxiter, tol=tol)
    problem = Problem(model.step, model.observe, tracking_cost(), H, model.init)

    def problem_params(params, x_init, goal, m, ceiling):
        dt = x_init.dtype
        free = (jnp.arange(H) < m)[:, None]
        lo = jnp.where(free, params["u_min"], 0.0).astype(dt)
        hi = jnp.where(free, params["u_max"], 0.0).astype(dt)
        inf = jnp.full((6,), jnp.inf, dt)
        # the planned depth's ceiling, a hard bound on x_1..x_{m+l} (rows of the QP's states x_1..x_H)
        capped = (jnp.arange(H) < m + L)[:, None] & (jnp.arange(6) == 5)[None, :]
        cap = jnp.where(capped, params["d_max"], jnp.inf).astype(dt) if ceiling else jnp.full((H, 6), jnp.inf, dt)
        return ProblemParams(params["model"], cost_params(x_init, goal, m, params, H, L), lo, hi, -inf, cap)

    def init(x0, params, key):
        dt = x0.dtype
        z = model.init(params["model"], x0)
        pp = problem_params(params, x0, goal_state(x0, params), jnp.asarray(M), False)
        ss = init_qp_state(problem, pp, z, key, 3, H)
        i0 = jnp.zeros((), jnp.int32)
        return NeedleMPCState(z, ss, jnp.zeros((H, 3), dt), jnp.zeros((H + 1, 6), dt), i0, i0, x0,
                              jnp.zeros((3,), dt), jnp.asarray(True), jnp.asarray(False), i0, x0)

    def step(state: NeedleMPCState, x, params):
        first = state.t == 0
        # 1. outlier rejection against the rigid prediction (needle and depth only)
        rigid_tip = state.x_prev[NEEDLE] + state.u_prev
        outlier = (~first) & (jnp.linalg.norm(x[:2] - rigid_tip[:2]) > params["outlier_thresh"])
        if "resync" in params:   # traced flag (static presence): agreeing with the last raw measurement re-syncs
            raw_tip = state.x_raw[:2] + state.u_prev[:2]
            outlier = outlier & ((jnp.linalg.norm(x[:2] - raw_tip) > params["outlier_thresh"]) | ~params["resync"])
        x_clean = jnp.where(outlier, x.at[NEEDLE].set(rigid_tip).at[5].set(state.x_prev[5]), x)
        # 2. the model state
        def filtered(xm):
            upd = model.update(params["model"], state.z, state.u_prev, xm)
            ini = model.init(params["model"], xm)
            return jax.tree_util.tree_map(lambda a, b: jnp.where(first, a, b), ini, upd)

        z = filtered(x_clean)
        # 3. replanning
        replanning = state.replanning & (jnp.abs(x_clean[3] - x_clean[0]) >= params["stop_dist"])
        x_init = x_clean.at[NEEDLE].add(params["t_lag"] * state.u_prev)
        goal = goal_state(x_clean, params)
        m = jnp.clip(jnp.floor(jnp.abs(x_init[0] - goal[0]) / params["v_ref"]), 0, M).astype(jnp.int32)
        new_plan = replanning & (m > 0) & ~state.done

        def solve_with(ceiling):
            pp = problem_params(params, x_init, goal, m, ceiling)
            U, ss, info = solver.solve(problem, pp, state.solver, filtered(x_init))
            return U, info["X"], ss, info["result"], info["cost"]

        def solve(_):
            if "d_max" not in params:                  # static: the thesis's eq. 3.3, one solve
                return solve_with(False)
            # a depth ceiling the plan cannot keep (the depth already past it, or carried past it by
            # the lag) makes the QP infeasible: then the plan is eq. 3.3's, without the ceiling
            got = solve_with(True)
            kept = (got[3] == RESULT.SUCCESS) | (got[3] == RESULT.MAX_ITERATIONS) | ~jnp.isfinite(params["d_max"])
            return jax.lax.cond(kept, lambda _: got, lambda _: solve_with(False), None)

        def keep(_):
            return state.plan, state.plan_x, state.solver, jnp.zeros((), jnp.int32), jnp.zeros((), x.dtype)

        U, X, ss, result, cost = jax.lax.cond(new_plan, solve, keep, None)
        # 4. apply: the new plan's first control, or the old plan's next one, or zero when done
        followed = jnp.where(state.since < state.plan_len, state.plan[jnp.minimum(state.since, H - 1)], 0.0)
        u = jnp.where(new_plan, U[0], followed)
        u = jnp.where(state.done, 0.0, u).astype(x.dtype)
        since = jnp.where(new_plan, 1, state.since + 1).astype(jnp.int32)
        plan_len = jnp.where(new_plan, m, state.plan_len).astype(jnp.int32)
        done = state.done | (since >= plan_len) | (replanning & (m == 0))
        ss = ss._replace(U=jnp.concatenate([U[1:], jnp.zeros_like(U[:1])]))
        info = {"done": done, "m": m, "replanned": new_plan, "outlier": outlier, "plan_x": X,
                "result": result, "cost": cost, "x_clean": x_clean}
        return u, NeedleMPCState(z, ss, U, X, plan_len, since, x_clean, u, replanning, done, state.t + 1, x), info

    return Controller(init, step)


def needle_params(model_params, Q=(1.0, 1.0, 10.0, 0.0, 0.0, 3.0e5), R=(0.1, 0.1, 10.0), F=(20.0, 20.0, 6.0e6),
                  G=(20.0, 20.0, 6.0e6), v_ref=90.0, x_off=0.0, y_off=57.5, g_d=0.9, t_lag=0.0, stop_dist=500.0,
                  outlier_thresh=60.0, u_min=(0.0, -60.0, -3.0), u_max=(150.0, 60.0, 3.0), d_max=None,
                  resync=True) -> dict:
    """Traced MPC numbers (diagonal Q (6,), R (3,), F, G (3,) on (n_x, n_y, d)). The depth weights
    are 575^2 times the µm weights (1 % depth ~ 5.75 µm of a 575 µm cornea). ``d_max``: a ceiling on
    every planned depth ratio (a state bound of the QP). None or a Python inf: no ``"d_max"`` key,
    the thesis's eq. 3.3 solved once per replanning step; an array (inf entries allowed, e.g. to
    vmap over ceilings) or a finite number: the key, and the ceiling's infeasibility fallback.
    ``resync``: accept a measurement that agrees with the previous raw one even where it disagrees
    with the estimate (module docstring, step 1); False is the thesis's rejection rule alone. It is a
    traced boolean, so both settings share one compiled insertion program (and can be vmapped)."""
    a = lambda v: jnp.asarray(v, jnp.asarray(0.0).dtype)   # noqa: E731
    ceiling = {} if d_max is None or (isinstance(d_max, (int, float)) and math.isinf(d_max)) else {"d_max": a(d_max)}
    return {"model": model_params, "Q": jnp.diag(a(Q)), "R": jnp.diag(a(R)), "F": jnp.diag(a(F)), "G": jnp.diag(a(G)),
            "v_ref": a(v_ref), "x_off": a(x_off), "y_off": a(y_off), "g_d": a(g_d), "t_lag": a(t_lag),
            "stop_dist": a(stop_dist), "outlier_thresh": a(outlier_thresh), "u_min": a(u_min), "u_max": a(u_max),
            **ceiling, "resync": jnp.asarray(bool(resync))}
