"""brax environments (MJX backend) as jmpc plants: ``jmpc.benchmarks.get("brax:NAME")``.

The reference is brax itself: its ``env.reset`` and ``env.step`` on its own ``State`` (which keeps
the constraint solver's warm start and the episode fields the flat state drops). MJX compiles are
slow on the 2-core CPU; durations measured there are noted per test.
"""
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")

import jmpc  # noqa: E402
from jmpc.benchmarks import brax_env  # noqa: E402
from jmpc.errors import JmpcError  # noqa: E402

STEPS = 4   # brax steps compared


def _check_against_brax(name, loop):
    """One jitted program: brax's reset + STEPS brax steps on its own State, vs the flat plant.

    The plant steps once from each state brax visited, with brax's action: vmapped over that batch
    of states, and (``loop``) one at a time in a ``lax.map`` loop (a third MJX step to compile).
    """
    bm = jmpc.benchmarks.get(f"brax:{name}")
    env = brax_env.make_env(name)
    step, params = bm.plant.step, bm.plant.params

    @jax.jit
    def run(key, us):
        s0 = env.reset(key)
        x0 = brax_env.from_state(s0)
        rebuilt = brax_env.to_state(env, x0)

        def brax_body(s, u):
            s1 = env.step(s, u)
            return s1, (brax_env.from_state(s), brax_env.from_state(s1))

        _, (xb_in, xb) = jax.lax.scan(brax_body, s0, us)
        xv = jax.vmap(step, in_axes=(None, 0, 0))(params, xb_in, us)
        xl = jax.lax.map(lambda a: step(params, a[0], a[1]), (xb_in, us)) if loop else xv
        return x0, brax_env.from_state(rebuilt), s0.obs, rebuilt.obs, xb, xv, xl

    us = jax.random.uniform(jax.random.PRNGKey(3), (STEPS, bm.system.m), minval=-1.0, maxval=1.0)
    return bm, [np.asarray(a) for a in run(jax.random.PRNGKey(7), us)]


# measured on the 2-core CPU shared with other jobs (load 3-6; about half the wall time is this
# process's CPU): inverted_pendulum (2 MJX programs) 70 s; with the loop 75 s; reacher with the loop 114 s
@pytest.mark.parametrize("name, loop", [("inverted_pendulum", False),
                                        pytest.param("inverted_pendulum", True, marks=pytest.mark.slow),
                                        pytest.param("reacher", True, marks=pytest.mark.slow)])
def test_flat_state_round_trips_steps_equal_brax_and_vmap_equals_the_loop(name, loop):
    bm, (x0, x0_rt, obs0, obs0_rt, xb, xv, xl) = _check_against_brax(name, loop)
    env = brax_env.make_env(name)
    n = env.sys.nq + env.sys.nv
    assert bm.name == f"brax:{name}" and bm.system.n == n == x0.shape[0] and bm.system.m == env.action_size
    assert np.isclose(bm.system.dt, float(env.dt))
    # flat -> brax State -> flat is exact; the rebuilt State observes what brax's reset does
    np.testing.assert_array_equal(x0_rt, x0)
    np.testing.assert_allclose(obs0_rt, obs0, atol=1e-6)
    # each jmpc step (vmapped over brax's states) equals brax's env.step on the same state and
    # action (brax's own State keeps the solver's warm start)
    assert np.all(np.isfinite(xv)) and np.abs(xb - x0).max() > 1e-4   # it moved
    np.testing.assert_allclose(xv, xb, rtol=1e-5, atol=1e-5)
    # vmap over the batch of states equals the loop
    np.testing.assert_allclose(xv, xl, rtol=1e-6, atol=1e-7)
    assert xv.dtype == x0.dtype


# measured: 46-57 s (load 4-6)
@pytest.mark.slow
def test_generate_gives_a_valid_dataset_of_plant_rollouts():
    bm = jmpc.benchmarks.get("brax:inverted_pendulum")
    ds = bm.generate(jax.random.PRNGKey(0), 3, 5)
    assert ds.x.shape == (3, 6, 4) and ds.u.shape == (3, 5, 1)
    assert np.all(np.isfinite(ds.x)) and np.all(np.abs(ds.u) <= 1.0)
    # x0 from the env's reset: q, qd within its +-0.01 noise
    assert np.all(np.abs(ds.x[:, 0]) <= 0.01 + 1e-7)
    assert np.abs(ds.x[:, -1] - ds.x[:, 0]).max() > 1e-3


def test_tasks_come_from_the_env():
    ip = jmpc.benchmarks.get("brax:inverted_pendulum")
    t = ip.task
    assert t.metric.kind == "goal_region" and t.metric.spec["dims"] == [1]
    np.testing.assert_array_equal(t.u_min, [-1.0])
    np.testing.assert_array_equal(t.u_max, [1.0])
    assert t.init_states.shape == (4, 4) and np.all(np.abs(t.init_states) <= 0.01 + 1e-7)
    # J counts the states brax flags done (|hinge| > 0.2)
    xs = np.zeros((5, 4))
    xs[3:, 1] = 0.3
    assert float(t.score(jnp.asarray(xs), jnp.zeros((4, 1)))) == 2.0
    r = jmpc.benchmarks.get("brax:reacher")
    assert len(r.tasks) == 2 and all(tk.metric.kind == "threshold" for tk in r.tasks)


# measured: 9-13 s (brax's forward kinematics of the goal states)
def test_reacher_goal_puts_the_fingertip_on_the_target():
    r = jmpc.benchmarks.get("brax:reacher")
    env = brax_env.make_env("reacher")
    goals = jnp.asarray(np.stack([tk.goal for tk in r.tasks]))
    # brax's obs[-3:] is fingertip - target
    tip_to_target = jax.jit(jax.vmap(lambda x: brax_env.to_state(env, x).obs[-3:]))(goals)
    targets = np.stack([tk.init_states[0, 2:4] for tk in r.tasks])
    reachable = np.linalg.norm(targets, axis=1) > 0.03   # q1 within the joint's +-3 rad range
    d = np.linalg.norm(np.asarray(tip_to_target), axis=1)
    assert np.all(d[reachable] < 1e-5) and np.all(d < 5e-3), d


def test_unknown_env_and_missing_brax_are_one_line_errors(monkeypatch):
    with pytest.raises(JmpcError, match="unknown brax environment 'nosuch'; choose from .*reacher"):
        jmpc.benchmarks.get("brax:nosuch")
    with pytest.raises(JmpcError, match="unknown benchmark 'nosuch'.*brax:ENV"):
        jmpc.benchmarks.get("nosuch")
    brax_env.make_env.cache_clear()
    monkeypatch.setitem(sys.modules, "brax", None)
    monkeypatch.setitem(sys.modules, "brax.envs", None)
    try:
        with pytest.raises(JmpcError, match="need brax") as e:
            brax_env.make_env("reacher")
        assert "\n" not in str(e.value)
    finally:
        brax_env.make_env.cache_clear()


def test_import_jmpc_does_not_import_brax():
    code = "import sys, jmpc, jmpc.benchmarks; jmpc.benchmarks.get('pendulum'); print('brax' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False"


# measured: 334 s at load 5-6 (two trials in worker processes, the MJX plant in every true closed
# loop; then jmpc evaluate compiles the saved controller x MJX plant loop again)
@pytest.mark.slow
def test_cli_tune_saves_a_controller_and_evaluate_scores_it(tmp_path):
    out = str(tmp_path / "run")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS",)}
    env["JMPC_NO_REEXEC"] = "1"
    env["JMPC_COMPILE_CACHE"] = "off"
    tune = [sys.executable, "-m", "jmpc", "tune", "--benchmark", "brax:inverted_pendulum", "--model", "arx",
            "--objective", "quad", "--optimizer", "ilqr", "--fix", "ilqr:horizon=10", "--iters", "2",
            "--fix", "arx:history=2", "--trajectories", "8", "--length", "20", "--out", out, "--json"]
    r = subprocess.run(tune, capture_output=True, text=True, env=env, timeout=1500)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert os.path.exists(os.path.join(out, "controller", "controller.json")) or \
        os.path.exists(os.path.join(out, "controller.json"))
    ev = [sys.executable, "-m", "jmpc", "evaluate", out, "--benchmark", "brax:inverted_pendulum", "--json"]
    r2 = subprocess.run(ev, capture_output=True, text=True, env=env, timeout=1500)
    assert r2.returncode == 0, r2.stderr[-2000:]
    score = json.loads(r2.stdout.strip().splitlines()[-1])
    assert score["benchmark"] == "brax:inverted_pendulum" and 0 <= score["true_score"] <= 101
    assert res is not None
