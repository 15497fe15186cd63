"""d2 from joint-action tables: counting, zero-count treatment, symmetric KL against scipy."""
import numpy as np
import pytest
from scipy.stats import entropy

from mpr_ros.distance import frequencies, joint_action_table, kl_d2_matrix, symmetric_kl


def test_joint_action_table_counts_pairs():
    table = joint_action_table([0, 0, 4, 2], [1, 1, 0, 3], 5, 5)
    assert table.shape == (5, 5) and table.sum() == 4
    assert table[0, 1] == 2 and table[4, 0] == 1 and table[2, 3] == 1


def test_symmetric_kl_matches_scipy_on_smoothed_frequencies():
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, 50, (5, 5)), rng.integers(0, 50, (5, 5))
    fa, fb = frequencies(a).ravel(), frequencies(b).ravel()
    assert symmetric_kl(a, b) == pytest.approx(entropy(fa, fb) + entropy(fb, fa), rel=1e-12)


def test_zero_counts_give_finite_distance():
    a = np.zeros((5, 5), int)
    a[0, 0] = 100  # every other cell is empty
    b = np.zeros((5, 5), int)
    b[4, 4] = 100  # disjoint support: unsmoothed KL would be infinite
    d = symmetric_kl(a, b)
    assert np.isfinite(d) and d > 0
    assert symmetric_kl(np.zeros((5, 5)), np.zeros((5, 5))) == 0.0


def test_smoothing_vanishes_with_many_samples():
    rng = np.random.default_rng(1)
    p = rng.dirichlet(np.ones(25)).reshape(5, 5)
    q = rng.dirichlet(np.ones(25)).reshape(5, 5)
    exact = entropy(p.ravel(), q.ravel()) + entropy(q.ravel(), p.ravel())
    assert symmetric_kl(p * 1e7, q * 1e7) == pytest.approx(exact, rel=1e-4)


def test_d2_matrix_is_a_symmetric_zero_diagonal_matrix():
    rng = np.random.default_rng(2)
    tables = rng.integers(0, 30, (4, 5, 5))
    d2 = kl_d2_matrix(tables)
    assert d2.shape == (4, 4)
    np.testing.assert_allclose(d2, d2.T)
    np.testing.assert_array_equal(np.diag(d2), 0)
    assert np.all(d2[~np.eye(4, dtype=bool)] > 0)
    assert d2[1, 3] == pytest.approx(symmetric_kl(tables[1], tables[3]))


@pytest.mark.parametrize("call, match", [
    (lambda: joint_action_table([0, 1], [0], 5, 5), "pair up"),
    (lambda: joint_action_table([0, 5], [0, 0], 5, 5), r"ego actions must lie in \[0, 5\)"),
    (lambda: joint_action_table([0, 1], [-1, 0], 5, 5), "opponent actions"),
    (lambda: symmetric_kl(np.ones((5, 5)), np.ones((4, 5))), "differ in shape"),
    (lambda: frequencies(np.ones((2, 2)), pseudo_count=0), "pseudo_count"),
    (lambda: frequencies(-np.ones((2, 2))), "negative"),
    (lambda: kl_d2_matrix(np.ones((5, 5))), "stacked"),
])
def test_bad_input_is_named(call, match):
    with pytest.raises(ValueError, match=match):
        call()
