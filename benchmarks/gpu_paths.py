"""Closed loops that were slow on a GPU for structural reasons, timed beside their old form.

- LQR, infinite horizon: ``jmpc.optim.lqr`` now linearises, solves the DARE and forms the gains
  once, in ``init`` (they depend on the model and cost parameters only); the peer row is the same
  solver with the gains dropped from its state after every step, so each MPC step solves the
  DARE again (what the solver did before).
- iLQR: a 200-step closed loop (H = 20, 3 iterations) and one MPC step called alone.
- The price of padding (issue 11: one program for every size): the iLQR closed loop at horizon 20
  planned inside horizon_max = 40, and MPPI at 200 samples inside numtrajs_max = 1000, against
  the unpadded solvers; a 2 x 64 control-affine MLP fitted (250 trajectories x 200 steps, 30
  epochs) unpadded and inside padded maxima of 2 x 128 and 4 x 256, and the iLQR closed loop on
  each of these models (``--no-mlp`` skips the MLP rows).

Protocol: cart-pole, true model as the controller's model, float32, jit, one warm-up call,
``block_until_ready``, median of ``--repeats``; compile time apart.

Usage::

    python benchmarks/gpu_paths.py [--repeats 7] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from optim_speed import H, STEPS, problem, timed  # noqa: E402

from jmpc.control import mpc, mpc_params  # noqa: E402
from jmpc.optim import ilqr, lqr, mppi, mppi_params  # noqa: E402
from jmpc.optim.base import Solver  # noqa: E402
from jmpc.sim import closed_loop  # noqa: E402


def per_step(solver: Solver) -> Solver:
    """The same LQR with its gains recomputed at every step (the state never keeps them)."""
    def init(problem, params, z0, key):
        return solver.init(problem, params, z0, key)._replace(gains=None)

    def solve(problem, params, state, z0):
        U, st, info = solver.solve(problem, params, state, z0)
        return U, st._replace(gains=None), info

    return Solver(solver.name + "-per-step", init, solve, solver.requirements)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-mlp", action="store_true", help="skip the padded-MLP rows")
    ap.add_argument("--fit-repeats", type=int, default=1)
    args = ap.parse_args(argv)
    task, plant, tt, model, x0, key = problem()
    p = mpc_params(plant.params, tt.params(task), task)
    rows = {"device": str(jax.devices()[0].device_kind), "backend": jax.default_backend()}

    def loop_of(solver):
        ctrl = mpc(model, tt.cost, solver)

        def loop(pp, p, x0, k):
            ro = closed_loop(plant.step, pp, ctrl, p, x0, STEPS, k)
            return task.score(ro.xs, ro.us), ro.us
        return loop

    new = lqr(horizon=H, ishorizonfinite=False)
    for name, solver in (("lqr_inf_gains_once", new), ("lqr_inf_gains_per_step", per_step(new))):
        c, r, (J, us) = timed(loop_of(solver), plant.params, p, x0, key, repeats=args.repeats)
        rows[name] = {"compile_s": round(c, 3), "run_s": r, "J": float(J)}
        rows.setdefault("_us", []).append(us)
        print(name, rows[name], flush=True)
    rows["lqr_same_controls"] = bool(jnp.allclose(rows["_us"][0], rows["_us"][1], atol=1e-5))
    rows["lqr_speedup"] = rows["lqr_inf_gains_per_step"]["run_s"] / rows["lqr_inf_gains_once"]["run_s"]
    del rows["_us"]

    solver = ilqr(horizon=H, maxiter=3)
    c, r, (J, _) = timed(loop_of(solver), plant.params, p, x0, key, repeats=args.repeats)
    rows["ilqr_closed_loop"] = {"compile_s": round(c, 3), "run_s": r, "J": float(J), "per_step_ms": 1e3 * r / STEPS}
    ctrl = mpc(model, tt.cost, solver)
    s0 = ctrl.init(x0, p, key)
    one = lambda s, x, p: ctrl.step(s, x, p)[0]
    c, r, _ = timed(one, s0, x0, p, repeats=max(args.repeats, 21))
    rows["ilqr_one_step_ms"] = 1e3 * r

    def padded(name, solver, sp):
        pp = mpc_params(plant.params, tt.params(task), task, sp)
        c, r, (J, _) = timed(loop_of(solver), plant.params, pp, x0, key, repeats=args.repeats)
        rows[name] = {"compile_s": round(c, 3), "run_s": r, "J": float(J)}
        print(name, rows[name], flush=True)

    h20 = {"horizon": jnp.asarray(20, jnp.int32)}
    padded("ilqr_h20", ilqr(horizon=20, maxiter=3), {})
    padded("ilqr_h20_in_40", ilqr(horizon=40, maxiter=3), h20)
    mp = dict(mppi_params(0.2, 10.0))
    padded("mppi_k200", mppi(horizon=20, numtrajs=200), mp)
    padded("mppi_k200_in_1000", mppi(horizon=20, numtrajs=1000), {**mp, "numtrajs": jnp.asarray(200, jnp.int32)})
    if not args.no_mlp:
        mlp_rows(rows, args, task, plant, tt, x0, key)
    print(json.dumps(rows), flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


def mlp_rows(rows, args, task, plant, tt, x0, key):
    """The padded MLP: its fit and an iLQR closed loop on it, against the unpadded 2 x 64."""
    from jmpc import benchmarks
    from jmpc.sysid import mlp

    data = benchmarks.get("cartpole").generate(jax.random.key(5), 250, 200)
    data = data._replace(x=data.x.astype("float32"), u=data.u.astype("float32"))
    kw = dict(activation="tanh", learnrate=1e-2, epochs=30, schedule="cosine", controlaffine=True)
    for name, pad in (("2x64", None), ("2x64_in_2x128", (2, 128)), ("2x64_in_4x256", (4, 256))):
        model = mlp(2, 64, 64, **kw, pad=pad)
        c, r, params = timed(model.fit, data, jax.random.key(0), repeats=args.fit_repeats)
        ctrl = mpc(model, tt.cost, ilqr(horizon=H, maxiter=3))
        p = mpc_params(params, tt.params(task), task)

        def loop(pp, p, x0, k, ctrl=ctrl):
            ro = closed_loop(plant.step, pp, ctrl, p, x0, STEPS, k)
            return task.score(ro.xs, ro.us)
        cl_c, cl_r, J = timed(loop, plant.params, p, x0, key, repeats=args.repeats)
        rows[f"mlp_{name}"] = {"fit_compile_s": round(c, 3), "fit_run_s": r, "ilqr_loop_compile_s": round(cl_c, 3),
                               "ilqr_loop_run_s": cl_r, "J": float(J)}
        print(f"mlp_{name}", rows[f"mlp_{name}"], flush=True)


if __name__ == "__main__":
    main()
