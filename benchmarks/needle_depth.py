"""Perforations against the goal depth on the SYNTHETIC DALK plant: how deep each controller can aim.

Chapter 3 aims the needle at a depth ratio of 0.9 and reports perforations (baseline 2 of 24, MPC
0 of 22). Deeper goals favour type II bubbles (Yoo et al., thesis §3.1: > 90 % depth) and bring
the needle closer to the posterior surface, so the question a surgeon-engineer asks is how often
each controller perforates as the goal moves towards 1, and, since a controller that stops short
of its goal is safe for that reason alone, how often each perforates at the same *achieved*
depth. This script sweeps the goal depth ratio ``g_d`` with everything else as in
``benchmarks/needle.py`` (seed, data, the ARX4-NDA planning
model, the held-out "ex vivo" corneas), and runs **every controller on every insertion** (same
cornea, start and noise keys), so perforations are compared pair by pair (McNemar's exact test).

Controllers, at each goal ``g``:

- ``MPC``: the ARX4-NDA-MPC with the settings cross-simulation chose in docs/results/needle.md
  at g = 0.9 (stop_dist 250 µm, depth ceiling 0.93), the ceiling moved with the goal:
  ``d_max = g + margin`` (``--margin``, 0.03). The margin is this script's rule, not re-chosen per goal.
- ``Baseline``: the straight-line planner (no command noise), as in needle.md's "ex vivo" table.

    python benchmarks/needle_depth.py --smoke --out /tmp/nd/needle_depth.md   # toy sizes, numbers meaningless
    python benchmarks/needle_depth.py          # 30 corneas x 8 insertions, goals 0.90 0.93 0.96 0.99
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
import needle as nb  # noqa: E402  (benchmarks/needle.py: grading, corneas, machine line)
from _report import save_figure  # noqa: E402
from jmpc.benchmarks import needle as nd  # noqa: E402
from jmpc.crosssim import mean_ci  # noqa: E402
from jmpc.needle import models as nm  # noqa: E402
from jmpc.needle.mpc import needle_mpc, needle_params  # noqa: E402

CONTROLLERS = ("MPC", "Baseline")
GOALS = [0.90, 0.93, 0.96, 0.99]
MATCH = 0.01   # median final depths this close count as the same achieved depth
THESIS = {"MPC": "0 of 22", "Baseline": "2 of 24"}   # Table 3.2, goal 0.9


@jax.jit
def grade_at(ins, g_d):
    """Per insertion at goal ``g_d``: true depth error (%), true final depth ratio, perforated by
    the graded frame (benchmarks/needle.py's frame: SETTLE frames after the controller stops)."""
    d, _ = jax.vmap(lambda xs, dn: nb.final_errors(xs, dn, g_d=g_d))(ins.true, ins.done)
    fi = jax.vmap(lambda dn: nd.final_index(dn, nb.SETTLE))(ins.done)
    rows = jnp.arange(fi.shape[0])
    return d, ins.true[rows, fi, 5], ins.perforated[rows, fi]


def mcnemar(a: np.ndarray, b: np.ndarray) -> tuple[int, int, float]:
    """Paired perforations: (a only, b only, two-sided exact McNemar p = binomial test on the
    discordant pairs; 1.0 when there are none)."""
    from scipy import stats
    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(b & ~a))
    n = only_a + only_b
    return only_a, only_b, (float(stats.binomtest(only_a, n, 0.5).pvalue) if n else 1.0)


def rate_ci(k: int, n: int) -> tuple[float, float]:
    """Clopper-Pearson 95 % interval of a perforation rate (scipy.stats.binomtest)."""
    from scipy import stats
    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    return float(ci.low), float(ci.high)


def goal_y_off(g: float) -> float:
    """The goal point's height above the posterior apex for a depth ratio ``g``: (1 - g) of the
    nominal thickness (g = 0.9: both planners' default y_off, 57.5 µm)."""
    return (1.0 - g) * float(nd.nominal_params().thickness)


def sweep(goals, corneas: int, per: int, seed: int = 0, margin: float = 0.03) -> dict:
    """{(goal, controller): {"depth_err" (%), "depth" (true final ratio), "perf" (bool), "s"}},
    each over the same corneas x per held-out insertions (benchmarks/needle.py's for ``seed``)."""
    # the same keys as benchmarks/needle.py --seed S: data, fit, (cross-simulation), ex-vivo corneas
    k_data, k_fit, _, k_vivo = jax.random.split(jax.random.key(seed), 4)
    train, _ = nd.chapter_split(nd.generate_insertions(k_data, 43))
    m4 = nm.all_models()["ARX4-NDA"]
    p4 = m4.fit(train, k_fit)
    cor, s0, keys = nb.held_out_insertions(k_vivo, corneas, per)
    n = corneas * per
    stack = lambda p: jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n,) + jnp.shape(a)), p)   # noqa: E731
    mpc = needle_mpc(m4, max_steps=40, tail=nb.SETTLE + 2, backend="osqp")
    # the baseline steers to the goal point; the MPC also weighs the depth ratio g in its cost
    params = {
        "MPC": lambda g: needle_params(p4, g_d=g, y_off=goal_y_off(g), stop_dist=250.0, d_max=g + margin),
        "Baseline": lambda g: nd.line_params(g_d=g, y_off=goal_y_off(g), noise=(0.0, 0.0, 0.0)),
    }
    res = {}
    for g in goals:
        for name in CONTROLLERS:
            t = time.time()
            ctrl = nd.LINE_PLANNER if name == "Baseline" else mpc
            ins = nd.insert_chunked(ctrl, nb.STEPS, cor, s0, stack(params[name](g)), keys, chunk=None)
            d, depth, perf = (np.asarray(a) for a in grade_at(ins, jnp.asarray(g)))
            res[(g, name)] = dict(depth_err=d, depth=depth, perf=perf.astype(bool), s=time.time() - t)
            print(f"goal {g:.2f} {name}: {int(perf.sum())} of {n} perforated, depth error {d.mean():.2f} % "
                  f"({time.time() - t:.0f} s)", flush=True)
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", type=float, nargs="+", default=GOALS,
                    help="goal depth ratios g_d to sweep (each in (0, 1))")
    ap.add_argument("--margin", type=float, default=0.03, help="MPC depth ceiling d_max = goal + margin")
    ap.add_argument("--corneas", type=int, default=30)
    ap.add_argument("--per", type=int, default=8, help="insertions per cornea (each controller runs all of them)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--smoke", action="store_true", help="2 corneas x 2 insertions, goals 0.9 0.95 (numbers meaningless)")
    ap.add_argument("--out", default=None, help="the report (default docs/results/needle_depth/needle_depth.md)")
    args = ap.parse_args(argv)
    if args.smoke:
        args.corneas, args.per, args.goals = 2, 2, [0.9, 0.95]
    bad = [g for g in args.goals if not 0.0 < g < 1.0]
    if bad:
        ap.error(f"--goals: a goal depth ratio lies in (0, 1); got {bad}")
    if args.corneas < 1 or args.per < 1 or args.margin < 0:
        ap.error("--corneas and --per must be >= 1 and --margin >= 0")
    out = args.out or os.path.join(os.path.dirname(__file__), "..", "docs", "results", "needle_depth", "needle_depth.md")
    outdir = os.path.dirname(os.path.abspath(out))
    os.makedirs(outdir, exist_ok=True)
    t_start = time.time()
    mach = nb.machine()

    res = sweep(args.goals, args.corneas, args.per, args.seed, args.margin)
    n = args.corneas * args.per
    wall = time.time() - t_start

    # --- plot: perforation rate (Clopper-Pearson bars) against the goal and against the achieved
    # depth, and where the needle ends
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(14, 4))
    gs = np.asarray(args.goals)
    for j, name in enumerate(CONTROLLERS):
        k = np.array([res[(g, name)]["perf"].sum() for g in args.goals])
        lo, hi = np.array([rate_ci(int(kk), n) for kk in k]).T
        bars = [100 * (k / n - lo), 100 * (hi - k / n)]
        med = np.array([np.median(res[(g, name)]["depth"]) for g in args.goals])
        q = np.array([np.percentile(res[(g, name)]["depth"], [5, 95]) for g in args.goals]).T
        x = gs + (j - 0.5) * 0.002
        a1.errorbar(x, 100 * k / n, yerr=bars, marker="o", capsize=3, label=name)
        a2.errorbar(x, med, yerr=[med - q[0], q[1] - med], marker="o", capsize=3, label=name)
        a3.errorbar(med, 100 * k / n, yerr=bars, marker="o", capsize=3, label=name)
        for g, m_, r_ in zip(args.goals, med, 100 * k / n):
            a3.annotate(f"{g:.2f}", (m_, r_), fontsize=6, xytext=(3, 3), textcoords="offset points")
    a1.set_xlabel("goal depth ratio g_d"); a1.set_ylabel(f"perforated insertions (%, of {n})"); a1.legend(fontsize=8)
    a1.set_title("perforations (95 % Clopper-Pearson)", fontsize=9)
    a2.plot(gs, gs, "k:", lw=1, label="goal"); a2.axhline(1.0, color="r", lw=1, ls="--", label="posterior surface")
    a2.set_xlabel("goal depth ratio g_d"); a2.set_ylabel("true final depth ratio (median, 5-95 %)"); a2.legend(fontsize=7)
    a2.set_title("where the needle ends", fontsize=9)
    a3.set_xlabel("achieved depth ratio (median of the goal's insertions)"); a3.set_ylabel("perforated insertions (%)")
    a3.set_title("perforations at the depth reached (labels: goal)", fontsize=9); a3.legend(fontsize=8)
    fig.suptitle("SYNTHETIC DALK plant: goal depth sweep", fontsize=10)
    png = os.path.basename(save_figure(fig, os.path.join(outdir, "needle_depth.png")))

    # --- report
    hashseed = os.environ.get("PYTHONHASHSEED")
    cmd = (f"PYTHONHASHSEED={hashseed} " if hashseed is not None else "") + "python benchmarks/needle_depth.py" + (
        " --smoke" if args.smoke else
        (f" --goals {' '.join(f'{g:g}' for g in args.goals)}" if args.goals != GOALS else "")
        + (f" --margin {args.margin:g}" if args.margin != 0.03 else "")
        + (f" --corneas {args.corneas}" if args.corneas != 30 else "") + (f" --per {args.per}" if args.per != 8 else "")) \
        + (f" --seed {args.seed}" if args.seed else "")
    L = ["# Perforations against the goal depth (SYNTHETIC DALK plant)", "",
         "**Synthetic.** `jmpc.benchmarks.needle` (equations in `docs/needle.md`), not corneas. The chapter "
         "(thesis §3.7) aims at a depth ratio of 0.9; this page moves the goal towards the posterior surface "
         "(ratio 1) and counts perforations. Everything else is `benchmarks/needle.py`'s: the seed's data, "
         "ARX4-NDA planning model and held-out corneas (docs/results/needle.md). Here **every controller runs "
         "every insertion** (same cornea, start and noise keys), so perforations are compared pair by pair.", "",
         f"- command: `{cmd}`" + (" — **smoke run: toy sizes, the numbers mean nothing**" if args.smoke else ""),
         f"- seed: {args.seed} (keys as benchmarks/needle.py: `split(key({args.seed}), 4)`, data, fit, -, corneas)",
         f"- insertions: {args.corneas} held-out corneas x {args.per} = {n} per controller and goal",
         f"- machine: {mach}",
         f"- wall time: {wall:.0f} s, compile time included",
         f"- MPC: ARX4-NDA-MPC, stop_dist 250 µm, depth ceiling d_max = goal + {args.margin:g} (needle.md's "
         "cross-simulation chose 250 µm and 0.93 at goal 0.9; the ceiling's margin is kept, not re-chosen per goal). "
         "Baseline: the straight-line planner, no command noise (needle.md's \"ex vivo\" baseline).",
         "- goal: the point (1 - g_d) x 575 µm (the nominal thickness) above the perceived posterior apex, "
         "y_off of both planners (57.5 µm at 0.9, their default), and the depth ratio g_d in the MPC's cost.",
         "- perforated: the true depth ratio reached 1 by the graded frame (3 frames after the controller stops).", "",
         "| goal g_d | controller | perforations | rate, 95 % CI (%) | depth error (%) μ ± CI | true final depth: median [5 %, 95 %] "
         "| McNemar vs baseline: only this / only baseline, p |",
         "|---|---|---|---|---|---|---|"]
    verdict = {}
    for g in args.goals:
        base = res[(g, "Baseline")]["perf"]
        for name in CONTROLLERS:
            r = res[(g, name)]
            k = int(r["perf"].sum())
            lo, hi = rate_ci(k, n)
            dm, dh, _ = mean_ci(r["depth_err"])
            q = np.percentile(r["depth"], [5, 95])
            if name == "Baseline":
                mc = ""
            else:
                a, b, p = mcnemar(r["perf"], base)
                verdict[(g, name)] = (k, int(base.sum()), p)
                mc = f"{a} / {b}, p = {p:.3g}"
            thesis = f" (thesis: {THESIS[name]})" if abs(g - 0.9) < 1e-9 and name in THESIS else ""
            L.append(f"| {g:.2f} | {name} | {k} of {n}{thesis} | {100 * k / n:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] | "
                     f"{dm:.2f} ± {dh:.2f} | {np.median(r['depth']):.3f} [{q[0]:.3f}, {q[1]:.3f}] | {mc} |")
    L += ["", f"![goal depth sweep]({png})", "", "## Findings", ""]
    fewer = [g for g in args.goals if verdict[(g, "MPC")][0] < verdict[(g, "MPC")][1]]
    more = [g for g in args.goals if verdict[(g, "MPC")][0] > verdict[(g, "MPC")][1]]
    sig = [g for g in args.goals if verdict[(g, "MPC")][2] < 0.05]
    L.append("- At the same goal, the MPC perforates less than the baseline at "
             + (", ".join(f"{g:.2f}" for g in fewer) if fewer else "no goal")
             + ", more at " + (", ".join(f"{g:.2f}" for g in more) if more else "no goal")
             + f" (of {len(args.goals)}); McNemar p < 0.05 at " + (", ".join(f"{g:.2f}" for g in sig) if sig else "none") + ".")
    for name in CONTROLLERS:
        clean = [g for g in args.goals if res[(g, name)]["perf"].sum() == 0]
        med = ", ".join(f"{np.median(res[(g, name)]['depth']):.3f}" for g in args.goals)
        L.append(f"- {name}: no perforation at goals " + (", ".join(f"{g:.2f}" for g in clean) if clean else "none")
                 + f"; median final depth {med} at goals " + ", ".join(f"{g:.2f}" for g in args.goals) + ".")
    # the same achieved depth: pairs of (MPC goal, baseline goal) whose median final depths are
    # within MATCH; the same insertions, so McNemar again
    pairs = []
    for gm in args.goals:
        for gb in args.goals:
            mm, mb = np.median(res[(gm, "MPC")]["depth"]), np.median(res[(gb, "Baseline")]["depth"])
            if abs(mm - mb) <= MATCH:
                a, b, p = mcnemar(res[(gm, "MPC")]["perf"], res[(gb, "Baseline")]["perf"])
                pairs.append(f"MPC at goal {gm:.2f} (median depth {mm:.3f}): {int(res[(gm, 'MPC')]['perf'].sum())} of {n}, "
                             f"baseline at goal {gb:.2f} ({mb:.3f}): {int(res[(gb, 'Baseline')]['perf'].sum())} of {n}, "
                             f"McNemar p = {p:.3g}")
    L.append(f"- At the same achieved depth (medians within {MATCH}): " + ("; ".join(pairs) if pairs else
             "no MPC goal and baseline goal reach medians this close; see the right-hand plot") + ".")
    L.append("")
    with open(out, "w") as f:
        f.write("\n".join(L))
    print(f"wrote {out} ({wall:.0f} s)")


if __name__ == "__main__":
    main()
