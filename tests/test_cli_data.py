"""``jmpc data`` through the real CLI (subprocess): output file, and one-line errors with exit 2."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jmpc.cli import main
from jmpc.data import load_npz

PY = [sys.executable, "-m", "jmpc"]


def jmpc(*args, timeout=120):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run(PY + list(args), capture_output=True, text=True, timeout=timeout, env=env)


def test_data_writes_loadable_npz(tmp_path):
    out = tmp_path / "pend.dat"  # any name: written at exactly this path
    r = jmpc("data", "--benchmark", "pendulum", "--trajectories", "7", "--length", "13", "--seed", "3",
             "-o", str(out), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info == {"benchmark": "pendulum", "file": str(out), "x": [7, 14, 2], "u": [7, 13, 1]}
    ds = load_npz(str(out))
    assert ds.x.shape == (7, 14, 2) and ds.u.shape == (7, 13, 1)
    assert np.all(np.abs(ds.u) <= 2) and np.all(ds.lengths == 13)


@pytest.mark.parametrize("args,msg", [
    (["--benchmark", "nope"], "unknown benchmark 'nope'"),
    (["--benchmark", "pendulum", "--trajectories", "0"], "must be positive"),
    (["--benchmark", "pendulum", "--trajectories", "abc"], "invalid int value"),
    (["--benchmark", "pendulum", "--length", "-4"], "must be positive"),
    (["--benchmark", "pendulum", "--seed", "-1"], "--seed must be in"),
    (["--benchmark", "pendulum", "--trajectories", "100000", "--length", "100000"], "exceeds"),
    (["--benchmark", "pendulum", "--engine", "mujoco-c"], "only available for halfcheetah"),
    (["--benchmark", "pendulum", "--engine", "warp"], "invalid choice"),
])
def test_errors_in_process(tmp_path, capsys, args, msg):
    try:
        rc = main(["data", *args, "-o", str(tmp_path / "o.npz")])
    except SystemExit as e:  # argparse errors
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2
    assert msg in err and err.startswith("jmpc: error:") and err.count("\n") == 1


def test_bad_path_and_unknown_benchmark_subprocess(tmp_path):
    r = jmpc("data", "--benchmark", "pendulum", "--trajectories", "2", "--length", "3",
             "-o", str(tmp_path / "missing" / "dir" / "d.npz"))
    assert r.returncode == 2 and r.stderr.startswith("jmpc: error: cannot write") and r.stderr.count("\n") == 1
    assert "Traceback" not in r.stderr
    r = jmpc("data", "--benchmark", "nope", "-o", str(tmp_path / "d.npz"))
    assert r.returncode == 2 and "unknown benchmark 'nope'" in r.stderr and r.stderr.count("\n") == 1
    assert not (tmp_path / "d.npz").exists()


def test_halfcheetah_c_engine(tmp_path):
    out = tmp_path / "hc.npz"
    assert main(["data", "--benchmark", "halfcheetah", "--engine", "mujoco-c", "--trajectories", "2",
                 "--length", "5", "-o", str(out)]) == 0
    ds = load_npz(str(out))
    assert ds.x.shape == (2, 6, 18) and ds.u.shape == (2, 5, 6)
