"""The least-squares core's helpers."""

from __future__ import annotations

import numpy as np

from rigcal.calib.lsq import block_jacobian


def test_block_jacobian_places_each_block_and_sums_overlaps():
    rng = np.random.default_rng(0)
    rows = np.array([[0, 1], [2, 3], [0, 1]])
    cols = np.array([[4, 0, 2], [1, 2, 3], [4, 0, 2]])
    vals = rng.normal(size=(3, 2, 3))
    J = block_jacobian([(rows, cols, vals), (rows[:1], np.array([[5]]), np.ones((1, 2, 1)))], (4, 6)).toarray()
    dense = np.zeros((4, 6))
    for n in range(3):
        dense[np.ix_(rows[n], cols[n])] += vals[n]
    dense[0:2, 5] += 1.0
    assert np.array_equal(J, dense)
