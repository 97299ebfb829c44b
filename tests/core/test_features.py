"""The motion representation: invertibility, mirroring, resampling, segments."""

import numpy as np
import pytest

import synth
from core.bvh import format_bvh, parse_bvh
from core.errors import MotionError
from core.features import Normalizer, decode, encode, layout_for, mirror_features
from core.motion import Motion
from core.segments import SegmentConfig, pose_descriptors, primary_segments


@pytest.fixture(scope="module")
def walk():
    return Motion.from_bvh(parse_bvh(format_bvh(synth.bandai_like_bvh(frames=90, turn_deg=60))))


def test_layout_sizes(walk):
    lay = layout_for(walk.skeleton)
    J = walk.skeleton.num_joints
    assert lay.dim == 4 + 6 * J + 3 * (J - 1) + 3 * J + 4
    names = [walk.skeleton.names[j] for j in lay.contact_joints]
    assert names == ["Foot_L", "Toes_L", "Foot_R", "Toes_R"]


def test_canonical_frame(walk):
    m = walk.canonicalized()
    assert abs(m.heading()[0]) < 1e-9
    np.testing.assert_allclose(m.root_positions[0, [0, 2]], 0, atol=1e-12)
    np.testing.assert_allclose(m.root_positions[:, 1], walk.root_positions[:, 1])


def test_decode_inverts_encode(walk):
    m = walk.resampled(20).canonicalized()
    back = decode(encode(m), m.skeleton, m.fps)
    err_mm = 1000 * np.abs(back.positions() - m.positions()).max()
    assert err_mm < 0.01  # float32 features: micrometres
    # The position block agrees with FK of the decoded rotations.
    f = encode(m)
    s = layout_for(m.skeleton).slices
    P = back.positions()
    rel = f[:, s["positions"]].reshape(len(f), -1, 3)
    np.testing.assert_allclose(np.linalg.norm(rel, axis=-1),
                               np.linalg.norm(P[:, 1:] - P[:, :1], axis=-1), atol=1e-5)


def test_encode_ignores_start_position_and_heading(walk):
    turned = Motion(walk.skeleton, walk.rotations.copy(), walk.root_positions + [3.0, 0, -1.0], walk.fps)
    np.testing.assert_allclose(encode(turned), encode(walk), atol=1e-5)


def test_feature_mirror_equals_motion_mirror(walk):
    f = encode(walk)
    np.testing.assert_allclose(mirror_features(f, walk.skeleton), encode(walk.mirrored()), atol=1e-5)
    np.testing.assert_allclose(mirror_features(mirror_features(f, walk.skeleton), walk.skeleton), f)


def test_contacts_standing_vs_sliding(walk):
    s = layout_for(walk.skeleton).slices["contacts"]
    still = Motion(walk.skeleton, np.repeat(walk.rotations[:1], 10, 0), np.repeat(walk.root_positions[:1], 10, 0), 20)
    assert encode(still)[:, s].min() == 1.0  # both feet planted
    root = walk.root_positions[:1] + np.arange(10)[:, None] * [0.0, 0.0, 0.2]  # 4 m/s glide
    glide = Motion(walk.skeleton, np.repeat(walk.rotations[:1], 10, 0), root, 20)
    assert encode(glide)[:, s].max() == 0.0


def test_resampling_counts_and_endpoints(walk):
    m20 = walk.resampled(20)
    assert m20.num_frames == int((walk.num_frames - 1) / 30 * 20) + 1
    np.testing.assert_allclose(m20.rotations[0], walk.rotations[0], atol=1e-9)
    m60 = walk.resampled(60)
    np.testing.assert_allclose(m60.rotations[::2][: walk.num_frames], walk.rotations[: m60.num_frames // 2 + 1],
                               atol=1e-9)
    with pytest.raises(MotionError):
        walk.resampled(0)


def test_one_frame_motion_encodes(walk):
    one = walk.slice(0, 1)
    f = encode(one)
    assert f.shape[0] == 1
    np.testing.assert_allclose(decode(f, one.skeleton, one.fps).positions(),
                               one.canonicalized().positions(), atol=1e-5)


def test_decode_rejects_bad_shape_and_nan(walk):
    f = encode(walk)
    with pytest.raises(MotionError, match="needs"):
        decode(f[:, :-1], walk.skeleton, walk.fps)
    f[3, 10] = np.nan
    with pytest.raises(MotionError, match="NaN"):
        decode(f, walk.skeleton, walk.fps)


def test_normalizer_round_trip(walk):
    f = encode(walk)
    norm = Normalizer.fit([f, mirror_features(f, walk.skeleton)])
    np.testing.assert_allclose(norm.denormalize(norm.normalize(f)), f, atol=1e-4)
    assert (norm.std >= 1e-3).all()
    again = Normalizer.from_dict(norm.to_dict())
    np.testing.assert_array_equal(again.mean, norm.mean)


def test_primary_segment_of_a_periodic_signal():
    # A 1 s cycle in the middle of a 6 s clip, with a still lead-in and lead-out.
    fps = 20
    t = np.arange(6 * fps) / fps
    active = (t > 1.0) & (t < 5.0)
    d = np.stack([np.sin(2 * np.pi * t) * active, np.cos(2 * np.pi * t) * active, 0.2 * ~active], 1)
    segs = primary_segments(d, fps, SegmentConfig(top_w=3))
    assert len(segs) == 3
    ts, te, _ = segs[0]
    length = (te - ts) / fps
    assert abs(length - round(length)) < 0.11 and length >= 2  # whole cycles, long
    assert 1.0 <= ts / fps and te / fps <= 5.0  # inside the active part
    # Kept pairs differ from one another.
    assert len({(a, b) for a, b, _ in segs}) == 3


def test_short_clip_gives_whole_clip():
    assert primary_segments(np.zeros((5, 3)), 20.0) == [(0, 4, 0.0)]


def test_pose_descriptors_shape(walk):
    f = encode(walk)
    d = pose_descriptors(f, layout_for(walk.skeleton), walk.fps)
    J = walk.skeleton.num_joints
    assert d.shape == (walk.num_frames, 3 * (J - 1) + 3 * J + 1)
