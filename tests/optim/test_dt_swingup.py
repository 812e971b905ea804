"""Direct transcription swings up the true cart-pole and pendulum through mpc + closed_loop (BENCHMARKS.md J)."""
import jax
import jax.numpy as jnp
import pytest

import jmpc.benchmarks
from jmpc.control import mpc, mpc_params
from jmpc.costs import quad_transformer
from jmpc.optim import transcription
from jmpc.sim import closed_loop
from jmpc.sysid.base import known


def _swingup_J(name, Q, F, R, horizon, maxiter, qp_maxiter):
    bm = jmpc.benchmarks.get(name)
    tt = quad_transformer(Q, F, R)
    ctrl = mpc(known(bm.plant.step, bm.plant.params), tt.cost, transcription(horizon, maxiter=maxiter, qp_maxiter=qp_maxiter))
    params = mpc_params(bm.plant.params, tt.params(bm.task, None), bm.task)
    x0 = jnp.asarray(bm.task.init_states[0])
    run = jax.jit(lambda p: closed_loop(bm.plant.step, bm.plant.params, ctrl, p, x0, bm.task.steps, jax.random.key(0)))
    ro = run(params)
    assert jnp.all(jnp.isfinite(ro.xs))
    assert jnp.all(ro.us >= bm.task.u_min - 1e-9) and jnp.all(ro.us <= bm.task.u_max + 1e-9)
    return float(bm.task.score(ro.xs, ro.us)), ro


def test_dt_swings_up_cartpole():
    J, ro = _swingup_J("cartpole", [10.0, 1.0, 0.1, 0.1], [100.0, 10.0, 1.0, 1.0], [0.001], 20, 10, 50)
    assert J <= 40, J
    assert float(jnp.mean(ro.info["converged"])) > 0.8


def test_dt_swings_up_pendulum():
    J, ro = _swingup_J("pendulum", [10.0, 0.1], [100.0, 10.0], [0.001], 20, 10, 50)
    assert J <= 40, J
