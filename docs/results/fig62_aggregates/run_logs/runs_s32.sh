#!/bin/bash
# Session 32's Fig. 6.2 runs with the nested aggregate median/worst (each goal's median over the 4 members,
# then the worst goal), seeds 0 and 1 at the same time on the 2-core CPU, the single-task baselines read
# from the same pages as session 31's runs (runs.sh). Output: f62_median_worst_s<seed>.log here.
cd "$(dirname "$0")/../../../.." || exit 1
mkdir -p runs/s32
for s in 0 1; do
  sfx=$([ $s = 1 ] && echo _s1)
  .venv/bin/python benchmarks/ensemble_tasks.py --only fig62 --horizon free --start portfolio --seed $s --aggregate median/worst \
    --singles docs/results/ensemble_tasks_horizon_portfolio$sfx/ensemble_tasks.json \
    --runs runs/ensemble_tasks/s32/seed$s --out docs/results/fig62_aggregates/median_worst_s$s > runs/s32/f62_median_worst_s$s.log 2>&1 &
done
wait
