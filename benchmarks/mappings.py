"""Memory mappings that compiled programs hold (Linux; ``jmpc._memo``).

Fits an unpadded sparse GP for ``PROGRAMS_KEPT + 10`` inducing counts (one compiled fit each) and
counts ``/proc/self/maps`` after every fit, in three variants:

- ``fit``: the GP fit alone, the bounded memo as it is;
- ``fit_unbounded``: the same with every model and its params held, so every program stays alive
  (what the unbounded ``lru_cache`` did);
- ``fit_rmse``: the fit plus ``rollout_rmse`` of each model, with the fit memo emptied after every
  structure, then the same with ``jax.clear_caches()`` as well (``fit_rmse_cleared``).

Usage::

    python benchmarks/mappings.py --json docs/results/mappings.json
"""
from __future__ import annotations

import argparse
import gc
import importlib
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import jax  # noqa: E402

from jmpc import benchmarks  # noqa: E402
from jmpc._memo import PROGRAMS_KEPT, mappings  # noqa: E402
from jmpc.sysid import gp, rollout_rmse  # noqa: E402

GP = importlib.import_module("jmpc.sysid.gp")


def run(variant: str, data, counts) -> list[int]:
    GP._build.cache_clear()
    GP._fit_with.cache_clear()
    jax.clear_caches()
    gc.collect()
    held, out = [], []
    for k in counts:
        model = gp(inducingcount=k, steps=5, batch_size=32)
        params = jax.block_until_ready(model.fit(data, jax.random.key(1)))
        if variant == "fit_unbounded":
            held.append((model, params))
        if variant.startswith("fit_rmse"):
            float(rollout_rmse(model, params, data, 10))
            del model, params
            GP._build.cache_clear()
            GP._fit_with.cache_clear()
            if variant == "fit_rmse_cleared":
                jax.clear_caches()
        gc.collect()
        out.append(mappings()[0])
    return out


def per_step(xs) -> float:
    return (xs[-1] - xs[0]) / (len(xs) - 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default="")
    args = ap.parse_args()
    if mappings() is None:
        sys.exit("mappings: needs /proc/self/maps and /proc/sys/vm/max_map_count (Linux)")
    data = benchmarks.get("pendulum").generate(jax.random.key(0), 20, 50)
    counts = list(range(8, 8 + PROGRAMS_KEPT + 10))
    res = {"command": "python " + " ".join(sys.argv), "programs_kept": PROGRAMS_KEPT,
           "cap": mappings()[1], "counts": counts}
    for v in ("fit", "fit_unbounded", "fit_rmse", "fit_rmse_cleared"):
        m = run(v, data, counts)
        res[v] = {"mappings": m, "per_structure_while_kept": per_step(m[:PROGRAMS_KEPT]),
                  "per_structure_after": per_step(m[PROGRAMS_KEPT:])}
        print(f"{v:17s} mappings per new structure: {res[v]['per_structure_while_kept']:7.1f} while the memo fills, "
              f"{res[v]['per_structure_after']:7.1f} after (last {m[-1]})", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
