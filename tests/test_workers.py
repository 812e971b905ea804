"""jmpc.workers' pools hold any evaluator (not only the tuner's): results in job order, a dying,
hanging (0 % CPU) or slow item costs that item only, a failed multi-item job is re-run item by
item, and the pool goes on with a replacement worker."""
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pool_toys  # noqa: E402
from jmpc.workers import ProcessPool  # noqa: E402


def _run(pool, jobs):
    got = {}
    try:
        pool.run(jobs, lambda j, p, r: got.__setitem__((j, p), r))
    finally:
        pool.close()
    return [[got[(j, p)] for p in range(len(job))] for j, job in enumerate(jobs)]


def test_process_pool_isolates_a_dying_and_a_hanging_item():
    pool = ProcessPool(pool_toys.load, b"1", pool_toys.fail, workers=1, stall_timeout=3.0)
    res = _run(pool, [[1, 2], [3, "die", 4], ["hang"], [5]])
    assert res[0] == [2, 5] and res[3] == [26]
    assert res[1][0] == 10 and res[1][2] == 17            # re-run one by one: only the culprit fails
    assert res[1][1][:2] == ("failed", "crashed") and "exit code 3" in res[1][1][2]
    assert res[2][0][:2] == ("failed", "hung") and "no CPU progress" in res[2][0][2]


def test_process_pool_deadline_counts_per_item():
    pool = ProcessPool(pool_toys.load, b"0", pool_toys.fail, workers=2, timeout=3.0, stall_timeout=60.0)
    res = _run(pool, [["spin"], [6], [7, 8]])
    assert res[0][0][:2] == ("failed", "timeout") and "time limit of 3.0 s" in res[0][0][2]
    assert res[1] == [36] and res[2] == [49, 64]


def test_a_loader_that_raises_is_a_clear_error():
    from jmpc.errors import JmpcError
    with pytest.raises(JmpcError, match="worker setup failed: ValueError"):
        _run(ProcessPool(pool_toys.load, b"not a number", pool_toys.fail), [[1]])
