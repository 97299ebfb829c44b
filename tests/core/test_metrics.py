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


def test_motion_errors_known_answers():
    true = np.zeros((5, 3, 3))
    pred = true.copy()
    pred[..., 0] = 0.01  # every joint 1 cm off
    assert metrics.mpjpe_mm(pred, true) == pytest.approx(10.0)
    from core.rotations import rotation_y
    R = np.broadcast_to(np.eye(3), (4, 2, 3, 3))
    Ry = np.broadcast_to(rotation_y(np.deg2rad(30.0)), (4, 2, 3, 3))
    assert metrics.rotation_error_deg(R, R) == pytest.approx(0.0, abs=1e-5)
    assert metrics.rotation_error_deg(Ry, R) == pytest.approx(30.0)
    with pytest.raises(MetricError):
        metrics.mpjpe_mm(pred[:2], true)


def test_seam_of_a_perfect_loop_looks_like_any_other_frame():
    t = np.arange(40) / 40
    p = np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t), 0 * t], -1)[:, None, :].repeat(2, 1)  # (40, 2, 3)
    s = metrics.seam_discontinuity(p)
    assert s["step_mm"] == pytest.approx(s["typical_step_mm"], rel=1e-6)
    assert s["accel_mm"] == pytest.approx(s["typical_accel_mm"], rel=1e-6)
    broken = metrics.seam_discontinuity(p[:30])  # cut mid-cycle: a jump at the wrap
    assert broken["step_mm"] > 5 * broken["typical_step_mm"]


def test_jitter_and_foot_skate_known_answers():
    T = 20
    p = np.zeros((T, 3, 3))
    p[:, :, 2] = np.arange(T)[:, None] * 0.01  # everything glides forward at 1 cm/frame
    p[:, 1, 1] = 0.5  # joint 1 stays up
    assert metrics.joint_acceleration_mm(p) == pytest.approx(0.0, abs=1e-9)
    # Joint 2 (a foot) stays on the floor and slides 10 mm per frame; joint 1 never touches.
    assert metrics.foot_skate_mm(p, (2,)) == pytest.approx(10.0)
    p[:, 1, 0] = 0.003 * (-1.0) ** np.arange(T)  # joint 1 shakes by ±3 mm around the root
    assert metrics.joint_acceleration_mm(p) == pytest.approx(12.0 / 3, rel=1e-6)  # |±12 mm| on 1 of 3 joints
    p[:, 2, 1] = 0.2 + 0.1 * np.sin(np.arange(T))  # the foot lifts: only near-lowest frames count
    assert metrics.foot_skate_mm(p, (2,)) == pytest.approx(10.0)
