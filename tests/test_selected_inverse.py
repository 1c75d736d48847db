import numpy as np
import pytest
import scipy.sparse as sp

from graph.selected_inverse import SelectedInverse


def _information(rng: np.random.Generator, n: int) -> np.ndarray:
    """An SPD matrix shaped like a pose graph's: a chain, a few long links, zeros inside."""
    lam = np.eye(n) * 0.5
    edges = [(k, k + 1) for k in range(n - 1)] + [(2, 25), (7, 31), (11, 12)]
    for a, b in edges:
        J = np.zeros((2, n))
        J[:, a], J[:, b] = rng.normal(size=2), rng.normal(size=2)
        lam += J.T @ J
    lam[0, 1] = lam[1, 0] = 0.0  # an exact zero inside the pattern's band
    return lam


def test_selected_entries_equal_the_dense_inverse_on_and_off_the_pattern():
    lam = _information(np.random.default_rng(0), 40)
    # (3, 30) and (0, 39) are off the pattern: wanted ones join it
    idx = np.array([[0, 1, 2, 3], [3, 30, 0, 39], [5, 6, 7, 8]])
    wanted = np.stack(np.broadcast_arrays(idx[:, :, None], idx[:, None, :]), -1).reshape(-1, 2)
    got = SelectedInverse(sp.csc_matrix(lam), wanted).blocks(idx)
    Z = np.linalg.inv(lam)
    for row, block in zip(idx, got, strict=True):
        np.testing.assert_allclose(block, Z[np.ix_(row, row)], rtol=1e-10, atol=1e-12)


def test_an_entry_neither_in_the_pattern_nor_wanted_is_refused():
    lam = _information(np.random.default_rng(1), 40)
    inv = SelectedInverse(sp.csc_matrix(lam), np.zeros((0, 2), int))
    with pytest.raises(ValueError, match="neither in the pattern nor wanted"):
        inv.blocks(np.array([[0, 39]]))


def test_a_singular_matrix_is_refused():
    lam = _information(np.random.default_rng(2), 40)
    lam[:, 4] = lam[4, :] = 0.0
    with pytest.raises(RuntimeError):
        SelectedInverse(sp.csc_matrix(lam), np.zeros((0, 2), int))
