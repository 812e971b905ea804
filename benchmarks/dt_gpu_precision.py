"""Direct transcription on a GPU: TF32 matrix products against full precision (issue 12, Table 5.2).

The first ``STEPS`` closed-loop steps of the half-cheetah direct-transcription tune's first
configuration on the true MJX plant (the fitted MLP and history in
``docs/results/optimizer_table_runs/halfcheetah_dt_h100_seed0``), once under JAX's default matmul
precision (TF32 on an NVIDIA GPU) and once under ``highest``: mean |u| and the first steps'
largest control. Run it where the GPU is::

    python benchmarks/dt_gpu_precision.py 10

Before ``jmpc.optim._common.full_precision`` wrapped DT's solve, the default row planned zero
controls on an H200 (docs/results/optimizer_table_runs/halfcheetah_dt_h100_seed0/gpu_precision.md);
with it both rows agree with the CPU.
"""
from __future__ import annotations

import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from dt_halfcheetah_probe import load_run  # noqa: E402

RUN = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "docs", "results", "optimizer_table_runs",
                   "halfcheetah_dt_h100_seed0")


def main(argv=None):
    from jmpc.sim import batched_closed_loop

    steps = int((argv if argv is not None else sys.argv[1:] or ["10"])[0])
    print(jax.devices(), flush=True)
    bm, _, mp, pl = load_run(RUN)
    cps = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], pl.params(mp, bm.task))
    one = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], bm.plant.params)
    x0s = jnp.asarray(bm.task.init_states)
    for prec in ("default", "highest"):
        t = time.perf_counter()
        with jax.default_matmul_precision(prec):
            ro = jax.jit(lambda c: batched_closed_loop(bm.plant.step, one, pl.controller, c, x0s, steps,
                                                       jax.random.key(0)))(cps)
            ro.us.block_until_ready()
        first = np.round(np.max(np.abs(np.asarray(ro.us[0, 0, 0, :5])), axis=-1), 3)
        print(f"{prec}: steps {steps}, mean |u| {float(jnp.mean(jnp.abs(ro.us))):.4f}, "
              f"max |u| of steps 0-4 {first.tolist()}, {time.perf_counter() - t:.0f} s (compile included)", flush=True)


if __name__ == "__main__":
    main()
