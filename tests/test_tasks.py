"""Metrics vs NumPy; task construction, JSON task files and their errors (hypothesis)."""
import json

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jmpc.errors import JmpcError
from jmpc.tasks import (goal_region_metric, halfcheetah_metric, load_task, make_task, metric_from_spec,
                        quadratic_metric, task_from_dict, task_to_dict, threshold_metric)
from jmpc.types import System

SYS = System(("a", "b", "c"), ("u", "v"), 0.1)
SETTINGS = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
finite = st.floats(-5, 5, allow_nan=False, allow_infinity=False, allow_subnormal=False)  # XLA CPU flushes denormals


def traj(draw_shape=(11, 3)):
    return hnp.arrays(np.float64, draw_shape, elements=finite)


@SETTINGS
@given(traj(), traj((11, 3)), st.floats(0.05, 3), st.sampled_from(["inf", "2"]),
       st.lists(st.integers(0, 2), min_size=1, max_size=3, unique=True))
def test_threshold_metric_vs_numpy(xs, g, delta, norm, dims):
    goal = g[0]
    e = xs[:, dims] - goal[dims]
    d = np.max(np.abs(e), axis=1) if norm == "inf" else np.linalg.norm(e, axis=1)
    J = threshold_metric(delta, dims, norm).fn(jnp.asarray(xs), jnp.zeros((10, 2)), jnp.asarray(goal))
    assert float(J) == np.sum(d > delta)


@SETTINGS
@given(traj(), hnp.arrays(np.float64, (10, 2), elements=finite), hnp.arrays(np.float64, 3, elements=st.floats(0, 3)),
       hnp.arrays(np.float64, (2, 2), elements=finite))
def test_quadratic_metric_vs_numpy(xs, us, q, Rh):
    goal = np.array([0.5, -1.0, 2.0])
    R = Rh @ Rh.T
    ref = sum((x - goal) @ np.diag(q) @ (x - goal) for x in xs) + sum(u @ R @ u for u in us)
    J = quadratic_metric(q, R).fn(jnp.asarray(xs), jnp.asarray(us), jnp.asarray(goal))
    assert float(J) == pytest.approx(ref, rel=1e-10, abs=1e-10)


@SETTINGS
@given(traj(), st.floats(-3, 0, allow_subnormal=False), st.floats(0, 3, allow_subnormal=False))
def test_goal_region_metric_vs_numpy(xs, lo, hi):
    ref = np.sum((xs[:, [0, 2]] < [lo, lo]).any(1) | (xs[:, [0, 2]] > [hi, hi]).any(1))
    J = goal_region_metric([0, 2], [lo, lo], [hi, hi]).fn(jnp.asarray(xs), jnp.zeros((10, 2)), jnp.zeros(3))
    assert float(J) == ref


def test_halfcheetah_metric_vs_numpy():
    rng = np.random.default_rng(0)
    xs, us = rng.normal(size=(21, 4)), rng.normal(size=(20, 2))
    ref = 20.0 - sum(-0.1 * us[t] @ us[t] + (xs[t + 1, 0] - xs[t, 0]) / 0.05 for t in range(20))
    assert float(halfcheetah_metric(0.05, 0.1, 20.0).fn(jnp.asarray(xs), jnp.asarray(us), None)) == pytest.approx(ref)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_metrics_dtype_and_vmap(dtype):
    xs, us, g = jnp.ones((4, 11, 3), dtype), jnp.ones((4, 10, 2), dtype), jnp.zeros(3, dtype)
    for m in (threshold_metric(0.1, [0, 1]), quadratic_metric([1, 2, 3], [1, 1]),
              goal_region_metric([1], [-1], [1]), halfcheetah_metric(0.05)):
        J = jax.jit(jax.vmap(m.fn, in_axes=(0, 0, None)))(xs, us, g)
        assert J.shape == (4,) and J.dtype == dtype, m.kind


def base_dict():
    return {"name": "t", "dt": 0.1, "state_names": ["a", "b", "c"], "control_names": ["u", "v"],
            "u_min": [-1, -2], "u_max": [1, 2], "init_states": [[0, 0, 0], [1, 1, 1]], "steps": 20,
            "goal": [0, 0, 1], "metric": {"kind": "threshold", "delta": 0.2, "dims": [0, 1], "norm": "2"},
            "x_min": [-5, -5, -5], "x_max": [5, 5, 5], "extra_prop": 3}


def test_task_json_round_trip(tmp_path):
    t = task_from_dict(base_dict())
    p = tmp_path / "t.json"
    p.write_text(json.dumps(task_to_dict(t)))
    t2 = load_task(str(p))
    for f in ("u_min", "u_max", "x_min", "x_max", "init_states", "goal"):
        np.testing.assert_array_equal(getattr(t2, f), getattr(t, f))
    assert t2.steps == 20 and t2.metric.spec == t.metric.spec and t2.props == {"extra_prop": 3}
    assert t2.system == t.system


@SETTINGS
@given(hnp.arrays(np.float64, 2, elements=finite), hnp.arrays(np.float64, 2, elements=st.floats(0.01, 5)),
       hnp.arrays(np.float64, (3, 3), elements=finite), st.integers(1, 500),
       st.sampled_from([{"kind": "threshold", "delta": 0.3, "dims": [2]},
                        {"kind": "quadratic", "Q": [1.0, 2.0, 3.0], "R": [[1.0, 0.0], [0.0, 1.0]]},
                        {"kind": "goal_region", "dims": [0, 1], "low": [-1.0, -1.0], "high": [1.0, 2.0]},
                        {"kind": "halfcheetah", "dt": 0.05, "ctrl_weight": 0.1, "offset": 200.0}]))
def test_random_valid_tasks_round_trip(lo, width, x0, steps, metric):
    d = base_dict() | {"u_min": lo.tolist(), "u_max": (lo + width).tolist(), "init_states": x0.tolist(),
                       "steps": steps, "metric": metric}
    t = task_from_dict(d)
    t2 = task_from_dict(json.loads(json.dumps(task_to_dict(t))))
    np.testing.assert_array_equal(t2.u_max, t.u_max)
    np.testing.assert_array_equal(t2.init_states, x0)
    assert t2.metric.spec == t.metric.spec and t2.steps == steps


BAD = [
    ({"u_min": [1, -2], "u_max": [0, 2]}, "inverted control bounds"),
    ({"x_min": [0, -5, -5], "x_max": [0, 5, 5]}, "inverted state bounds"),
    ({"u_min": [-1]}, "u_min/u_max must have 2"),
    ({"u_max": [1, float("nan")]}, "finite"),
    ({"init_states": [[0, 0]]}, "init_states"),
    ({"init_states": [[0, float("nan"), 0]]}, "NaN"),
    ({"init_states": []}, "init_states"),
    ({"steps": 0}, "steps"),
    ({"steps": "ten"}, "steps"),
    ({"goal": [0, 0]}, "goal"),
    ({"dt": -1}, "dt must be positive"),
    ({"dt": "x"}, "dt must be a number"),
    ({"state_names": []}, "state_names"),
    ({"control_names": "u"}, "control_names"),
    ({"metric": {"kind": "wat"}}, "unknown metric kind 'wat'"),
    ({"metric": {"delta": 1}}, "kind"),
    ({"metric": {"kind": "threshold"}}, "missing key 'delta'"),
    ({"metric": {"kind": "threshold", "delta": "x"}}, "bad value"),
    ({"metric": {"kind": "threshold", "delta": -1.0}}, "delta must be positive"),
    ({"metric": {"kind": "threshold", "delta": 1.0, "norm": "1"}}, "norm"),
    ({"metric": {"kind": "threshold", "delta": 1.0, "dims": [3]}}, "dims"),
    ({"metric": {"kind": "threshold", "delta": 1.0, "dims": 1}}, "dims"),
    ({"metric": {"kind": "quadratic", "Q": [1, 1], "R": [1, 1]}}, "Q must be 3 x 3"),
    ({"metric": {"kind": "quadratic", "Q": [1, 1, 1], "R": [1]}}, "R must be 2 x 2"),
    ({"metric": {"kind": "quadratic", "Q": [[1, 2, 3]], "R": [1, 1]}}, "square"),
    ({"metric": {"kind": "quadratic", "Q": [1, "a", 1], "R": [1, 1]}}, "numeric"),
    ({"metric": {"kind": "goal_region", "dims": [0], "low": [1.0], "high": [0.0]}}, "low must be <= high"),
    ({"metric": {"kind": "goal_region", "dims": [0], "low": [1.0, 2.0], "high": [3.0]}}, "entries"),
    ({"metric": {"kind": "halfcheetah", "dt": 0}}, "dt must be positive"),
]


@pytest.mark.parametrize("change,msg", BAD)
def test_bad_task_dicts(change, msg):
    with pytest.raises(JmpcError, match=msg) as e:
        task_from_dict(base_dict() | change)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("key", ["dt", "state_names", "u_min", "init_states", "steps", "metric"])
def test_missing_keys(key):
    d = base_dict()
    del d[key]
    with pytest.raises(JmpcError, match=f"missing keys \\['{key}'\\]"):
        task_from_dict(d)


json_values = st.recursive(st.none() | st.booleans() | st.integers(-3, 300) | st.floats(allow_nan=True) | st.text(max_size=3),
                           lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=3), c, max_size=3),
                           max_leaves=8)


@SETTINGS
@given(st.sampled_from(list(base_dict())), json_values)
def test_fuzzed_task_dict_only_jmpc_errors(key, value):
    d = base_dict() | {key: value}
    try:
        task_from_dict(d)
    except JmpcError as e:
        assert "\n" not in str(e)


@SETTINGS
@given(json_values)
def test_fuzzed_metric_spec_only_jmpc_errors(value):
    spec = value if not isinstance(value, dict) else value | {"kind": "quadratic"}
    for s in (spec, {"kind": "threshold", "delta": value}, {"kind": "goal_region", "dims": value, "low": [0], "high": [1]}):
        try:
            metric_from_spec(s, 3)
        except JmpcError:
            pass


def test_file_errors(tmp_path):
    with pytest.raises(JmpcError, match="task file not found"):
        load_task(str(tmp_path / "nope.json"))
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(JmpcError, match="invalid JSON"):
        load_task(str(p))
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(JmpcError, match="cannot read|invalid JSON"):
        load_task(str(p))
    with pytest.raises(JmpcError, match="cannot read"):
        load_task(str(tmp_path))  # a directory
    p.write_text("[1, 2]")
    with pytest.raises(JmpcError, match="JSON object"):
        load_task(str(p))


def test_make_task_direct():
    t = make_task(SYS, threshold_metric(0.1, [0]), [-1, -1], [1, 1], [0, 0, 0], 5)
    assert t.init_states.shape == (1, 3) and np.all(np.isinf(t.x_max)) and t.goal.tolist() == [0, 0, 0]
    with pytest.raises(JmpcError, match="steps"):
        make_task(SYS, threshold_metric(0.1, [0]), [-1, -1], [1, 1], [0, 0, 0], True)
