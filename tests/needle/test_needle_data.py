"""Chapter-like data: 43 line-planner insertions split 24 / 19 (thesis §3.4.2), frame translated so
the initial perceived apex is the origin, the planner's commands equal the line formula."""
import jax
import numpy as np
import pytest

from jmpc.benchmarks import needle as nd

pytestmark = pytest.mark.slow      # one ~20 s compile of the batched insertion


@pytest.fixture(scope="module")
def data():
    return nd.generate_insertions(jax.random.key(0), 43)


@pytest.fixture(scope="module")
def quiet():
    return nd.generate_insertions(jax.random.key(1), 6, noise=(0.0, 0.0, 0.0), y_off=(57.5, 57.5))


def test_split_sizes_like_the_chapter(data):
    train, val = nd.chapter_split(data)
    assert train.num_trajectories == 24 and val.num_trajectories == 19
    assert 600 <= train.lengths.sum() <= 1000 and 450 <= val.lengths.sum() <= 800   # thesis: 771 / 545


def test_frame_is_translated_to_the_initial_apex(data):
    d = data.dataset
    np.testing.assert_array_equal(d.x[:, 0, 3:5], 0.0)
    assert np.all(d.x[:, 0, 0] < -2000)                   # the needle starts 2.3-3 mm before the apex
    assert np.all((data.true[:, 0, 5] > 0.4 - 1e-9) & (data.true[:, 0, 5] < 0.6 + 1e-9))
    assert np.median(np.abs(d.x[:, 0, 5] - data.true[:, 0, 5])) < 0.03     # perceived = true + noise


def test_padding_and_bounds(data):
    d = data.dataset
    N, T = d.u.shape[:2]
    for i in range(N):
        L = d.lengths[i]
        np.testing.assert_array_equal(d.u[i, L:], 0.0)
        np.testing.assert_array_equal(d.x[i, L + 1:], np.broadcast_to(d.x[i, L], d.x[i, L + 1:].shape))
        np.testing.assert_array_equal(d.u[i, L - 3:L], 0.0)   # 3 settle periods after the robot stops
    assert np.all(d.u >= nd.U_MIN - 1e-12) and np.all(d.u <= nd.U_MAX + 1e-12)


def test_commands_are_the_line_planner_formula(quiet):
    d = quiet.dataset
    for i in range(d.num_trajectories):
        for t in range(d.lengths[i] - 3):
            x = d.x[i, t]
            gx, gy = x[3], x[4] + 57.5
            dx = gx - x[0]
            ux = min(max(dx, 0.0), d.u[i, 0, 0])              # v is the first (full) step
            ref = np.clip([ux, ux * (gy - x[1]) / max(dx, 1.0), ux * (0.0 - x[2]) / max(dx, 1.0)], nd.U_MIN, nd.U_MAX)
            np.testing.assert_allclose(d.u[i, t], ref, rtol=1e-9, atol=1e-9)


def test_baseline_mostly_does_not_perforate(data):
    assert data.perforated.sum() <= 8


def test_surface_points_ride_along_without_changing_the_six_features(data):
    d, sf = data.dataset, data.surfaces
    N, T1 = d.x.shape[:2]
    assert sf.shape == (N, T1, 20)
    for i in range(N):                                    # padded like the states
        L = d.lengths[i]
        np.testing.assert_array_equal(sf[i, L + 1:], np.broadcast_to(sf[i, L], sf[i, L + 1:].shape))
    ds = nd.surface_dataset(data)
    assert ds.n == 26 and ds.m == 3
    np.testing.assert_array_equal(ds.x[..., :6], d.x)
    np.testing.assert_array_equal(ds.u, d.u)
    train, val = nd.chapter_split(ds)
    assert (train.num_trajectories, val.num_trajectories) == (24, 19)
    # anterior above posterior by about the thickness near the apex (o = 200 µm and 600 µm are j = 8, 9)
    gap = sf[:, 0, 8] - sf[:, 0, 18]
    assert np.all((gap > 450) & (gap < 700))
