"""d2 from joint-action tables: counting, zero-count treatment, symmetric KL against scipy."""
import numpy as np
import pytest
from scipy.stats import entropy

from mpr_ros.distance import (frequencies, joint_action_table, kl_d2_matrix, random_projections,
                              sliced_wasserstein, sw_d2_matrix, symmetric_kl)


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


# --- sliced Wasserstein (continuous actions) ------------------------------------------------

def _pot_sw(x, y, projections, scale=None):
    import ot
    if scale is not None:
        x, y = x / scale, y / scale
    # POT takes projections as (dim, num_projections); p=1 is the paper's average of W_1
    return float(ot.sliced_wasserstein_distance(x, y, projections=projections.T, p=1))


@pytest.mark.parametrize("n, m", [(500, 500), (300, 470)])
def test_sliced_wasserstein_equals_pot_on_the_same_projections(n, m):
    rng = np.random.default_rng(3)
    x = rng.normal(size=(n, 4))
    y = rng.normal(loc=[0.5, 0, -0.2, 1.0], scale=[1, 2, 0.5, 1], size=(m, 4))
    proj = random_projections(4, 50, np.random.default_rng(0))
    scale = np.array([2.0, 2.0, 1.7, 1.7])
    assert sliced_wasserstein(x, y, proj) == pytest.approx(_pot_sw(x, y, proj), rel=1e-10)
    assert sliced_wasserstein(x, y, proj, scale) == pytest.approx(_pot_sw(x, y, proj, scale), rel=1e-10)


def test_sw_d2_matrix_matches_pairwise_pot():
    rng = np.random.default_rng(4)
    sets = [rng.normal(loc=k, size=(200, 4)) for k in range(4)]
    proj = random_projections(4, 30, np.random.default_rng(1))
    d2 = sw_d2_matrix(sets, proj)
    assert d2.shape == (4, 4)
    np.testing.assert_allclose(d2, d2.T)
    np.testing.assert_array_equal(np.diag(d2), 0)
    for i in range(4):
        for j in range(i + 1, 4):
            assert d2[i, j] == pytest.approx(_pot_sw(sets[i], sets[j], proj), rel=1e-10)
    assert d2[0, 1] < d2[0, 2] < d2[0, 3]  # farther apart, larger d2


def test_sliced_wasserstein_of_a_shift_along_one_axis():
    """A shift by s along x moves every projection sigma by |sigma_x| s: SW_1 = s * mean |sigma_x|."""
    rng = np.random.default_rng(5)
    x = rng.normal(size=(1000, 2))
    proj = random_projections(2, 64, np.random.default_rng(2))
    assert np.allclose(np.linalg.norm(proj, axis=1), 1)
    d = sliced_wasserstein(x, x + [0.3, 0.0], proj)
    assert d == pytest.approx(0.3 * np.mean(np.abs(proj[:, 0])), rel=1e-12)
    assert sliced_wasserstein(x, x, proj) == 0.0


@pytest.mark.parametrize("call, match", [
    (lambda: sliced_wasserstein(np.zeros((5, 3)), np.zeros((5, 4)), random_projections(4, 3)),
     "3 dimensions"),
    (lambda: sliced_wasserstein(np.zeros((0, 4)), np.zeros((5, 4)), random_projections(4, 3)), "non-empty"),
    (lambda: sliced_wasserstein(np.full((2, 4), np.nan), np.zeros((5, 4)), random_projections(4, 3)), "NaN"),
    (lambda: sliced_wasserstein(np.zeros((2, 4)), np.zeros((2, 4)), random_projections(4, 3), [1, 0, 1, 1]),
     "scale"),
    (lambda: random_projections(0, 3), "dim"),
])
def test_bad_samples_are_named(call, match):
    with pytest.raises(ValueError, match=match):
        call()
