"""Contact-aware clean-up: the two-bone IK, planted feet on the floor, drift, loops, contacts."""

import numpy as np
import pytest

from core.cleanup import CleanupConfig, clean_up, detect_contacts, legs, two_bone_ik
from core.errors import ConfigError, MotionError
from core.features import contact_joints, encode, foot_contacts
from core.motion import Motion
from core.rotations import axis_angle_to_matrix, rotation_y

FPS = 30.0
#: No floor, no drift and no trim: only the feet are planted, over exactly the contacts given, so
#: everything else must stay exactly as it was.
FEET_ONLY = CleanupConfig(floor_height=None, remove_drift=False, trim_seconds=0.0)


def rx(a):
    a = np.asarray(a, np.float64)
    return axis_angle_to_matrix(np.stack([a, 0 * a, 0 * a], -1))


def standing(skeleton, frames=90, bend=0.35, sway=0.0, drift=0.0, turn_deg=0.0, lift=0.0, wobble=0.0,
             left_bend=None):
    """A figure standing with its knees bent by ``2 * bend`` rad, feet flat, toes ``lift`` m above 0.057
    (the lower foot's, where ``left_bend`` bends the left knee otherwise).

    ``sway`` (m) moves the root side to side once every 2 s and ``wobble`` (rad) turns the feet
    (so the raw feet slide); ``drift`` (m/s) carries the root forward and ``turn_deg`` turns it per
    second (the slow drift of generated in-place motion).
    """
    T, J = frames, skeleton.num_joints
    t = np.arange(T) / FPS
    rot = np.tile(np.eye(3), (T, J, 1, 1))
    for leg in legs(skeleton):
        b = left_bend if left_bend is not None and leg.foot == contact_joints(skeleton)[0] else bend
        rot[:, leg.hip] = rx(np.full(T, -b))
        rot[:, leg.knee] = rx(np.full(T, 2 * b))
        rot[:, leg.foot] = rx(-b + wobble * np.sin(2 * np.pi * t))
    rot[:, 0] = rotation_y(np.radians(turn_deg) * t)
    root = np.zeros((T, 3))
    root[:, 0] = sway * np.sin(np.pi * t)
    root[:, 2] = drift * t
    m = Motion(skeleton, rot, root, FPS)
    toes = [leg.toe for leg in legs(skeleton)]
    root[:, 1] = 0.057 + lift - m.positions()[:, toes, 1].min()
    return Motion(skeleton, rot, root, FPS)


def planted_speed(motion, contacts):
    """Mean horizontal speed (m/s) of each contact joint over steps where it is planted at both ends."""
    cj = list(contact_joints(motion.skeleton))
    p = motion.positions()[:, cj]
    v = np.linalg.norm(np.diff(p[..., [0, 2]], axis=0), axis=-1) * motion.fps  # (T-1, C)
    on = (contacts[1:] > 0.5) & (contacts[:-1] > 0.5)
    return np.array([v[on[:, c], c].mean() if on[:, c].any() else 0.0 for c in range(len(cj))])


@pytest.fixture(scope="module")
def rig(tiny_dataset):
    return tiny_dataset.skeleton


# --- the IK ------------------------------------------------------------------------------------

def test_two_bone_ik_reaches_a_reachable_target_within_a_millimetre(rng):
    n = 200
    hip = rng.normal(size=(n, 3))
    knee = hip + np.array([0.0, -0.37, 0.13])  # a knee bent about 40 degrees
    ankle = knee + np.array([0.0, -0.37, -0.17])
    v = ankle - hip + rng.uniform(-0.15, 0.15, size=(n, 3))  # the foot moved by up to 15 cm ...
    target = hip + v * np.minimum(1.0, 0.78 / np.linalg.norm(v, axis=1, keepdims=True))  # ... within reach (0.80 m)
    knee2, ankle2 = two_bone_ik(hip, knee, ankle, target)
    assert np.linalg.norm(ankle2 - target, axis=1).max() < 1e-3
    # The bones keep their lengths.
    np.testing.assert_allclose(np.linalg.norm(knee2 - hip, axis=1), np.linalg.norm(knee - hip, axis=1), rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(ankle2 - knee2, axis=1), np.linalg.norm(ankle - knee, axis=1), rtol=1e-9)
    # The knee stays in the plane of the hip, the target and the old knee, on the old knee's side.
    u = (target - hip) / np.linalg.norm(target - hip, axis=1, keepdims=True)
    bent = np.linalg.norm(np.cross(knee - hip, u), axis=1) > 0.039  # where the old knee is clear of the line
    assert bent.mean() > 0.5
    normal = np.cross(target - hip, knee - hip)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    assert np.abs(np.einsum("ni,ni->n", knee2 - hip, normal))[bent].max() < 1e-9
    side = lambda k: np.einsum("ni,ni->n", k - hip, np.cross(normal, u))  # noqa: E731
    assert (np.sign(side(knee2)) == np.sign(side(knee)))[bent].all()


def test_a_straight_or_overstretched_leg_gives_no_nan():
    hip = np.zeros((5, 3))
    knee = np.array([[0.0, -0.39, 0.0]] * 5)  # straight legs
    ankle = np.array([[0.0, -0.80, 0.0]] * 5)
    target = np.array([[0.0, -3.0, 0.0],  # far out of reach, straight down the leg
                       [0.0, -0.80, 0.0],  # exactly at full stretch
                       [0.0, 0.0, 0.0],  # on the hip
                       [2.0, -2.0, 0.5],  # out of reach to the side
                       [0.0, -0.01, 0.0]])  # folded closer than the bones allow
    knee2, ankle2 = two_bone_ik(hip, knee, ankle, target)
    assert np.isfinite(knee2).all() and np.isfinite(ankle2).all()
    np.testing.assert_allclose(np.linalg.norm(knee2 - hip, axis=1), 0.39, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(ankle2 - knee2, axis=1), 0.41, rtol=1e-9)
    reach = np.linalg.norm(ankle2 - hip, axis=1)
    assert reach[0] == pytest.approx(0.80, abs=1e-4) and reach[3] == pytest.approx(0.80, abs=1e-4)
    d = target[3] / np.linalg.norm(target[3])
    np.testing.assert_allclose(ankle2[3] / reach[3], d, atol=1e-9)  # as close as it gets, towards the target
    assert (knee2[:2, 2] > 0).all()  # a straight leg bends its knee forward (+Z), never backwards
    knee3, _ = two_bone_ik(hip[:1], knee[:1], ankle[:1], np.array([[0.0, -0.7, 0.0]]), pole=np.array([[1.0, 0, 0]]))
    assert knee3[0, 0] > 0.05 and abs(knee3[0, 2]) < 1e-9  # or toward the pole it is given


def test_a_plant_beyond_the_legs_reach_gives_no_nan(rig):
    m = standing(rig, frames=40, bend=0.0)  # straight legs, toes on the floor
    root = m.root_positions.copy()
    root[20:, 2] += 1.5  # the body jumps 1.5 m away while the feet are planted
    m = Motion(rig, m.rotations, root, FPS)
    out = clean_up(m, np.ones((40, 4)))
    assert np.isfinite(out.rotations).all() and np.isfinite(out.positions()).all()


def test_clean_up_holds_a_planted_foot_at_one_point_and_leaves_the_rest_alone(rig):
    m = standing(rig, frames=60, sway=0.03, wobble=0.1)  # the raw feet slide with the sway
    contacts = np.zeros((60, 4))
    contacts[20:36, :2] = 1.0  # the left heel and toe, frames 20-35
    out = clean_up(m, contacts, FEET_ONLY)
    cj = contact_joints(rig)
    left = [leg for leg in legs(rig) if leg.foot == cj[0]][0]
    before, after = m.positions(), out.positions()
    plant = before[20:36, left.foot].mean(0)  # the mean of the interval (no floor: its own height)
    assert np.linalg.norm(after[20:36, left.foot] - plant, axis=1).max() < 1e-3
    assert np.ptp(after[20:36, cj[1]], axis=0).max() < 1e-3  # the toe holds still too (the foot is held flat)
    assert np.ptp(before[20:36, left.foot], axis=0).max() > 0.04  # and it did slide before
    # Outside the contact and its blend windows (0.2 s = 6 frames) nothing changes, to the bit.
    outside = np.r_[0:14, 42:60]
    np.testing.assert_array_equal(out.rotations[outside], m.rotations[outside])
    np.testing.assert_array_equal(out.root_positions, m.root_positions)
    # Inside the windows, only the left leg's hip, knee and ankle turn.
    others = [j for j in range(rig.num_joints) if j not in (left.hip, left.knee, left.foot)]
    np.testing.assert_array_equal(out.rotations[:, others], m.rotations[:, others])
    assert not np.allclose(out.rotations[14:42, left.knee], m.rotations[14:42, left.knee])


def test_the_blend_is_smooth(rig):
    m = standing(rig, frames=60, sway=0.03, wobble=0.1)
    contacts = np.zeros((60, 4))
    contacts[20:36, :2] = 1.0
    raw = m.positions()[:, contact_joints(rig)[0]]
    accel = lambda x: np.linalg.norm(x[2:] - 2 * x[1:-1] + x[:-2], axis=-1).max()  # noqa: E731
    for seconds, smooth in ((0.2, True), (0.0, False)):
        p = clean_up(m, contacts, CleanupConfig(floor_height=None, remove_drift=False, trim_seconds=0.0,
                                                blend_seconds=seconds)).positions()[:, contact_joints(rig)[0]]
        held = np.linalg.norm(p - raw, axis=1).max()  # how far the plant holds the foot from where it was
        assert held > 0.02
        # Faded over 6 frames the foot's acceleration stays a small part of that; a cut jumps by it.
        assert (accel(p) < 0.25 * held) == smooth


# --- planted feet, floor, drift -----------------------------------------------------------------

def test_planted_feet_do_not_slide_and_rest_on_the_floor(rig):
    config = CleanupConfig()
    # Floating 6 cm; sunk 3 cm into the floor; one foot on the floor and the other 3 cm above it.
    for lift, left_bend in ((0.06, None), (-0.03, None), (0.0, 0.45)):
        m = standing(rig, frames=90, sway=0.03, wobble=0.1, lift=lift, left_bend=left_bend)
        contacts = np.ones((90, 4))
        out = clean_up(m, contacts)
        assert planted_speed(m, contacts).max() > 0.03  # the raw feet slide
        assert planted_speed(out, contacts).max() < 1e-3  # ~0 m/s
        cj = list(contact_joints(rig))
        h = out.positions()[:, cj, 1]
        toe, heel = h[:, [1, 3]], h[:, [0, 2]]
        ankle_rest = config.toe_height + np.linalg.norm(rig.offsets[cj[1]]) * np.sin(np.radians(config.foot_pitch_deg))
        # Each foot rests on the floor: its lowest joint at its resting height, the other above its own.
        lowest = np.minimum(toe - config.toe_height, heel - ankle_rest)
        np.testing.assert_allclose(lowest, 0.0, atol=1e-3)
        assert (toe >= config.toe_height - 1e-3).all() and (heel >= ankle_rest - 1e-3).all()


def test_with_the_rigs_contact_rule_planted_feet_rest_at_its_heights(rig):
    """The rig's calibration (:class:`core.contacts.ContactRule`) decides where a planted joint rests,
    as the physics benchmark and the preview measure it; the foot's own shape decides which of
    its two joints is the lower."""
    from core.contacts import ContactRule

    cj = list(contact_joints(rig))
    for rest in ((0.142, 0.068, 0.142, 0.068), (0.10, 0.03, 0.10, 0.03)):
        rule = ContactRule(rest)
        m = standing(rig, frames=90, sway=0.03, wobble=0.1, lift=0.04)
        out = clean_up(m, np.ones((90, 4)), rule=rule)
        h = out.positions()[:, cj, 1] - np.asarray(rest)[None]  # above each joint's resting height
        lowest = np.minimum(h[:, [0, 1]].min(1), h[:, [2, 3]].min(1))
        np.testing.assert_allclose(np.minimum(h[:, 0], h[:, 1]), 0.0, atol=1e-3)  # left foot on the floor
        np.testing.assert_allclose(np.minimum(h[:, 2], h[:, 3]), 0.0, atol=1e-3)
        assert lowest.min() > -1e-3  # nothing under its resting height
    with pytest.raises(ConfigError, match="2 resting heights; this rig has 4 contact joints"):
        clean_up(standing(rig, frames=30), np.ones((30, 4)), rule=ContactRule((0.1, 0.05)))


def test_feet_in_a_walk_are_planted_and_it_still_travels(tiny_dataset):
    clip = [c for c in tiny_dataset.clips() if "walk" in c.name][0]  # the one that walks straight
    m = tiny_dataset.motion(clip).resampled(FPS)
    T = m.num_frames
    t = np.arange(T) / FPS
    # Alternate feet with a fifth of the cycle on both (double support), as in a walk.
    contacts = np.zeros((T, 4))
    contacts[:, :2] = (np.sin(2 * np.pi * t) > -0.3)[:, None]
    contacts[:, 2:] = (np.sin(2 * np.pi * t) < 0.3)[:, None]
    out = clean_up(m, contacts)
    travel = lambda x: np.linalg.norm(x.root_positions[-1, [0, 2]] - x.root_positions[0, [0, 2]])  # noqa: E731
    assert travel(out) == pytest.approx(travel(m), rel=1e-6) and travel(m) > 0.9
    assert np.isfinite(out.positions()).all()


def test_in_place_drift_is_removed(rig):
    # Generated waves drift at ~0.09 m/s and turn a few degrees a second (real: 0.02 m/s, 1 degree).
    m = standing(rig, frames=240, sway=0.02, drift=0.09, turn_deg=3.0)
    out = clean_up(m, np.ones((240, 4)))
    net = lambda x: np.linalg.norm(x.root_positions[-1, [0, 2]] - x.root_positions[0, [0, 2]]) / x.seconds  # noqa: E731
    assert net(m) == pytest.approx(0.09, rel=0.05)
    assert net(out) < 0.01
    turn = np.degrees(np.abs(np.unwrap(out.heading())[-1] - out.heading()[0]))
    assert turn < 1.0
    # The sway (a 2 s weight shift, not a drift) stays.
    sway = out.root_positions[:, 0] - out.root_positions[:, 0].mean()
    assert np.ptp(sway) > 0.03
    # Switched off, the drift stays.
    kept = clean_up(m, np.ones((240, 4)), CleanupConfig(remove_drift=False))
    assert net(kept) == pytest.approx(net(m), rel=1e-6)


# --- loops ----------------------------------------------------------------------------------------

def walking_loop(skeleton, periods, turn_deg=20.0):
    """An exactly periodic walk on a circle (1 s a period, 30 frames): turning ``turn_deg`` a period.

    Returns ``(motion, contacts (T, 4), next_root)``: the feet alternate (contacts that run over
    the seam), and ``next_root`` is the root in the frame after the last.
    """
    import synth

    T = int(periods * FPS)
    n = np.arange(T + 1)
    t = n / FPS
    rot = synth.walk_pose_rotations(skeleton.names, T + 1, FPS, turn_deg=0.0)
    omega = np.radians(turn_deg)
    yaw = omega * t
    rot[:, 0] = rotation_y(yaw) @ rot[:, 0]
    radius = 1.2 / omega  # 1.2 m/s round a circle
    root = np.stack([radius * (1 - np.cos(yaw)), 0.9 + 0.015 * np.cos(4 * np.pi * t), radius * np.sin(yaw)], 1)
    contacts = np.zeros((T, 4))
    phase = np.sin(2 * np.pi * t[:T] + 0.4)  # left planted over the seam
    contacts[:, :2] = (phase > -0.3)[:, None]
    contacts[:, 2:] = (phase < 0.3)[:, None]
    contacts[::T // periods, :2] = 0.0  # a one-frame break in the left contact at the seam (filled)
    return Motion(skeleton, rot[:T], root[:T], FPS), contacts, (root[T], rot[T, 0])


def standing_loop(skeleton, periods):
    """An exactly periodic in-place loop (2 s a period), feet planted throughout, that sways, drifts
    0.09 m/s forward and turns 3 degrees a second (so its root goes round a wide circle)."""
    frames = int(periods * 60) + 1
    m = standing(skeleton, frames=frames, wobble=0.1)
    t = np.arange(frames) / FPS
    yaw = np.radians(3.0) * t
    rot = m.rotations.copy()
    rot[:, 0] = rotation_y(yaw)
    step = np.stack([0.03 * np.pi * np.cos(np.pi * t), 0 * t, np.full(frames, 0.09)], 1) / FPS  # heading frame
    root = m.root_positions.copy()
    root[1:, [0, 2]] = np.cumsum(np.einsum("tij,tj->ti", rotation_y(yaw), step)[:-1], axis=0)[:, [0, 2]]
    T = frames - 1
    return Motion(skeleton, rot[:T], root[:T], FPS), np.ones((T, 4)), (root[T], rot[T, 0])


@pytest.mark.parametrize("make, config", [(walking_loop, CleanupConfig()), (standing_loop, CleanupConfig()),
                                          (standing_loop, CleanupConfig(remove_drift=False))])
def test_a_looped_motion_stays_an_exact_loop(rig, make, config):
    one, c1, next1 = make(rig, 1)
    two, c2, next2 = make(rig, 2)
    T = one.num_frames
    np.testing.assert_allclose(two.rotations[T:, 1:], one.rotations[:, 1:], atol=1e-12)  # the input is a loop
    a = clean_up(one, c1, config, loop=True, next_root=next1)
    b = clean_up(two, c2, config, loop=True, next_root=next2)
    assert not np.allclose(a.rotations, one.rotations)  # something was cleaned
    # Cleaning two periods gives the cleaned period twice: the frame after the last is the first.
    fa, fb = encode(a), encode(b)
    np.testing.assert_allclose(fb[: T - 1], fa[: T - 1], atol=1e-5)
    np.testing.assert_allclose(fb[T: 2 * T - 1], fa[: T - 1], atol=1e-5)
    np.testing.assert_allclose(b.rotations[T:, 1:], a.rotations[:, 1:], atol=1e-5)
    np.testing.assert_allclose(b.root_positions[T:, 1], a.root_positions[:, 1], atol=1e-5)
    # Planted feet hold still across the seam too (where the loop keeps travelling while they are
    # planted throughout, they go with it, evenly), on the contacts as trimmed.
    from core.cleanup import clean_flags

    trim, gap = round(config.trim_seconds * FPS), round(config.max_gap_seconds * FPS)
    planted = np.stack([clean_flags(c2[:, c] > 0.5, 1, gap, True, trim) for c in range(c2.shape[1])], 1)
    speed = planted_speed(b, planted.astype(float))
    assert speed.max() < (0.02 if config.remove_drift else 0.1)


def test_a_loop_without_its_next_root_is_still_cleaned_as_a_loop(rig):
    one, c1, _ = walking_loop(rig, 1)
    out = clean_up(one, c1, loop=True)
    assert np.isfinite(out.rotations).all() and out.num_frames == one.num_frames


# --- contacts -------------------------------------------------------------------------------------

def test_detected_contacts_agree_with_the_datasets_labels(tiny_dataset):
    agree = []
    for clip in tiny_dataset.clips():
        labels = clip.features[:, tiny_dataset.layout.slices["contacts"]] > 0.5
        found = detect_contacts(tiny_dataset.motion(clip)) > 0.5
        agree.append((found == labels).mean(axis=0))
    agree = np.array(agree)  # (clips, C)
    # Measured on the 48 synthetic clips: 0.99 on average, 0.93 at worst (a toe that the dataset's
    # per-joint floor calls planted a frame sooner); 1.000 on all 247 test clips of the corpus.
    assert agree.mean() > 0.97 and agree.min() > 0.9


def test_the_floor_is_one_for_the_whole_clip_not_each_joints_own(rig):
    m = standing(rig, frames=60)
    p = m.positions()
    cj = contact_joints(rig)
    assert detect_contacts(m).min() == 1.0  # standing still: planted throughout
    lifted = p.copy()
    lifted[:, cj[2:], 1] += 0.10  # the right foot held 10 cm up all clip long
    assert foot_contacts(lifted, FPS, cj)[:, 2:].min() == 1.0  # its own lowest point calls it planted
    from core.cleanup import _detect

    found = _detect(lifted[:, list(cj)], FPS, rig, CleanupConfig(), None)
    assert found[:, :2].min() == 1.0 and found[:, 2:].max() == 0.0


def test_bad_contacts_and_settings_are_refused(rig):
    m = standing(rig, frames=10)
    with pytest.raises(MotionError, match="contacts have shape"):
        clean_up(m, np.ones((10, 3)))
    with pytest.raises(MotionError, match="NaN"):
        clean_up(m, np.full((10, 4), np.nan))
    with pytest.raises(ConfigError, match="blend_seconds"):
        CleanupConfig(blend_seconds=-1)
    with pytest.raises(ConfigError, match="standing_low"):
        CleanupConfig(standing_low=0.9, standing_high=0.5)


def test_contact_runs_are_trimmed_at_both_ends_but_not_at_the_clips_ends():
    from core.cleanup import clean_flags

    m = np.zeros(20, bool)
    m[0:5] = m[8:15] = m[17:20] = True
    got = clean_flags(m, 1, 0, trim=1)
    want = np.zeros(20, bool)
    want[0:4] = want[9:14] = want[18:20] = True  # the first and last runs go on past the clip
    np.testing.assert_array_equal(got, want)
    looped = clean_flags(m, 1, 0, circular=True, trim=1)  # on a circle 17-19 and 0-4 are one run
    want = np.zeros(20, bool)
    want[0:4] = want[9:14] = want[18:20] = True
    np.testing.assert_array_equal(looped, want)
    assert clean_flags(np.ones(20, bool), 1, 0, circular=True, trim=2).all()  # standing all loop long
    short = np.zeros(20, bool)
    short[5:7] = True
    assert not clean_flags(short, 1, 0, trim=1).any()
