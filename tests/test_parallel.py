"""Sharded batch evaluation equals single-device vmap (2 forced host devices, see conftest)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc import benchmarks
from jmpc.parallel import batch_mesh, sharded_vmap
from jmpc.sim import closed_loop, linear_feedback


def _setup(num_members):
    bm = benchmarks.get("cartpole")
    ctrl = linear_feedback()
    params = dict(K=jnp.array([[-30.0, -8.0, -1.0, -2.0]]), goal=jnp.zeros(4),
                  u_min=jnp.array([-20.0]), u_max=jnp.array([20.0]))
    scale = jnp.linspace(0.8, 1.2, num_members)
    members = jax.tree_util.tree_map(lambda a: a * scale, bm.plant.params)

    def one(pp, x0):
        return closed_loop(bm.plant.step, pp, ctrl, params, x0, 40, jax.random.key(0)).xs

    return one, members


def test_two_devices_visible():
    assert len(jax.devices()) >= 2, "conftest forces 2 host devices"


@pytest.mark.parametrize("num_members", [4, 5])  # 5: padding to a multiple of the device count
def test_sharded_equals_vmap(num_members):
    one, members = _setup(num_members)
    x0 = jnp.array([0.2, 0.0, 0.0, 0.0])
    ref = jax.vmap(one, in_axes=(0, None))(members, x0)
    out = sharded_vmap(one, batch_mesh(), in_axes=(0, None))(members, x0)
    assert out.shape == ref.shape == (num_members, 41, 4)
    # the same program per lane; XLA may vectorise a 2-lane shard differently from a 4-lane batch,
    # so equal to float64 rounding (seen: bitwise on one VM, 1 ulp apart on another)
    np.testing.assert_allclose(np.asarray(out), np.asarray(ref), rtol=1e-13, atol=1e-14)


def test_sharded_actually_splits_work():
    one, members = _setup(4)
    x0 = jnp.array([0.2, 0.0, 0.0, 0.0])
    g = sharded_vmap(one, batch_mesh(), in_axes=(0, None))
    hlo = g.lower(members, x0).compile().as_text()
    # each device's program sees a local batch of 2, not the global 4
    assert "f64[2,41,4]" in hlo or "f32[2,41,4]" in hlo or "[2,40," in hlo


@pytest.mark.parametrize("chunk", [2, 3, 8])   # 3: a remainder chunk; 8: larger than the batch
def test_chunked_equals_vmap(chunk):
    from jmpc.parallel import chunked_vmap

    one, members = _setup(7)
    x0 = jnp.array([0.2, 0.0, 0.0, 0.0])
    ref = jax.vmap(one, in_axes=(0, None))(members, x0)
    out = jax.jit(chunked_vmap(one, in_axes=(0, None), chunk=chunk))(members, x0)
    np.testing.assert_allclose(np.asarray(out), np.asarray(ref), rtol=1e-12, atol=1e-12)
    sh = sharded_vmap(one, batch_mesh(), in_axes=(0, None), chunk=chunk)(members, x0)
    np.testing.assert_allclose(np.asarray(sh), np.asarray(ref), rtol=1e-12, atol=1e-12)
