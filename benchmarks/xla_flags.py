"""Which XLA flag set compiles the W1 programs fastest without slowing them down (GPU or CPU).

Runs ``benchmarks/fit_speed.py`` (the 40-member surrogate fit: AOT compile seconds and run
seconds) once per flag set, each in a fresh process with ``XLA_FLAGS`` set, and prints a table.
With ``--w1`` it then runs ``perf.py --only w1`` (cold, no compilation cache) under the default
flags and under the flag set with the least compile time whose run time stays within
``--max-slowdown`` of the default's.

Usage::

    python benchmarks/xla_flags.py --json [--w1] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))

FLAG_SETS = {
    "default": "",
    "parallel16": "--xla_gpu_force_compilation_parallelism=16",
    "no_triton_gemm": "--xla_gpu_enable_triton_gemm=false",
    "no_command_buffer": "--xla_gpu_enable_command_buffer=",
    "cheap_llvm": "--xla_llvm_disable_expensive_passes=true",
    "autotune0_no_triton": "--xla_gpu_autotune_level=0 --xla_gpu_enable_triton_gemm=false",
}


def run(cmd, flags, timeout):
    env = dict(os.environ)
    base = env.get("XLA_FLAGS", "")
    env["XLA_FLAGS"] = f"{base} {flags}".strip()
    env["JMPC_XLA_DEFAULTS"] = "0"          # exactly the flags named here, not jmpc's defaults
    try:
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, "timeout"
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        return None, (p.stderr.strip().splitlines() or ["no output"])[-1][:200]
    return json.loads(lines[-1]), ""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default=",".join(FLAG_SETS), help="comma list of flag-set names")
    ap.add_argument("--w1", action="store_true", help="then run W1 cold under default and the best set")
    ap.add_argument("--fit-args", default="", help="extra fit_speed.py arguments, e.g. '--members 4'")
    ap.add_argument("--max-slowdown", type=float, default=1.2)
    ap.add_argument("--out", default="", help="directory for the JSON results")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = {}
    for name in args.sets.split(","):
        res, err = run([sys.executable, os.path.join(HERE, "fit_speed.py"), "--unroll", "1", "--repeats", "2",
                        "--json", *args.fit_args.split()], FLAG_SETS[name], 240)
        if res is None:
            rows[name] = {"error": err}
            print(f"{name:22s} failed: {err}", flush=True)
            continue
        r = res["rows"][0]
        rows[name] = {"compile_seconds": r["compile_seconds"], "run_seconds": r["run_seconds"],
                      "device": res["device"]}
        print(f"{name:22s} compile {r['compile_seconds']:6.2f} s  run {r['run_seconds']:6.3f} s", flush=True)
    out = {"fit": rows, "flag_sets": FLAG_SETS}
    ok = {k: v for k, v in rows.items() if "error" not in v}
    if args.w1 and "default" in ok:
        limit = args.max_slowdown * ok["default"]["run_seconds"]
        best = min((k for k in ok if ok[k]["run_seconds"] <= limit), key=lambda k: ok[k]["compile_seconds"])
        out["w1"] = {}
        for name in dict.fromkeys(["default", best]):
            cmd = [sys.executable, os.path.join(HERE, "perf.py"), "--only", "w1", "--no-peers", "--json"]
            res, err = run(cmd, FLAG_SETS[name], 300)
            if res is None:
                out["w1"][name] = {"error": err}
                print(f"W1 {name}: failed: {err}", flush=True)
                continue
            out["w1"][name] = {"w1_seconds": res["w1_seconds"], "w1_phases": res["w1_phases"],
                               "device": res["machine"]["device"]}
            print(f"W1 {name}: {res['w1_seconds']:.1f} s; " + ", ".join(
                f"{k} {v:.1f}" for k, v in res["w1_phases"].items()), flush=True)
    if args.out:
        with open(os.path.join(args.out, "xla_flags.json"), "w") as fh:
            json.dump(out, fh, indent=1)
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
