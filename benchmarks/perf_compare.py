"""W1/W3/W4 of ``benchmarks/perf.py`` on this tree and on an earlier commit, in one run on one machine.

The earlier commit is checked out as a temporary git worktree of this repository (its own
``benchmarks/perf.py``, same virtual environment); the two trees run alternately, ``--rounds``
times each, so both see the same drift of a shared machine. Ratios are this tree / the base,
per figure the median over rounds (<= 1.05: not slower). Writes JSON and a Markdown table.

Usage::

    python benchmarks/perf_compare.py --base 1707f2d --rounds 2 --out docs/results/perf_compare
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
FIGURES = ("w1_seconds", "w1_eval_seconds", "w3_p50_ms", "w3_p99_ms", "w4_compile_seconds", "w4_recompiles")


def run_perf(tree: str, only: str, quick: bool, out: str) -> dict:
    env = dict(os.environ, PYTHONPATH=tree, PYTHONHASHSEED="0")
    env.pop("XLA_FLAGS", None)
    cmd = [sys.executable, os.path.join(tree, "benchmarks", "perf.py"), "--only", only, "--no-peers", "--out", out]
    if quick:
        cmd.append("--quick")
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"perf.py failed in {tree}:\n{r.stderr[-3000:]}")
    res = json.load(open(out))
    res["wall_seconds"] = time.perf_counter() - t0
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the earlier commit (e.g. the one before a change)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--only", default="w1,w3,w4")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "results", "perf_compare"))
    args = ap.parse_args(argv)

    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--", "jmpc", "benchmarks"], cwd=ROOT,
                                capture_output=True, text=True).stdout.strip())
    tmp = tempfile.mkdtemp(prefix="jmpc-base-")
    base_tree = os.path.join(tmp, "tree")
    subprocess.run(["git", "worktree", "add", "--detach", base_tree, args.base], cwd=ROOT, check=True,
                   capture_output=True)
    runs = {"base": [], "head": []}
    try:
        for i in range(args.rounds):
            for name, tree in (("base", base_tree), ("head", ROOT)):
                res = run_perf(tree, args.only, args.quick, os.path.join(tmp, f"{name}{i}.json"))
                runs[name].append(res)
                print(f"round {i} {name}: " + ", ".join(f"{k} {res[k]:.4g}" for k in FIGURES if k in res), flush=True)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", base_tree], cwd=ROOT, capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)
    med = {n: {k: statistics.median(r[k] for r in rs) for k in FIGURES if all(k in r for r in rs)}
           for n, rs in runs.items()}
    ratios = {k: (med["head"][k] / med["base"][k] if med["base"].get(k) else None) for k in med["head"]}
    summary = {"base": args.base, "head": head + ("+uncommitted" if dirty else ""), "rounds": args.rounds,
               "quick": args.quick, "machine": runs["head"][0].get("machine"), "median": med, "ratio_head_over_base": ratios,
               "runs": runs}
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out + ".json", "w") as fh:
        json.dump(summary, fh, indent=1)
    lines = [f"# perf.py {args.only.upper()}: {summary['head']} vs {args.base}", "",
             f"Command: `python benchmarks/perf_compare.py --base {args.base} --rounds {args.rounds}"
             f"{' --quick' if args.quick else ''}` (alternating trees, median over rounds).",
             f"Machine: {summary['machine'] or platform.platform()}.", "",
             "| figure | base | this tree | ratio |", "|---|---|---|---|"]
    for k in med["head"]:
        r = ratios[k]
        lines.append(f"| {k} | {med['base'][k]:.4g} | {med['head'][k]:.4g} | {'' if r is None else f'{r:.3f}'} |")
    with open(args.out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
