"""core.continuation: a new motion placed where the old one stands and faded in from its last pose."""

from __future__ import annotations

import numpy as np

from core.continuation import blend_in, place
from core.motion import Motion
from core.rotations import axis_angle_to_matrix, rotation_y
from synth import bandai_skeleton


def walk(skeleton, frames=20, heading=0.0, start=(0.0, 0.9, 0.0), seed=0):
    """A motion walking along its heading (+Z turned by ``heading``), joints gently rotated."""
    rng = np.random.default_rng(seed)
    J = skeleton.num_joints
    rot = axis_angle_to_matrix(rng.normal(scale=0.2, size=(frames, J, 3)))
    rot[:, 0] = rotation_y(np.full(frames, heading)) @ rot[:, 0]
    step = rotation_y(np.array(heading)) @ np.array([0.0, 0.0, 0.04])
    root = np.asarray(start) + np.arange(frames)[:, None] * step
    return Motion(skeleton, rot, root, 30.0)


def test_place_stands_the_new_motion_where_the_old_one_ends_facing_its_way():
    sk = bandai_skeleton()
    old = walk(sk, heading=1.2, start=(3.0, 0.92, -2.0), seed=1)
    new = walk(sk, heading=0.0, start=(0.0, 0.85, 0.0), seed=2)
    placed = place(new, old)
    np.testing.assert_allclose(placed.root_positions[0, [0, 2]], old.root_positions[-1, [0, 2]], atol=1e-9)
    np.testing.assert_allclose(placed.root_positions[:, 1], new.root_positions[:, 1])  # height kept
    np.testing.assert_allclose(placed.heading()[0], old.heading()[-1], atol=1e-6)
    # Rigid on the ground: the path's shape and the poses below the root are the new motion's.
    d_new = np.diff(new.root_positions, axis=0)
    d_placed = np.diff(placed.root_positions, axis=0)
    np.testing.assert_allclose(np.linalg.norm(d_placed, axis=1), np.linalg.norm(d_new, axis=1), atol=1e-9)
    np.testing.assert_allclose(placed.rotations[:, 1:], new.rotations[:, 1:])


def test_place_one_step_on_begins_a_frame_past_the_old_motion():
    sk = bandai_skeleton()
    old = walk(sk, heading=0.5, seed=3)
    placed = place(walk(sk, seed=4), old, one_step=True)
    expected = 2 * old.root_positions[-1] - old.root_positions[-2]
    np.testing.assert_allclose(placed.root_positions[0, [0, 2]], expected[[0, 2]], atol=1e-9)


def test_blend_in_fades_from_the_old_pose_over_the_frames_given():
    sk = bandai_skeleton()
    old, new = walk(sk, seed=5), walk(sk, seed=6)
    n = 8
    out = blend_in(new, old, n)

    def angle(a, b):  # (J,) degrees between rotation matrices
        cos = (np.trace(np.swapaxes(a, -1, -2) @ b, axis1=-2, axis2=-1) - 1) / 2
        return np.degrees(np.arccos(np.clip(cos, -1, 1)))

    to_old = [angle(out.rotations[k], old.rotations[-1]).max() for k in range(n)]
    assert to_old[0] < 0.1 * angle(new.rotations[0], old.rotations[-1]).max()
    assert all(b >= a - 1e-9 for a, b in zip(to_old, to_old[1:]))  # it leaves the old pose steadily
    np.testing.assert_allclose(out.rotations[n:], new.rotations[n:])
    np.testing.assert_allclose(out.root_positions[:, [0, 2]], new.root_positions[:, [0, 2]])
    assert blend_in(new, old, 0) is new
