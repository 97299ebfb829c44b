"""The physics measures of benchmarks/physics.py against motions whose answers are known."""

import numpy as np
import pytest

from core import contacts, metrics

FPS = 30.0
JOINTS = (1, 2, 3, 4)  # foot_L, toe_L, foot_R, toe_R of the toy rig below
RULE = contacts.ContactRule(rest=(0.08, 0.04, 0.08, 0.04), height=0.03, speed=0.3)


def toy(T=90, foot_lift=0.0, slide=0.0, drift=0.0):
    """``(T, 5, 3)`` positions: a root at hip height and four foot joints at their rest heights, the
    left side lifted by ``foot_lift`` m, every foot sliding along X at ``slide`` m/s and the whole
    body moving at ``drift`` m/s."""
    t = np.arange(T) / FPS
    p = np.zeros((T, 5, 3))
    p[:, 0, 1] = 0.9
    for j, (rest, x) in zip(JOINTS, [(0.08, -0.1), (0.04, -0.1), (0.08, 0.1), (0.04, 0.1)]):
        p[:, j, 0] = x
        p[:, j, 1] = rest
    p[:, 1:3, 1] += foot_lift
    p[:, 1:, 2] += slide * t[:, None]
    p[:, :, 2] += drift * t[:, None]
    return p


def test_a_still_stance_is_planted_on_the_floor():
    out = metrics.physics(toy(), FPS, JOINTS, RULE)
    assert out["contact_ratio"] == 1.0 and out["skate_m_s"] == 0.0 and out["drift_m_s"] == 0.0
    assert out["contact_height_cm"] == pytest.approx(0.0) and out["lowest_cm"] == pytest.approx(0.0)
    assert out["jerk"] == pytest.approx(0.0) and out["penetration_cm"] == 0.0


def test_a_floating_foot_shows_in_stance_height_and_contact_ratio():
    out = metrics.physics(toy(foot_lift=0.05), FPS, JOINTS, RULE)
    assert out["contact_ratio"] == pytest.approx(0.5)  # the left side never touches
    assert out["stance_height_cm"] == pytest.approx(2.5)  # median over 2 lifted and 2 resting joints
    assert out["lowest_cm"] == pytest.approx(0.0)


def test_sliding_feet_and_drift_are_measured_in_metres_per_second():
    out = metrics.physics(toy(slide=0.1), FPS, JOINTS, RULE)
    assert out["skate_m_s"] == pytest.approx(0.1) and out["contact_ratio"] == 1.0
    assert metrics.physics(toy(drift=0.05), FPS, JOINTS, RULE)["drift_m_s"] == pytest.approx(0.05)
    fast = metrics.physics(toy(slide=0.5), FPS, JOINTS, RULE)  # over the rule's speed: not a contact
    assert fast["contact_ratio"] == 0.0 and np.isnan(fast["skate_m_s"])


def test_jerk_is_the_third_derivative_at_20_fps():
    p = toy(T=121)
    t = np.arange(121) / FPS
    p[:, :, 0] += (t ** 3)[:, None]  # d3/dt3 = 6 m/s^3 everywhere
    assert metrics.physics(p, FPS, JOINTS, RULE)["jerk"] == pytest.approx(6.0, rel=2e-2)


def test_feet_below_the_floor_count_as_penetration():
    p = toy()
    p[:45, 1:, 1] -= 0.03  # half the clip 3 cm under
    out = metrics.physics(p, FPS, JOINTS, RULE)
    assert out["penetration_cm"] == pytest.approx(3.0 * 0.5) and out["lowest_cm"] == pytest.approx(-3.0)


def test_calibration_finds_the_resting_heights_of_real_feet(tiny_dataset):
    joints = tiny_dataset.layout.contact_joints
    clips = tiny_dataset.clips("train", mirror=False)
    rule = contacts.calibrate([(tiny_dataset.motion(c).positions(), tiny_dataset.fps) for c in clips],
                             joints)
    for c in clips[:4]:
        pos = tiny_dataset.motion(c).positions()
        detected = contacts.contact_mask(pos, tiny_dataset.fps, joints, rule)
        labels = c.features[:, tiny_dataset.layout.slices["contacts"]] > 0.5
        assert np.mean(detected == labels) > 0.8  # agrees with the dataset's own foot-contact features
