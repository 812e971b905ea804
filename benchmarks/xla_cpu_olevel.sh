#!/bin/bash
# benchmarks/trial_cost.py under the XLA CPU backend optimisation levels (default, 0, 1, 3): one core each, two processes at a time, paired and swapped.
# Usage: OUT=DIR benchmarks/xla_cpu_olevel.sh  (writes rR_LEVEL.json and .log there; docs/results/olevel_s32/ by default)
cd "$(dirname "$0")/.." || exit 1; mkdir -p "${OUT:-docs/results/olevel_s32}"
run() { # core level tag
  local flags="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
  [ "$2" != "default" ] && flags="$flags --xla_backend_optimization_level=$2"
  env PYTHONHASHSEED=0 JMPC_COMPILE_CACHE=0 JMPC_HOST_DEVICES=1 XLA_FLAGS="$flags" taskset -c $1 .venv/bin/python benchmarks/trial_cost.py \
    --benchmark cartpole --pairs mlp:ilqr sindy:mppi arx:lqr --no-plant --json ${OUT:-docs/results/olevel_s32}/$3.json > ${OUT:-docs/results/olevel_s32}/$3.log 2>&1
}
run 0 default r1_default & run 1 1 r1_O1 & wait
run 0 1 r2_O1 & run 1 default r2_default & wait
run 0 0 r3_O0 & run 1 3 r3_O3 & wait
