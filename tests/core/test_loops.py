"""core.loops: a loop baked so the frame after the last is exactly the first, with its root in
place, carried on straight, or carried on turning."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import MotionError
from core.loops import GroundTurn, closed, loop_root
from core.motion import Motion
from core.rotations import axis_angle_to_matrix, rotation_y
from synth import bandai_skeleton

N = 24


def periodic_in_place(seed=0):
    """``N`` frames of an exactly periodic pose sequence standing at the origin (the 'true' loop)."""
    sk = bandai_skeleton()
    phase = 2 * np.pi * np.arange(N) / N
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(sk.num_joints, 3)) * 0.3
    rot = axis_angle_to_matrix(np.sin(phase)[:, None, None] * axes[None])
    root = np.stack([0.02 * np.sin(phase), 0.9 + 0.01 * np.cos(2 * phase), 0.03 * np.cos(phase)], -1)
    return Motion(sk, rot, root, 30.0)


def travelling(base, theta=0.3, b=(0.4, 0.0, 1.5)):
    """``base`` carried on by the k/N-th power of the ground motion (theta, b): a loop that travels
    and turns one M per cycle, and its next root (M applied to the first frame)."""
    turn = GroundTurn(theta, np.asarray(b, np.float64))
    k = np.arange(N) / N
    rot = base.rotations.copy()
    rot[:, 0] = turn.spin(k) @ rot[:, 0]
    m = Motion(base.skeleton, rot, turn.apply(base.root_positions, k), base.fps)
    next_root = (turn.apply(base.root_positions[:1])[0], turn.rotation @ base.rotations[0, 0])
    return m, next_root, turn


def test_in_place_takes_the_travel_and_turn_out_exactly():
    base = periodic_in_place()
    loop, next_root, _ = travelling(base)
    frames, offset = loop_root(loop, next_root, "in_place")
    np.testing.assert_allclose(frames.root_positions, base.root_positions, atol=1e-9)
    np.testing.assert_allclose(frames.rotations, base.rotations, atol=1e-9)
    assert np.all(offset == 0)
    c = closed(frames, offset)
    assert c.num_frames == N + 1
    np.testing.assert_allclose(c.positions()[-1], c.positions()[0], atol=1e-12)


def test_offset_goes_straight_on_by_the_cycle_chord():
    base = periodic_in_place(1)
    loop, next_root, turn = travelling(base)
    frames, d = loop_root(loop, next_root, "offset")
    np.testing.assert_allclose(d, [next_root[0][0] - loop.root_positions[0, 0], 0.0,
                                   next_root[0][2] - loop.root_positions[0, 2]])
    # No turn left: the heading is the in-place loop's, and each cycle is the last shifted by d.
    np.testing.assert_allclose(frames.heading(), base.heading(), atol=1e-9)
    c = closed(frames, d)
    np.testing.assert_allclose(c.positions()[-1], c.positions()[0] + d, atol=1e-9)
    # The step into the closing frame is a step like the others (the seam is smooth).
    steps = np.linalg.norm(np.diff(c.root_positions, axis=0), axis=-1)
    assert steps[-1] < 1.5 * np.median(steps[:-1])


def test_offset_turn_writes_the_cycles_out_turning():
    base = periodic_in_place(2)
    loop, next_root, turn = travelling(base, theta=0.5)
    frames, offset = loop_root(loop, next_root, "offset_turn", cycles=3)
    assert offset is None and frames.num_frames == 3 * N
    for c in range(3):  # cycle c is the first moved by M^c
        np.testing.assert_allclose(frames.root_positions[c * N:(c + 1) * N],
                                   turn.apply(loop.root_positions, float(c)), atol=1e-9)
        np.testing.assert_allclose(frames.rotations[c * N:(c + 1) * N, 0],
                                   rotation_y(np.array(c * 0.5)) @ loop.rotations[:, 0], atol=1e-9)
    # Continuous across each join: cycle c's first frame is where the one before was heading.
    np.testing.assert_allclose(frames.root_positions[N], next_root[0], atol=1e-9)


def test_a_loop_without_a_next_root_is_continued_from_its_steps():
    base = periodic_in_place(3)
    loop, next_root, _ = travelling(base, theta=0.1)
    given, _ = loop_root(loop, next_root, "in_place")
    estimated, _ = loop_root(loop, None, "in_place")
    assert np.abs(estimated.root_positions - given.root_positions).max() < 0.05


def test_bad_modes_and_cycles_are_refused():
    loop = periodic_in_place()
    with pytest.raises(MotionError, match="in_place"):
        loop_root(loop, None, "sideways")
    for cycles in (0, 2.5, True, 20_000):
        with pytest.raises(MotionError, match="cycles"):
            loop_root(loop, None, "offset_turn", cycles=cycles)
