"""A horizon given as traced data (``params.solver["horizon"] = h`` under a solver built for H >= h)
plans exactly like the solver built for h: the same closed-loop controls (the warm start shifted
by the controller included) and the same gradient with respect to a cost weight, to float64
rounding; several horizons share one compiled program."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc import benchmarks
from jmpc.control import mpc, mpc_params
from jmpc.costs import quad_transformer
from jmpc.optim import ilqr, lqr, mppi, mppi_params
from jmpc.sim import closed_loop
from jmpc.sysid.base import known

PADDED = {"ilqr": lambda H: ilqr(horizon=H, maxiter=2), "mppi": lambda H: mppi(horizon=H, numtrajs=32, maxiter=2),
          "lqr": lambda H: lqr(horizon=H, ishorizonfinite=True)}
SOLVER_PARAMS = {"ilqr": {}, "mppi": dict(mppi_params(0.3, 5.0, 0.5, 0.5)), "lqr": {}}


def _setup():
    bm = benchmarks.get("cartpole")
    tt = quad_transformer([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001])
    model = known(bm.plant.step, bm.plant.params)
    return bm, tt, model


def _loop(bm, tt, model, solver, h=None, steps=20, base=None, extra=None):
    ctrl = mpc(model, tt.cost, solver)

    def run(r):
        sp = {**(base or {}), **({} if h is None else {"horizon": jnp.asarray(h)}), **(extra or {})}
        cp = tt.params(bm.task)
        cp = {**cp, "quad": {**cp["quad"], "R": cp["quad"]["R"] * r}} if "quad" in cp else cp
        p = mpc_params(bm.plant.params, cp, bm.task, sp)
        ro = closed_loop(bm.plant.step, bm.plant.params, ctrl, p, jnp.asarray([3.1, 0.0, 0.0, 0.0]), steps,
                         jax.random.key(0))
        return ro.us

    return run


@pytest.mark.parametrize("name", sorted(PADDED))
def test_padded_horizon_gives_the_unpadded_controls_and_gradients(name, h=9):
    bm, tt, model = _setup()
    make = PADDED[name]
    ref = _loop(bm, tt, model, make(h), base=SOLVER_PARAMS[name])
    pad = _loop(bm, tt, model, make(16), h=h, base=SOLVER_PARAMS[name])
    np.testing.assert_allclose(jax.jit(pad)(1.0), jax.jit(ref)(1.0), rtol=1e-9, atol=1e-9)
    g = lambda f: jax.jit(jax.grad(lambda r: jnp.sum(f(r)[:10] ** 2)))(1.0)
    np.testing.assert_allclose(g(pad), g(ref), rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("name", sorted(PADDED))
def test_one_program_serves_every_horizon(name):
    bm, tt, model = _setup()
    x0 = jnp.asarray([0.4, 0.3, 0.2, 0.0])

    def first_plan(solver, sp):
        ctrl = mpc(model, tt.cost, solver)
        p = mpc_params(bm.plant.params, tt.params(bm.task), bm.task, sp)
        u, _, info = ctrl.step(ctrl.init(x0, p, jax.random.key(0)), x0, p)
        return jnp.concatenate([u, info["cost"][None]])

    sp = SOLVER_PARAMS[name]
    padded = jax.jit(lambda h: first_plan(PADDED[name](16), {**sp, "horizon": h}))
    for h in (5, 9, 16):
        np.testing.assert_allclose(padded(jnp.asarray(h)), first_plan(PADDED[name](h), sp), rtol=1e-9)
    assert padded._cache_size() == 1


def test_mppi_sample_count_as_traced_data():
    """MPPI built for 64 samples with ``numtrajs = 24`` traced: the plan of mppi(numtrajs=24)."""
    bm, tt, model = _setup()
    sp = SOLVER_PARAMS["mppi"]
    ref = _loop(bm, tt, model, mppi(horizon=12, numtrajs=24, maxiter=2), base=sp)
    pad = _loop(bm, tt, model, mppi(horizon=16, numtrajs=64, maxiter=2), h=12, base=sp,
                extra={"numtrajs": jnp.asarray(24)})
    np.testing.assert_allclose(jax.jit(pad)(1.0), jax.jit(ref)(1.0), rtol=1e-9, atol=1e-9)
