"""Test configuration: references are compared in float64."""
import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import sys  # noqa: E402

import pytest  # noqa: E402


class _CurrentStderr:
    """A stream that writes to whatever ``sys.stderr`` is at the moment and is never closed."""

    def write(self, s):
        return sys.stderr.write(s)

    def flush(self):
        sys.stderr.flush()

    def isatty(self):
        return False

    def close(self):
        pass


@pytest.fixture(autouse=True)
def _absl_handler_writes_to_the_current_stderr():
    """absl's log handler keeps the ``sys.stderr`` of absl's import (in a test process: pytest's
    capture stream of the test module that imported optax/flax at collection). SMAC's logging setup
    (``logging.config.dictConfig``) closes every existing handler, and absl's ``close`` closes its
    stream unless it is the ``sys.stderr`` of that moment: the capture file of another test, which
    pytest then fails to read at teardown ('I/O operation on closed file'), and every later test
    in that worker errors at setup (the slow tier's 39 errors of 2026-12-21, after
    test_auto_tune_first_trial_swings_up ran SMAC in-process). Point it at a proxy instead."""
    absl = sys.modules.get("absl.logging")
    if absl is not None:
        handler = absl.get_absl_handler().python_handler
        if not isinstance(handler.stream, _CurrentStderr):
            handler.stream = _CurrentStderr()
    yield


@pytest.fixture(autouse=True)
def _room_for_memory_mappings():
    """Start each test with at most half of the process's memory mappings held. One process that
    runs many tests keeps their compiled programs; past 75 % of ``vm.max_map_count`` the tuner drops
    them all between trials (``jmpc._memo.relieve_mappings``) and compiles again, so a test that
    counts compiles would see that depend on the tests before it (the whole default tier in one
    process, 2026-12-23: ``test_free_mlp_sizes_compile_once`` counted 2). Clearing here, before the
    test, keeps what each test measures its own."""
    from jmpc import _memo

    got = _memo.mappings()
    if got is not None and got[0] > 0.5 * got[1]:
        jax.clear_caches()
    yield


def pytest_collection_modifyitems(config, items):
    """Run the test files longest first (``tests/durations.json`` for the default tier,
    ``tests/durations_slow.json`` for ``-m slow``, both written by ``tests/update_durations.py``;
    files it does not list keep their order, after the listed ones).

    ``make test`` runs two ``loadfile`` workers, each taking the next whole file. xdist's own order
    (most tests first) put one-test files such as the needle smoke (about 90 s) near the end, where
    the other worker idles while it runs; longest first aims to keep the two workers' ends close
    (docs/results/ci.md, session 28: one A/B pair 13 % faster, another equal). The order changes
    nothing that a test checks: each file's tests keep theirs."""
    import json

    slow = (config.getoption("markexpr", "") or "").strip() == "slow"   # make test-slow: the slow tier's own times
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "durations_slow.json" if slow else "durations.json")
    try:
        with open(path) as fh:
            seconds = json.load(fh)
    except (OSError, ValueError):
        return
    root = str(config.rootpath)
    files = {id(it): os.path.relpath(str(it.path), root).replace(os.sep, "/") for it in items}
    items.sort(key=lambda it: -seconds.get(files[id(it)], 0.0))   # stable: each file's tests keep their order
