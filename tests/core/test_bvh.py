"""BVH reading and writing, on fixtures made by tests/synth.py."""

import numpy as np
import pytest

import synth
from core.bvh import format_bvh, parse_bvh, read_bvh, write_bvh
from core.errors import BVHError
from core.motion import Motion
from core.skeleton import forward_kinematics


def test_bandai_like_reads_with_static_root_folded():
    bvh = parse_bvh(format_bvh(synth.bandai_like_bvh()), "walk.bvh")
    assert len(bvh.names) == 22 and all(len(c) == 6 for c in bvh.channels)
    assert bvh.has_end_site.sum() == 5
    sk, R, root = bvh.to_arrays()
    assert sk.names[0] == "Hips" and sk.num_joints == 21
    full, R_full, _ = bvh.to_arrays(fold_dummy_root=False)
    assert full.num_joints == 22
    # joint_Root never moves, so the folded root is exactly Hips' own channels.
    hips = bvh.channel_slices()[1][0]
    np.testing.assert_allclose(root, bvh.values[:, hips:hips + 3], atol=1e-9)
    np.testing.assert_allclose(R, R_full[:, 1:], atol=1e-12)
    P, _ = forward_kinematics(sk, R, root)
    assert R.shape == (40, 21, 3, 3) and np.isfinite(P).all()


def test_cmu_like_31_joints_root_positions_only():
    bvh = parse_bvh(format_bvh(synth.cmu_like_bvh()), "cmu.bvh")
    assert len(bvh.names) == 31
    assert len(bvh.channels[0]) == 6 and all(len(c) == 3 for c in bvh.channels[1:])
    assert bvh.channels[1] == ("Zrotation", "Yrotation", "Xrotation")
    assert bvh.frame_time == pytest.approx(1 / 120, rel=1e-8)
    assert np.abs(bvh.end_sites[bvh.has_end_site]).sum() > 0


@pytest.mark.parametrize("make", [synth.bandai_like_bvh, synth.cmu_like_bvh])
def test_write_read_round_trip_is_exact(tmp_path, make):
    original = make()
    path = tmp_path / "clip.bvh"
    write_bvh(original, path)
    back = read_bvh(path)
    assert back.names == original.names and back.channels == original.channels
    np.testing.assert_allclose(back.values, original.values, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(back.offsets, original.offsets, rtol=1e-8, atol=1e-12)
    write_bvh(back, tmp_path / "again.bvh")
    assert (tmp_path / "again.bvh").read_text() == path.read_text()


def test_motion_to_bvh_and_back_keeps_positions(tmp_path):
    motion = Motion.from_bvh(parse_bvh(format_bvh(synth.bandai_like_bvh())))
    for order in ("ZXY", "XYZ"):
        motion.write_bvh(tmp_path / "m.bvh", order=order)
        back = Motion.read(tmp_path / "m.bvh", unit="m")
        np.testing.assert_allclose(back.positions(), motion.positions(), atol=1e-7)


def good_text():
    return format_bvh(synth.cmu_like_bvh(frames=3))


def replace_line(text, startswith, new):
    lines = text.splitlines()
    i = next(k for k, l in enumerate(lines) if l.strip().startswith(startswith))
    lines[i] = new
    return "\n".join(lines) + "\n", i + 1


def test_truncated_file_names_file_and_line():
    text = good_text()
    cut = text[: len(text) - 40]
    with pytest.raises(BVHError, match=r"clip\.bvh, line \d+: frame 2 has \d+ values.*truncated"):
        parse_bvh(cut, "clip.bvh")
    head_only = text.split("MOTION")[0]
    with pytest.raises(BVHError, match="truncated"):
        parse_bvh(head_only[: len(head_only) // 2], "clip.bvh")
    lines = text.splitlines()
    with pytest.raises(BVHError, match="ends after 2 of 3 frames"):
        parse_bvh("\n".join(lines[:-1]), "clip.bvh")


def test_wrong_channel_count():
    text, line = replace_line(good_text(), "CHANNELS 3", "CHANNELS 4 Zrotation Yrotation Xrotation Xposition")
    with pytest.raises(BVHError, match=rf"line {line}: joint .* has 4 channels"):
        parse_bvh(text, "c.bvh")
    text, line = replace_line(good_text(), "CHANNELS 3", "CHANNELS 3 Zrotation Yrotation")
    with pytest.raises(BVHError, match=rf"line {line}: CHANNELS says 3 but names 2"):
        parse_bvh(text, "c.bvh")


def test_unknown_rotation_order():
    text, line = replace_line(good_text(), "CHANNELS 3", "CHANNELS 3 Zrotation Zrotation Xrotation")
    with pytest.raises(BVHError, match=rf"line {line}: unknown rotation order"):
        parse_bvh(text, "c.bvh")
    text, line = replace_line(good_text(), "CHANNELS 3", "CHANNELS 3 Wrotation Yrotation Xrotation")
    with pytest.raises(BVHError, match=rf"line {line}: unknown channel 'Wrotation'"):
        parse_bvh(text, "c.bvh")


def test_nan_values_name_joint_and_line():
    lines = good_text().splitlines()
    vals = lines[-2].split()
    vals[7] = "nan"
    lines[-2] = " ".join(vals)
    with pytest.raises(BVHError, match=rf"line {len(lines) - 1}: frame 1 has a NaN .* joint 'LHipJoint'"):
        parse_bvh("\n".join(lines), "c.bvh")
    text, line = replace_line(good_text(), "OFFSET", "OFFSET 0 nan 0")
    with pytest.raises(BVHError, match=rf"line {line}: OFFSET contains NaN"):
        parse_bvh(text, "c.bvh")


def test_not_a_bvh_and_missing_file(tmp_path):
    with pytest.raises(BVHError, match="expected HIERARCHY"):
        parse_bvh("hello\n", "x.bvh")
    with pytest.raises(BVHError, match="cannot read"):
        read_bvh(tmp_path / "missing.bvh")
    with pytest.raises(BVHError, match="file ends"):
        parse_bvh("", "empty.bvh")


def test_write_refuses_nan_and_leaves_nothing(tmp_path):
    bvh = synth.cmu_like_bvh(frames=2)
    bvh.values[0, 0] = np.nan
    with pytest.raises(BVHError, match="NaN"):
        write_bvh(bvh, tmp_path / "x.bvh")
    assert list(tmp_path.iterdir()) == []
