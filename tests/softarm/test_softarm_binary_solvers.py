"""The binary-valve solvers (jmpc.optim.binary): only valid patterns (two levels, never both valves
of a pair), the solver contract (every item but the finite-difference gradient, which a
piecewise-constant output cannot pass: its gradient is zero, tested as such), and optimality on
small problems against brute-force enumeration of every valve sequence in NumPy."""
import itertools
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "contract"))
import test_solver_contract as contract  # noqa: E402
from solvers import SolverCase  # noqa: E402

from jmpc import optim  # noqa: E402
from jmpc.costs import quadratic, quadratic_params  # noqa: E402
from jmpc.errors import JmpcError  # noqa: E402
from jmpc.optim.base import Problem, ProblemParams  # noqa: E402
from jmpc.optim.binary import (bernoulli_mppi, bernoulli_mppi_params, exclusive_pairs, relax_round,  # noqa: E402
                               round_plan, units)

CASES = [
    SolverCase("bmppi", lambda H: (bernoulli_mppi(horizon=H, numtrajs=64, maxiter=2),
                                   bernoulli_mppi_params(0.3, 1.0, 0.8))),
    SolverCase("round-mppi", lambda H: (relax_round(optim.mppi(horizon=H, numtrajs=64, maxiter=2)),
                                        {"inner": optim.mppi_params(0.3, 1.0), "threshold": jnp.asarray(0.5)})),
    SolverCase("round-ilqr", lambda H: (relax_round(optim.ilqr(horizon=H, maxiter=2)), {"threshold": jnp.asarray(0.5)})),
]
CONTRACT = [contract.test_no_recompile_on_new_numbers, contract.test_vmap_over_x0_and_ensemble,
            contract.test_carry_types_stable, contract.test_float32_preserved,
            contract.test_bounded_and_nan_free_from_far_states]


# the vmap item compiles 3 closed loops (20-30 s here): slow
@pytest.mark.parametrize("check", [pytest.param(c, marks=pytest.mark.slow) if "vmap" in c.__name__ else c
                                   for c in CONTRACT], ids=[c.__name__[5:] for c in CONTRACT])
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_solver_contract_items(case, check):
    check(case)


@pytest.mark.slow   # 20-30 s each here (a jitted closed loop and its gradient)
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_contract_outputs_are_the_two_bounds_and_gradient_is_zero(case):
    model, cost, task, ctrl, params, x0 = contract._setup(case)
    run = contract._loop(ctrl, task, steps=6)
    ro = jax.jit(run)(params, x0, jax.random.key(0))
    assert set(np.unique(np.asarray(ro.us))) <= {-1.0, 1.0}

    def loss(q0):
        cp = dict(params.cost)
        cp["quad"] = dict(cp["quad"], Q=cp["quad"]["Q"].at[0].set(q0))
        r = run(params._replace(cost=cp), x0, jax.random.key(0))
        return jnp.sum(r.xs ** 2)

    assert float(jax.grad(loss)(params.cost["quad"]["Q"][0])) == 0.0   # piecewise constant: no gradient


# ------------------------------------------------------------------ valid patterns on the soft-arm layout

NAMES = tuple(f"a{j}_{v}" for j in range(1, 5) for v in ("in", "out"))
PAIRS = exclusive_pairs(NAMES)


def _valve_problem(H, seed=0):
    """A random stable linear model of 4 pressures driven by 8 valves, quadratic cost to a goal."""
    rng = np.random.default_rng(seed)
    A = 0.9 * np.eye(4) + 0.02 * rng.standard_normal((4, 4))
    B = np.zeros((4, 8))
    for j in range(4):
        B[j, 2 * j], B[j, 2 * j + 1] = 10.0, -12.0
    B += 0.5 * rng.standard_normal((4, 8))
    prob = Problem(lambda mp, z, u: mp["A"] @ z + mp["B"] @ u, lambda mp, z: z, quadratic(), H)
    cp = quadratic_params(np.ones(4), np.ones(4), 0.01 * np.ones(8), goal=rng.uniform(20, 80, 4))
    return prob, lambda sp: ProblemParams({"A": jnp.asarray(A), "B": jnp.asarray(B)}, cp, jnp.zeros(8), jnp.ones(8),
                                          jnp.full(4, -jnp.inf), jnp.full(4, jnp.inf), sp)


def test_exclusive_pairs_from_names_and_bad_pairs():
    assert PAIRS == ((0, 1), (2, 3), (4, 5), (6, 7))
    with pytest.raises(JmpcError):
        units(4, ((0, 1), (1, 2)))
    with pytest.raises(JmpcError):
        bernoulli_mppi(horizon=0)


@pytest.mark.parametrize("which", ["bmppi", "round-mppi"])
def test_valve_patterns_are_valid_on_random_states(which):
    H = 6
    prob, mk = _valve_problem(H)
    if which == "bmppi":
        solver, sp = bernoulli_mppi(horizon=H, numtrajs=64, maxiter=2, pairs=PAIRS), bernoulli_mppi_params(0.5, 1.0)
    else:
        solver, sp = relax_round(optim.mppi(horizon=H, numtrajs=64), PAIRS), {"inner": optim.mppi_params(0.8, 1.0)}
    params = mk(sp)

    def plan(z0, key):
        return solver.solve(prob, params, solver.init(prob, params, z0, key), z0)[0]

    z0s = jax.random.uniform(jax.random.key(1), (32, 4), minval=0.0, maxval=100.0)
    Us = np.asarray(jax.jit(jax.vmap(plan))(z0s, jax.random.split(jax.random.key(2), 32)))
    assert set(np.unique(Us)) <= {0.0, 1.0}
    assert not np.any((Us[..., 0::2] == 1) & (Us[..., 1::2] == 1))
    assert len(np.unique(Us.reshape(-1, 8), axis=0)) > 3       # not a constant pattern


def test_rounding_respects_pairs_and_threshold():
    un = units(4, ((0, 1),))
    U = jnp.asarray([[0.9, 0.8, 0.6, 0.4], [0.3, 0.45, 0.2, 0.9], [0.2, 0.7, 0.51, 0.49]])
    R = np.asarray(round_plan(U, un, jnp.zeros(4), jnp.ones(4), 0.5))
    np.testing.assert_array_equal(R, [[1, 0, 1, 0], [0, 0, 0, 1], [0, 1, 1, 0]])


# ------------------------------------------------------------- optimality against brute-force enumeration

def _brute_force(a, b_in, b_out, q, f, r, goal, p0, H, n_act):
    """min over every sequence of per-actuator options {off, in, out}^(n_act H) of
    sum_{t<H} q |p_t - g|^2 + r |u_t|^2 + f |p_H - g|^2 with p' = a p + b_in i - b_out o."""
    seqs = np.array(list(itertools.product(range(3), repeat=n_act * H))).reshape(-1, H, n_act)   # every sequence
    p = np.tile(np.asarray(p0, float), (len(seqs), 1))
    J = np.zeros(len(seqs))
    for t in range(H):
        i, out = (seqs[:, t] == 1).astype(float), (seqs[:, t] == 2).astype(float)
        J += q * np.sum((p - goal) ** 2, -1) + r * (np.sum(i, -1) + np.sum(out, -1))
        p = a * p + b_in * i - b_out * out
    J += f * np.sum((p - goal) ** 2, -1)
    return J.min()


def _pressure_problem(H, n_act, a=0.9, b_in=8.0, b_out=10.0, q=1.0, f=2.0, r=0.5, goal=30.0):
    pairs = tuple((2 * j, 2 * j + 1) for j in range(n_act))
    B = np.zeros((n_act, 2 * n_act))
    for j in range(n_act):
        B[j, 2 * j], B[j, 2 * j + 1] = b_in, -b_out
    prob = Problem(lambda mp, z, u: mp["a"] * z + mp["B"] @ u, lambda mp, z: z, quadratic(), H)
    cp = quadratic_params(np.full(n_act, q), np.full(n_act, f), np.full(2 * n_act, r), goal=np.full(n_act, goal))
    mk = lambda sp: ProblemParams({"a": jnp.asarray(a), "B": jnp.asarray(B)}, cp, jnp.zeros(2 * n_act),
                                  jnp.ones(2 * n_act), jnp.full(n_act, -jnp.inf), jnp.full(n_act, jnp.inf), sp)
    ref = lambda p0: _brute_force(a, b_in, b_out, q, f, r, goal, p0, H, n_act)
    return prob, mk, pairs, ref


def _solve_costs(solver, prob, params, z0, seeds):
    """Plan costs (len(seeds),) and plans of one solve from ``z0``, one key per seed (one vmapped jit)."""
    def one(key):
        U, _, info = solver.solve(prob, params, solver.init(prob, params, z0, key), z0)
        return info["cost"], U

    J, U = jax.jit(jax.vmap(one))(jax.vmap(jax.random.key)(jnp.asarray(seeds)))
    return np.asarray(J), np.asarray(U)


# 3^5 = 243 sequences: exactly optimal for every key; 3^6 = 729 and 9^4 = 6561: within 10 %
@pytest.mark.parametrize("n_act, H, p0, rtol", [(1, 5, [0.0], 0.0), (1, 5, [60.0], 0.0), (1, 6, [25.0], 0.1),
                                                (2, 4, [0.0, 55.0], 0.1)])
def test_bernoulli_mppi_reaches_the_enumerated_optimum(n_act, H, p0, rtol):
    prob, mk, pairs, ref = _pressure_problem(H, n_act)
    solver = bernoulli_mppi(horizon=H, numtrajs=256, maxiter=4, pairs=pairs)
    params = mk(bernoulli_mppi_params(0.5, 10.0, 0.7))
    J_star = ref(p0)
    costs = _solve_costs(solver, prob, params, jnp.asarray(p0, float), [0, 1, 2])[0]
    assert min(costs) >= J_star - 1e-9                      # never below the true optimum
    assert max(costs) <= J_star * (1.0 + rtol) + 1e-6, (costs, J_star)


@pytest.mark.parametrize("n_act, H, p0", [(1, 5, [0.0]), (1, 5, [60.0]), (2, 4, [0.0, 55.0])])
def test_relax_round_is_near_the_enumerated_optimum(n_act, H, p0):
    prob, mk, pairs, ref = _pressure_problem(H, n_act)
    solver = relax_round(optim.mppi(horizon=H, numtrajs=256, maxiter=3, noisecorr=0.0), pairs)
    params = mk({"inner": optim.mppi_params(0.6, 1.0), "threshold": jnp.asarray(0.5)})
    J_star = ref(p0)
    J = _solve_costs(solver, prob, params, jnp.asarray(p0, float), [0])[0][0]
    assert J >= J_star - 1e-9
    assert J <= 1.25 * J_star, (J, J_star)


@pytest.mark.parametrize("comp", ["BMPPI", "ROUND_MPPI"])
def test_component_static_names_fix_the_structure(comp):
    """The catalog contract (tests/contract/test_component_catalog.py) for the binary components."""
    from jmpc.benchmarks import softarm
    from jmpc.optim import binary

    c = getattr(binary, comp)
    space = c.space(softarm.SYSTEM)
    space.seed(0)
    assert set(c.static) <= set(space.keys())
    for a, b in zip(space.sample_configuration(6), space.sample_configuration(6)):
        a, b = dict(a), dict(b)
        mixed = {**a, **{k: v for k, v in b.items() if k in a and k not in c.static}}
        one, two = c.build(a, softarm.SYSTEM), c.build(mixed, softarm.SYSTEM)
        assert one[0] is two[0], (a, mixed)
        assert one[0].name in ("bmppi", "round-mppi")
