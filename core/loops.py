"""A loop's rigid motion, and baking a loop so the frame after the last is exactly the first.

A looping clip of ``N`` frames is one period of its poses, but its root goes on: the frame after
the last is the first moved by a rigid motion of the ground, ``M: x -> R_y(theta) x + b`` (a walk
loop travels and turns a little each cycle; :class:`GroundTurn`, with its fractional powers).
For a key range that Blender's Cycles modifier repeats without a skipped or doubled frame, the
bake keys ``N + 1`` frames, the last a closing copy of the first (:func:`closed`); what the root
does from cycle to cycle is the bake's choice (:data:`LOOP_ROOTS`):

* ``"in_place"``: travel and turn removed, frame ``k`` moved by ``M^(-k/N)``: the clip is exactly
  periodic (for game engines, which add root motion themselves);
* ``"offset"``: the turn removed, the travel kept straight, frame ``k`` moved by
  ``Trans(k/N d) M^(-k/N)`` with ``d`` the cycle's chord: each cycle is the last one shifted by
  ``d``, which Blender's Cycles "repeat with offset" on the root's location reproduces exactly;
* ``"offset_turn"``: travel and turn kept, the cycles written out one after another (frame
  ``cN + k`` is frame ``k`` moved by ``M^c``): a curve's Cycles offset cannot turn.
"""

from __future__ import annotations

import numpy as np

from core.errors import MotionError
from core.motion import Motion
from core.rotations import heading_of, rotation_y, wrap_angle

#: How a loop's root goes on from cycle to cycle (module docstring).
LOOP_ROOTS = ("in_place", "offset", "offset_turn")


class GroundTurn:
    """A rigid motion of the ground plane: ``x -> R_y(theta) x + b`` (``b`` horizontal), and its powers.

    XZ is written as the complex number ``w = z + i x``, so ``R_y(theta)`` is ``w -> e^{i theta} w``
    and the motion's ``alpha``-th power is ``w -> e^{i alpha theta} w + b (1 - e^{i alpha theta}) /
    (1 - e^{i theta})`` (the fraction in a form that holds at ``theta = 0``).
    """

    def __init__(self, theta: float, b: np.ndarray):
        self.theta = float(theta)
        self.beta = complex(b[2], b[0])
        self.rotation = rotation_y(np.array(self.theta))

    def apply(self, x: np.ndarray, alpha=1.0) -> np.ndarray:
        """``x (N, 3)`` moved by the ``alpha (N,)``-th power (1: the motion itself, -1: its inverse)."""
        alpha = np.broadcast_to(np.asarray(alpha, np.float64), x.shape[:-1])
        th = self.theta
        spin = np.exp(1j * alpha * th)
        frac = np.exp(1j * (alpha - 1) * th / 2) * alpha * np.sinc(alpha * th / (2 * np.pi)) / np.sinc(th / (2 * np.pi))
        w = (x[..., 2] + 1j * x[..., 0]) * spin + self.beta * frac
        return np.stack([w.imag, x[..., 1], w.real], -1)

    def spin(self, alpha) -> np.ndarray:
        """``(N, 3, 3)`` the rotation part of the ``alpha``-th power."""
        return rotation_y(np.asarray(alpha, np.float64) * self.theta)



def seam_root(motion: Motion, next_root) -> tuple[np.ndarray, np.ndarray]:
    """``(position (3,), rotation (3, 3))`` of the root in the frame after the last of a loop: given,
    or continued from the steps on either side of the seam (their mean, in the heading frame)."""
    if next_root is not None:
        pos, rot = next_root
        pos, rot = np.asarray(pos, np.float64), np.asarray(rot, np.float64)
        if pos.shape != (3,) or rot.shape != (3, 3) or not (np.isfinite(pos).all() and np.isfinite(rot).all()):
            raise MotionError("next_root is (position (3,), rotation (3, 3)) of the frame after the last, "
                              f"got shapes {pos.shape} and {rot.shape}")
        return pos, rot
    root, R0 = motion.root_positions, motion.rotations[:, 0]
    T = len(root)
    yaw = heading_of(R0)
    if T < 3:
        return root[0].copy(), R0[0].copy()
    H = rotation_y(yaw)
    v_last = H[-2].T @ (root[-1] - root[-2])
    v_first = H[0].T @ (root[1] - root[0])
    turn = 0.5 * (wrap_angle(yaw[-1] - yaw[-2]) + wrap_angle(yaw[1] - yaw[0]))
    pos = root[-1] + H[-1] @ (0.5 * (v_last + v_first))
    pos[1] = root[0, 1]
    rot = rotation_y(np.array(yaw[-1] + turn - yaw[0])) @ R0[0]
    return pos, rot


def ground_turn(root0: np.ndarray, R0: np.ndarray, next_pos: np.ndarray, next_rot: np.ndarray) -> GroundTurn:
    """The rigid motion taking the first frame's body onto its repetition after the last."""
    theta = heading_of(next_rot[None])[0] - heading_of(R0[None])[0]
    b = next_pos - rotation_y(np.array(theta)) @ root0
    b[1] = 0.0
    return GroundTurn(theta, b)


def _moved(motion: Motion, turn: GroundTurn, alpha: np.ndarray, shift: np.ndarray | None = None) -> Motion:
    """Every frame ``k`` of ``motion`` moved rigidly by the ``alpha[k]``-th power of ``turn`` (then
    shifted by ``shift (T, 3)``): the root's position and rotation, so the whole body."""
    root = turn.apply(motion.root_positions, alpha)
    if shift is not None:
        root = root + shift
    rotations = motion.rotations.copy()
    rotations[:, 0] = turn.spin(alpha) @ rotations[:, 0]
    return Motion(motion.skeleton, rotations, root, motion.fps)


def loop_root(motion: Motion, next_root, mode: str = "in_place", cycles: int = 1) -> tuple[Motion, np.ndarray]:
    """A loop's frames as the bake keys them (module docstring), before the closing frame.

    Args:
        motion: one period, ``N`` frames.
        next_root: ``(position (3,), rotation (3, 3))`` of the root in the frame after the last
            (:attr:`core.synthesis.SynthesisResult.loop_next_root`); None: continued from the
            steps on either side of the seam.
        mode: one of :data:`LOOP_ROOTS`.
        cycles: ``"offset_turn"``: how many cycles to write out.
    Returns:
        ``(frames, offset)``: ``N`` frames (``cycles * N`` for ``"offset_turn"``), and the ground
        offset ``(3,)`` (our axes) of the closing frame from the first: zero in place, the
        chord ``d`` with offset, and for ``"offset_turn"`` None (the frame after the last is the
        first moved by ``M^cycles``: it closes nothing, a written-out path ends).
    """
    if mode not in LOOP_ROOTS:
        raise MotionError(f"a loop's root goes on {' / '.join(LOOP_ROOTS)}, not {mode!r}")
    N = motion.num_frames
    pos, rot = seam_root(motion, next_root)
    turn = ground_turn(motion.root_positions[0], motion.rotations[0, 0], pos, rot)
    k = np.arange(N) / N
    if mode == "in_place":
        return _moved(motion, turn, -k), np.zeros(3)
    if mode == "offset":
        d = pos - motion.root_positions[0]
        d[1] = 0.0
        return _moved(motion, turn, -k, k[:, None] * d), d
    if isinstance(cycles, bool) or not isinstance(cycles, (int, np.integer)) or not 1 <= cycles <= 10_000:
        raise MotionError(f"a written-out loop has 1 to 10000 cycles, got {cycles!r}")
    parts = [_moved(motion, turn, np.full(N, float(c))) for c in range(int(cycles))]
    return Motion(motion.skeleton, np.concatenate([p.rotations for p in parts]),
                  np.concatenate([p.root_positions for p in parts]), motion.fps), None


def closed(motion: Motion, offset: np.ndarray) -> Motion:
    """``motion`` with a closing frame: its first frame again, the root shifted by ``offset (3,)``
    (so Blender's Cycles modifier repeats ``N`` frames: the frame after the last is the first)."""
    rotations = np.concatenate([motion.rotations, motion.rotations[:1]])
    root = np.concatenate([motion.root_positions, motion.root_positions[:1] + np.asarray(offset, np.float64)])
    return Motion(motion.skeleton, rotations, root, motion.fps)
