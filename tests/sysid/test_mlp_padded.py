"""A padded MLP (``pad=(depth_max, width_max)``: depth and widths as traced, masked data) trains to
the network that the unpadded MLP of the same sizes trains to from the same canonical draw
(``init_width``), predicts the same states and Jacobians, gives an iLQR closed loop the same
controls and cost-weight gradients (float64 rounding), and one compiled fit serves every size."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jmpc import benchmarks
from jmpc.optim import ilqr
from jmpc.sysid import mlp
from jmpc.sysid.mlp import _build_padded
from closed_loop_check import assert_same_closed_loop

PAD = (3, 32)
KW = dict(epochs=3, batch_size=128, activation="tanh", schedule="cosine")


@pytest.fixture(scope="module")
def data():
    return benchmarks.get("cartpole").generate(jax.random.key(0), 16, 40)


@pytest.mark.parametrize("sizes, affine", [((20,), False), pytest.param((12, 32), True, marks=pytest.mark.slow),
                                           ((32, 8, 16), False)])   # the affine case (18 s): slow tier
def test_padded_fit_and_step_equal_the_unpadded_network(data, sizes, affine):
    args = (len(sizes), *sizes, *(1,) * (4 - len(sizes)))
    ref = mlp(*args, **KW, controlaffine=affine, init_width=PAD[1])
    pad = mlp(*args, **KW, controlaffine=affine, pad=PAD)
    pr, pp = ref.fit(data, jax.random.key(1)), pad.fit(data, jax.random.key(1))
    for i, (W, b) in enumerate(pr.layers[:-1]):                  # trained weights: the active blocks
        np.testing.assert_allclose(pp.hidden[i][0][: W.shape[0], : W.shape[1]], W, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(pp.hidden[i][1][: b.shape[0]], b, rtol=1e-9, atol=1e-12)
    head = pp.heads[len(sizes) - 1]
    np.testing.assert_allclose(head[0][: sizes[-1]], pr.layers[-1][0], rtol=1e-9, atol=1e-12)
    x, u = jnp.asarray(data.x[3, 7]), jnp.asarray(data.u[3, 7])
    np.testing.assert_allclose(pad.step(pp, x, u), ref.step(pr, x, u), rtol=1e-10, atol=1e-12)
    jac = lambda m, p: jax.jacfwd(lambda xu: m.step(p, xu[:4], xu[4:]))(jnp.concatenate([x, u]))
    np.testing.assert_allclose(jac(pad, pp), jac(ref, pr), rtol=1e-9, atol=1e-11)


@pytest.mark.slow   # 10-60 s on the 2-core box (docs/results/ci.md, session 9)
def test_padded_model_gives_ilqr_the_same_controls_and_gradients(data):
    ref = mlp(2, 16, 24, **KW, controlaffine=True, init_width=PAD[1])
    pad = mlp(2, 16, 24, **KW, controlaffine=True, pad=PAD)
    assert_same_closed_loop(ref, ref.fit(data, jax.random.key(2)), pad, pad.fit(data, jax.random.key(2)),
                            ilqr(horizon=8, maxiter=2), [3.0, 0.0, 0.0, 0.0], 12)


def test_one_compiled_fit_serves_every_size(data):
    train = _build_padded((PAD[1],) * PAD[0], 2, 128, "constant", False, 1)[1]
    before = train._cache_size()
    for sizes in [(8,), (16, 32), (32, 4, 9)]:
        m = mlp(len(sizes), *sizes, *(1,) * (4 - len(sizes)), activation="relu", epochs=2, batch_size=128, pad=PAD)
        jax.block_until_ready(m.fit(data, jax.random.key(0)))
    assert train._cache_size() - before == 1


def test_sizes_beyond_the_maxima_are_refused():
    with pytest.raises(ValueError, match="does not fit the padded maxima"):
        mlp(2, 16, 64, pad=PAD)
    with pytest.raises(ValueError, match="does not fit the padded maxima"):
        mlp(4, 8, 8, 8, 8, pad=PAD)


def test_population_fit_equals_one_fit_each(data):
    """MLPs of one padded structure with different sizes and learning rates: one vmapped fit
    (``fit_population``) gives what fitting each alone gives."""
    from jmpc.sysid.base import fit_population

    models = [mlp(1, 20, 1, 1, 1, **{**KW, "learnrate": 3e-3}, pad=PAD),
              mlp(2, 12, 32, 1, 1, **{**KW, "learnrate": 1e-2}, pad=PAD),
              mlp(3, 32, 8, 16, 1, **{**KW, "learnrate": 5e-2}, pad=PAD)]
    together = fit_population(models, data, jax.random.key(4))
    for m, p in zip(models, together):
        alone = m.fit(data, jax.random.key(4))
        for a, b in zip(jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves(alone)):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="share one fit_with"):
        fit_population([models[0], mlp(1, 8, **KW)], data, jax.random.key(4))


@pytest.mark.slow   # 25 s: one fit per activation
def test_the_activation_is_traced_data(data):
    """Under declared maxima the activation is an index, not a structure: every activation trains with
    one compiled fit to the network the unpadded MLP of that activation trains to."""
    from jmpc.sysid.mlp import ACTIVATIONS

    train = _build_padded((PAD[1],) * PAD[0], 2, 128, "constant", False, 1)[1]
    x, u = jnp.asarray(data.x[2, 5]), jnp.asarray(data.u[2, 5])
    steps, sizes = [], []
    for act in ACTIVATIONS:
        kw = dict(activation=act, epochs=2, batch_size=128, schedule="constant")
        ref, pad = mlp(2, 12, 20, **kw, init_width=PAD[1]), mlp(2, 12, 20, **kw, pad=PAD)
        pr, pp = ref.fit(data, jax.random.key(3)), pad.fit(data, jax.random.key(3))
        np.testing.assert_allclose(pad.step(pp, x, u), ref.step(pr, x, u), rtol=1e-10, atol=1e-12)
        steps.append(pad.step)
        sizes.append(train._cache_size())   # an earlier test may have compiled it already: no growth after the first
    assert len(set(sizes)) == 1 and sizes[0] >= 1
    assert all(s is steps[0] for s in steps)   # one step function for every activation
