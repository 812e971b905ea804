"""``jmpc tune``: tune a data-driven MPC with SMAC (thesis Alg. 4.1 / 6.1) and save it in ``--out``."""
from __future__ import annotations

import json
import os


def add_parser(sub):
    p = sub.add_parser("tune", help="tune model + objective + optimizer with SMAC3")
    src = p.add_mutually_exclusive_group(required=False)
    src.add_argument("--benchmark", help="benchmark name (its data, task and true plant)")
    src.add_argument("--data", help="dataset file (.npz or .csv); needs --task")
    p.add_argument("--task", action="append", default=[], help="task JSON file (repeat for multi-task)")
    p.add_argument("--trajectories", type=int, default=500, help="benchmark trajectories to generate")
    p.add_argument("--length", type=int, default=200, help="benchmark trajectory length")
    p.add_argument("--model", default="auto", help="model class, comma list, or auto")
    p.add_argument("--objective", default="auto", help="objective class, comma list, or auto")
    p.add_argument("--optimizer", default="auto", help="optimizer class, comma list, or auto")
    p.add_argument("--surrogate", default="mlp", help="surrogate model class (its default config)")
    p.add_argument("--mode", default="end-to-end", choices=["end-to-end", "sysid", "decoupled"])
    p.add_argument("--iters", type=int, required=False, help="total number of trials")
    p.add_argument("--ensemble", type=int, default=1, help="surrogate ensemble size M (bootstrap)")
    p.add_argument("--aggregate", default="median", help="median | mean | worst | pXX | cvarXX (mean of the worst XX %%) over every lane, or WITHIN/ACROSS, e.g. median/worst (per task, then over tasks)")
    p.add_argument("--holdout", type=float, default=0.5, help="fraction of trajectories for the surrogate")
    p.add_argument("--batch", type=int, default=1, help="configurations per SMAC round")
    p.add_argument("--batch-pool", type=int, default=3,
                   help="with --batch B: keep a diverse B of POOL*B candidates per round (1 = SMAC's own asks)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address to join")
    p.add_argument("--dask", action="store_true", help="run workers on a Dask LocalCluster")
    p.add_argument("--inprocess", action="store_true", help="no worker processes (no isolation)")
    p.add_argument("--trial-timeout", type=float, default=None, help="seconds per configuration")
    p.add_argument("--walltime", type=float, default=None, metavar="SECONDS",
                   help="start no new trial after SECONDS of this call: the run ends with the trials it has "
                        "(saved controller included) and --resume continues it (e.g. within a bounded job)")
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE", help="fix a hyperparameter")
    p.add_argument("--kstep", type=int, default=1, help="SysID validation horizon")
    p.add_argument("--true-scores", default="incumbent", choices=["incumbent", "all"],
                   help="with a benchmark's true plant: score each new incumbent on it (default) or every trial")
    p.add_argument("--refine", type=int, default=0, metavar="EVERY",
                   help="after every EVERY trials, refine the incumbent's quadratic weights by gradient "
                        "descent on the surrogate and score the result as a trial (0 = off)")
    p.add_argument("--refine-steps", type=int, default=5, help="Adam steps of each refinement")
    p.add_argument("--no-portfolio", action="store_true",
                   help="start from SMAC's Sobol design even when classes are free (default: a portfolio of "
                        "robust model/optimizer pairs weighted from the task and the data)")
    p.add_argument("--no-pad", action="store_true",
                   help="with the model class free, compile every model size separately (default: sizes are "
                        "padded to moderate maxima, one program per class pair; see jmpc.tune._portfolio.AUTO_MAXIMA)")
    p.add_argument("--focus", type=float, default=None, metavar="FRACTION",
                   help="fraction of the trials spent last on the incumbent's structure (its classes and discrete "
                        "settings fixed; default 0.8 when model and optimizer are both free, else 0; 0 = off)")
    p.add_argument("--padded-focus", action="store_true",
                   help="run the focus phase in the first phase's padded program (default: each trial at its own "
                        "sizes, model, objective and solver: one more compile, cheaper trials)")
    p.add_argument("--plausible", type=float, nargs=2, default=None, metavar=("LOW", "HIGH"))
    p.add_argument("--no-tie-break", action="store_true", help="report J alone (no shaped secondary score)")
    p.add_argument("--import", dest="imports", action="append", default=[], help="module registering components")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--json", action="store_true", help="print one JSON line at the end")
    p.set_defaults(func=run)


def _names(v):
    return None if v in (None, "auto") else [s for s in v.split(",") if s]


def _value(s):
    for cast in (int, float):
        try:
            return cast(s)
        except ValueError:
            pass
    return s   # categorical choices are strings ("true"/"false", "yes"/"no"): no bool cast


def _meta_path(out):
    return os.path.join(out, "run.json")


def fixed_hash_seed(argv=None) -> None:
    """Re-run this command with ``PYTHONHASHSEED=0`` unless it is set.

    SMAC 2.4's model-based asks depend on Python's string-hash seed (measured: the first
    model-based ask differs between PYTHONHASHSEED=0 and 1), so the same ``--seed`` gives the
    same run, and ``--resume`` replays the same asks, only with a fixed hash seed.
    ``JMPC_NO_REEXEC=1`` turns this off (for calling :func:`jmpc.cli.main` in-process).
    """
    import sys

    if os.environ.get("PYTHONHASHSEED") is None and not os.environ.get("JMPC_NO_REEXEC"):
        env = dict(os.environ, PYTHONHASHSEED="0")
        os.execve(sys.executable, [sys.executable, "-m", "jmpc", *(sys.argv[1:] if argv is None else argv)], env)


def run(args):
    from jmpc.errors import JmpcError
    from jmpc.io import atomic_open

    fixed_hash_seed()

    if args.resume:
        path = _meta_path(args.out)
        if not os.path.exists(path):
            raise JmpcError(f"nothing to resume in {args.out} (run.json not found)")
        with open(path) as fh:
            saved = json.load(fh)
        extend = args.iters                  # --iters on --resume: the run's new total budget
        for k, v in saved.items():           # the original run's settings win
            if k not in ("resume", "json", "out", "workers", "scheduler", "dask", "inprocess", "walltime"):
                setattr(args, k, v)
        if extend is not None and extend != saved.get("iters"):
            args.iters = extend
            with atomic_open(path) as fh:
                json.dump({**saved, "iters": extend}, fh, indent=1)
    if args.iters is None:
        raise JmpcError("--iters is required")
    if not args.benchmark and not args.data:
        raise JmpcError("give --benchmark NAME or --data FILE --task TASK.json")
    from jmpc.cli import import_modules

    import_modules(args.imports)   # first: a user's module may register the benchmark itself
    if args.benchmark:      # then the benchmark's own components (its workers import them too)
        from jmpc import benchmarks as _bms
        bm = _bms.get(args.benchmark)
        import_modules(bm.imports)
        args.imports = list(dict.fromkeys([*args.imports, *bm.imports]))
        if args.objective in (None, "auto") and bm.objectives:
            args.objective = ",".join(bm.objectives)

    import jax

    from jmpc import benchmarks
    from jmpc.data import load_dataset
    from jmpc.tasks import load_task
    from jmpc.tune import AutoMPC, Execution, Refinement, Scoring, SearchSpace

    plant = None
    if args.benchmark:
        bm = benchmarks.get(args.benchmark)
        system = bm.system
        tasks = [load_task(t) for t in args.task] if args.task else list(bm.tasks)
        data = bm.generate(jax.random.key(args.seed + 1000), args.trajectories, args.length)
        plant = bm.plant
    else:
        if not args.task:
            raise JmpcError("--data needs at least one --task TASK.json")
        tasks = [load_task(t) for t in args.task]
        system = tasks[0].system
        data = load_dataset(args.data, system)
    fixed = {}
    for f in args.fix:
        if "=" not in f:
            raise JmpcError(f"--fix expects NAME=VALUE, got {f!r}")
        k, v = f.split("=", 1)
        fixed[k] = _value(v)
    backend = "inprocess" if args.inprocess else ("dask" if (args.dask or args.scheduler) else "process")
    workers = args.workers if args.workers is not None else (2 if backend == "dask" else 1)
    os.makedirs(args.out, exist_ok=True)
    if not args.resume:
        keep = {k: v for k, v in vars(args).items() if k != "func"}
        with atomic_open(_meta_path(args.out)) as fh:
            json.dump(keep, fh, indent=1)
    space = SearchSpace(_names(args.model), _names(args.objective), _names(args.optimizer), fixed=fixed,
                        portfolio=False if getattr(args, "no_portfolio", False) else None,
                        pad=False if getattr(args, "no_pad", False) else None, focus=getattr(args, "focus", None),
                        unpad_focus=not getattr(args, "padded_focus", False))
    scoring = Scoring(args.surrogate, ensemble=args.ensemble, aggregate=args.aggregate, holdout=args.holdout,
                      plausible=tuple(args.plausible) if args.plausible else None, tie_break=not args.no_tie_break,
                      kstep=args.kstep, true_scores=getattr(args, "true_scores", "incumbent"))
    execution = Execution(backend, workers, args.scheduler, args.trial_timeout, batch=args.batch,
                          imports=tuple(args.imports), progress=not args.json,
                          batch_pool=getattr(args, "batch_pool", 3), walltime=getattr(args, "walltime", None))
    tuner = AutoMPC(system, tasks, data, mode=args.mode, space=space, scoring=scoring, execution=execution,
                    plant=plant, seed=args.seed, out=args.out,
                    refine=Refinement(getattr(args, "refine", 0), getattr(args, "refine_steps", 5)))
    from jmpc.tune._loop import HISTORY, read_history

    before = len(read_history(os.path.join(args.out, HISTORY))) if args.resume else 0
    res = tuner.tune(args.iters, resume=args.resume)
    new = max(0, res.iterations - before)
    # programs_compiled: XLA programs compiled over the whole run, all workers (each trial record
    # counts those its evaluation compiled); programs_loaded: those a worker loaded from the
    # persistent compilation cache instead (a replacement worker, a second run); true_programs_compiled:
    # the true plant's own scorers (--true-scores incumbent), a diagnostic outside the tuning's
    # programs; trials_per_second: trials evaluated by this call / its wall time
    out = {"best_config": res.best_config, "surrogate_score": res.surrogate_score, "true_score": res.true_score,
           "iterations": res.iterations, "seconds": round(res.seconds, 3),
           "programs_compiled": int(sum(r.get("compiles", 0) for r in res.history)),
           "programs_loaded": int(sum(r.get("loaded", 0) for r in res.history)),
           "true_programs_compiled": int(sum(r.get("true_compiles", 0) for r in res.history)),
           "trials_per_second": round(new / res.seconds, 4) if res.seconds > 0 else None,
           "stopped_by_walltime": bool(res.stopped)}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"best surrogate score {res.surrogate_score}  true score {res.true_score}  "
              f"({res.iterations} trials, {res.seconds:.1f} s, {out['programs_compiled']} programs compiled)")
        print(f"saved in {args.out}: history.csv, incumbent.json, controller/, tuning_curve.png, trajectory.png")
        if res.stopped:
            print(f"the walltime ended this call after {res.iterations} of {args.iters} trials; "
                  f"`jmpc tune --out {args.out} --resume` continues it")
    return 0
