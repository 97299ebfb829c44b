"""Metric functions against known answers."""

import numpy as np
import pytest

from core import metrics
from core.errors import MetricError


def test_fid_of_a_gaussian_with_itself_is_zero_and_shift_is_squared(rng):
    A = rng.standard_normal((6, 6))
    sigma = A @ A.T + np.eye(6)
    mu = rng.standard_normal(6)
    assert metrics.frechet_distance(mu, sigma, mu, sigma) == pytest.approx(0.0, abs=1e-8)
    shift = np.array([3.0, -1.0, 0.5, 0.0, 2.0, 0.0])
    assert metrics.frechet_distance(mu, sigma, mu + shift, sigma) == pytest.approx(shift @ shift, rel=1e-8)


def test_fid_of_samples_shifted_equals_squared_shift(rng):
    x = rng.standard_normal((2000, 8))
    shift = np.full(8, 0.5)
    assert metrics.fid(x, x) == pytest.approx(0.0, abs=1e-8)
    assert metrics.fid(x, x + shift) == pytest.approx(8 * 0.25, rel=1e-6)


def test_fid_of_two_isotropic_gaussians_known_answer():
    # N(0, a^2 I) vs N(0, b^2 I) in d dims: d (a - b)^2.
    d, a, b = 4, 2.0, 0.5
    assert metrics.frechet_distance(np.zeros(d), a * a * np.eye(d), np.zeros(d), b * b * np.eye(d)) == \
        pytest.approx(d * (a - b) ** 2, rel=1e-8)


def test_r_precision_of_perfectly_matching_embeddings_is_one(rng):
    x = rng.standard_normal((96, 16))
    prec, mm = metrics.r_precision(x, x.copy(), rng)
    assert prec.tolist() == [1.0, 1.0, 1.0]
    assert mm == pytest.approx(0.0, abs=1e-6)


def test_r_precision_of_random_embeddings_is_chance(rng):
    text = rng.standard_normal((32 * 300, 8))
    motion = rng.standard_normal((32 * 300, 8))
    prec, _ = metrics.r_precision(text, motion, rng)
    np.testing.assert_allclose(prec, metrics.chance_r_precision(), atol=0.012)


def test_r_precision_known_ranks():
    # Text i is nearest to motion i for the first 16 of a 32-batch, to motion i+1 otherwise.
    n = 32
    motion = np.eye(n) * 10
    text = motion.copy()
    for i in range(16, n):
        text[i] = 0.6 * motion[(i + 1) % n] + 0.4 * motion[i]  # own motion second nearest
    prec, mm = metrics.r_precision(text, motion, np.random.default_rng(1))
    assert prec.tolist() == [0.5, 1.0, 1.0]


def test_top_k_hits_cumulative():
    dist = np.array([[0.0, 1.0, 2.0], [0.0, 1.0, 2.0], [0.0, 1.0, 2.0]])
    hits = metrics.top_k_hits(dist, 3)
    assert hits.tolist() == [[True, True, True], [False, True, True], [False, False, True]]


def test_label_ceiling():
    rng = np.random.default_rng(0)
    assert metrics.label_ceiling(np.arange(64), rng).tolist() == [1.0, 1.0, 1.0]
    # Every label twice per batch: the true motion is top-1 half of the time, always top-2.
    labels = np.repeat(np.arange(16), 2)
    assert metrics.label_ceiling(labels, rng).tolist() == [0.5, 1.0, 1.0]


def test_diversity_of_identical_motions_is_zero_and_scales(rng):
    same = np.tile(rng.standard_normal(8), (400, 1))
    assert metrics.diversity(same, rng) == 0.0
    # Two points 3 apart, half each: pairs drawn without replacement differ about half the time.
    two = np.vstack([np.zeros((300, 2)), np.full((300, 2), 3.0 / np.sqrt(2))])
    assert metrics.diversity(two, rng, 300) == pytest.approx(1.5, abs=0.3)


def test_multimodality(rng):
    same = np.tile(rng.standard_normal((5, 1, 4)), (1, 30, 1))
    assert metrics.multimodality(same, rng) == 0.0
    spread = rng.standard_normal((50, 30, 4))
    # E|x - y| for independent N(0, I_4) is 2 * Gamma(2.5) / Gamma(2) ≈ 2.659; pairs can repeat an index.
    assert 2.0 < metrics.multimodality(spread, rng) < 2.8


def test_confidence_interval():
    assert metrics.confidence_interval([2.0, 2.0, 2.0]) == (2.0, 0.0)
    mean, ci = metrics.confidence_interval([1.0, 3.0])
    assert mean == 2.0 and ci == pytest.approx(1.96 * 1.0 / np.sqrt(2))


def test_errors_for_too_few_samples(rng):
    with pytest.raises(MetricError, match="at least 32"):
        metrics.r_precision(np.zeros((10, 3)), np.zeros((10, 3)), rng)
    with pytest.raises(MetricError, match="300"):
        metrics.diversity(np.zeros((10, 3)), rng)
    with pytest.raises(MetricError, match="repeats"):
        metrics.multimodality(np.zeros((3, 5, 2)), rng)
    with pytest.raises(MetricError, match="shape"):
        metrics.r_precision(np.zeros((40, 3)), np.zeros((40, 4)), rng)
