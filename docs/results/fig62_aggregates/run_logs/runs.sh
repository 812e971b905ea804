#!/bin/bash
# Session 31's Fig. 6.2 runs (seeds 0 and 1, median then mean, two at a time on the 2-core CPU).
# Run once with TAG unset: the full 100-trial runs (f62_<agg>_s<seed>.log, each ending in its wall_s);
# then with TAG=_replay on the fixed scoring of 9cf0a1d: the same run directories replayed, which wrote
# the pages (f62_<agg>_s<seed>_replay.log). The logs here are those runs' output.
cd "$(dirname "$0")/../../../.." || exit 1
mkdir -p runs/s31
for agg in ${AGGS:-median mean}; do
  for s in 0 1; do
    sfx=$([ $s = 1 ] && echo _s1)
    .venv/bin/python benchmarks/ensemble_tasks.py --only fig62 --horizon free --start portfolio --seed $s --aggregate $agg \
      --singles docs/results/ensemble_tasks_horizon_portfolio$sfx/ensemble_tasks.json \
      --runs runs/ensemble_tasks/s31/seed$s --out docs/results/fig62_aggregates/${agg}_s$s > runs/s31/f62_${agg}_s$s${TAG}.log 2>&1 &
  done
  wait
done
