"""Rotations, skeleton, forward kinematics and the T-pose rig."""

import numpy as np
import pytest
import torch

import synth
from core.errors import MotionError, SkeletonError
from core.rotations import (euler_to_matrix, matrix_to_6d, matrix_to_euler, matrix_to_quat,
                            quat_to_matrix, sixd_to_matrix)
from core.skeleton import (MIRROR, Skeleton, forward_kinematics, joint_side, mirror_rotations,
                           swap_side, to_tpose_rig, tpose_alignment)


def random_rotations(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return quat_to_matrix(q)


def test_quaternion_order_is_wxyz():
    # 90 degrees about +Z, (w, x, y, z) = (cos 45, 0, 0, sin 45): x axis goes to y.
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    R = quat_to_matrix(q)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(matrix_to_quat(R), q, atol=1e-12)


def test_round_trips_numpy_and_torch():
    R = random_rotations(64)
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-10)
    np.testing.assert_allclose(sixd_to_matrix(matrix_to_6d(R)), R, atol=1e-10)
    Rt = torch.from_numpy(R).float()
    assert torch.allclose(sixd_to_matrix(matrix_to_6d(Rt)), Rt, atol=1e-5)
    for order in ("ZXY", "ZYX", "XYZ", "YXZ"):
        np.testing.assert_allclose(euler_to_matrix(matrix_to_euler(R, order), order), R, atol=1e-9)


def test_euler_is_intrinsic_channel_order():
    # BVH "Zrotation Xrotation Yrotation" = Rz @ Rx @ Ry.
    a = np.array([30.0, -50.0, 70.0])
    Rz = euler_to_matrix(np.array([a[0], 0, 0]), "ZXY")
    Rx = euler_to_matrix(np.array([0, a[1], 0]), "ZXY")
    Ry = euler_to_matrix(np.array([0, 0, a[2]]), "ZXY")
    assert np.allclose(Rz @ [0, 0, 1], [0, 0, 1]) and np.allclose(Rx @ [1, 0, 0], [1, 0, 0])
    np.testing.assert_allclose(euler_to_matrix(a, "ZXY"), Rz @ Rx @ Ry, atol=1e-12)


def test_unknown_rotation_order():
    with pytest.raises(MotionError, match="unknown rotation order"):
        euler_to_matrix(np.zeros(3), "XXY")


def test_fk_rest_pose_is_summed_offsets():
    sk = Skeleton(("a", "b", "c"), (-1, 0, 1), np.array([[0, 1, 0], [0, 2, 0], [1, 0, 0]]))
    P, _ = forward_kinematics(sk, np.broadcast_to(np.eye(3), (3, 3, 3)), np.array([0, 1, 0]))
    np.testing.assert_allclose(P, [[0, 1, 0], [0, 3, 0], [1, 3, 0]])


def test_fk_ninety_degree_turn_numpy_and_torch():
    sk = Skeleton(("a", "b"), (-1, 0), np.array([[0, 0, 0], [1, 0, 0]]))
    rz90 = euler_to_matrix(np.array([[90.0, 0, 0], [0, 0, 0]]), "ZXY")  # (J, 3, 3)
    P, G = forward_kinematics(sk, rz90[None], np.zeros((1, 3)))
    np.testing.assert_allclose(P[0, 1], [0, 1, 0], atol=1e-12)
    Pt, _ = forward_kinematics(sk, torch.from_numpy(rz90[None]), torch.zeros(1, 3, dtype=torch.float64))
    np.testing.assert_allclose(Pt.numpy(), P, atol=1e-12)


def test_skeleton_validation():
    with pytest.raises(SkeletonError, match="unique"):
        Skeleton(("a", "a"), (-1, 0), np.zeros((2, 3)))
    with pytest.raises(SkeletonError, match="parents"):
        Skeleton(("a", "b"), (-1, 1), np.zeros((2, 3)))


@pytest.mark.parametrize("name,side,partner", [
    ("Hand_L", 1, "Hand_R"), ("UpperLeg_R", -1, "UpperLeg_L"), ("LeftForeArm", 1, "RightForeArm"),
    ("LHipJoint", 1, "RHipJoint"), ("RThumb", -1, "LThumb"), ("Spine", 0, "Spine"),
    ("LowerBack", 0, "LowerBack"), ("Head", 0, "Head"),
])
def test_sides(name, side, partner):
    assert joint_side(name) == side
    assert swap_side(name) == partner


def test_tpose_rig_of_bandai_hierarchy():
    sk = synth.bandai_skeleton()
    rig, _ = to_tpose_rig(sk)
    rest = rig.rest_positions()
    idx = {n: i for i, n in enumerate(rig.names)}
    # Arms along +/-X, legs straight down, head above the hips, feet forward.
    for side, s in (("L", 1), ("R", -1)):
        arm = rest[idx[f"Hand_{side}"]] - rest[idx[f"UpperArm_{side}"]]
        assert s * arm[0] > 0.95 * np.linalg.norm(arm)
        leg = rest[idx[f"Foot_{side}"]] - rest[idx[f"UpperLeg_{side}"]]
        assert -leg[1] > 0.99 * np.linalg.norm(leg)
        assert rest[idx[f"Toes_{side}"]][2] > rest[idx[f"Foot_{side}"]][2]
    assert rest[idx["Head"]][1] > rest[idx["Hips"]][1]
    # Symmetric about the YZ plane, rooted at the hierarchy's root.
    np.testing.assert_allclose(rest[rig.mirror_map()] @ MIRROR - rest[0] @ MIRROR,
                               rest - rest[0], atol=1e-9)


def test_tpose_rig_keeps_positions():
    bvh = synth.bandai_like_bvh(frames=10)
    sk, R, root = bvh.to_arrays()
    P, _ = forward_kinematics(sk, R, root)
    rig, R2 = to_tpose_rig(sk, R, symmetrize=False)
    P2, _ = forward_kinematics(rig, R2, root)
    np.testing.assert_allclose(P2, P, atol=1e-9)
    B = tpose_alignment(sk)
    np.testing.assert_allclose(B @ np.swapaxes(B, -1, -2), np.broadcast_to(np.eye(3), B.shape), atol=1e-12)


def test_mirror_rotations_mirror_positions():
    rig, _ = to_tpose_rig(synth.bandai_skeleton().scaled(0.01))
    R = random_rotations(rig.num_joints, seed=3)[None]  # (1, J, 3, 3)
    root = np.array([[0.3, 0.9, -0.2]])
    P, _ = forward_kinematics(rig, R, root)
    Pm, _ = forward_kinematics(rig, mirror_rotations(rig, R), root @ MIRROR)
    np.testing.assert_allclose(Pm, (P @ MIRROR)[:, rig.mirror_map()], atol=1e-9)


def test_twist_corrections_remove_a_constant_bone_twist_and_keep_positions():
    from core.skeleton import _axis_rotation, apply_twist, forward_kinematics, twist_angle, twist_axes, \
        twist_corrections

    rig, _ = to_tpose_rig(synth.bandai_skeleton())
    axes = twist_axes(rig)
    rng = np.random.default_rng(0)
    T, J = 30, rig.num_joints
    from scipy.spatial.transform import Rotation
    rot = Rotation.from_rotvec(0.2 * rng.standard_normal((T * J, 3))).as_matrix().reshape(T, J, 3, 3)
    j = rig.index("Spine")
    assert j in axes
    c = rig.children(j)[0]
    # Turn j's rest frame by 70 degrees about its bone, and let its child undo it: same positions.
    Tw = _axis_rotation(axes[j], np.deg2rad(70.0))
    twisted = rot.copy()
    twisted[:, j] = rot[:, j] @ Tw
    twisted[:, c] = Tw.T @ rot[:, c]
    p0, _ = forward_kinematics(rig, rot, np.zeros((T, 3)))
    p1, _ = forward_kinematics(rig, twisted, np.zeros((T, 3)))
    np.testing.assert_allclose(p1, p0, atol=1e-9)
    theta = twist_corrections(rig, [twisted])
    fixed = apply_twist(rig, twisted, theta)
    np.testing.assert_allclose(forward_kinematics(rig, fixed, np.zeros((T, 3)))[0], p0, atol=1e-9)
    assert abs(np.degrees(np.median(twist_angle(fixed[:, j], axes[j])))) < 3.0
    assert abs(np.degrees(np.median(twist_angle(twisted[:, j], axes[j]))) - 70.0) < 5.0


def test_rotation_between_takes_a_onto_b_one_pair_or_a_batch():
    from core.rotations import rotation_between

    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    a[0], b[0] = [0.0, 1.0, 0.0], [0.0, -2.0, 0.0]  # opposite
    a[1], b[1] = [1.0, 0.0, 0.0], [3.0, 0.0, 0.0]  # the same direction
    R = rotation_between(a, b)
    assert R.shape == (50, 3, 3)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)  # noqa: E731
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, unit(a)), unit(b), atol=1e-12)
    np.testing.assert_allclose(R[1], np.eye(3), atol=1e-15)
    for i in (0, 7):  # a single pair gives the batch's matrix
        np.testing.assert_allclose(rotation_between(a[i], b[i]), R[i], atol=1e-15)
