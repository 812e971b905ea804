"""``benchmarks/needle_depth.py``: the goal-depth sweep of perforations (issue 13).

Its statistics are checked against formulas written out here, its goal against the plant (a deeper
goal must end deeper, for the baseline too, which steers to a point and not to a ratio), and bad
arguments against the CLI's one-line error."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import needle_depth as ndp  # noqa: E402


def _exact_mcnemar(b: int, c: int) -> float:
    """Two-sided exact McNemar p from the binomial pmf written out (not scipy)."""
    n = b + c
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


@pytest.mark.parametrize("pairs", [(5, 0), (7, 2), (3, 3), (0, 1), (12, 4)])
def test_mcnemar_counts_the_discordant_pairs_and_matches_the_binomial_formula(pairs):
    b, c = pairs
    rng = np.random.default_rng(b * 31 + c)
    both = rng.integers(0, 5)
    neither = rng.integers(0, 20)
    a = np.array([True] * b + [False] * c + [True] * both + [False] * neither)
    z = np.array([False] * b + [True] * c + [True] * both + [False] * neither)
    perm = rng.permutation(a.size)
    only_a, only_b, p = ndp.mcnemar(a[perm], z[perm])
    assert (only_a, only_b) == (b, c)
    assert p == pytest.approx(_exact_mcnemar(b, c), rel=1e-12)


def test_mcnemar_without_discordant_pairs_is_one():
    x = np.array([True, False, False])
    assert ndp.mcnemar(x, x) == (0, 0, 1.0)


def test_rate_ci_is_clopper_pearson():
    """Against the beta quantiles of the Clopper-Pearson definition (k = 0 and k = n: one-sided)."""
    from scipy import stats
    for k, n in ((0, 20), (3, 40), (20, 20)):
        lo, hi = ndp.rate_ci(k, n)
        want_lo = 0.0 if k == 0 else stats.beta.ppf(0.025, k, n - k + 1)
        want_hi = 1.0 if k == n else stats.beta.ppf(0.975, k + 1, n - k)
        assert lo == pytest.approx(want_lo, abs=1e-9) and hi == pytest.approx(want_hi, abs=1e-9)


def test_the_goal_point_is_the_planners_default_at_depth_ninety():
    from jmpc.benchmarks import needle as nd
    assert ndp.goal_y_off(0.9) == pytest.approx(float(nd.line_params()["y_off"]))
    assert ndp.goal_y_off(0.95) < ndp.goal_y_off(0.9)


@pytest.mark.slow   # about a minute on one core: the MPC's insertion program compiles
def test_a_deeper_goal_ends_deeper_for_both_controllers():
    """Both controllers, on the same four insertions, end deeper when the goal is deeper, and a
    perforation means the true depth ratio reached 1."""
    res = ndp.sweep([0.88, 0.96], corneas=2, per=2, seed=0)
    for name in ndp.CONTROLLERS:
        shallow, deep = res[(0.88, name)], res[(0.96, name)]
        assert np.median(deep["depth"]) > np.median(shallow["depth"]) + 0.02, name
        for r in (shallow, deep):
            assert r["depth"].shape == (4,) and r["perf"].dtype == bool
            assert not np.any(r["perf"] & (r["depth"] < 1.0 - 0.2)), name


def test_cli_rejects_a_goal_outside_the_cornea_in_one_line():
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "needle_depth.py"), "--goals", "0.9", "1.2"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "--goals" in p.stderr and "1.2" in p.stderr and "Traceback" not in p.stderr
