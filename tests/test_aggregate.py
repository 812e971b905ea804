"""Aggregates over members x tasks x x0 against NumPy references: CVaR is the Rockafellar-Uryasev
minimum min_c c + E[(J - c)+] / alpha (computed here by brute force over c), the mean of the
worst k when alpha N = k, the mean at 100 %, and lies between the mean and the worst."""
import numpy as np
import pytest

from jmpc.errors import JmpcError
from jmpc.tasks import aggregate, aggregate_tasks, check_aggregate


def _ru_cvar(v, alpha):
    """Rockafellar & Uryasev (2000): CVaR_alpha = min over c of c + mean((v - c)+) / alpha; the
    minimum is attained at a sample, so a search over the samples is exact."""
    return min(c + np.mean(np.maximum(v - c, 0.0)) / alpha for c in v)


@pytest.mark.parametrize("q", [5, 10, 12.5, 20, 33, 50, 80, 100])
@pytest.mark.parametrize("n", [1, 7, 40, 201])
def test_cvar_matches_the_rockafellar_uryasev_minimum(q, n):
    v = np.random.default_rng(n).gamma(2.0, 10.0, size=n)
    got = aggregate(v.reshape(-1, 1) if n % 2 else v, f"cvar{q:g}")
    assert got == pytest.approx(_ru_cvar(v, q / 100), rel=1e-12)
    assert np.mean(v) - 1e-9 <= got <= np.max(v) + 1e-9


def test_cvar_integer_tail_is_the_mean_of_the_worst_k():
    v = np.random.default_rng(0).integers(20, 201, size=(4, 3, 5)).astype(float)   # members x tasks x x0
    assert aggregate(v, "cvar20") == pytest.approx(np.mean(np.sort(v.ravel())[-12:]))
    assert aggregate(v, "cvar100") == pytest.approx(v.mean())


def test_other_aggregates_match_numpy():
    v = np.random.default_rng(1).normal(size=(3, 2, 5))
    assert aggregate(v, "mean") == pytest.approx(np.mean(v))
    assert aggregate(v, "median") == pytest.approx(np.median(v))
    assert aggregate(v, "worst") == np.max(v)
    assert aggregate(v, "p80") == np.percentile(v, 80, method="nearest")


@pytest.mark.parametrize("within, across, ref_within, ref_across", [
    ("median", "worst", lambda a: np.median(a, axis=1), np.max),
    ("mean", "p80", lambda a: np.mean(a, axis=1), lambda t: np.percentile(t, 80, method="nearest")),
    ("worst", "median", lambda a: np.max(a, axis=1), np.median),
    ("p50", "mean", lambda a: np.percentile(a, 50, axis=1, method="nearest"), np.mean),
])
def test_nested_aggregate_reduces_each_tasks_lanes_then_the_tasks(within, across, ref_within, ref_across):
    v = np.random.default_rng(2).gamma(2.0, 10.0, size=(4, 5, 3))     # members x tasks x x0
    per_task = np.moveaxis(v, 1, 0).reshape(5, -1)                      # each task's 12 lanes
    want = ref_across(ref_within(per_task))
    assert aggregate(v, f"{within}/{across}") == pytest.approx(want, rel=1e-12)
    # the same from per-task lists, and from (tasks, x0) without a member axis
    assert aggregate_tasks(list(per_task), f"{within}/{across}") == pytest.approx(want, rel=1e-12)
    assert aggregate(per_task.reshape(5, 12), f"{within}/{across}") == pytest.approx(want, rel=1e-12)


def test_a_nested_worst_sees_one_bad_task_that_the_flat_median_ignores():
    v = np.full((4, 5, 1), 30.0)
    v[:, 0, 0] = 120.0                          # every member is bad on the first task
    assert aggregate(v, "median") == 30.0
    assert aggregate(v, "median/worst") == 120.0
    assert aggregate(v[:, :, 0].T.reshape(-1), "median") == 30.0   # flat: the layout does not matter
    # ragged tasks (different numbers of initial states): per-task lists
    assert aggregate_tasks([[1.0, 2.0, 9.0], [4.0]], "median/mean") == pytest.approx(3.0)
    assert aggregate_tasks([[1.0, 2.0, 9.0], [4.0]], "median") == pytest.approx(3.0)


@pytest.mark.parametrize("bad", ["cvar0", "cvar101", "cvarx", "p-1", "p101", "best", "",
                                 "median/", "/worst", "median/worst/mean", "median/best"])
def test_unknown_aggregates_are_one_line_errors(bad):
    with pytest.raises(JmpcError, match="unknown aggregate") as e:
        check_aggregate(bad)
    assert "\n" not in str(e.value)
