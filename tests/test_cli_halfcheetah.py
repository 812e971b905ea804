"""The half-cheetah's first try through the command line: ``jmpc control --benchmark halfcheetah``.

In a file of its own: under ``--dist loadfile`` one worker runs a file, and this test is the slow
tier's longest (about 10 min on one core), so it should not queue behind the other CLI tests.
"""
import json

import pytest

from jmpc.cli import main


@pytest.fixture(autouse=True)
def _no_reexec(monkeypatch):
    monkeypatch.setenv("JMPC_NO_REEXEC", "1")


@pytest.mark.slow   # compile ~100 s + run ~330 s on this 2-core CPU (true MJX model inside iLQR)
def test_control_runs_the_half_cheetah_forward_with_its_own_objective(capsys):
    """The defaults (--objective auto = cheetah with its hand-set weights) run forward: 200 is
    standing still (the quad default scored 200.4 before cheetah was the auto choice). On two
    host devices and two cores, as CI runs it: before MJX's Cholesky was traced LAPACK-free this
    hung at 0 % CPU (tests/optim/test_lapack_free.py)."""
    rc = main(["control", "--benchmark", "halfcheetah", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    print(json.dumps(res))   # shown by `pytest -rP`: J, compile and run seconds
    assert res["objective"] == "cheetah" and res["finite"] and res["score"] < 170, res
