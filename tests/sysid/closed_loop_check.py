"""A shared check of the padded-model tests (imported by them, not collected)."""
import jax
import numpy as np


def assert_same_closed_loop(model_a, params_a, model_b, params_b, solver, x0, steps):
    """Two models give a cart-pole MPC closed loop (true plant) the same controls and the same
    gradient of sum(u^2) with respect to a scale r of the control weight R (float64 rounding)."""
    import jax.numpy as jnp

    from jmpc import benchmarks
    from jmpc.control import mpc, mpc_params
    from jmpc.costs import quad_transformer
    from jmpc.sim import closed_loop

    bm = benchmarks.get("cartpole")
    tt = quad_transformer([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001])

    def loop(model, mp):
        ctrl = mpc(model, tt.cost, solver)

        def us(r):
            cp = tt.params(bm.task)
            cp = {**cp, "quad": {**cp["quad"], "R": cp["quad"]["R"] * r}}
            return closed_loop(bm.plant.step, bm.plant.params, ctrl, mpc_params(mp, cp, bm.task),
                               jnp.asarray(x0), steps, jax.random.key(0)).us
        return us

    a, b = loop(model_a, params_a), loop(model_b, params_b)
    np.testing.assert_allclose(jax.jit(b)(1.0), jax.jit(a)(1.0), rtol=1e-8, atol=1e-10)
    g = lambda f: jax.jit(jax.grad(lambda r: jnp.sum(f(r) ** 2)))(1.0)
    np.testing.assert_allclose(g(b), g(a), rtol=1e-6, atol=1e-9)
