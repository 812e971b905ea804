"""No batched LAPACK on the CPU solver paths: a compiled-program check and a two-device stress run.

jaxlib 0.10.2's batched LAPACK kernels (``lapack_spotrf_ffi``, ``sgetrf``, ``sgesdd``, ...) split a
vmapped call over XLA's intra-op thread pool (``jax::ParallelBatchMap``) and block on a
``BlockingCounter``; when two run at once (here: one per host device of ``sharded_vmap``) every pool
thread of a 2-core machine waits and the program hangs at 0 % CPU. The solvers and the ARX/Koopman
fits now use :mod:`jmpc._linalg` (plain-JAX scans) instead.

How the stress test was verified against the code before the change (``/work/base``, commit
1707f2d, jaxlib 0.10.2, 2 cores), running this file as a script with that tree first on the path::

    cd /work/base && XLA_FLAGS=--xla_force_host_platform_device_count=2 PYTHONPATH=/work/base \\
        python /work/main/tests/optim/test_lapack_free.py dt 32 5

- ``dt``, batch 32 (16 lanes per device): hung on the first call, 2 of 2 tries, and 2 of 2 at
  batch 64, each killed by ``timeout 40`` (batch 16 finished in 5 s); gdb showed both device
  threads in ``lapack_spotrf_ffi`` -> ``jax::ParallelBatchMap`` -> ``BlockingCounter::Wait``
  with 1 CPU tick in 10 s.
- ``arx`` (bootstrap members via ``jax.vmap`` over keys, sharded), batch 128: 5 calls passed,
  100 calls hung (``lapack_sgesdd_ffi`` in ``ParallelBatchMap``, 0 CPU ticks in 10 s).
- ``qp`` (jax backend), batch 128: hung (``lapack_sgetrf_ffi`` in ``ParallelBatchMap``): jaxopt
  BoxOSQP's ``eq_qp_solve="lu"``; :mod:`jmpc._jaxopt` now inverts that SPD system in plain JAX
  (its tests here were xfail until then, the static one strictly).
- ``ilqr``, ``lqr``, ``lqr_inf``, ``koopman``: no hang seen on /work/base (batch 32 and 128, 100
  calls); they are run here as well since they also called batched LAPACK (getrf/trsm, gesdd).
- This file's tests run against /work/base (a copy of the file, ``PYTHONPATH=/work/base``):
  ``test_solvers_and_fits_on_two_devices_do_not_hang`` failed at its 240 s timeout ("finished [],
  stuck in ['dt']"); the static checks failed for dt (spotrf, trsm), ilqr, lqr, lqr_inf (sgetrf,
  trsm), arx and koopman (sgesdd).

After the change the default variant (dt, arx, koopman at batch 32) takes about 15-25 s, mostly
compiling; the slow one (all six, batch 128, 40 calls each) about 1-2 min.
"""
import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# Runs in a fresh process with two host devices: names (comma separated), batch, calls.
WORKER = r'''
import sys, time
t0 = time.time()
import jax, jax.numpy as jnp, numpy as np
from jmpc.costs import quadratic, quadratic_params
from jmpc.optim import ilqr, lqr, qp, transcription
from jmpc.optim.base import Problem, ProblemParams
from jmpc.parallel import sharded_vmap

names, batch, reps = sys.argv[1].split(","), int(sys.argv[2]), int(sys.argv[3])
assert jax.device_count() == 2, jax.devices()
f32 = lambda v: jnp.asarray(v, jnp.float32)
H = 8


def pendulum_cart(mp, z, u):   # 3 states, 2 controls, nonlinear (the hang was seen on 3-state data)
    th, om, x = z
    return jnp.array([th + mp["dt"] * om, om + mp["dt"] * (9.8 * jnp.sin(th) - 0.1 * om + u[0] * jnp.cos(th)),
                      x + mp["dt"] * (u[1] + 0.1 * om)])


def linear(mp, z, u):
    return mp["A"] @ z + mp["B"] @ u


mp = {"dt": f32(0.05), "A": f32([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.02, 0.0, 1.01]]),
      "B": f32([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]])}
pp = ProblemParams(mp, jax.tree_util.tree_map(f32, quadratic_params([1.0, 0.5, 0.2], [5.0, 2.0, 1.0], [0.1, 0.3], np.zeros(3))),
                   f32(-np.ones(2)), f32(np.ones(2)), f32(np.full(3, -np.inf)), f32(np.full(3, np.inf)))
SOLVERS = {"dt": (transcription(H, maxiter=3, qp_maxiter=10), pendulum_cart), "ilqr": (ilqr(H, maxiter=3), pendulum_cart),
           "lqr": (lqr(H), pendulum_cart), "lqr_inf": (lqr(H, ishorizonfinite=False), pendulum_cart),
           "qp": (qp(H, maxiter=50), linear)}
rng = np.random.default_rng(0)
print("start", round(time.time() - t0, 2), flush=True)
for name in names:
    t = time.time()
    if name in SOLVERS:
        solver, f = SOLVERS[name]
        problem = Problem(f, lambda mp, z: z, quadratic(), H)

        def plan(x0, solver=solver, problem=problem):
            return solver.solve(problem, pp, solver.init(problem, pp, x0, jax.random.key(0)), x0)[0]

        run = sharded_vmap(plan)                    # lanes split over the two devices
        args = lambda r: (f32(rng.uniform(-1, 1, (batch, 3))),)
    else:
        from jmpc.data import make_dataset
        from jmpc.sysid import arx, koopman
        from jmpc.sysid.ensemble import member_fit

        model = {"arx": arx(history=3), "koopman": koopman(usetrigbasis=True, trigfreq=1)}[name]
        ds = make_dataset(rng.normal(size=(8, 21, 3)), rng.normal(size=(8, 20, 2)))
        run = sharded_vmap(member_fit(model, ds))   # bootstrap members (vmap over keys) over the devices
        args = lambda r: (jax.random.split(jax.random.key(r), batch),)
    for r in range(reps):
        jax.block_until_ready(run(*args(r)))
    print("ok", name, round(time.time() - t, 2), flush=True)
'''

ALL = ("dt", "ilqr", "lqr", "lqr_inf", "arx", "koopman")


def _stress(names, batch, reps, timeout):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_ENABLE_X64")}
    env.update(XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join([ROOT] + [p for p in [env.get("PYTHONPATH")] if p]))
    cmd = [sys.executable, "-c", WORKER, ",".join(names), str(batch), str(reps)]
    try:
        r = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        out = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        done = re.findall(r"^ok (\w+)", out, re.M)
        pytest.fail(f"timed out after {timeout} s (a LAPACK deadlock?): finished {done}, stuck in "
                    f"{[n for n in names if n not in done][:1]}\n{out}")
    assert r.returncode == 0, r.stderr[-2000:]
    assert re.findall(r"^ok (\w+)", r.stdout, re.M) == list(names), r.stdout
    return r.stdout


@pytest.mark.slow   # issue 15: the default tier's time (10-21 s here at -O0, 2026-12-23)
def test_solvers_and_fits_on_two_devices_do_not_hang():
    """dt hung here on its first call before the change (see the module docstring); the other
    solvers, which never hung there, run in the slow variant."""
    _stress(("dt", "arx", "koopman"), batch=32, reps=3, timeout=240)


@pytest.mark.slow
def test_solvers_and_fits_on_two_devices_do_not_hang_long():
    _stress(ALL, batch=128, reps=40, timeout=600)


@pytest.mark.slow
def test_qp_jax_backend_on_two_devices_does_not_hang():
    _stress(("qp",), batch=128, reps=20, timeout=120)


# ---------------------------------------------------------------------------------------------
# Static check: the CPU program of each vmapped solve (with its gradient with respect to a cost
# weight) and of the vmapped ARX/Koopman bootstrap fits has no LAPACK custom call.

def _lapack_targets(fn, *args):
    """LAPACK custom-call targets in the lowered (StableHLO) program of ``jax.jit(fn)`` on CPU:
    jaxlib lowers ``cholesky``/``lu``/``eigh``/``svd``/``triangular_solve`` to ``lapack_*_ffi``
    custom calls there; lowering without compiling keeps this check cheap."""
    import jax

    text = jax.jit(fn).lower(*args).as_text()
    targets = re.findall(r'custom_call @([\w.]+)', text) + re.findall(r'custom_call_target\s*=\s*"([^"]+)"', text)
    return sorted({t for t in targets if "lapack" in t.lower()})


def _lq_setup():
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jmpc.costs import quadratic, quadratic_params
    from jmpc.optim.base import Problem, ProblemParams

    def dyn(mp, z, u):
        return mp["A"] @ z + mp["B"] @ u + 0.01 * jnp.sin(z)

    problem = Problem(dyn, lambda mp, z: z, quadratic(), 5)
    mp = {"A": jnp.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.02, 0.0, 1.01]]),
          "B": jnp.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]])}
    cp = jax.tree_util.tree_map(jnp.asarray, quadratic_params([1.0, 0.5, 0.2], [5.0, 2.0, 1.0], [0.1, 0.3], np.zeros(3)))
    pp = ProblemParams(mp, cp, -jnp.ones(2), jnp.ones(2), jnp.full(3, -jnp.inf), jnp.full(3, jnp.inf))
    return problem, pp


def _solver(name):
    from jmpc.optim import ilqr, lqr, qp, transcription

    return {"dt": transcription(5, maxiter=2, qp_maxiter=5), "ilqr": ilqr(5, maxiter=2), "lqr": lqr(5),
            "lqr_inf": lqr(5, ishorizonfinite=False), "qp": qp(5, maxiter=20)}[name]


@pytest.mark.parametrize("name", ["dt", "ilqr", "lqr", "lqr_inf", "qp"])
def test_compiled_vmapped_solve_has_no_lapack_call(name):
    import jax
    import jax.numpy as jnp

    problem, pp = _lq_setup()
    solver = _solver(name)

    def u0(r, x0):
        p = pp._replace(cost={**pp.cost, "quad": {**pp.cost["quad"], "R": pp.cost["quad"]["R"] * r}})
        return solver.solve(problem, p, solver.init(problem, p, x0, jax.random.key(0)), x0)[0][0, 0]

    x0s = jnp.linspace(-1.0, 1.0, 12).reshape(4, 3)
    value_and_grad = jax.vmap(jax.value_and_grad(u0), in_axes=(None, 0))
    assert _lapack_targets(value_and_grad, jnp.asarray(1.0), x0s) == []


@pytest.mark.parametrize("name", ["arx", "koopman"])
def test_compiled_vmapped_bootstrap_fit_has_no_lapack_call(name):
    import jax
    import numpy as np

    from jmpc.data import make_dataset
    from jmpc.sysid import arx, koopman
    from jmpc.sysid.ensemble import member_fit

    rng = np.random.default_rng(0)
    ds = make_dataset(rng.normal(size=(6, 11, 3)), rng.normal(size=(6, 10, 2)))
    model = {"arx": arx(history=2), "koopman": koopman(usepolybasis=True, usetrigbasis=True)}[name]
    assert _lapack_targets(jax.vmap(member_fit(model, ds)), jax.random.split(jax.random.key(0), 4)) == []


@pytest.mark.slow   # 30-35 s each (MJX plant compiles); the solvers' and fits' checks above stay default
@pytest.mark.parametrize("name", ["halfcheetah", "brax:inverted_pendulum"])
def test_mjx_plant_step_and_its_jacobian_have_no_lapack_call(name):
    """MJX's dense Cholesky (mass matrix, Newton solver) lowered to batched ``lapack_dpotrf_ffi``
    and ``lapack_dtrsm_ffi`` under ``jacfwd``; two at once hung `jmpc control --benchmark
    halfcheetah` at 0 % CPU on 2 cores (gdb: both pool threads in ``lapack_dtrsm_ffi`` ->
    ``ParallelBatchMap``), which timed CI out at stop 22. The plants trace it LAPACK-free."""
    import jax
    import jax.numpy as jnp
    import jax.scipy.linalg as jsl

    from jmpc import benchmarks

    before = jsl.cho_factor, jsl.cho_solve
    bm = benchmarks.get(name)
    x, u = jnp.asarray(bm.task.init_states[0]), jnp.zeros(bm.system.m)
    step = bm.plant.step
    assert _lapack_targets(jax.jacfwd(step, argnums=(1, 2)), bm.plant.params, x, u) == []
    assert _lapack_targets(jax.vmap(step, (None, 0, 0)), bm.plant.params, jnp.stack([x, x]), jnp.stack([u, u])) == []
    assert (jsl.cho_factor, jsl.cho_solve) == before   # the substitution ends with the trace


if __name__ == "__main__":   # the stress worker alone: python test_lapack_free.py dt,arx 32 5
    exec(compile(WORKER, "worker", "exec"))
