"""FID, diversity and the real-set normalisation against known answers."""

import numpy as np
import pytest

from midget.metrics.fid import constant_features, diversity, fid, normalize


def gaussian_set(n, d, seed, shift=0.0, scale=1.0):
    rng = np.random.default_rng(seed)
    return rng.normal(shift, scale, (n, d)) @ rng.normal(0, 1, (d, d)) / np.sqrt(d)


def test_fid_of_a_set_with_itself_is_zero():
    x = gaussian_set(300, 72, 0)
    assert abs(fid(x, x)) < 1e-6


def test_fid_of_a_rank_deficient_set_with_itself_is_near_zero():
    # 20 samples in 72 dimensions: the covariance product is singular, where the matrix
    # square root of the reference protocol is accurate only to about 1e-5.
    x = gaussian_set(20, 72, 1)
    assert abs(fid(x, x)) < 1e-3


def test_fid_is_symmetric_and_positive():
    a, b = gaussian_set(200, 16, 2), gaussian_set(150, 16, 3, shift=0.5, scale=1.5)
    assert fid(a, b) == pytest.approx(fid(b, a), rel=1e-9)
    assert fid(a, b) > 1.0


def test_fid_one_dimensional_by_hand():
    # (mu1 - mu2)^2 + (s1 - s2)^2 with sample std: means 1 and 12, stds 1 and 2 -> 122
    a = np.array([[0.0], [1.0], [2.0]])
    b = np.array([[10.0], [12.0], [14.0]])
    assert fid(a, b) == pytest.approx(122.0, rel=1e-12)


def test_fid_matches_the_eigenvalue_form():
    a, b = gaussian_set(400, 12, 4), gaussian_set(300, 12, 5, shift=0.3)
    sa, sb = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    w, v = np.linalg.eigh(sa)
    root_a = v @ np.diag(np.sqrt(w)) @ v.T
    tr = np.sum(np.sqrt(np.clip(np.linalg.eigvalsh(root_a @ sb @ root_a), 0, None)))
    d = a.mean(0) - b.mean(0)
    assert fid(a, b) == pytest.approx(d @ d + np.trace(sa) + np.trace(sb) - 2 * tr, rel=1e-9)


def test_diversity_by_hand_and_of_identical_samples():
    assert diversity(np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 8.0]])) == pytest.approx(6.0)
    assert diversity(np.repeat([[1.0, 2.0, 3.0]], 5, axis=0)) == 0.0


def test_normalisation_uses_the_real_sets_statistics():
    real = np.array([[0.0, 10.0], [2.0, 10.0]])            # std (1, 0), population
    gen = np.array([[4.0, 10.0], [1.0, 11.0]])
    rn, gn = normalize(real, gen)
    np.testing.assert_allclose(rn, [[-1.0, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(gn[:, 0], [3.0, 0.0])
    assert gn[1, 1] == pytest.approx(1e10)                  # (11 - 10) / (0 + 1e-10)
    assert constant_features(real, gen) == [1]
    assert constant_features(real, real) == []
