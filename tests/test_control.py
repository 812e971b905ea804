"""mpc controller: no recompiles, batched evaluation, measurement update, differentiable MPC."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc import benchmarks
from jmpc.control import closed_loop_loss, mpc, mpc_params, refine_weights
from jmpc.costs import quad_transformer, quadratic, stack_params
from jmpc.optim import ilqr, mppi, mppi_params
from jmpc.sim import batched_closed_loop, closed_loop
from jmpc.sysid.base import Model, ModelTraits, known, markov_model
from jmpc.tasks import make_task, quadratic_metric
from jmpc.types import System

CP_W = ([100, 1, 1, 0.01], [100, 10, 0.1, 0.01], [0.001])


def test_new_numbers_never_recompile():
    bm = benchmarks.get("cartpole")
    tt = quad_transformer(*CP_W)
    ctrl = mpc(known(bm.plant.step, bm.plant.params), tt.cost, ilqr(horizon=10, maxiter=1))
    f = jax.jit(lambda pp, p, x0, k: closed_loop(bm.plant.step, pp, ctrl, p, x0, 20, k))
    x0 = jnp.asarray(bm.task.init_states[0])
    p = mpc_params(bm.plant.params, tt.params(bm.task), bm.task)
    f(bm.plant.params, p, x0, jax.random.key(0))
    tt2 = quad_transformer([3, 2, 1, 1], [5, 5, 5, 5], [0.1])
    mp2 = bm.plant.params._replace(b=jnp.asarray(0.5), L=jnp.asarray(1.2))
    ro = f(mp2, mpc_params(mp2, tt2.params(bm.tasks[0]), bm.task), x0 * 0.5, jax.random.key(1))
    assert f._cache_size() == 1 and np.all(np.isfinite(ro.xs))


def test_batched_closed_loop_over_members_tasks_and_x0():
    bm = benchmarks.get("cartpole-multitask")
    tt = quad_transformer(*CP_W)
    ctrl = mpc(known(bm.plant.step, bm.plant.params), tt.cost, ilqr(horizon=10, maxiter=1))
    members = stack_params([bm.plant.params._replace(b=jnp.asarray(b)) for b in (0.8, 1.0, 1.2)])
    # the controller's model params are the member's own (vmapped together with the plant)
    tasks = stack_params([mpc_params(bm.plant.params, tt.params(t), t) for t in bm.tasks[:2]])
    x0s = jnp.array([[3.1, 0.0, 0.0, 0.0], [0.2, 0.0, 0.0, 0.0]])
    steps = 15
    ro = jax.jit(lambda m, t, x, k: batched_closed_loop(bm.plant.step, m, ctrl, t, x, steps, k))(
        members, tasks, x0s, jax.random.key(0))
    assert ro.xs.shape == (3, 2, 2, steps + 1, 4) and ro.us.shape == (3, 2, 2, steps, 1)
    i, j, s = 2, 1, 0
    member = jax.tree_util.tree_map(lambda a: a[i], members)
    task_p = jax.tree_util.tree_map(lambda a: a[j], tasks)
    key = jax.random.split(jax.random.split(jax.random.key(0), 3)[i], 2)[s]
    single = jax.jit(lambda: closed_loop(bm.plant.step, member, ctrl, task_p, x0s[s], steps, key))()
    np.testing.assert_allclose(ro.xs[i, j, s], single.xs, rtol=1e-10, atol=1e-12)


def test_measurement_update_skipped_on_first_step():
    counting = Model("count", None, lambda p, x0: {"x": x0, "n": jnp.zeros((), jnp.int32)},
                     lambda p, z, u: {"x": z["x"] + u[0], "n": z["n"]},
                     lambda p, z: z["x"],
                     lambda p, z, u, x: {"x": x, "n": z["n"] + 1}, ModelTraits(markov=False))
    tt = quad_transformer([1.0], [1.0], [0.1])
    system = System(("x",), ("u",), 0.1)
    task = make_task(system, quadratic_metric([1.0], [0.1]), [-1.0], [1.0], [[2.0]], 5, [0.0])
    ctrl = mpc(counting, tt.cost, ilqr(horizon=4, maxiter=1))
    p = mpc_params(None, tt.params(task), task)
    s = ctrl.init(jnp.array([2.0]), p, jax.random.key(0))
    x = jnp.array([2.0])
    step = jax.jit(ctrl.step)
    for t in range(4):
        u, s, _ = step(s, x, p)
        x = x + u
        assert int(s.z["n"]) == t and int(s.t) == t + 1


# a smooth nonlinear system (damped pendulum, Euler) whose bounds stay inactive
def pend_step(p, x, u):
    return x + 0.05 * jnp.stack([x[1], -p["g"] * jnp.sin(x[0]) - p["b"] * x[1] + u[0]])


PEND = markov_model("pend", None, pend_step)
PSYS = System(("th", "om"), ("u",), 0.05)
PTASK = make_task(PSYS, quadratic_metric([1.0, 0.1], [0.01]), [-50.0], [50.0], [[0.6, 0.0]], 10, [0.0, 0.0])
PMODEL = {"g": jnp.asarray(9.8), "b": jnp.asarray(0.3)}


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
@pytest.mark.parametrize("solver", [ilqr(horizon=5, maxiter=1),
                                    pytest.param(ilqr(horizon=6, maxiter=2), marks=pytest.mark.slow),
                                    pytest.param(mppi(horizon=6, numtrajs=32, maxiter=2), marks=pytest.mark.slow)],
                         ids=["ilqr1-unconverged", "ilqr2", "mppi"])
def test_closed_loop_gradients_match_finite_differences(solver):
    tt = quad_transformer([1.0, 0.1], [2.0, 0.2], [0.01])
    ctrl = mpc(PEND, tt.cost, solver)
    loss = closed_loop_loss(pend_step, ctrl, tt.cost, steps=6)
    cp = tt.params(PTASK)
    sp = mppi_params(0.1, 0.1) if solver.name == "mppi" else {}
    plant = {"g": jnp.asarray(9.8), "b": jnp.asarray(0.25)}
    key = jax.random.key(0)

    def L(q0, g_model, x0):
        c = {**cp, "quad": {**cp["quad"], "Q": cp["quad"]["Q"].at[0].set(q0)}}
        params = mpc_params({"g": g_model, "b": PMODEL["b"]}, c, PTASK, sp)
        return loss(plant, params, cp, x0, key)

    args = (jnp.asarray(1.0), jnp.asarray(9.5), jnp.array([0.6, -0.2]))
    grads = jax.jit(jax.grad(L, argnums=(0, 1, 2)))(*args)
    Lj = jax.jit(L)
    h = 1e-6
    for i in range(3):
        a = args[i]
        directions = [jnp.ones(())] if a.ndim == 0 else [jnp.eye(2)[0], jnp.eye(2)[1]]
        for d in directions:
            up = list(args); dn = list(args)
            up[i], dn[i] = a + h * d, a - h * d
            fd = (Lj(*up) - Lj(*dn)) / (2 * h)
            g = jnp.vdot(grads[i], d)
            assert abs(g) > 1e-8, "gradient silently zero"
            np.testing.assert_allclose(g, fd, rtol=2e-5, atol=1e-8)


@pytest.mark.slow   # about 10 s in one process (the default tier's ~10 minutes, issue 15)
def test_refine_weights_reduces_the_closed_loop_cost():
    tt = quad_transformer([1.0, 0.1], [2.0, 0.2], [0.01])
    ctrl = mpc(PEND, tt.cost, ilqr(horizon=5, maxiter=1))
    loss = closed_loop_loss(pend_step, ctrl, tt.cost, steps=8)
    cp = tt.params(PTASK)
    # score the closed loop by a different objective than the controller's (as a tuner would)
    eval_cp = {**cp, "quad": {"Q": jnp.array([10.0, 1.0]), "F": jnp.array([10.0, 1.0]), "R": jnp.array([0.01])}}

    def L(w):
        params = mpc_params(PMODEL, {**cp, "quad": w}, PTASK)
        return loss(PMODEL, params, eval_cp, jnp.array([1.0, 0.0]), jax.random.key(0))

    w, hist = jax.jit(lambda w: refine_weights(L, w, steps=10, learning_rate=0.2))(cp["quad"])
    assert hist[-1] < 0.97 * hist[0], hist
    assert np.all(np.isfinite(hist))
