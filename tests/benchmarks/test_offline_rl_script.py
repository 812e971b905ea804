"""``benchmarks/offline_rl.py`` (thesis Fig. 5.3): BCQ's reward is the task's own metric split per
step, so a trajectory's return is J(x_0) - J, and each step's reward is the metric's term for it
(cart-pole: -1 for a state outside the goal, by a NumPy count; half-cheetah: the Gym reward). BCQ
itself needs the torch-based `baselines` extra and is not run here; its rendering is, from a
result file, with jmpc's committed histories."""
import importlib.util
import json
import os
import sys

import jax
import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def orl():
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    spec = importlib.util.spec_from_file_location("offline_rl", os.path.join(ROOT, "benchmarks", "offline_rl.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_per_step_rewards_are_the_metric_split_per_step(orl):
    from jmpc import benchmarks

    bm = benchmarks.get("cartpole")
    data = bm.generate(jax.random.key(3), 6, 50)
    r = orl.step_rewards(bm.task, data.x, data.u)
    spec = bm.task.metric.spec
    idx, goal = np.asarray(spec["dims"]), np.asarray(bm.task.goal)[np.asarray(spec["dims"])]
    e = np.abs(np.asarray(data.x)[:, 1:, idx] - goal)
    outside = (e.max(-1) if spec["norm"] == "inf" else np.sqrt((e ** 2).sum(-1))) > spec["delta"]
    np.testing.assert_array_equal(r, -outside.astype(float))
    J = np.array([float(bm.task.score(x, u)) for x, u in zip(data.x, data.u)])
    J0 = np.array([float(bm.task.score(x[:1], u[:0])) for x, u in zip(data.x, data.u)])
    np.testing.assert_allclose(r.sum(1), J0 - J)


def test_half_cheetah_rewards_are_the_gym_reward(orl):
    from jmpc.tasks import halfcheetah_metric, make_task
    from jmpc.types import System

    system = System(tuple("abc"), ("u", "v"), 0.05)
    task = make_task(system, halfcheetah_metric(0.05), [-1, -1], [1, 1], [[0.0, 0.0, 0.0]], 4)
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(2, 5, 3)), rng.uniform(-1, 1, size=(2, 4, 2))
    want = (x[:, 1:, 0] - x[:, :-1, 0]) / 0.05 - 0.1 * (u ** 2).sum(-1)
    np.testing.assert_allclose(orl.step_rewards(task, x, u), want, rtol=1e-5, atol=1e-5)


def test_render_writes_the_table_and_plot_from_a_result_file(orl, tmp_path):
    jm = orl.jmpc_curves("cartpole")
    assert len(jm) >= 5 and all(len(r["curve"]) == 100 for r in jm)
    res = {"command": "python benchmarks/offline_rl.py --quick", "d3rlpy": "x", "torch": "y", "steps": 10,
           "seeds": [0, 1], "machine": "m", "wall_s": 1.0, "jmpc": {"cartpole": jm},
           "bcq": {"cartpole": [{"seed": s, "true_score": 201.0 - s, "train_seconds": 1.0} for s in (0, 1)]}}
    orl.render(res, str(tmp_path))
    text = (tmp_path / "offline_rl.md").read_text()
    med = float(np.median([r["final"] for r in jm]))
    assert f"| cartpole | {len(jm)} | {med:g} |" in text and "200.5" in text
    assert (tmp_path / "offline_rl.png").stat().st_size > 5_000


def _steps_result(jm, ks=(5, 10, 20)):
    rows = [{"seed": 0, "true_score": 150.0, "train_seconds": 3.0,
             "checkpoints": [{"steps": k, "true_score": v, "train_seconds": k / 10}
                             for k, v in zip(ks, (201.0, 180.0, 150.0))]}]
    return {"command": "python benchmarks/offline_rl.py --checkpoints 5 10 20", "d3rlpy": "x", "torch": "y",
            "steps": max(ks), "seeds": [0], "machine": "m", "wall_s": 1.0, "checkpoints": list(ks),
            "jmpc": {"cartpole": jm}, "bcq": {"cartpole": rows}}


def test_render_steps_writes_one_row_per_seed_with_every_checkpoint(orl, tmp_path):
    jm = orl.jmpc_curves("cartpole")
    med = float(np.median([r["final"] for r in jm]))
    orl.render_steps(_steps_result(jm), str(tmp_path))
    text = (tmp_path / "offline_rl_steps.md").read_text()
    assert f"| cartpole | 0 | 201 | 180 | 150 | {med:g} ({len(jm)}) | " in text
    assert ("**yes**" in text) == (med < 150.0)
    assert "| cartpole | 0 | 0 | 1 | 2 |" in text                     # training seconds per checkpoint
    assert (tmp_path / "offline_rl_steps.png").stat().st_size > 5_000


def test_render_refuses_a_checkpoint_run_merged_with_others(orl, tmp_path, capsys):
    a = tmp_path / "a.json"
    a.write_text(json.dumps(_steps_result([])))
    b = tmp_path / "b.json"
    plain = {k: v for k, v in _steps_result([]).items() if k != "checkpoints"}
    b.write_text(json.dumps(plain))
    assert orl.main(["--render", str(a), str(b), "--out", str(tmp_path)]) == 2
    assert "not a mix" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--checkpoints", "0", "10"], ["--checkpoints", "10", "--steps", "5"],
                                  ["--checkpoints", "10", "--quick"]])
def test_checkpoints_refuse_bad_arguments(orl, argv, capsys):
    with pytest.raises(SystemExit) as e:
        orl.main(argv)
    assert e.value.code == 2 and "--checkpoints" in capsys.readouterr().err


def test_render_merges_checkpoint_runs_over_every_step_count(orl, tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_steps_result([], ks=(5, 10))))
    hc = _steps_result([], ks=(5, 10, 20))
    hc["bcq"] = {"pendulum": hc["bcq"]["cartpole"]}
    b.write_text(json.dumps(hc))
    assert orl.main(["--render", str(a), str(b), "--out", str(tmp_path)]) == 0
    text = (tmp_path / "offline_rl_steps.md").read_text()
    assert "BCQ J at 20 |" in text
    assert "| cartpole | 0 | 201 | 180 | - |" in text and "| pendulum | 0 | 201 | 180 | 150 |" in text
