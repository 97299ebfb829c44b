"""Which way a BVH stands: up axis, facing axis and unit from its rest pose (core.bvh.detect_orientation),
and reading a file of any axes into our Y-up, +Z-facing world (Motion.from_bvh(up=, facing=))."""

import itertools

import numpy as np
import pytest

import synth
from core.bvh import AXES, BVH, Orientation, axes_matrix, axis_vector, detect_orientation, format_bvh, guess_unit, parse_bvh
from core.errors import BVHError, MotionError
from core.motion import Motion
from core.skeleton import Skeleton

#: Every (up, facing) pair of perpendicular axes: 24 ways a file can stand.
FRAMES = [(u, f) for u, f in itertools.product(AXES, AXES) if u[-1] != f[-1]]


def turned(bvh: BVH, up: str, facing: str) -> BVH:
    """``bvh`` (Y up, facing +Z) written as a file whose figure stands along ``up`` and faces ``facing``.

    Built without axes_matrix: M's columns are where our X, Y and Z go (X = Y x Z), and every joint moves
    by M (offsets, root and End Sites by M, local rotations as M R M^T).
    """
    u, f = axis_vector(up), axis_vector(facing)
    M = np.stack([np.cross(u, f), u, f], axis=1)  # (3, 3), M @ e_y = u, M @ e_z = f
    sk, R, root = bvh.to_arrays()
    moved = Skeleton(sk.names, sk.parents, sk.offsets @ M.T, sk.end_sites @ M.T)
    out = BVH.from_motion(moved, M @ R @ M.T, root @ M.T, bvh.frame_time)
    return parse_bvh(format_bvh(out), f"{up}_{facing}.bvh")


@pytest.mark.parametrize("up,facing", FRAMES)
def test_a_turned_bandai_file_is_detected_and_reads_upright(up, facing):
    original = synth.bandai_like_bvh(frames=6)
    bvh = turned(original, up, facing)
    assert detect_orientation(bvh) == Orientation(up, facing, "cm")
    motion = Motion.from_bvh(bvh, up=up, facing=facing)
    upright = Motion.from_bvh(original)
    np.testing.assert_allclose(motion.positions(), upright.positions(), atol=1e-6)
    # Known answer: hips 0.9 to 1 m above the floor in our world, whatever axes the file had.
    assert 0.8 < motion.root_positions[0, 1] < 1.1


@pytest.mark.parametrize("make", [synth.cmu_like_bvh, synth.mixamo_rig_bvh])
def test_other_rigs_are_detected(make):
    bvh = parse_bvh(format_bvh(make()), "rig.bvh")
    got = detect_orientation(bvh)
    assert (got.up, got.facing) == ("Y", "Z")
    turned_bvh = turned(bvh, "Z", "-Y")                       # as Blender's exporter writes a Blender rig
    assert (detect_orientation(turned_bvh).up, detect_orientation(turned_bvh).facing) == ("Z", "-Y")


def test_structure_alone_says_up_and_facing_when_names_say_nothing():
    bvh = synth.bandai_like_bvh(frames=2)
    anonymous = BVH(tuple(f"j{i}" for i in range(len(bvh.names))), bvh.parents, bvh.offsets, bvh.channels,
                    bvh.end_sites, bvh.has_end_site, bvh.frame_time, bvh.values)
    for up, facing in [("Y", "Z"), ("Z", "-Y"), ("-X", "Y")]:
        got = detect_orientation(turned(anonymous, up, facing))
        assert (got.up, got.facing) == (up, facing)


def test_a_given_up_axis_is_kept_and_only_facing_detected():
    bvh = turned(synth.bandai_like_bvh(frames=2), "Z", "X")
    assert detect_orientation(bvh, up="Z").facing == "X"
    assert detect_orientation(bvh, up="Z").up == "Z"


def test_a_rest_pose_that_says_nothing_gives_none():
    # A straight chain with no head, feet or branches: no up, no facing.
    chain = Skeleton(("a", "b", "c"), (-1, 0, 1), np.array([[0.0, 0, 0], [0.3, 0.3, 0], [0.3, 0.3, 0.3]]))
    bvh = BVH.from_motion(chain, np.broadcast_to(np.eye(3), (1, 3, 3, 3)), np.zeros((1, 3)), 1 / 30)
    got = detect_orientation(bvh)
    assert (got.up, got.facing, got.unit) == (None, None, "m")


def test_our_metre_and_centimetre_files_both_read_right(tmp_path):
    motion = Motion.from_bvh(synth.bandai_like_bvh(frames=8))
    for unit, want in [("m", "m"), ("cm", "cm"), ("mm", "mm")]:
        motion.write_bvh(tmp_path / f"{unit}.bvh", unit=unit)
        got = detect_orientation(parse_bvh((tmp_path / f"{unit}.bvh").read_text()))
        assert (got.up, got.facing, got.unit) == ("Y", "Z", want)
        np.testing.assert_allclose(Motion.read(tmp_path / f"{unit}.bvh").positions(), motion.positions(), atol=1e-6)


def test_guess_unit_and_its_gap():
    sk = synth.bandai_skeleton()                                # cm, about 170 tall
    assert guess_unit(sk) == "cm" and guess_unit(sk.scaled(0.01)) == "m" and guess_unit(sk.scaled(10)) == "mm"
    assert guess_unit(sk.scaled(0.1)) is None                   # 17 units: no human in any unit
    with pytest.raises(MotionError, match="cannot tell the length unit"):
        Motion.from_bvh(BVH.from_motion(sk.scaled(0.1), np.broadcast_to(np.eye(3), (1, sk.num_joints, 3, 3)),
                                        np.zeros((1, 3)), 1 / 30))


def test_axes_matrix_is_a_rotation_and_refuses_parallel_axes():
    for up, facing in FRAMES:
        C = axes_matrix(up, facing)
        np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(C) == pytest.approx(1.0)
        np.testing.assert_allclose(C @ axis_vector(up), [0, 1, 0])
        np.testing.assert_allclose(C @ axis_vector(facing), [0, 0, 1])
    with pytest.raises(BVHError, match=r"the up axis \(Z\) and the forward axis \(-Z\) must be different axes"):
        axes_matrix("Z", "-Z")
    with pytest.raises(BVHError, match="unknown axis 'W'"):
        axis_vector("W")
