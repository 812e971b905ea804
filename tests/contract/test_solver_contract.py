"""Contract every optimizer in ``solvers.SOLVERS`` passes (STYLE.md item 8)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from solvers import HORIZON, SOLVERS, linear_step, model_params, problem

from jmpc.control import closed_loop_cost, mpc, mpc_params
from jmpc.costs import stack_params
from jmpc.sim import closed_loop

IDS = [c.name for c in SOLVERS]


def _cases(slow=()):
    """SOLVERS as parameters; those named in ``slow`` run in the slow tier (``.ci/run`` runs it)."""
    return [pytest.param(c, id=c.name, marks=[pytest.mark.slow] if c.name in slow else []) for c in SOLVERS]


#: the contract's two costliest checks (20-40 s each on 2 cores) for these solvers run in the slow tier
HEAVY = ("qp", "dt", "dt-rollout", "mppi")


def _setup(case, dtype=jnp.float64):
    model, cost, task, mp, cp = problem(dtype)
    solver, sp = case.make(HORIZON)
    sp = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), sp)
    ctrl = mpc(model, cost, solver)
    params = mpc_params(mp, cp, task, sp)
    params = params._replace(u_min=params.u_min.astype(dtype), u_max=params.u_max.astype(dtype),
                             x_min=params.x_min.astype(dtype), x_max=params.x_max.astype(dtype))
    x0 = jnp.asarray(task.init_states[0], dtype)
    return model, cost, task, ctrl, params, x0


def _loop(ctrl, task, steps=None):
    def run(params, x0, key, plant_params=None):
        pp = params.model if plant_params is None else plant_params
        return closed_loop(linear_step, pp, ctrl, params, x0, steps or task.steps, key)
    return run


@pytest.mark.parametrize("case", SOLVERS, ids=IDS)
def test_no_recompile_on_new_numbers(case):
    model, cost, task, ctrl, params, x0 = _setup(case)
    f = jax.jit(_loop(ctrl, task))
    ro1 = f(params, x0, jax.random.key(0))
    cp2 = jax.tree_util.tree_map(lambda a: a * 1.7, params.cost)
    mp2 = jax.tree_util.tree_map(lambda a: a * 0.99, params.model)
    sp2 = jax.tree_util.tree_map(lambda a: a * 0.5, params.solver)
    ro2 = f(params._replace(cost=cp2, model=mp2, solver=sp2), x0 + 0.1, jax.random.key(1))
    assert f._cache_size() == 1
    assert not np.allclose(ro1.us, ro2.us)


@pytest.mark.parametrize("case", _cases(slow=HEAVY))
def test_vmap_over_x0_and_ensemble(case):
    model, cost, task, ctrl, params, x0 = _setup(case)
    run = _loop(ctrl, task, steps=6)
    x0s = jnp.stack([x0, x0 * -1.0, x0 + jnp.array([0.3, -0.5])])
    key = jax.random.key(3)
    single = jax.jit(run)   # one compile serves every single call below
    batched = jax.jit(jax.vmap(run, in_axes=(None, 0, None)))(params, x0s, key)
    for i in (1, 2):
        np.testing.assert_allclose(batched.us[i], single(params, x0s[i], key).us, rtol=1e-6, atol=1e-9)
    scales = (0.5, 2.0)
    members = stack_params([model_params(scale=s) for s in scales])
    x0 = jnp.asarray(task.goal) + jnp.array([0.4, 0.2])   # unsaturated, so the members differ
    ens = jax.jit(jax.vmap(lambda mp: run(params._replace(model=mp), x0, key)))(members)
    for i, s in enumerate(scales):
        np.testing.assert_allclose(ens.us[i], single(params._replace(model=model_params(scale=s)), x0, key).us,
                                   rtol=1e-6, atol=1e-9)
    assert not np.allclose(ens.us[0], ens.us[1])


@pytest.mark.parametrize("case", _cases(slow=HEAVY))
def test_gradient_wrt_cost_weight_matches_finite_differences(case):
    model, cost, task, ctrl, params, x0 = _setup(case)
    x0 = jnp.asarray(task.goal) + jnp.array([0.4, 0.2])   # bounds inactive: a smooth closed loop
    run = _loop(ctrl, task, steps=6)   # the first steps saturate; later ones are smooth in the weight
    eval_cp = params.cost

    def loss(q0):
        cp = dict(params.cost)
        cp["quad"] = dict(cp["quad"], Q=cp["quad"]["Q"].at[0].set(q0))
        ro = run(params._replace(cost=cp), x0, jax.random.key(0))
        return closed_loop_cost(cost, eval_cp, ro.xs, ro.us)

    q0 = params.cost["quad"]["Q"][0]
    g = jax.jit(jax.grad(loss))(q0)
    h = 1e-5
    fd = (jax.jit(loss)(q0 + h) - jax.jit(loss)(q0 - h)) / (2 * h)
    assert np.isfinite(g) and abs(g) > 1e-8, "gradient must not be silently zero"
    np.testing.assert_allclose(g, fd, rtol=case.grad_rtol, atol=1e-7)


@pytest.mark.parametrize("case", SOLVERS, ids=IDS)
def test_carry_types_stable(case):
    model, cost, task, ctrl, params, x0 = _setup(case)
    s0 = jax.jit(ctrl.init)(x0, params, jax.random.key(0))
    u, s1, info = jax.jit(ctrl.step)(s0, x0, params)
    spec = lambda t: jax.tree_util.tree_map(lambda a: (jnp.shape(a), jnp.result_type(a)), t)
    assert jax.tree_util.tree_structure(s0) == jax.tree_util.tree_structure(s1)
    assert spec(s0) == spec(s1)
    for k in ("cost", "converged", "iterations", "result"):
        assert k in info, k


@pytest.mark.parametrize("case", SOLVERS, ids=IDS)
def test_float32_preserved(case):
    model, cost, task, ctrl, params, x0 = _setup(case, jnp.float32)
    ro = jax.jit(_loop(ctrl, task, steps=4))(params, x0, jax.random.key(0))
    assert ro.us.dtype == jnp.float32 and ro.xs.dtype == jnp.float32
    assert np.all(np.isfinite(ro.us))


@pytest.mark.parametrize("case", SOLVERS, ids=IDS)
def test_bounded_and_nan_free_from_far_states(case):
    model, cost, task, ctrl, params, x0 = _setup(case)
    run = jax.jit(jax.vmap(_loop(ctrl, task), in_axes=(None, 0, None)))
    x0s = jax.random.uniform(jax.random.key(7), (16, 2), minval=-30.0, maxval=30.0)
    ro = run(params, x0s, jax.random.key(1))
    assert np.all(np.isfinite(ro.us)) and np.all(np.isfinite(ro.xs))
    assert np.all(ro.us >= task.u_min - 1e-12) and np.all(ro.us <= task.u_max + 1e-12)
    assert np.any(np.abs(ro.us) > 0.9), "the bounds should be (nearly) active from these states"
