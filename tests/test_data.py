"""Dataset validation, .npz/CSV round trips, splits and bootstrap (hypothesis, NumPy references)."""
import hypothesis.extra.numpy as hnp
import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from jmpc.data import (Dataset, bootstrap_indices, load_csv, load_dataset, load_npz, make_dataset, save_csv,
                       save_npz)
from jmpc.errors import JmpcError
from jmpc.types import System

SETTINGS = settings(max_examples=50, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=64)


@st.composite
def datasets(draw, max_n=4, max_m=3):
    N = draw(st.integers(1, 6))
    T = draw(st.integers(1, 8))
    n = draw(st.integers(1, max_n))
    m = draw(st.integers(1, max_m))
    x = draw(hnp.arrays(np.float64, (N, T + 1, n), elements=finite))
    u = draw(hnp.arrays(np.float64, (N, T, m), elements=finite))
    lengths = draw(hnp.arrays(np.int64, N, elements=st.integers(1, T)))
    return x, u, lengths


def system_for(n, m):
    return System(tuple(f"s{i}" for i in range(n)), tuple(f"c{j}" for j in range(m)), 0.1)


def assert_same(a: Dataset, b: Dataset):
    np.testing.assert_array_equal(a.lengths, b.lengths)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)


@SETTINGS
@given(datasets())
def test_make_dataset_padding_and_transitions(data):
    x, u, lengths = data
    ds = make_dataset(x, u, lengths)
    X, U, Xn = ds.transitions()
    # reference: concatenate valid transitions trajectory by trajectory
    Xr = np.concatenate([x[i, :L] for i, L in enumerate(lengths)])
    Ur = np.concatenate([u[i, :L] for i, L in enumerate(lengths)])
    Xnr = np.concatenate([x[i, 1:L + 1] for i, L in enumerate(lengths)])
    np.testing.assert_array_equal(X, Xr)
    np.testing.assert_array_equal(U, Ur)
    np.testing.assert_array_equal(Xn, Xnr)
    for i, L in enumerate(lengths):
        assert np.all(ds.u[i, L:] == 0) and np.all(ds.x[i, L + 1:] == x[i, L])


@SETTINGS
@given(datasets())
def test_npz_round_trip(tmp_path_factory, data):
    ds = make_dataset(*data)
    p = str(tmp_path_factory.mktemp("npz") / "d.npz")
    save_npz(p, ds)
    assert_same(load_npz(p), ds)
    assert_same(load_dataset(p), ds)


@SETTINGS
@given(datasets())
def test_csv_round_trip(tmp_path_factory, data):
    ds = make_dataset(*data)
    sysm = system_for(ds.n, ds.m)
    p = str(tmp_path_factory.mktemp("csv") / "d.csv")
    save_csv(p, ds, sysm)
    # CSV stores only valid rows: the padded horizon becomes the longest trajectory
    Tm = int(ds.lengths.max())
    trimmed = Dataset(ds.x[:, :Tm + 1], ds.u[:, :Tm], ds.lengths)
    assert_same(load_csv(p, sysm), trimmed)
    assert_same(load_dataset(p, sysm), trimmed)


def test_save_npz_exact_path(tmp_path):
    ds = make_dataset(np.zeros((1, 3, 1)), np.zeros((1, 2, 1)))
    p = tmp_path / "data.bin"
    save_npz(str(p), ds)
    assert p.exists() and not (tmp_path / "data.bin.npz").exists()
    assert_same(load_npz(str(p)), ds)
    with pytest.raises(JmpcError, match="cannot write"):
        save_npz(str(tmp_path / "no" / "dir.npz"), ds)


@st.composite
def bad_arrays(draw):
    """(x, u, lengths, expected message fragment) with exactly one problem."""
    x, u, lengths = draw(datasets())
    N, T1, n = x.shape
    kind = draw(st.sampled_from(["x_rank", "u_rank", "N", "T", "empty_n", "empty_T", "nan_x", "inf_u",
                                 "len_hi", "len_lo", "len_shape", "len_frac", "strings"]))
    if kind == "x_rank":
        return x[0], u, None, "states x must have shape"
    if kind == "u_rank":
        return x, u[..., 0], None, "controls u must have shape"
    if kind == "N":
        return x, np.concatenate([u, u]), None, "shape mismatch"
    if kind == "T":
        return x, u[:, :0] if T1 == 2 else u[:, :-1], None, "shape mismatch|empty"
    if kind == "empty_n":
        return x[..., :0], u, None, "empty"
    if kind == "empty_T":
        return x[:, :1], u[:, :0], None, "empty"
    if kind == "nan_x":
        i = draw(st.integers(0, N - 1))
        t = draw(st.integers(0, int(lengths[i])))
        x = x.copy()
        x[i, t, draw(st.integers(0, n - 1))] = np.nan
        return x, u, lengths, f"non-finite state .* trajectory {i} at step {t}"
    if kind == "inf_u":
        i = draw(st.integers(0, N - 1))
        t = draw(st.integers(0, int(lengths[i]) - 1))
        u = u.copy()
        u[i, t, 0] = -np.inf
        return x, u, lengths, f"non-finite control .* trajectory {i} at step {t}"
    if kind == "len_hi":
        lengths = lengths.copy()
        lengths[0] = T1
        return x, u, lengths, "out of range"
    if kind == "len_lo":
        lengths = lengths.copy()
        lengths[-1] = draw(st.integers(-3, 0))
        return x, u, lengths, "out of range"
    if kind == "len_shape":
        return x, u, np.ones(N + 1, int), "lengths must have shape"
    if kind == "len_frac":
        return x, u, lengths + 0.5, "integers"
    return np.full(x.shape, "a"), u, None, "numeric"


@SETTINGS
@given(bad_arrays())
def test_bad_arrays_raise_jmpc_error(case):
    x, u, lengths, msg = case
    with pytest.raises(JmpcError, match=msg) as e:
        make_dataset(x, u, lengths)
    assert "\n" not in str(e.value)


def test_nan_past_length_is_allowed():
    x = np.zeros((1, 4, 2))
    u = np.zeros((1, 3, 1))
    x[0, 3], u[0, 2] = np.nan, np.nan
    ds = make_dataset(x, u, [2])
    assert np.all(np.isfinite(ds.x)) and np.all(ds.u == 0)


def test_system_mismatch():
    with pytest.raises(JmpcError, match="system expects n=3"):
        make_dataset(np.zeros((1, 3, 2)), np.zeros((1, 2, 1)), system=system_for(3, 1))


def test_file_errors(tmp_path):
    s = system_for(2, 1)
    with pytest.raises(JmpcError, match="not found"):
        load_npz(str(tmp_path / "x.npz"))
    with pytest.raises(JmpcError, match="not found"):
        load_csv(str(tmp_path / "x.csv"), s)
    p = tmp_path / "k.npz"
    np.savez(p, x=np.zeros((1, 2, 2)))
    with pytest.raises(JmpcError, match="needs keys 'x' and 'u'"):
        load_npz(str(p))
    p = tmp_path / "junk.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(JmpcError, match="cannot read"):
        load_npz(str(p))
    p = tmp_path / "obj.npz"
    np.savez(p, x=np.array([object()]), u=np.zeros(1))
    with pytest.raises(JmpcError, match="cannot read"):
        load_npz(str(p))
    with pytest.raises(JmpcError, match="cannot read"):
        load_npz(str(tmp_path))  # a directory
    c = tmp_path / "d.csv"
    c.write_text("traj,t,s0,c0\n0,0,1.0,0.5\n")
    with pytest.raises(JmpcError, match="missing CSV columns \\['s1'\\]"):
        load_csv(str(c), s)
    c.write_text("traj,t,s0,s1,c0\n0,0,1.0,2.0,0.5\n0,1,1.0,x,\n")
    with pytest.raises(JmpcError, match="line 3: non-numeric"):
        load_csv(str(c), s)
    c.write_text("traj,t,s0,s1,c0\n0,0,1.0,2.0,0.5\n0,2,1.0,1.0,\n")
    with pytest.raises(JmpcError, match="missing or repeated time steps"):
        load_csv(str(c), s)
    c.write_text("traj,t,s0,s1,c0\n0,0,1.0,2.0,0.5\n")
    with pytest.raises(JmpcError, match="fewer than 2 rows"):
        load_csv(str(c), s)
    c.write_text("traj,t,s0,s1,c0\n")
    with pytest.raises(JmpcError, match="empty"):
        load_csv(str(c), s)
    c.write_text("traj,t,s0,s1,c0\n0,0,1.0,2.0,\n0,1,1.0,1.0,\n")
    with pytest.raises(JmpcError, match="non-finite control"):
        load_csv(str(c), s)
    c.write_bytes(b"\xff\xfe\xfa\x00\x01")
    with pytest.raises(JmpcError, match="cannot read CSV|missing CSV columns"):
        load_csv(str(c), s)
    with pytest.raises(JmpcError, match="needs a system"):
        load_dataset(str(c))


@SETTINGS
@given(st.sampled_from([4, 11, 60]), st.lists(st.floats(0.05, 1), min_size=1, max_size=4), st.integers(0, 2**31 - 1))  # few N: each N compiles
def test_split_partitions(N, raw, seed):
    fr = np.array(raw) / np.sum(raw)
    assume(N >= len(fr))
    ds = make_dataset(np.arange(N, dtype=float)[:, None, None] * np.ones((1, 3, 1)), np.zeros((N, 2, 1)))
    parts = ds.split(tuple(fr), jax.random.key(seed))
    ids = np.concatenate([p.x[:, 0, 0] for p in parts]).astype(int)
    assert sorted(ids.tolist()) == list(range(N))  # disjoint and complete
    for p, f in zip(parts, fr):
        assert p.num_trajectories >= 1
        assert abs(p.num_trajectories - f * N) < len(fr) + 1e-9 or p.num_trajectories == 1
    again = ds.split(tuple(fr), jax.random.key(seed))
    for a, b in zip(parts, again):
        assert_same(a, b)


def test_split_fractions_accuracy():
    ds = make_dataset(np.zeros((100, 2, 1)), np.zeros((100, 1, 1)))
    sizes = [p.num_trajectories for p in ds.split((0.7, 0.15, 0.15), jax.random.key(0))]
    assert sizes == [70, 15, 15]
    sizes = [p.num_trajectories for p in ds.split((0.5, 0.5), jax.random.key(0))]
    assert sizes == [50, 50]


@pytest.mark.parametrize("fr,msg", [((0.5, 0.6), "sum to 1"), ((1.2, -0.2), "positive"), ((), "sum to 1"),
                                    ((float("nan"), 1.0), "positive"), (("a", "b"), "numbers"),
                                    ((0.25,) * 4, "cannot split 3")])
def test_split_errors(fr, msg):
    ds = make_dataset(np.zeros((3, 2, 1)), np.zeros((3, 1, 1)))
    with pytest.raises(JmpcError, match=msg):
        ds.split(fr, jax.random.key(0))


@SETTINGS
@given(st.sampled_from([1, 7, 40]), st.integers(0, 2**31 - 1))  # few N: each N compiles
def test_bootstrap_by_trajectory_deterministic(N, seed):
    x = np.arange(N, dtype=float)[:, None, None] * np.ones((1, 4, 2))
    ds = make_dataset(x, np.ones((N, 3, 1)) * np.arange(N)[:, None, None], np.arange(N) % 3 + 1)
    b1, b2 = ds.bootstrap(jax.random.key(seed)), ds.bootstrap(jax.random.key(seed))
    assert_same(b1, b2)
    assert b1.num_trajectories == N
    idx = b1.x[:, 0, 0].astype(int)
    np.testing.assert_array_equal(idx, np.asarray(bootstrap_indices(jax.random.key(seed), N)))
    for j, i in enumerate(idx):  # whole trajectories are drawn, with their lengths
        np.testing.assert_array_equal(b1.x[j], ds.x[i])
        assert b1.lengths[j] == ds.lengths[i]


def test_bootstrap_draws_with_replacement_and_vmaps():
    idx = jax.vmap(bootstrap_indices, in_axes=(0, None))(jax.random.split(jax.random.key(0), 8), 50)
    assert idx.shape == (8, 50)
    assert all(len(np.unique(r)) < 50 for r in np.asarray(idx))  # repeats (P(no repeat) ~ 1e-21)
    assert not np.array_equal(idx[0], idx[1])


def test_statistics_vs_numpy():
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(5, 7, 3)), rng.normal(size=(5, 6, 2))
    L = np.array([6, 3, 1, 6, 2])
    ds = make_dataset(x, u, L)
    mx, Sx, mu, Su = ds.statistics()
    X = np.concatenate([x[i, :l] for i, l in enumerate(L)])
    U = np.concatenate([u[i, :l] for i, l in enumerate(L)])
    np.testing.assert_allclose(mx, X.mean(0))
    np.testing.assert_allclose(Sx, np.cov(X.T))
    np.testing.assert_allclose(mu, U.mean(0))
    np.testing.assert_allclose(Su, np.cov(U.T))
