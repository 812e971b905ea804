"""Pytrees on disk: a round trip through NumPy's own reader, and writes that a crash cannot cut short."""
import os
from typing import NamedTuple

import jax
import numpy as np
import pytest

from jmpc.io import atomic_open, load_pytree, save_pytree


class Pair(NamedTuple):
    a: np.ndarray
    b: tuple


def test_round_trip_and_plain_npz(tmp_path):
    tree = {"w": [np.arange(3.0), None], "p": Pair(np.eye(2), (np.int64(4),)), "k": jax.random.key(7)}
    path = str(tmp_path / "t.npz")
    save_pytree(path, tree)
    back = load_pytree(path)
    np.testing.assert_array_equal(back["w"][0], tree["w"][0])
    assert back["w"][1] is None and isinstance(back["p"], Pair)
    np.testing.assert_array_equal(back["p"].a, np.eye(2))
    np.testing.assert_array_equal(jax.random.key_data(back["k"]), jax.random.key_data(tree["k"]))
    with np.load(path) as f:                      # an ordinary .npz any NumPy reads, no pickle
        assert "__structure__" in f.files
    assert os.listdir(tmp_path) == ["t.npz"]      # no temporary left behind


def test_a_write_that_fails_midway_keeps_the_old_file(tmp_path):
    path = str(tmp_path / "t.npz")
    save_pytree(path, {"x": np.ones(4)})
    before = open(path, "rb").read()

    class Boom(Exception):
        pass

    with pytest.raises(Boom):
        with atomic_open(path, "wb") as fh:
            fh.write(b"half a file")
            raise Boom
    assert open(path, "rb").read() == before
    assert os.listdir(tmp_path) == ["t.npz"]
    np.testing.assert_array_equal(load_pytree(path)["x"], np.ones(4))
