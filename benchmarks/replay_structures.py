"""Replay a tuning run's successful configurations in one process and count the XLA programs.

Separates the compiles a tuning run needs (one per static structure: class triple and the static
hyperparameters left) from those a worker restart adds (a trial stopped at ``--trial-timeout``
kills its worker; the new one compiles every structure again). The replay runs in-process on
small pendulum data (30 trajectories x 200 steps) with a 1 x 16 MLP surrogate: the structures, not
the scores, are the point.

    PYTHONHASHSEED=0 python benchmarks/replay_structures.py docs/results/tuning_s9/auto_pendulum_seed0.jsonl --first 91

(docs/results/tuning.md, session 9: 89 configurations, 30 programs.)
"""
from __future__ import annotations

import argparse
import json

import jax

from jmpc import benchmarks
from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("history", help="a history.jsonl of a pendulum --auto run")
    ap.add_argument("--first", type=int, default=None, help="replay the first N trials only")
    args = ap.parse_args()
    rows = [json.loads(line) for line in open(args.history)]
    bm = benchmarks.get("pendulum")
    data = bm.generate(jax.random.key(0), 30, 200)
    init = [r["config"] for r in rows[:args.first] if r["status"] == "success"]
    res = AutoMPC(bm.system, bm.task, data, space=SearchSpace(fixed={"mlp:controlaffine": "yes"}, initial=init),
                  scoring=Scoring("mlp", {"numhiddenlayers": 1, "hiddensize1": 16, "activation": "tanh",
                                          "learnrate": 1e-2}),
                  execution=Execution("inprocess"), seed=0).tune(len(init))
    for r in res.history:
        c = r["config"]
        if r["compiles"]:
            print(r["index"], c["model"], c["objective"], c["optimizer"], r["compiles"], flush=True)
    print("total", sum(r["compiles"] for r in res.history), "trials", len(res.history))


if __name__ == "__main__":
    main()
