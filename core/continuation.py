"""Continuing a motion: the new one where the old one stands, faded in from its last pose.

The decoder integrates the root from velocities, so a generated motion starts at the origin
facing +Z.  ``place`` moves it rigidly on the ground (a turn about +Y, then a shift in XZ) to
where the start pose stands, and ``blend_in`` cross-fades its first frames from the start
pose's last frame (slerp of every local rotation, the root height linearly; the root's ground
track stays the placed motion's, so a walk is not held back).

Used where a motion continues a character's own (the add-on's Start From Current Pose and
Continue Action).
"""

from __future__ import annotations

import numpy as np
import torch

from core.motion import Motion
from core.rotations import matrix_to_quat, quat_slerp, quat_to_matrix, rotation_y


def place(motion: Motion, start: Motion, one_step: bool = False) -> Motion:
    """``motion`` turned and moved on the ground so its first frame stands where ``start``'s last
    frame does, facing its way (``one_step``: one more step of ``start`` on, for a motion that
    begins on the frame after it).  Root height is left as it is."""
    R = rotation_y(np.array(start.heading()[-1] - motion.heading()[0]))   # (3, 3)
    ground = np.array([1.0, 0.0, 1.0])
    there = start.root_positions[-1]
    if one_step and start.num_frames > 1:
        there = there + (start.root_positions[-1] - start.root_positions[-2])
    root = (motion.root_positions - motion.root_positions[0] * ground) @ R.T + there * ground   # (T, 3)
    rotations = motion.rotations.copy()
    rotations[:, 0] = R @ rotations[:, 0]
    return Motion(motion.skeleton, rotations, root, motion.fps)


def blend_in(motion: Motion, start: Motion, frames: int) -> Motion:
    """``motion`` whose first ``frames`` frames fade in from ``start``'s last pose (smoothstep
    weights ``w_k = s((k + 1) / (frames + 1))``, so frame 0 is nearly the start pose)."""
    n = min(int(frames), motion.num_frames)
    if n <= 0:
        return motion
    x = (np.arange(n) + 1.0) / (n + 1.0)
    w = x * x * (3.0 - 2.0 * x)                                                  # (n,)
    q0 = np.broadcast_to(matrix_to_quat(start.rotations[-1]), (n, motion.skeleton.num_joints, 4))
    q1 = matrix_to_quat(motion.rotations[:n])                                    # (n, J, 4)
    wt = torch.from_numpy(np.broadcast_to(w[:, None], q1.shape[:2]).copy())
    q = quat_slerp(torch.from_numpy(q0.copy()), torch.from_numpy(q1), wt).numpy()
    rotations = motion.rotations.copy()
    rotations[:n] = quat_to_matrix(q)
    root = motion.root_positions.copy()
    root[:n, 1] = (1 - w) * start.root_positions[-1, 1] + w * root[:n, 1]
    return Motion(motion.skeleton, rotations, root, motion.fps)
