"""The soft-arm baselines: the learned IK against the NumPy plant reference, the bang-bang
pressure rule, and the open-loop / visual-servo controller structure."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_softarm as ref
from jmpc.benchmarks import softarm as sa

C = {k: np.asarray(v) for k, v in sa.DEFAULT_PARAMS._asdict().items() if k != "noise_key"}


@pytest.fixture(scope="module")
def ik_params():
    return sa.fit_ik(sa.generate(jax.random.key(0), 30, 200))


@pytest.mark.slow   # the data fixture compiles a 30 x 200 generation (~30 s here)
def test_learned_ik_lands_near_in_distribution_goals(ik_params):
    ip = ik_params
    errs = []
    for t in sa.tasks("tune"):
        c = np.asarray(t.props["center"])
        p = np.asarray(sa.ik(ip, jnp.asarray(c)))
        k, l = ref.shape_target(C, p)
        errs.append(np.max(np.abs(ref.markers(k, l)[-1] - c)))     # steady tip at the IK pressures
    assert np.median(errs) < 1.0 and max(errs) < 3.0, errs


def test_bang_bang_rule_and_valid_patterns():
    rng = np.random.default_rng(0)
    for _ in range(20):
        pt, p, db = rng.uniform(0, 100, 4), rng.uniform(0, 100, 4), rng.uniform(0.5, 5)
        u = np.asarray(sa.bang_bang(jnp.asarray(pt), jnp.asarray(p), db))
        expect = np.ravel([[1.0 if pt[j] - p[j] > db else 0.0, 1.0 if pt[j] - p[j] < -db else 0.0] for j in range(4)])
        np.testing.assert_array_equal(u, expect)


@pytest.mark.slow
def test_open_loop_ik_ignores_markers_and_servo_uses_them(ik_params):
    ip = ik_params
    ctrl = sa.ik_controller()
    goal = jnp.asarray(sa.tasks("tune")[3].props["center"])
    x = sa.rest_observation(sa.DEFAULT_PARAMS, sa.ik(ip, goal))     # pressures at the IK target: valves rest
    moved = x.at[20:22].add(jnp.asarray([3.0, -2.0]))
    for kp, ki, same in ((0.0, 0.0, True), (0.5, 0.0, False)):
        par = {"ik": ip, "goal": goal, "deadband": jnp.asarray(0.5), "kp": jnp.asarray(kp), "ki": jnp.asarray(ki)}
        s = ctrl.init(x, par, jax.random.key(0))
        u1, _, _ = ctrl.step(s, x, par)
        u2, _, _ = ctrl.step(s, moved, par)
        assert bool(np.array_equal(u1, u2)) == same
    par = {"ik": ip, "goal": goal, "deadband": jnp.asarray(0.5), "kp": jnp.asarray(0.0), "ki": jnp.asarray(1.0)}
    s = ctrl.init(x, par, jax.random.key(0))
    for _ in range(500):
        _, s, _ = ctrl.step(s, moved, par)
    assert np.all(np.abs(np.asarray(s.integral)) <= 20.0)       # anti-windup clip
