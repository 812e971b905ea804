"""CLI input errors: one clear line, exit code 2, no traceback."""
import json
import sys

import pytest

from jmpc.cli import main


@pytest.fixture(autouse=True)
def _no_reexec(monkeypatch):
    monkeypatch.setenv("JMPC_NO_REEXEC", "1")


@pytest.mark.parametrize("argv, needle", [
    (["tune", "--benchmark", "nosuch", "--iters", "2"], "unknown benchmark"),
    (["tune", "--data", "missing.npz", "--task", "missing.json", "--iters", "2"], "task file not found"),
    (["tune", "--benchmark", "cartpole", "--model", "nosuch", "--iters", "2", "--trajectories", "4",
      "--length", "5"], "unknown model"),
    (["tune", "--benchmark", "cartpole", "--aggregate", "p200", "--iters", "2", "--trajectories", "4",
      "--length", "5"], "unknown aggregate"),
    (["tune", "--benchmark", "cartpole", "--aggregate", "median/best", "--iters", "2", "--trajectories", "4",
      "--length", "5"], "unknown aggregate 'median/best'"),
    (["tune", "--iters", "2"], "--benchmark"),
    (["evaluate", "nosuchdir", "--benchmark", "cartpole"], "directory not found"),
])
def test_bad_input_is_one_line_exit_2(argv, needle, tmp_path, capsys):
    rc = main(argv + ["--out", str(tmp_path / "o")] if argv[0] == "tune" else argv)
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_bad_task_file(tmp_path, capsys):
    bad = tmp_path / "t.json"
    bad.write_text(json.dumps({"dt": 0.05}))
    rc = main(["tune", "--data", str(tmp_path / "d.npz"), "--task", str(bad), "--iters", "2", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "missing keys" in err


def test_resume_without_run(tmp_path, capsys):
    assert main(["tune", "--out", str(tmp_path), "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("benchmark", ["cartpole", "pendulum"])
def test_auto_tune_first_trial_swings_up(benchmark, tmp_path, capsys):
    """``jmpc tune`` with every class on auto (the defaults): its portfolio's first configuration,
    weighted from the task and the data alone, already swings up the true plant."""
    rc = main(["tune", "--benchmark", benchmark, "--iters", "1", "--trajectories", "200", "--inprocess", "--json",
               "--out", str(tmp_path / "o")])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and out["iterations"] == 1
    assert out["best_config"]["model"] == "sindy" and out["best_config"]["optimizer"] == "ilqr"
    assert out["true_score"] < 60, out    # 201 = never upright


def test_cli_warnings_go_to_the_current_stderr(monkeypatch):
    """jmpc's log handler writes to whatever sys.stderr is when it emits (a handler bound to the
    stream of its creation wrote to a closed one in the suite: 'Logging error' and a traceback)."""
    import io
    import logging

    from jmpc.cli import _log_to_stderr

    _log_to_stderr()
    for _ in range(2):
        buf = io.StringIO()
        monkeypatch.setattr(sys, "stderr", buf)
        logging.getLogger("jmpc.tune").warning("a warning")
        assert buf.getvalue() == "jmpc: WARNING: a warning\n"


def test_fixed_categorical_values_from_the_command_line_are_legal():
    """``--fix lqr:ishorizonfinite=false`` keeps the choice's string (a bool cast made it illegal), and the
    horizon it removes takes its forbidden relation to horizon_max with it (KeyError before)."""
    from jmpc import benchmarks
    from jmpc.cli.tune import _value
    from jmpc.tune import config_space

    bm = benchmarks.get("cartpole")
    fixed = {"lqr:ishorizonfinite": _value("false"), "mlp:controlaffine": _value("yes"), "lqr:horizon_max": _value("30")}
    cs = config_space(bm.system, ["mlp"], ["quad"], ["lqr"], fixed=fixed)
    assert cs["lqr:ishorizonfinite"].value == "false" and cs["mlp:controlaffine"].value == "yes"
    assert cs["lqr:horizon_max"].value == 30
