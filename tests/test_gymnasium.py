"""gymnasium and Minari interop (the extra ``jmpc[gym]``), against the real environments: datasets
collected from envs equal stepping them by hand, a collect -> tune -> save/load -> evaluate round
trip, a MuJoCo env, a Minari dataset written by Minari's own DataCollector, and bad input."""
import subprocess
import sys

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
minari = pytest.importorskip("minari")

import jmpc  # noqa: E402
from jmpc.data import from_gymnasium, from_minari, task_from_env  # noqa: E402
from jmpc.errors import JmpcError  # noqa: E402


def test_mountaincar_shapes_dtypes_and_reproducible():
    env = gym.make("MountainCarContinuous-v0")
    ds = from_gymnasium(env, episodes=3, steps=40, seed=7)
    n, m = env.observation_space.shape[0], env.action_space.shape[0]
    assert ds.x.shape == (3, 41, n) and ds.u.shape == (3, 40, m) and ds.lengths.tolist() == [40, 40, 40]
    assert ds.x.dtype == np.float64 and ds.u.dtype == np.float64
    # the float64 states hold the env's float32 observations exactly, inside its observation box
    assert np.array_equal(ds.x.astype(env.observation_space.dtype).astype(np.float64), ds.x)
    assert all(env.observation_space.contains(x.astype(np.float32)) for x in ds.x.reshape(-1, n))
    assert np.all(ds.u >= env.action_space.low) and np.all(ds.u <= env.action_space.high)
    again = from_gymnasium("MountainCarContinuous-v0", episodes=3, steps=40, seed=7)
    assert np.array_equal(ds.x, again.x) and np.array_equal(ds.u, again.u)
    other = from_gymnasium("MountainCarContinuous-v0", episodes=3, steps=40, seed=8)
    assert not np.array_equal(ds.x[:, 0], other.x[:, 0]) and not np.array_equal(ds.u, other.u)


def test_mountaincar_transitions_equal_stepping_by_hand():
    ds = from_gymnasium("MountainCarContinuous-v0", episodes=2, steps=30, seed=3)
    env = gym.make("MountainCarContinuous-v0")
    for i in range(2):
        obs, _ = env.reset(seed=3 + i)
        assert np.array_equal(ds.x[i, 0], obs)
        for t in range(30):
            obs, *_ = env.step(ds.u[i, t].astype(np.float32))
            assert np.array_equal(ds.x[i, t + 1], obs), (i, t)


def test_policy_gets_obs_and_a_seeded_rng():
    seen = []

    def push_right(obs, rng):
        seen.append((np.array(obs), rng.uniform()))
        return np.array([5.0])                  # outside the box: clipped to 1, and recorded as 1

    ds = from_gymnasium("MountainCarContinuous-v0", policy=push_right, episodes=1, steps=5, seed=0)
    assert np.all(ds.u == 1.0) and np.array_equal(seen[0][0], ds.x[0, 0])
    draws = [r for _, r in seen]
    seen.clear()
    from_gymnasium("MountainCarContinuous-v0", policy=push_right, episodes=1, steps=5, seed=0)
    assert draws == [r for _, r in seen]


def test_mujoco_inverted_pendulum_ragged_episodes_and_state_fn():
    qstate = lambda env, obs: np.concatenate([env.unwrapped.data.qpos, env.unwrapped.data.qvel])
    ds = from_gymnasium("InvertedPendulum-v5", episodes=4, steps=100, seed=0, state_fn=qstate)
    assert ds.n == 4 and ds.m == 1 and ds.x.shape[0] == 4 and ds.x.shape[1] == ds.u.shape[1] + 1
    assert np.all(ds.lengths >= 1) and np.all(ds.lengths < 100)       # random actions: the pole falls
    assert ds.horizon == ds.lengths.max() and ds.mask().sum() == ds.lengths.sum()
    i = int(np.argmin(ds.lengths))
    L = int(ds.lengths[i])
    assert np.all(ds.x[i, L:] == ds.x[i, L]) and np.all(ds.u[i, L:] == 0)      # canonical padding
    obs = from_gymnasium("InvertedPendulum-v5", episodes=4, steps=100, seed=0)   # obs = (qpos, qvel) here
    assert np.array_equal(obs.lengths, ds.lengths)
    assert np.allclose(obs.x, ds.x, rtol=0, atol=1e-12)


def test_task_from_env():
    metric = {"kind": "quadratic", "Q": [1, 1, 0.1], "R": [0.001]}
    task = task_from_env("Pendulum-v1", metric, goal=[1, 0, 0], init_states=3, seed=5)
    assert task.u_min.tolist() == [-2.0] and task.u_max.tolist() == [2.0] and task.steps == 200
    assert task.system.dt == 0.05 and task.system.n == 3 and task.name == "Pendulum-v1"
    env = gym.make("Pendulum-v1")
    assert np.array_equal(task.init_states[1], env.reset(seed=6)[0])
    d = jmpc.tasks.task_to_dict(task)
    back = jmpc.tasks.task_from_dict(d)
    assert back.u_max.tolist() == [2.0] and np.array_equal(back.init_states, task.init_states)
    mc = task_from_env("MountainCarContinuous-v0", {"kind": "threshold", "delta": 0.1, "dims": [0]},
                       init_states=np.zeros((1, 2)), goal=[0.45, 0], steps=300)
    assert mc.system.dt == 1.0 and mc.steps == 300 and mc.u_min.tolist() == [-1.0]


def test_collect_tune_save_load_evaluate(tmp_path):
    """Pendulum-v1: random data -> two ARX + LQR trials -> saved controller -> episodes in the env."""
    from jmpc.tune import AutoMPC, Execution, Scoring, SearchSpace

    ds = from_gymnasium("Pendulum-v1", episodes=16, steps=60, seed=0)
    task = task_from_env("Pendulum-v1", {"kind": "quadratic", "Q": [1, 1, 0.1], "R": [0.001]},
                         goal=[1, 0, 0], steps=60, init_states=3)
    res = AutoMPC(task.system, task, ds, space=SearchSpace(["arx"], ["quad"], ["lqr"]),
                  scoring=Scoring(surrogate="arx"), execution=Execution("inprocess"), seed=0,
                  out=str(tmp_path / "run")).tune(2)
    assert res.iterations == 2 and any(r["status"] == "success" for r in res.history)
    ctrl = jmpc.load_controller(str(tmp_path / "run"))
    ev = jmpc.evaluate_in_env(ctrl, "Pendulum-v1", seeds=[10, 11, 12], steps=40)
    assert ev.returns.shape == (3,) and np.all(np.isfinite(ev.returns)) and ev.lengths.tolist() == [40, 40, 40]
    assert ev.data.x.shape == (3, 41, 3) and np.all(np.abs(ev.data.u) <= 2.0)
    # the returns are the env's: replaying the recorded actions by hand sums the same rewards
    env = gym.make("Pendulum-v1")
    env.reset(seed=11)
    ret = sum(float(env.step(a.astype(np.float32))[1]) for a in ev.data.u[1])
    assert ret == pytest.approx(ev.returns[1], rel=1e-12)
    # the env's own time limit ends episodes when steps is None
    full = jmpc.evaluate_in_env(ctrl, gym.make("Pendulum-v1", max_episode_steps=25), episodes=1)
    assert full.lengths.tolist() == [25] and np.isfinite(full.returns[0])


@pytest.mark.filterwarnings("ignore:`.*` is set to None:UserWarning")   # Minari's metadata reminders
def test_minari_round_trip(tmp_path, monkeypatch):
    from minari import DataCollector

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    env = DataCollector(gym.make("MountainCarContinuous-v0"))
    ds = from_gymnasium(env, episodes=3, steps=25, seed=1)
    made = env.create_dataset("jmpc/mountaincar-random-v0", description="jmpc test")
    env.close()
    for source in ("jmpc/mountaincar-random-v0", made, minari.load_dataset("jmpc/mountaincar-random-v0")):
        back = from_minari(source)
        assert np.array_equal(back.x, ds.x) and np.array_equal(back.u, ds.u)
        assert np.array_equal(back.lengths, ds.lengths)
    with pytest.raises(JmpcError, match="not found locally"):
        from_minari("jmpc/nosuch-v0")


def _one_line(excinfo):
    msg = str(excinfo.value)
    assert msg and "\n" not in msg
    return msg


@pytest.mark.parametrize("call, needle", [
    (lambda: from_gymnasium("CartPole-v1", episodes=1, steps=3), "only continuous (Box) action spaces"),
    (lambda: task_from_env("CartPole-v1", {"kind": "threshold", "delta": 1.0}), "only continuous (Box)"),
    (lambda: from_gymnasium("Pendulum-v1", policy=lambda o, r: np.array([np.nan]), episodes=1, steps=3),
     "non-finite action"),
    (lambda: from_gymnasium("Pendulum-v1", policy=lambda o, r: np.zeros(2), episodes=1, steps=3),
     "2 action entries"),
    (lambda: from_gymnasium("NoSuchEnv-v0", episodes=1, steps=3), "cannot make gymnasium env"),
    (lambda: from_gymnasium(object(), episodes=1, steps=3), "gymnasium Env or an env id"),
    (lambda: from_gymnasium("Pendulum-v1", episodes=0, steps=3), "episodes must be a positive integer"),
    (lambda: jmpc.evaluate_in_env(None, "Pendulum-v1"), "needs episodes or seeds"),
])
def test_bad_input_is_one_line(call, needle):
    with pytest.raises(JmpcError) as e:
        call()
    assert needle in _one_line(e)


class _NaNController:
    """A controller (init/step of a loaded one) whose control is NaN from the third step on."""

    def init(self, x0):
        return 0

    def step(self, s, x):
        return np.array([np.nan if s >= 2 else 0.0]), s + 1


def test_evaluate_in_env_rejects_a_nan_control():
    with pytest.raises(JmpcError) as e:
        jmpc.evaluate_in_env(_NaNController(), "Pendulum-v1", episodes=1, steps=10)
    assert "controller returned a non-finite action (NaN/inf) in episode 0 at step 2" == _one_line(e)


def test_missing_gymnasium_says_install_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnasium", None)      # import gymnasium -> ImportError
    with pytest.raises(JmpcError) as e:
        from_gymnasium("Pendulum-v1", episodes=1, steps=3)
    assert "pip install 'jmpc[gym]'" in _one_line(e)


def test_core_imports_without_gymnasium():
    code = "import sys, jmpc, jmpc.data, jmpc.tasks; jmpc.evaluate_in_env; assert 'gymnasium' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
