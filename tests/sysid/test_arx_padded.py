"""A padded ARX (``arx(k, pad=K)``: the window K, the order k traced) predicts what ``arx(k)``
predicts, gives a finite-horizon LQR closed loop the same controls and cost-weight gradients
(float64 rounding), and one compiled program serves every k <= K. (iLQR's controls agree to
1e-13 too until a line-search comparison between two near-equal costs flips, which rounding can
decide: measured 1e-6 after 9 closed-loop steps, so iLQR is not the exactness reference here.)"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc import benchmarks
from jmpc.optim import lqr
from jmpc.sysid import arx
from jmpc.sysid.base import rollout
from closed_loop_check import assert_same_closed_loop


@pytest.fixture(scope="module")
def data():
    return benchmarks.get("cartpole").generate(jax.random.key(0), 12, 30)


@pytest.mark.parametrize("k", [1, 2, 4])
def test_padded_arx_predicts_like_the_unpadded(data, k):
    a, b = arx(k), arx(k, pad=5)
    pa, pb = a.fit(data, None), b.fit(data, None)
    x0, us = jnp.asarray(data.x[2, 0]), jnp.asarray(data.u[2, :20])
    np.testing.assert_allclose(rollout(b, pb, x0, us), rollout(a, pa, x0, us), rtol=1e-9, atol=1e-10)


@pytest.mark.slow   # about 9 s in one process (the default tier's ~10 minutes, issue 15)
def test_padded_arx_gives_lqr_the_same_controls_and_gradients(data):
    a, b = arx(2), arx(2, pad=4)
    assert_same_closed_loop(a, a.fit(data, None), b, b.fit(data, None), lqr(horizon=6, ishorizonfinite=True),
                            [0.5, 0.0, 0.0, 0.0], 10)


def test_one_program_serves_every_history(data):
    models = [arx(k, pad=4) for k in (1, 2, 3)]
    assert len({m.step for m in models}) == 1 and len({m.name for m in models}) == 1
    step = jax.jit(lambda p, z, u: models[0].step(p, z, u))
    for m in models:
        p = m.fit(data, None)
        jax.block_until_ready(step(p, m.init(p, jnp.asarray(data.x[0, 0])), jnp.asarray(data.u[0, 0])))
    assert step._cache_size() == 1


def test_history_beyond_the_window_is_refused():
    with pytest.raises(ValueError, match="exceeds the padded window"):
        arx(5, pad=3)
