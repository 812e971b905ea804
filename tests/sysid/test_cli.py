import json
import subprocess
import sys

import numpy as np

from jmpc.cli import main


def test_json_output_in_process(capsys):
    rc = main(["sysid", "--benchmark", "pendulum", "--model", "koopman", "--trajectories", "12", "--length", "40", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out) == {"model", "rmse_1s", "rmse_1step", "fit_seconds"} and out["model"] == "koopman"
    assert np.isfinite(out["rmse_1s"]) and out["rmse_1step"] <= out["rmse_1s"]


def test_data_file_and_dt(tmp_path, capsys):
    rng = np.random.default_rng(0)
    A = np.array([[0.9, 0.1], [0.0, 0.8]])
    u = rng.uniform(-1, 1, size=(10, 30, 1))
    x = np.zeros((10, 31, 2)); x[:, 0] = rng.normal(size=(10, 2))
    for t in range(30):
        x[:, t + 1] = x[:, t] @ A.T + u[:, t] @ np.array([[0.0, 1.0]])
    f = tmp_path / "d.npz"
    np.savez(f, x=x, u=u)
    assert main(["sysid", "--data", str(f), "--model", "arx", "--dt", "0.1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["rmse_1s"] < 1e-3  # linear data: ARX is exact up to float32
    assert main(["sysid", "--data", str(f), "--model", "arx", "--dt", "-1"]) == 2
    assert main(["sysid", "--data", str(tmp_path / "missing.npz"), "--model", "arx"]) == 2
    # a tuning run kept in --out: a second run there needs --resume, which continues it
    run = tmp_path / "run"
    base = ["sysid", "--data", str(f), "--model", "arx", "--dt", "0.1", "--out", str(run)]
    assert main(base + ["--tune-iters", "2"]) == 0
    assert main(base + ["--tune-iters", "3"]) == 2                      # would overwrite it
    assert main(["sysid", "--data", str(f), "--model", "arx", "--resume", "--tune-iters", "3"]) == 2   # no --out
    assert main(base + ["--tune-iters", "3", "--resume"]) == 0
    hist = [json.loads(line) for line in (run / "history.jsonl").read_text().splitlines()]
    assert len(hist) == 3 and len({h["config"]["arx:history"] for h in hist}) == 3


def test_bad_input_exit_code_subprocess():
    r = subprocess.run([sys.executable, "-m", "jmpc", "sysid", "--benchmark", "nosuch", "--model", "arx"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "nosuch" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = subprocess.run([sys.executable, "-m", "jmpc", "sysid", "--benchmark", "pendulum", "--model", "lstm"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
