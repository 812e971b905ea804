"""QP-MPC's OSQP host solve with and without the rows bounded on neither side (docs/results/speed.md).

A padded horizon's QP carries state-bound rows with both bounds infinite; in the condensed needle
QP (ARX4-NDA, 40 + 5 steps) they are 276 of its 414 rows and nearly all of its nonzeros.
``jmpc.optim.qp.osqp_solve_numpy`` leaves them out of the problem it gives OSQP. The peer is OSQP
given every row, set up as the function did before (the same CSC conversion, tolerances and warm
start), so the ratio is what leaving the rows out buys.

The QPs are the ones the needle benchmark solves: a cross-simulation of the ARX4-NDA MPC on
``--trials`` bootstrap simulation models (``benchmarks/needle.py``'s stage, at its settings),
every host solve recorded. Both solvers then solve every recorded QP, ``--repeats`` times each;
the figure is the median over repeats summed over the QPs. Accuracy: each plan's objective above
that of a tight solve (tolerance 1e-10), relative to max(|tight objective|, 1) (the QPs after the
robot stops are all zero), the largest over the QPs, for both solvers
(the depth weights make these QPs badly scaled, so two plans within OSQP's 1e-6 can still
differ by a few µm where the objective is flat; ``max_plan_difference`` is that largest gap).

    taskset -c 0 python benchmarks/qp_free_rows.py --json docs/results/qp_free_rows.json
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from jmpc.benchmarks import needle as nd  # noqa: E402
from jmpc.crosssim import cross_simulation  # noqa: E402
from jmpc.needle import models as nm  # noqa: E402
from jmpc.needle.mpc import needle_mpc, needle_params  # noqa: E402

QP = importlib.import_module("jmpc.optim.qp")   # the module (jmpc.optim exports a function of this name)


def every_row(P, q, G, l, h, w0, y0, maxiter, tol):
    """The peer: OSQP given the whole QP, free rows included (as osqp_solve_numpy set it up before)."""
    import osqp
    import scipy.sparse as sp

    inf = 1e30
    s = osqp.OSQP()
    s.setup(sp.triu(sp.csc_matrix(0.5 * (P + P.T)), format="csc"), q, sp.csc_matrix(G), np.clip(l, -inf, inf),
            np.clip(h, -inf, inf), verbose=False, eps_abs=tol, eps_rel=tol, max_iter=int(maxiter), polishing=True)
    s.warm_start(x=w0, y=y0)
    r = s.solve(raise_error=False)
    return r.x, int(r.info.iter)


def record_qps(trials: int, seed: int) -> list:
    """Every QP the ARX4-NDA MPC's host solve gets in a cross-simulation of ``trials`` trials."""
    import benchmarks.needle as bn

    key = jax.random.key(seed)
    k_data, k_fit, k_cs, _ = jax.random.split(key, 4)
    train, _ = nd.chapter_split(nd.generate_insertions(k_data, 43))
    model = nm.all_models()["ARX4-NDA"]
    params = model.fit(train, k_fit)
    ctrl = needle_mpc(model, max_steps=40, tail=bn.SETTLE + 2, backend="osqp")
    seen, solve = [], QP.osqp_solve_numpy

    def recording(P, q, G, l, h, w0=None, y0=None, maxiter=4000, tol=1e-3):
        seen.append(tuple(np.array(a, np.float64) for a in (P, q, G, l, h, w0, y0)) + (maxiter, tol))
        return solve(P, q, G, l, h, w0, y0, maxiter, tol)

    QP.osqp_solve_numpy = recording   # the callback looks the function up when it runs
    try:
        cross_simulation(model, train, ctrl, needle_params(params), train.x[:, 0], bn.STEPS, k_cs, trials,
                         bn.crosssim_score)
    finally:
        QP.osqp_solve_numpy = solve
    return seen


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    t = time.perf_counter()
    qps = record_qps(args.trials, args.seed)
    record_s = time.perf_counter() - t
    if not qps:
        raise SystemExit("the cross-simulation made no host solve")
    times = {"jmpc": [], "every_row": []}
    diff, iters, excess = 0.0, {"jmpc": [], "every_row": []}, {"jmpc": 0.0, "every_row": 0.0}
    for P, q, G, l, h, w0, y0, maxiter, tol in qps:
        wt = QP.osqp_solve_numpy(P, q, G, l, h, w0, y0, 200000, 1e-10)[0]
        obj = lambda w: 0.5 * w @ P @ w + q @ w   # noqa: E731
        for name in times:
            ts = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                if name == "jmpc":
                    w, _, it, _ = QP.osqp_solve_numpy(P, q, G, l, h, w0, y0, maxiter, tol)
                else:
                    w, it = every_row(P, q, G, l, h, w0, y0, maxiter, tol)
                ts.append(time.perf_counter() - t)
            times[name].append(float(np.median(ts)))
            iters[name].append(int(it))
            excess[name] = max(excess[name], float((obj(w) - obj(wt)) / max(abs(obj(wt)), 1.0)))
            if name == "jmpc":
                w_j = w
        diff = max(diff, float(np.max(np.abs(w_j - w))))
    P, _, G, l, h = qps[0][:5]
    free = (np.abs(l) >= 1e30) & (np.abs(h) >= 1e30)   # inf or OSQP's 1e30: bounded on neither side
    out = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}, {platform.processor() or ''}".strip(", "),
           "command": "python benchmarks/qp_free_rows.py " + " ".join(sys.argv[1:] if argv is None else argv),
           "qps": len(qps), "variables": int(P.shape[0]), "rows": int(G.shape[0]), "free_rows": int(free.sum()),
           "nonzeros_of_G": int(np.count_nonzero(G)),
           "nonzeros_of_G_in_bounded_rows": int(np.count_nonzero(G[~free])),
           "record_s": record_s,
           "total_s": {k: float(np.sum(v)) for k, v in times.items()},
           "median_ms": {k: 1e3 * float(np.median(v)) for k, v in times.items()},
           "median_iterations": {k: float(np.median(v)) for k, v in iters.items()},
           "ratio_every_row_over_jmpc": float(np.sum(times["every_row"]) / np.sum(times["jmpc"])),
           "max_relative_objective_above_tight": excess, "max_plan_difference": diff}
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
