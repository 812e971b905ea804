"""Goal-region tasks of the soft arm: eq. 6.3 (seconds outside the box) and the task metric
against a NumPy reference, and the goal sets' place in the data coverage."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc.benchmarks import softarm as sa
from jmpc.errors import JmpcError
from jmpc.tasks import goal_region_metric


def _outside_reference(ee, low, high):
    """Per-step outside flags by explicit comparisons, one state at a time."""
    return np.array([0.0 if (low[0] <= e[0] <= high[0] and low[1] <= e[1] <= high[1]) else 1.0 for e in ee])


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_seconds_outside_and_task_metric_match_reference():
    rng = np.random.default_rng(0)
    for _ in range(10):
        T = int(rng.integers(5, 60))
        c = rng.uniform(-10, 10, 2)
        ee = c + rng.uniform(-2.5, 2.5, (T + 1, 2))
        flags = _outside_reference(ee, c - 1, c + 1)
        got = sa.seconds_outside(jnp.asarray(ee), jnp.asarray(c - 1), jnp.asarray(c + 1), sa.DT)
        np.testing.assert_allclose(got, sa.DT * flags[1:].sum(), rtol=1e-12)   # eq. 6.3: j = 1..T
        xs = np.zeros((T + 1, 26))
        xs[:, 20:22] = ee
        task = sa.goal_task(c, "t", "tune", steps=T)
        np.testing.assert_allclose(task.score(jnp.asarray(xs), jnp.zeros((T, 8))), flags.sum())
        assert task.metric.spec == goal_region_metric([20, 21], c - 1, c + 1).spec
        shared = sa.shared_metric(task)        # goal-relative form, the same for every goal
        np.testing.assert_allclose(shared.score(jnp.asarray(xs), jnp.zeros((T, 8))), flags.sum())


def test_goal_sets_and_reachability():
    tune, idt, ood = sa.tasks("tune"), sa.tasks("id"), sa.tasks("ood")
    assert (len(tune), len(idt), len(ood), len(sa.tasks("test"))) == (10, 12, 6, 18)
    x0 = np.asarray(sa.rest_observation())
    for t in tune + idt + ood:
        c = np.asarray(t.props["center"])
        assert np.max(np.abs(c - x0[20:22])) > 1.0             # x_0 is outside every goal box
        np.testing.assert_allclose(t.goal[20:22], c)
        np.testing.assert_allclose(np.delete(t.goal, [20, 21]), np.delete(x0, [20, 21]))
    # every goal is reachable in the task time: a bang-bang loop on the true goal pressures
    # (deadband 2 kPa, noise-free plant) ends inside every box
    quiet = sa.DEFAULT_PARAMS._replace(sigma_marker=jnp.asarray(0.0), sigma_pressure=jnp.asarray(0.0),
                                       p_drop=jnp.asarray(0.0))
    P = jnp.asarray(sa.TUNE_PRESSURES + sa.TEST_ID_PRESSURES + sa.TEST_OOD_PRESSURES, float)

    def final_tip(p_goal):
        def body(s, _):
            e = p_goal - s.y[22:]
            u = jnp.stack([e > 2.0, e < -2.0], -1).reshape(-1).astype(float)
            return sa.step(quiet, s, u), None
        s, _ = jax.lax.scan(body, sa.init(quiet, jnp.asarray(x0)), None, length=sa.TASK_STEPS)
        return s.y[20:22]

    tips = np.asarray(jax.jit(jax.vmap(final_tip))(P))
    centers = np.array([t.props["center"] for t in tune + idt + ood])
    assert np.all(np.abs(tips - centers) <= sa.GOAL_HALF_WIDTH), np.abs(tips - centers).max(0)
    with pytest.raises(JmpcError):
        sa.tasks("train")


@pytest.mark.slow
def test_goal_sets_sit_where_the_docs_say_in_the_coverage():
    """Tuning goals in well-covered boxes (>= 120 samples), in-distribution test goals >= 40,
    peripheral goals <= 15, in the default data ``generate(key(0))``."""
    d = sa.generate(jax.random.key(0))
    ee = d.x[:, :, 20:22].reshape(-1, 2)
    count = lambda t: int(np.sum(np.all(np.abs(ee - np.asarray(t.props["center"])) <= 1.0, -1)))
    assert d.u.shape[0] * d.u.shape[1] == 11400
    assert min(count(t) for t in sa.tasks("tune")) >= 120
    assert min(count(t) for t in sa.tasks("id")) >= 40
    assert max(count(t) for t in sa.tasks("ood")) <= 15
    H, xe, ye = sa.coverage(ee)
    assert H.sum() == len(ee) and np.allclose(np.diff(xe), 2.0) and np.allclose(np.diff(ye), 2.0)
