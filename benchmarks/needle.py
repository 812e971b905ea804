"""The thesis's chapter 3 (DALK needle insertion) on the SYNTHETIC plant of jmpc.benchmarks.needle.

Writes docs/results/needle.md (+ PNGs): model accuracy vs horizon (rigid, ARXk-NDA, the hybrids,
ARX4-NDAS with surface points, the AutoMPC-tuned MLP) and the start-step x horizon heatmaps
(Fig. 3.5), cross-simulation controller selection (Table 3.1), the "ex vivo" analogue on
held-out synthetic corneas (Table 3.2) and the plan-tracking error (Fig. 3.8a).

    python benchmarks/needle.py --smoke --out /tmp/needle/needle.md   # < 1 min: the default suite's smoke test
    python benchmarks/needle.py --quick      # a few minutes on a shared 2-core CPU
    python benchmarks/needle.py              # full: every candidate, 100 trials, 30 corneas

``--smoke`` runs every stage (data, model fits and accuracy grids, cross-simulation, the "ex vivo"
comparison with its t-tests, plan tracking, plots, the report) at toy sizes, except the MLP's
SMAC tuning (~25 s a trial here), which it skips and says so; its numbers mean nothing and it
never writes docs/results unless ``--out`` says so. The MLP's SMAC asks are reproducible across
processes only with PYTHONHASHSEED set (the report's command line shows it).
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from functools import partial

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from jmpc.benchmarks import needle as nd  # noqa: E402
from jmpc.crosssim import cross_simulation, mean_ci  # noqa: E402
from jmpc.needle import models as nm  # noqa: E402
from jmpc.needle.mpc import needle_mpc, needle_params  # noqa: E402

SETTLE = 3     # frames after the robot stops at which an insertion is graded (= the data's settle)
STEPS = 48
NO_RESYNC = "MPC, the thesis's outlier rule alone"   # the ex-vivo row without the re-sync (resync=False)
ALL_ACC = ["rigid", "ARX1-NDA", "ARX2-NDA", "ARX3-NDA", "ARX4-NDA", "ARX5-NDA", "ARX4-DA-RN", "ARX4-ND-RA", "ARX4-NA",
           "ARX4-NDAS", "MLP"]
ALL_CANDS = [("ARX3-NDA", "ARX3-NDA"), ("ARX4-NDA", "ARX4-NDA"), ("ARX5-NDA", "ARX5-NDA"),
             ("ARX4-DA-RN", "ARX4-NDA"), ("ARX4-ND-RA", "ARX4-NDA"), ("ARX4-NA", "ARX4-NDA")]

#: sizes per mode: accuracy models, SMAC trials of the MLP's SysID tuning (0: the MLP is skipped),
#: cross-simulation candidates (planning, simulation model) and trials, held-out corneas x
#: insertions each, the accuracy grid (horizons, start steps), and the ARX4-NDA-MPC's settings
#: (stop_dist µm, d_max) that cross-simulation chooses among (the first: the thesis's, no ceiling)
INF = float("inf")
ALL_SETTINGS = [(500.0, INF), (250.0, INF), (500.0, 0.95), (250.0, 0.95), (500.0, 0.93), (250.0, 0.93)]
MODES = {
    "full": dict(acc=ALL_ACC, mlp_iters=20, cands=ALL_CANDS, trials=100, corneas=30, per=8, max_h=20, starts=30,
                 settings=ALL_SETTINGS),
    "quick": dict(acc=["rigid", "ARX1-NDA", "ARX4-NDA", "ARX4-NA", "ARX4-NDAS", "MLP"], mlp_iters=5,
                  cands=[ALL_CANDS[1], ALL_CANDS[5]], trials=20, corneas=6, per=8, max_h=20, starts=30,
                  settings=[ALL_SETTINGS[0], ALL_SETTINGS[2], ALL_SETTINGS[5]]),
    # smoke: two stop_dists without a ceiling share one compiled program (a finite d_max compiles the
    # ceiling's; that path runs in --quick and in tests/needle/test_needle_mpc.py)
    "smoke": dict(acc=["rigid", "ARX4-NDA", "ARX4-NDAS"], mlp_iters=0, cands=[ALL_CANDS[1]], trials=4, corneas=2, per=4,
                  max_h=20, starts=30, settings=[ALL_SETTINGS[0], ALL_SETTINGS[1]]),
}


# ---------------------------------------------------------------------------------------------
# Model accuracy (Fig. 3.5)

@partial(jax.jit, static_argnames=("fns", "max_h", "num_starts"))
def _tip_errors(fns, params, x, u, lengths, max_h, num_starts):
    init, step, observe, update = fns
    T = u.shape[1]
    x_pad = jnp.concatenate([x, jnp.repeat(x[:, -1:], max_h, 1)], 1)
    u_pad = jnp.concatenate([u, jnp.zeros((u.shape[0], max_h, u.shape[2]), u.dtype)], 1)

    def traj(xi, ui, Li):
        z0 = init(params, xi[0])
        _, zs = jax.lax.scan(lambda z, t: (update(params, z, ui[t], xi[t + 1]), z), z0, jnp.arange(T))

        def window(s):
            z = jax.tree_util.tree_map(lambda a: a[s], zs)
            us = jax.lax.dynamic_slice_in_dim(ui, s, max_h)
            xt = jax.lax.dynamic_slice_in_dim(xi, s + 1, max_h)
            _, xh = jax.lax.scan(lambda z, uu: (step(params, z, uu), observe(params, step(params, z, uu))), z, us)
            err = jnp.linalg.norm(xh[:, :2] - xt[:, :2], axis=-1)
            valid = s + 1 + jnp.arange(max_h) <= Li
            return jnp.where(valid, err, 0.0), valid

        return jax.vmap(window)(jnp.arange(num_starts))

    e, v = jax.vmap(traj)(x_pad, u_pad, lengths)
    return e.sum(0), v.sum(0)


def tip_error_grid(model, params, ds, max_h=20, num_starts=30):
    """(num_starts, max_h) mean needle-tip error (µm) of an open-loop prediction from start s over
    h = 1..max_h steps (true controls, state filtered from the data up to s), and the counts."""
    e, c = _tip_errors((model.init, model.step, model.observe, model.update), params, jnp.asarray(ds.x),
                       jnp.asarray(ds.u), jnp.asarray(ds.lengths), max_h, num_starts)
    e, c = np.asarray(e), np.asarray(c)
    return np.where(c > 0, e / np.maximum(c, 1), np.nan), c


# ---------------------------------------------------------------------------------------------
# Grading

def final_errors(xs, done, y_off=57.5, g_d=0.9):
    """(depth error %, vertical error µm) at the insertion's end + SETTLE frames; xs (T+1, 6)."""
    i = nd.final_index(done, SETTLE)
    f = xs[i]
    return 100.0 * jnp.abs(f[5] - g_d), jnp.abs(f[1] - (f[4] + y_off))


def crosssim_score(ro):
    """Final depth and vertical errors, and whether the simulated depth ratio reached 1 (the
    posterior surface: a perforation) by the graded frame."""
    d, v = final_errors(ro.xs, ro.info["done"])
    i = nd.final_index(ro.info["done"], SETTLE)
    reached = jnp.any((jnp.arange(ro.xs.shape[0]) <= i) & (ro.xs[:, 5] >= 1.0))
    return {"depth": d, "vertical": v, "perforated": reached}


def choose_settings(rows):
    """The cross-simulation's choice among settings rows: fewest simulated perforations, then the
    lowest mean depth error."""
    return min(rows, key=lambda r: (r["perf"], r["depth"][0]))


@partial(jax.jit, static_argnames=("n_corneas", "per"))
def held_out_insertions(key, n_corneas, per):
    """(corneas, starts, run keys), each stacked over n_corneas x per insertions (cornea-major):
    the "ex vivo" corneas, drawn apart from the data's."""
    kc, ks, kr = jax.random.split(key, 3)
    corneas = jax.vmap(nd.draw_cornea)(jax.random.split(kc, n_corneas))
    cor = jax.tree_util.tree_map(lambda a: jnp.repeat(a, per, axis=0), corneas)
    s0 = jax.vmap(nd.initial_state)(cor, jax.random.split(ks, n_corneas * per))
    return cor, s0, jax.random.split(kr, n_corneas * per)


@jax.jit
def grade(ins):
    """Per insertion: true depth error (%), true vertical error (µm), depth error graded from
    perception ("auto", %), perforated at the graded frame."""
    d, v = jax.vmap(final_errors)(ins.true, ins.done)
    dp, _ = jax.vmap(final_errors)(ins.xs, ins.done)
    fi = jax.vmap(lambda dn: nd.final_index(dn, SETTLE))(ins.done)
    return d, v, dp, ins.perforated[jnp.arange(fi.shape[0]), fi]


def perforation_report(ins, thickness, u_min_y=-60.0) -> list:
    """One row per perforated insertion (at its graded frame): its cornea's thickness, the frame
    it perforated, where replanning stopped (MPC) and its true depth there, the frames after that
    with the vertical control at its bound, and the first frame's perception error in depth
    (a frame-0 outlier has no earlier measurement to be rejected against), and how many frames
    before the perforation the outlier rule rejected."""
    d, _, _, perf = (np.asarray(a) for a in grade(ins))
    rows = []
    true, xs, us = np.asarray(ins.true), np.asarray(ins.xs), np.asarray(ins.us)
    replanned = np.asarray(ins.info["replanned"]) if "replanned" in ins.info else None
    for i in np.flatnonzero(perf):
        at = int(np.argmax(np.asarray(ins.perforated[i])))
        row = {"insertion": int(i), "thickness": float(thickness[i]), "perforated_at": at,
               "final_depth_error": float(d[i]), "frame0_depth_error": float(abs(xs[i, 0, 5] - true[i, 0, 5])),
               "rejected": int(np.asarray(ins.info["outlier"])[i, :at].sum()) if "outlier" in ins.info else 0}
        if replanned is not None:
            last = int(np.flatnonzero(replanned[i])[-1]) if replanned[i].any() else -1
            row.update(replan_stop=last + 1, depth_at_stop=float(true[i, last + 1, 5]),
                       bound_after_stop=int(np.sum(us[i, last + 1:at, 1] <= u_min_y + 1e-6)))
        rows.append(row)
    return rows


def plan_tracking(plans, tips, valid, max_h):
    """Fig. 3.8a: mean over plan times t of the distance from the actual tip at t + h to the planned
    path made at t (a polyline), for h = 1..max_h. plans (T, K, 2), tips (T+1, 2), valid (T,)."""
    T = plans.shape[0]
    out = np.full(max_h, np.nan)
    for h in range(1, max_h + 1):
        ds = []
        for t in range(T - h + 1):
            if not valid[t]:
                continue
            P, q = plans[t], tips[t + h]
            a, b = P[:-1], P[1:]
            ab = b - a
            w = np.clip(((q - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
            ds.append(np.min(np.linalg.norm(a + w[:, None] * ab - q, axis=1)))
        if ds:
            out[h - 1] = np.mean(ds)
    return out


# ---------------------------------------------------------------------------------------------

def machine():
    try:
        cpu = subprocess.run(["sh", "-c", "lscpu | grep 'Model name' | cut -d: -f2"], capture_output=True, text=True).stdout.strip()
    except OSError:
        cpu = platform.processor()
    return f"{cpu or platform.processor()}, {os.cpu_count()} cores (load average {os.getloadavg()[0]:.1f} at start), {platform.system()}, jax {jax.__version__} on {jax.devices()[0].platform}"


def fmt(mean, half, sd, digits=1):
    return f"{mean:.{digits}f} ± {half:.{digits}f}", f"{sd:.{digits}f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="ARX4-NDA and one hybrid in cross-simulation, 20 trials, 6 corneas")
    size.add_argument("--smoke", action="store_true", help="every stage at toy sizes (< 1 min; numbers meaningless); "
                      "writes to a temporary folder unless --out is given")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="the report's path (default docs/results/needle.md; --smoke: a temporary folder)")
    args = ap.parse_args(argv)
    mode = "smoke" if args.smoke else "quick" if args.quick else "full"
    cfg = MODES[mode]
    if args.out is None:
        if args.smoke:
            import tempfile
            args.out = os.path.join(tempfile.mkdtemp(prefix="needle-smoke-"), "needle.md")
        else:
            args.out = os.path.join(os.path.dirname(__file__), "..", "docs", "results", "needle.md")
    t_start = time.time()
    mach = machine()
    outdir = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(outdir, exist_ok=True)
    key = jax.random.key(args.seed)
    k_data, k_fit, k_cs, k_vivo = jax.random.split(key, 4)
    timings = {}
    lines = []

    # --- data
    t = time.time()
    data = nd.generate_insertions(k_data, 43)
    train, val = nd.chapter_split(data)
    timings["data"] = time.time() - t
    print(f"data: {train.lengths.sum()} train / {val.lengths.sum()} validation steps ({timings['data']:.0f} s)", flush=True)

    # --- models and accuracy: every model on the same validation insertions and the same tip error;
    # ARX4-NDAS on the 26-feature copy of the same insertions (the six features, then the surfaces)
    t = time.time()
    all_models = nm.all_models()
    all_models["ARX4-NDAS"] = nm.arx4_ndas()
    train_s, val_s = nd.chapter_split(nd.surface_dataset(data))
    feats = {n: (train, val) for n in all_models}
    feats["ARX4-NDAS"] = (train_s, val_s)
    feats["MLP"] = (train, val)
    acc_names = [n for n in cfg["acc"] if n != "MLP" or cfg["mlp_iters"] > 0]
    fitted = {n: all_models[n].fit(feats[n][0], k_fit) for n in acc_names if n != "MLP"}
    mlp_res = None
    if "MLP" in acc_names:
        tm = time.time()
        all_models["MLP"], fitted["MLP"], mlp_res = nm.mlp_autompc(train, cfg["mlp_iters"], args.seed, k_fit)
        timings["MLP tuning"] = time.time() - tm
        print(f"MLP: {cfg['mlp_iters']} SMAC trials ({timings['MLP tuning']:.0f} s), {mlp_res.best_config}", flush=True)
    grids = {n: tip_error_grid(all_models[n], fitted[n], feats[n][1], cfg["max_h"], cfg["starts"]) for n in acc_names}
    timings["accuracy"] = time.time() - t - timings.get("MLP tuning", 0.0)
    print(f"accuracy ({timings['accuracy']:.0f} s)", flush=True)

    # --- cross-simulation (Table 3.1)
    t = time.time()
    cands, trials = cfg["cands"], cfg["trials"]
    x0s = train.x[:, 0]
    cs_rows = []
    cs_runs = {}    # (planning model, settings) -> (controller, result): the settings stage reuses them
    for plan_name, sim_name in cands:
        pm = all_models[plan_name]
        pp = fitted[plan_name] if plan_name in fitted else pm.fit(train, k_fit)
        kw = {"Q": (1.0, 1.0, 10.0, 0.0, 0.0, 0.0), "F": (20.0, 20.0, 0.0), "G": (20.0, 20.0, 0.0)} if plan_name == "ARX4-NA" else {}
        ctrl = needle_mpc(pm, max_steps=40, tail=SETTLE + 2, backend="osqp")
        res = cross_simulation(all_models[sim_name], train, ctrl, needle_params(pp, **kw), x0s, STEPS, k_cs, trials, crosssim_score)
        cs_runs[(plan_name, sim_name, cfg["settings"][0])] = (ctrl, res)
        d, v = np.asarray(res.metrics["depth"]), np.asarray(res.metrics["vertical"])
        cs_rows.append((plan_name, sim_name, mean_ci(d), mean_ci(v)))
        print(f"cross-sim {plan_name}: depth {np.mean(d):.2f} %, vertical {np.mean(v):.1f} µm", flush=True)
    timings["crosssim"] = time.time() - t

    # --- the ARX4-NDA-MPC's own settings by cross-simulation (§3.6 applied to its levers): where
    # replanning stops and a ceiling on the planned depth; the same trials (key) for each
    t = time.time()
    m4 = all_models["ARX4-NDA"]
    ctrl4 = next((c for (pn, _, _), (c, _) in cs_runs.items() if pn == "ARX4-NDA"), None) \
        or needle_mpc(m4, max_steps=40, tail=SETTLE + 2, backend="osqp")
    set_rows = []
    for sd, dmx in cfg["settings"]:
        hit = cs_runs.get(("ARX4-NDA", "ARX4-NDA", (sd, dmx)))
        res = hit[1] if hit else cross_simulation(m4, train, ctrl4, needle_params(fitted["ARX4-NDA"], stop_dist=sd, d_max=dmx),
                                                  x0s, STEPS, k_cs, trials, crosssim_score)
        d, v, pf = (np.asarray(res.metrics[k]) for k in ("depth", "vertical", "perforated"))
        set_rows.append(dict(stop_dist=sd, d_max=dmx, depth=mean_ci(d), vertical=mean_ci(v), perf=int(pf.sum())))
        print(f"settings stop_dist {sd:.0f}, d_max {dmx}: {int(pf.sum())} of {trials} simulated perforations, "
              f"depth {np.mean(d):.2f} %", flush=True)
    chosen = choose_settings(set_rows)
    thesis_set = set_rows[0]
    timings["settings"] = time.time() - t

    # --- "ex vivo" analogue (Table 3.2) on held-out synthetic corneas
    t = time.time()
    n_corneas, per = cfg["corneas"], cfg["per"]
    cor, s0, keys = held_out_insertions(k_vivo, n_corneas, per)
    rng = np.random.default_rng(args.seed)
    assign = np.concatenate([rng.permutation([True] * (per // 2) + [False] * (per - per // 2)) for _ in range(n_corneas)])
    take = lambda tree, mask: jax.tree_util.tree_map(lambda a: a[np.flatnonzero(mask)], tree)   # noqa: E731
    m4 = all_models["ARX4-NDA"]
    mpc = needle_mpc(m4, max_steps=40, tail=SETTLE + 2, backend="osqp")
    n_mpc = int(assign.sum())
    stack = lambda p, n: jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n,) + jnp.shape(a)), p)   # noqa: E731
    run_mpc = lambda r, resync=True: nd.insert_chunked(   # noqa: E731
        mpc, STEPS, take(cor, assign), take(s0, assign),
        stack(needle_params(fitted["ARX4-NDA"], stop_dist=r["stop_dist"], d_max=r["d_max"], resync=resync), n_mpc),
        keys[assign], chunk=None)
    ins_mpc = run_mpc(chosen)
    # the thesis's settings on the same insertions, when cross-simulation chose others
    ins_thesis = run_mpc(thesis_set) if chosen is not thesis_set else None
    # the chosen settings with the thesis's outlier rule alone (no re-sync after a wrong estimate)
    ins_norsync = run_mpc(chosen, resync=False)
    # the baseline through the data's compiled program (nd.CHUNK insertions a call)
    ins_line = nd.insert_chunked(nd.LINE_PLANNER, STEPS, take(cor, ~assign), take(s0, ~assign),
                                 stack(nd.line_params(noise=(0.0, 0.0, 0.0)), len(assign) - n_mpc), keys[~assign])
    vivo = {}
    runs = [("MPC", ins_mpc, assign), ("Baseline", ins_line, ~assign)]
    if ins_thesis is not None:
        runs.insert(1, ("MPC, thesis settings", ins_thesis, assign))
    runs.insert(len(runs) - 1, (NO_RESYNC, ins_norsync, assign))
    for name, ins, mask in runs:
        d, v, dp, perf = (np.asarray(a) for a in grade(ins))
        vivo[name] = dict(depth=d, vertical=v, perf=int(perf.sum()), depth_auto=dp, ins=ins,
                          perforations=perforation_report(ins, np.asarray(take(cor, mask).thickness)))
    from scipy import stats
    p_depth = stats.ttest_ind(vivo["MPC"]["depth"], vivo["Baseline"]["depth"]).pvalue
    p_vert = stats.ttest_ind(vivo["MPC"]["vertical"], vivo["Baseline"]["vertical"]).pvalue
    p_auto = stats.ttest_ind(vivo["MPC"]["depth_auto"], vivo["Baseline"]["depth_auto"]).pvalue
    timings["ex vivo"] = time.time() - t
    print(f"ex vivo: MPC depth {vivo['MPC']['depth'].mean():.2f} % vs {vivo['Baseline']['depth'].mean():.2f} %, p = {p_depth:.3g}", flush=True)

    # --- plan tracking (Fig. 3.8a)
    max_ph = 15
    track = {}
    ins = vivo["MPC"]["ins"]
    tr_mpc = []
    for i in range(n_mpc):
        plans = np.asarray(ins.info["plan_x"][i])[:, :, :2]
        tr_mpc.append(plan_tracking(plans, np.asarray(ins.true[i])[:, :2], np.asarray(ins.info["replanned"][i]), max_ph))
    track["MPC"] = np.nanmean(tr_mpc, 0)
    ins = vivo["Baseline"]["ins"]
    tr_line = []
    for i in range(ins.xs.shape[0]):
        xs = np.asarray(ins.xs[i])
        done = np.asarray(ins.done[i])
        goal = np.stack([xs[:-1, 3], xs[:-1, 4] + 57.5], 1)
        lam = np.linspace(0, 1, 40)[None, :, None]
        plans = xs[:-1, None, :2] * (1 - lam) + goal[:, None, :] * lam     # the line planner's plan at t
        valid = ~np.concatenate([[False], done[:-1]])
        tr_line.append(plan_tracking(plans, np.asarray(ins.true[i])[:, :2], valid, max_ph))
    track["Baseline"] = np.nanmean(tr_line, 0)

    # --- plots
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    pngs = {}
    fig, ax = plt.subplots(figsize=(6, 4))
    for n in acc_names:
        g = grids[n][0]
        ax.plot(np.arange(1, g.shape[1] + 1), np.nanmean(g, 0), label=n, lw=2 if n in ("rigid", "ARX4-NDA") else 1,
                ls="--" if n in ("ARX4-NDAS", "MLP") else "-")
    ax.set_xlabel("prediction horizon H (frames)"); ax.set_ylabel("needle-tip error (µm)"); ax.legend(fontsize=7)
    ax.set_title("synthetic plant: validation tip error (Fig. 3.5a/b analogue)", fontsize=9)
    fig.tight_layout(); pngs["accuracy"] = "needle_accuracy.png"; fig.savefig(os.path.join(outdir, pngs["accuracy"]), dpi=110); plt.close(fig)
    fig, axs = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    vmax = np.nanpercentile(np.concatenate([grids["rigid"][0].ravel(), grids["ARX4-NDA"][0].ravel()]), 95)
    for ax, n in zip(axs, ("rigid", "ARX4-NDA")):
        im = ax.imshow(grids[n][0], aspect="auto", origin="lower", vmin=0, vmax=vmax, cmap="viridis",
                       extent=(0.5, grids[n][0].shape[1] + 0.5, -0.5, grids[n][0].shape[0] - 0.5))
        ax.set_title(f"{n} (Fig. 3.5{'c' if n == 'rigid' else 'd'} analogue)"); ax.set_xlabel("horizon H"); ax.set_ylabel("start step")
    fig.colorbar(im, ax=axs, label="tip error (µm)")
    pngs["heatmap"] = "needle_heatmaps.png"; fig.savefig(os.path.join(outdir, pngs["heatmap"]), dpi=110); plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for n, c in track.items():
        ax.plot(np.arange(1, max_ph + 1), c, marker="o", label=n)
    ax.set_xlabel("planning horizon (frames)"); ax.set_ylabel("plan-tracking error (µm)"); ax.legend()
    ax.set_title("Fig. 3.8a analogue (synthetic)")
    fig.tight_layout(); pngs["tracking"] = "needle_plan_tracking.png"; fig.savefig(os.path.join(outdir, pngs["tracking"]), dpi=110); plt.close(fig)

    # --- report
    wall = time.time() - t_start
    both = ~np.isnan(grids["rigid"][0]) & ~np.isnan(grids["ARX4-NDA"][0])
    frac = float(np.mean(grids["ARX4-NDA"][0][both] < grids["rigid"][0][both]))
    H = [1, 5, 10, 15, 20]
    hashseed = os.environ.get("PYTHONHASHSEED")
    cmd = (f"PYTHONHASHSEED={hashseed} " if hashseed is not None else "") + "python benchmarks/needle.py" \
        + {"full": "", "quick": " --quick", "smoke": " --smoke"}[mode] + (f" --seed {args.seed}" if args.seed else "")
    L = lines
    L += ["# Needle insertion (thesis ch. 3) on the SYNTHETIC DALK plant", "",
          "**Synthetic.** Every number below comes from `jmpc.benchmarks.needle`, a hand-written stand-in",
          "(equations and parameters in `docs/needle.md`), not from corneas. The thesis's numbers are beside",
          "ours for the *shape* of the findings only.", "",
          f"- command: `{cmd}` ({mode} mode)" + (" — **smoke run: toy sizes, the numbers mean nothing**" if mode == "smoke" else ""),
          f"- seed: {args.seed} (keys: data, fit, cross-simulation, ex-vivo corneas = `split(key({args.seed}), 4)`; ex-vivo assignment: `numpy.random.default_rng({args.seed})`)",
          f"- machine: {mach}",
          f"- wall time: {wall:.0f} s (" + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()) + "), compile time included",
          f"- data: 43 line-planner insertions, {train.num_trajectories} train ({int(train.lengths.sum())} steps) / "
          f"{val.num_trajectories} validation ({int(val.lengths.sum())} steps); thesis: 771 / 545 steps", ""]
    L += ["## Model accuracy (Fig. 3.5a/b analogue)", "",
          "Mean needle-tip error (µm) on the validation insertions, open loop from every start step under the",
          "recorded controls, against the *perceived* positions (12 µm RMS noise and outliers included).", "",
          "| model | " + " | ".join(f"H={h}" for h in H) + " |", "|---|" + "---|" * len(H)]
    for n in acc_names:
        g = np.nanmean(grids[n][0], 0)
        L.append(f"| {n} | " + " | ".join(f"{g[h - 1]:.1f}" for h in H) + " |")
    L += ["", f"ARX4-NDA is more accurate than rigid in {100 * frac:.0f} % of the (start step, horizon) cells "
          "(thesis: > 90 %).", "",
          "- ARX4-NDAS: `jmpc.needle.arx4_ndas()`, ARX of order 4 on the six features plus 2 × 10 perceived "
          "surface points (`nd.observe_surfaces`: anterior and posterior y at the initial perceived apex x + "
          f"{nd.SURFACE_OFFSETS[0]:.0f}..{nd.SURFACE_OFFSETS[-1]:.0f} µm every {np.diff(nd.SURFACE_OFFSETS)[0]:.0f} µm, "
          "5 µm segmentation noise), 4 × 26 + 4 × 3 + 1 = 117 regressors per output (ARX4-NDA: 37); "
          "it predicts all 26 and is graded on the same tip dims of the same validation insertions."]
    if mlp_res is not None:
        L += [f"- MLP: `jmpc.needle.mlp_autompc` — `jmpc.tune.tune_model(\"mlp\", train, ...)`, {cfg['mlp_iters']} SMAC "
              "trials on the 1 s (2-frame) open-loop RMSE over a 70/15/15 split of the 24 training insertions, "
              "the incumbent refitted on all 24 (30 epochs, the tuner's fixed budget); Markov: latest features "
              f"and control only. Incumbent: `{ {k.split(':', 1)[-1]: v for k, v in mlp_res.best_config.items() if k != 'model'} }`."]
    else:
        L += ["- MLP: **skipped in smoke mode** (its SMAC tuning costs ~25 s a trial); `--quick` and the full run tune it."]
    L += ["", f"![accuracy]({pngs['accuracy']})", "", f"![heatmaps]({pngs['heatmap']})", ""]
    L += [f"## Cross-simulation controller selection (Table 3.1 analogue, {trials} trials each)", "",
          "Each trial: a simulation model fitted on a bootstrap resample of the 24 training insertions,",
          "an initial configuration drawn from their first states, the MPC (planning model fitted on the",
          f"full training set) run for {STEPS} frames; graded {SETTLE} frames after it stops. ± = 95 % CI.", "",
          "| controller | simulation model | depth error (%) μ | σ | vertical error (µm) μ | σ | thesis depth μ | thesis vertical μ |",
          "|---|---|---|---|---|---|---|---|"]
    thesis31 = {"ARX3-NDA": ("6.9 ± 1.0", "41.3 ± 8.4"), "ARX4-NDA": ("6.1 ± 0.9", "40.4 ± 8.1"), "ARX5-NDA": ("7.1 ± 1.2", "65.9 ± 12.8"),
                "ARX4-DA-RN": ("41.5 ± 5.0", "1137.2 ± 90.1"), "ARX4-ND-RA": ("7.7 ± 1.0", "50.6 ± 8.3"), "ARX4-NA": ("7.2 ± 0.9", "36.3 ± 5.3")}
    for plan_name, sim_name, dci, vci in cs_rows:
        dm, ds_ = fmt(*dci, digits=2)
        vm, vs = fmt(*vci)
        L.append(f"| {plan_name}-MPC | {sim_name} | {dm} | {ds_} | {vm} | {vs} | {thesis31[plan_name][0]} | {thesis31[plan_name][1]} |")
    L += ["", "ARX4-NA drops the depth costs (its model does not predict depth)." if any(c[0] == "ARX4-NA" for c in cs_rows) else "", ""]
    fmt_set = lambda r: f"stop_dist {r['stop_dist']:.0f} µm, " + ("no depth ceiling" if not np.isfinite(r["d_max"])   # noqa: E731
                                                                 else f"d_max {r['d_max']:.2f}")
    L += [f"## The MPC's settings by cross-simulation ({trials} trials each)", "",
          "The same cross-simulation (ARX4-NDA plans, ARX4-NDA simulates, the same trials) chooses the ARX4-NDA-MPC's "
          "own levers: `stop_dist`, where replanning stops, and `d_max`, a ceiling on every planned depth ratio "
          "(a hard state bound of the QP, `needle_params(d_max=...)`; the thesis's eq. 3.3 has none). A trial "
          "perforates when its simulated depth ratio reaches 1 by the graded frame. The choice "
          "(`choose_settings`): fewest simulated perforations, then the lowest mean depth error. It is made on "
          "the training insertions only; the \"ex vivo\" corneas below grade it.", "",
          "| settings | simulated perforations | depth error (%) μ | σ | vertical error (µm) μ | σ | |",
          "|---|---|---|---|---|---|---|"]
    for r in set_rows:
        dm, ds_ = fmt(*r["depth"], digits=2)
        vm, vs = fmt(*r["vertical"])
        tag = "**chosen**" if r is chosen else ("the thesis's" if r is thesis_set else "")
        L.append(f"| {fmt_set(r)} | {r['perf']} of {trials} | {dm} | {ds_} | {vm} | {vs} | {tag} |")
    L += ["", f"The \"ex vivo\" MPC below runs the chosen settings ({fmt_set(chosen)})"
          + ("; the row \"MPC, thesis settings\" runs eq. 3.3 as the thesis does, on the same insertions." if ins_thesis is not None
             else ", which are the thesis's."), ""]
    L += [f"## \"Ex vivo\" analogue (Table 3.2): {n_corneas} held-out synthetic corneas × {per} insertions, half MPC half baseline", "",
          "Graded on the plant's *true* final state (depth and vertical error); \"auto\" = graded from perception.", "",
          "| controller | n | perforations | depth error (%) μ | σ | depth (auto, %) μ | vertical error (µm) μ | σ |", "|---|---|---|---|---|---|---|---|"]
    for name in vivo:
        r = vivo[name]
        dm, ds_ = fmt(*mean_ci(r["depth"]), digits=2)
        am, _ = fmt(*mean_ci(r["depth_auto"]), digits=2)
        vm, vs = fmt(*mean_ci(r["vertical"]))
        L.append(f"| {name} | {len(r['depth'])} | {r['perf']} | {dm} | {ds_} | {am} | {vm} | {vs} |")
    L += [f"| p-value, MPC vs baseline (two-sample t-test, scipy.stats.ttest_ind) | | | {p_depth:.3g} | | {p_auto:.3g} | {p_vert:.3g} | |", "",
          "Thesis (Table 3.2, 22 MPC / 24 baseline on 6 corneas): perforations 0 / 2; depth 3.96 ± 1.48 % vs "
          "7.80 ± 3.37 % (p = 0.039); vertical 43.29 ± 15.78 µm vs 75.71 ± 33.90 µm (p = 0.082).", ""]
    rows = vivo["MPC"]["perforations"]
    if rows:
        L += ["### The MPC's perforations", "",
              "Each perforated insertion of the MPC row (`perforation_report`): replanning stops within "
              f"`stop_dist` ({chosen['stop_dist'] / 1000:.2f} mm) of the apex and the rest of the last plan runs open loop.", "",
              "| insertion | thickness (µm) | replanning stopped at frame | true depth there | perforated at frame "
              "| frames after the stop at u_y = -60 (the bound) | frame-0 depth perception error | frames rejected as outliers "
              "before it | final depth error (%) |",
              "|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            L.append(f"| {r['insertion']} | {r['thickness']:.0f} | {r['replan_stop']} | {r['depth_at_stop']:.2f} | "
                     f"{r['perforated_at']} | {r['bound_after_stop']} | {r['frame0_depth_error']:.2f} | "
                     f"{r['rejected']} | {r['final_depth_error']:.1f} |")
        late = [r for r in rows if r["perforated_at"] >= r["replan_stop"]]
        L += ["", f"{len(late)} of {len(rows)} perforated after replanning had stopped, i.e. while the last plan "
              "ran open loop" + (f"; {len(rows) - len(late)} while still replanning" if len(late) < len(rows) else "")
              + ". Where the true depth at the stop is far below the goal of 0.9, that plan must "
              "make the whole descent in a few frames, at the vertical-control bound; the needle's deflection "
              "lag carries it past the plan. `stop_dist` and the depth ceiling were chosen by cross-simulation "
              "above; `t_lag` (0) is left as it is.", ""]
    lock = vivo[NO_RESYNC]["perforations"]
    L += ["### The thesis's outlier rule alone", ""]
    L += [f"The row *{NO_RESYNC}* runs the chosen settings with `needle_params(resync=False)`: a measurement "
          "far from the rigid prediction is always rejected. A perception outlier on the first frame has no earlier "
          "frame to be rejected against, so the estimate starts at the outlier and every later, correct, frame "
          "disagrees with its rigid path: the estimate is locked out for the whole insertion. jmpc's MPC (the other "
          "rows) also accepts a measurement that agrees with the previous raw one (`jmpc.needle.mpc`, step 1). "
          f"That row's {len(lock)} perforation(s): "
          + (", ".join(f"insertion {r['insertion']} ({r['rejected']} of its {r['perforated_at']} frames before "
                       f"the perforation rejected, frame-0 depth error {r['frame0_depth_error']:.2f})" for r in lock)
             if lock else "none") + ".", ""]
    L += ["## Plan-tracking error (Fig. 3.8a analogue)", "",
          "Distance from the true tip at t + h to the path planned at t (MPC: its predicted tip path; baseline:",
          "the straight line to the goal), averaged over insertions and plan times.", "",
          "| h | " + " | ".join(str(h) for h in (1, 2, 5, 10, 15)) + " |", "|---|" + "---|" * 5]
    for n, c in track.items():
        L.append(f"| {n} | " + " | ".join(f"{c[h - 1]:.1f}" for h in (1, 2, 5, 10, 15)) + " |")
    L += ["", f"![plan tracking]({pngs['tracking']})", ""]
    # findings: at how many of the horizons 1..max_h ARX4-NDA's mean tip error is below each model's
    curve = {n: np.nanmean(grids[n][0], 0) for n in acc_names}
    wins = {n: int(np.sum(curve["ARX4-NDA"] < curve[n])) for n in ("rigid", "MLP", "ARX4-NDAS") if n in curve}
    nh = cfg["max_h"]
    vs = [n for n in ("rigid", "MLP") if n in wins]
    acc_ok = all(wins[n] > nh / 2 for n in vs)
    dep_ok = vivo["MPC"]["depth"].mean() < vivo["Baseline"]["depth"].mean() and p_depth < 0.05
    perf_ok = vivo["MPC"]["perf"] < vivo["Baseline"]["perf"]
    L += ["## The chapter's findings on this plant", "",
          f"- ARX4-NDA more accurate than {' and '.join(vs)} at most horizons: **{'holds' if acc_ok else 'does not hold'}** "
          f"(lower mean tip error at " + ", ".join(f"{wins[n]} of {nh} horizons vs {n}" for n in vs) + ")"
          + ("; MLP not compared: skipped in smoke mode." if "MLP" not in wins else "."),
          *([f"- ARX4-NDAS (surface points) less accurate than ARX4-NDA (the thesis: overfitting): "
             f"**{'holds' if wins['ARX4-NDAS'] > nh / 2 else 'does not hold'}** (ARX4-NDA lower at {wins['ARX4-NDAS']} of {nh} horizons)."]
            if "ARX4-NDAS" in wins else []),
          f"- MPC final depth error smaller than the baseline's with p < 0.05: **{'holds' if dep_ok else 'does not hold'}** "
          f"({vivo['MPC']['depth'].mean():.2f} % vs {vivo['Baseline']['depth'].mean():.2f} %, p = {p_depth:.3g}).",
          f"- Fewer perforations than the baseline: **{'holds' if perf_ok else 'does not hold'}** "
          + ("(as few as the baseline's) " if vivo["MPC"]["perf"] == vivo["Baseline"]["perf"] else "")
          + f"({vivo['MPC']['perf']} vs {vivo['Baseline']['perf']}"
          + (f"; with the thesis's settings {vivo['MPC, thesis settings']['perf']}" if "MPC, thesis settings" in vivo else "")
          + f"; with the thesis's outlier rule alone {vivo[NO_RESYNC]['perf']}).", ""]
    with open(args.out, "w") as f:
        f.write("\n".join(L))
    print(f"wrote {args.out} ({wall:.0f} s)")


if __name__ == "__main__":
    main()
