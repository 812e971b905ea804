"""Aggregates over members x tasks x x0 against NumPy references: CVaR is the Rockafellar-Uryasev
minimum min_c c + E[(J - c)+] / alpha (computed here by brute force over c), the mean of the
worst k when alpha N = k, the mean at 100 %, and lies between the mean and the worst."""
import numpy as np
import pytest

from jmpc.errors import JmpcError
from jmpc.tasks import aggregate, check_aggregate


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


@pytest.mark.parametrize("bad", ["cvar0", "cvar101", "cvarx", "p-1", "p101", "best", ""])
def test_unknown_aggregates_are_one_line_errors(bad):
    with pytest.raises(JmpcError, match="unknown aggregate") as e:
        check_aggregate(bad)
    assert "\n" not in str(e.value)
