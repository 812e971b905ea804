"""Why the pendulum surrogate is control-affine: one-step error of MLPs beyond the data's controls.

BENCHMARKS.md's pendulum data apply torques |u| <= 2, the task allows |u| <= 10. For each seed,
a random half of the seed's tuning data (``benchmarks/tuning.py``'s draw: 500 trajectories x 200
steps from ``key(1000 + seed)``; the half is drawn with ``key(seed)``, not the tuner's own D_H
draw) fits the surrogate-sized MLP (the catalog default: 2 x 128, learning rate 1e-2, cosine
schedule) in three variants: plain tanh (x' = x + net(x, u)), plain ReLU, and control-affine
(x' = x + f(x) + G(x) u). The one-step RMSE against the true plant is taken over 2,000 random
states (theta in [-pi, pi], omega in [-6, 6]) at |u| = 1, 2, 5, 10 (random sign), all state
dimensions, float32 fits.

    PYTHONHASHSEED=0 python benchmarks/affine_saturation.py --seeds 1 3 --json OUT.json

Writes a Markdown table to stdout (docs/results/tuning.md, "Why: the plain network saturates").
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from jmpc import benchmarks
from jmpc.sysid.mlp import config_space as mlp_space
from jmpc.tune._pipeline import build_model

VARIANTS = {"plain (x' = x + net(x, u))": {"controlaffine": "no"},
            "plain, ReLU": {"controlaffine": "no", "activation": "relu"},
            "**control-affine (x' = x + f(x) + G(x) u)**": {"controlaffine": "yes"}}
TORQUES = (1.0, 2.0, 5.0, 10.0)


def one_step_rmse(bm, model, params, key, n=2000):
    k1, k2, k3 = jax.random.split(key, 3)
    th = jax.random.uniform(k1, (n,), minval=-np.pi, maxval=np.pi)
    om = jax.random.uniform(k2, (n,), minval=-6.0, maxval=6.0)
    x = jnp.stack([th, om], 1).astype(jnp.float32)
    sign = jnp.where(jax.random.bernoulli(k3, 0.5, (n, 1)), 1.0, -1.0).astype(jnp.float32)
    out = {}
    for a in TORQUES:
        u = a * sign
        true = jax.vmap(lambda xi, ui: bm.plant.step(bm.plant.params, xi, ui))(x, u)
        pred = jax.vmap(lambda xi, ui: model.observe(params, model.step(params, model.init(params, xi), ui)))(x, u)
        out[a] = float(jnp.sqrt(jnp.mean((pred - true) ** 2)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 3])
    ap.add_argument("--trajectories", type=int, default=500)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    bm = benchmarks.get("pendulum")
    base = dict(mlp_space().get_default_configuration())
    rows, t0 = {}, time.perf_counter()
    for seed in args.seeds:
        data = bm.generate(jax.random.key(1000 + seed), args.trajectories, 200)
        data = data._replace(x=data.x.astype(np.float32), u=data.u.astype(np.float32))
        _, d_h = data.split((0.5, 0.5), jax.random.key(seed))
        for name, over in VARIANTS.items():
            model = build_model("mlp", {**base, **over}, bm.system)
            params = jax.block_until_ready(model.fit(d_h, jax.random.key(10 + seed)))
            rows.setdefault(name, {})[seed] = one_step_rmse(bm, model, params, jax.random.key(99))
            print(name, seed, rows[name][seed], flush=True)
    seeds = " / ".join(str(s) for s in args.seeds)
    print(f"\n| MLP (seeds {seeds}) | " + " | ".join(f"\\|u\\| = {a:g}" for a in TORQUES) + " |")
    print("|---|" + "---|" * len(TORQUES))
    for name, by_seed in rows.items():
        cells = [" / ".join(f"{by_seed[s][a]:.3f}" for s in args.seeds) for a in TORQUES]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print(f"\nwall {time.perf_counter() - t0:.0f} s; surrogate config {base}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"seeds": args.seeds, "config": {k: (v.item() if hasattr(v, "item") else v) for k, v in base.items()},
                       "rmse": {n: {str(s): {str(a): v for a, v in d.items()} for s, d in bs.items()} for n, bs in rows.items()},
                       "wall_s": time.perf_counter() - t0}, fh, indent=1)


if __name__ == "__main__":
    main()
