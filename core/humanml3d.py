"""HumanML3D clips (Guo et al. 2022): SMPL joint positions and free-text captions.  Pure numpy.

**The motion** (``new_joints/<id>.npy``): ``(T, 22, 3)`` float joint positions in metres, Y up, 20 fps,
in SMPL's joint order (:data:`JOINT_NAMES`, :data:`PARENTS`).  There are no rotations in it.

**Positions to a Motion** (:func:`positions_motion`), by inverse kinematics on a skeleton of the
clip's own proportions, every joint's rest frame the world's (as a BVH's, an ASF's, a DeepMimic
character's), so the motion goes to :func:`core.retarget.motion_to_canonical` without rest rotations:

* **Rest pose**: a T-pose facing +Z, Y up, the character's left at +X (:data:`REST_DIRECTIONS`: legs
  and spine straight, feet along :data:`core.skeleton.FOOT_DIRECTION` as a standing foot, arms along
  +-X).  Each bone's length is the clip's median over its frames.
* **A joint with one child** turns by the smallest rotation (the swing) that takes its rest bone
  direction onto the observed one, in its parent's frame.  *Twist about a bone is not observable in
  positions and is zero*: a bone turns with its parent except for that swing, and the leaves (feet,
  head, wrists) keep their parent's frame.
* **The two joints with several children**, the pelvis (hips and spine) and spine3 (neck and
  collars), get a full rotation from two directions: left (left child minus right child) and up
  (towards the spine or the neck), with forward ``left x up``.  Their children's rest offsets are the
  clip's median offsets in that frame, so a pelvis (and a chest) that is rigid, as SMPL's is, is
  reproduced exactly.

So FK of the motion gives the input positions back up to bone-length changes and non-rigid pelvis or
chest (none in an exact FK clip; HumanML3D's bone lengths are fixed).

**The captions** (``texts/<id>.txt``, :func:`parse_texts`): one line per description,
``caption#tokens#start#end`` (tokens ``a/DET man/NOUN ...``, ignored; start and end in seconds;
``0.0#0.0`` is the whole clip, a non-zero range a sub-range; NaN reads as 0, as HumanML3D's own
loader reads it).

Errors are :class:`HumanML3DError` (a :class:`core.errors.MotionError`) naming the file and, for a
captions file, the line.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from core.bvh import read_text
from core.errors import MotionError, MotionFileError
from core.rotations import rotation_between
from core.skeleton import FOOT_DIRECTION, LEFT, UP, Skeleton

#: HumanML3D's frame rate.
FPS = 20.0
#: SMPL's first 22 joints, in HumanML3D's order.
JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)
#: Parent of each joint (HumanML3D's kinematic chains [0,2,5,8,11], [0,1,4,7,10], [0,3,6,9,12,15],
#: [9,14,17,19,21], [9,13,16,18,20]).
PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
#: Joints with several children: joint -> (left child, right child, up child).
BRANCHES = {0: (1, 2, 3), 9: (13, 14, 12)}
#: Rest direction of each bone whose parent has one child (by child joint): a T-pose facing +Z.
#: The children of :data:`BRANCHES` take their offsets from the clip.
REST_DIRECTIONS = {
    4: -UP, 5: -UP, 7: -UP, 8: -UP,  # knees, ankles: straight legs
    10: FOOT_DIRECTION, 11: FOOT_DIRECTION,  # ankle -> ball of the foot, as a standing foot
    6: UP, 9: UP, 15: UP,  # spine2, spine3, head
    16: LEFT, 18: LEFT, 20: LEFT,  # left arm along +X
    17: -LEFT, 19: -LEFT, 21: -LEFT,
}


class HumanML3DError(MotionFileError):
    """A HumanML3D motion or captions file cannot be read (names the file and, for captions, the line)."""


def check_positions(positions, path: str = "<array>") -> np.ndarray:
    """``positions`` as ``(T, 22, 3)`` float64, or :class:`HumanML3DError`: not a float array of that
    shape, fewer than 2 frames, or a NaN / infinite value."""
    arr = np.asarray(positions)
    if not np.issubdtype(arr.dtype, np.floating) or arr.ndim != 3 or arr.shape[1:] != (22, 3):
        what = f"an array of shape {arr.shape}" + ("" if np.issubdtype(arr.dtype, np.floating) else f" of {arr.dtype}")
        raise HumanML3DError(f"holds {what}; a HumanML3D clip is (frames, 22, 3) float joint positions", path)
    if arr.shape[0] < 2:
        raise HumanML3DError(f"has {arr.shape[0]} frame(s); a clip needs at least 2", path)
    bad = ~np.isfinite(arr).all(axis=(1, 2))
    if bad.any():
        raise HumanML3DError(f"frame {int(np.argmax(bad))} has a NaN or infinite value "
                             f"({int(bad.sum())} of {arr.shape[0]} frames do)", path)
    return arr.astype(np.float64)


def read_positions(path: str | os.PathLike) -> np.ndarray:
    """``(T, 22, 3)`` float64 joint positions of a ``new_joints/<id>.npy`` file (checked)."""
    path = os.fspath(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except OSError as err:
        raise HumanML3DError(f"cannot read the file: {err.strerror or err}", path) from None
    except ValueError as err:  # not a .npy, or an object array
        raise HumanML3DError(f"not a numpy array file ({err})", path) from None
    if not isinstance(arr, np.ndarray):
        raise HumanML3DError("holds several arrays (an .npz?); a HumanML3D clip is one (frames, 22, 3) array", path)
    return check_positions(arr, path)


def _frames(left: np.ndarray, up: np.ndarray, what: str, path: str) -> np.ndarray:
    """``(T, 3, 3)`` rotations with columns (left, up, left x up) from directions ``(T, 3)`` each."""
    nu = np.linalg.norm(up, axis=-1, keepdims=True)  # (T, 1)
    u = up / np.maximum(nu, 1e-12)
    lft = left - np.sum(left * u, axis=-1, keepdims=True) * u
    nl = np.linalg.norm(lft, axis=-1, keepdims=True)
    bad = (nu[:, 0] < 1e-9) | (nl[:, 0] < 1e-6 * np.maximum(np.linalg.norm(left, axis=-1), 1e-12))
    if bad.any():
        raise HumanML3DError(f"frame {int(np.argmax(bad))}: the {what} coincide or line up, so the turn "
                             "of the joint between them cannot be told", path)
    lft = lft / nl
    return np.stack([lft, u, np.cross(lft, u)], axis=-1)  # (T, 3, 3)


def positions_motion(positions, path: str = "<array>", fps: float = FPS):
    """The :class:`core.motion.Motion` of joint positions by inverse kinematics (module docstring).

    Args:
        positions: ``(T, 22, 3)`` joint positions in metres, Y up, SMPL order (:data:`JOINT_NAMES`).
        path: named in errors.
        fps: frames per second (HumanML3D's 20).
    Returns:
        a Motion on a 22-joint :class:`core.skeleton.Skeleton` of the clip's bone lengths: rotations
        ``(T, 22, 3, 3)`` (world-aligned rest frames, zero twist), root (pelvis) positions ``(T, 3)``.
    """
    from core.motion import Motion

    P = check_positions(positions, path)  # (T, 22, 3)
    T, J = P.shape[0], len(JOINT_NAMES)
    children = [[c for c in range(J) if PARENTS[c] == j] for j in range(J)]
    what = {0: "hips and spine", 9: "collars and neck"}
    F_obs = {j: _frames(P[:, l] - P[:, r], P[:, u] - P[:, j], what[j], path)
             for j, (l, r, u) in BRANCHES.items()}  # (T, 3, 3) each
    offsets = np.zeros((J, 3))
    for c in range(1, J):
        p = PARENTS[c]
        if p in BRANCHES:  # the clip's median offset in the parent's two-direction frame
            local = np.einsum("tki,tk->ti", F_obs[p], P[:, c] - P[:, p])  # (T, 3): F^T (x_c - x_p)
            offsets[c] = np.median(local, axis=0)
        else:
            length = float(np.median(np.linalg.norm(P[:, c] - P[:, p], axis=-1)))
            offsets[c] = REST_DIRECTIONS[c] * length
    G = np.zeros((T, J, 3, 3))  # global rotations
    L = np.zeros((T, J, 3, 3))  # local rotations
    eye = np.broadcast_to(np.eye(3), (T, 3, 3))
    for j in range(J):
        Gp = G[:, PARENTS[j]] if j else eye
        if j in BRANCHES:
            l, r, u = BRANCHES[j]
            F_rest = _frames((offsets[l] - offsets[r])[None], offsets[u][None], "rest offsets", path)[0]
            G[:, j] = F_obs[j] @ F_rest.T
            L[:, j] = np.swapaxes(Gp, -1, -2) @ G[:, j]
        elif len(children[j]) == 1:
            c = children[j][0]
            d = np.einsum("tki,tk->ti", Gp, P[:, c] - P[:, j])  # (T, 3): the bone in the parent's frame
            L[:, j] = rotation_between(np.broadcast_to(offsets[c], (T, 3)), d)  # the swing, no twist
            G[:, j] = Gp @ L[:, j]
        else:  # a leaf: its parent's frame
            L[:, j] = np.eye(3)
            G[:, j] = Gp
    rest = Skeleton(JOINT_NAMES, PARENTS, offsets).rest_positions()
    offsets[0] = [0.0, -float(rest[:, 1].min()), 0.0]  # the rest pose stands on y = 0 above the origin
    try:
        return Motion(Skeleton(JOINT_NAMES, PARENTS, offsets), L, P[:, 0], fps)
    except MotionError as err:
        raise HumanML3DError(str(err), path) from None


def read_humanml3d(path: str | os.PathLike):
    """The :class:`core.motion.Motion` of a ``new_joints/<id>.npy`` file (:func:`positions_motion`)."""
    path = os.fspath(path)
    return positions_motion(read_positions(path), path)


# --- captions ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class TextLine:
    """One description of ``texts/<id>.txt``: its caption, its range in seconds (``0, 0``: the whole
    clip) and its line number (1-based)."""

    caption: str
    start: float
    end: float
    line: int

    @property
    def whole(self) -> bool:
        return self.start == 0.0 and self.end == 0.0

    def frames(self, fps: float = FPS) -> tuple[int, int]:
        """``(first, stop)`` frames of the range (as HumanML3D's loader cuts it: ``int(s * fps)``)."""
        return int(math.floor(self.start * fps + 1e-6)), int(math.floor(self.end * fps + 1e-6))


def parse_texts(text: str, path: str = "<string>") -> list[TextLine]:
    """The descriptions of a ``texts/<id>.txt`` file, blank lines skipped.

    Raises:
        HumanML3DError: a line without the four ``#`` fields, with no caption, with a start or end
            that is not a number, negative, or an end before its start (naming the line).
    """
    out = []
    for n, raw in enumerate(text.splitlines(), start=1):
        if not raw.strip():
            continue
        parts = raw.split("#")
        if len(parts) < 4:
            raise HumanML3DError("expected caption#tokens#start#end", path, n)
        caption = "#".join(parts[:-3]).strip()
        if not caption:
            raise HumanML3DError("has no caption", path, n)
        try:
            start, end = float(parts[-2]), float(parts[-1])
        except ValueError:
            raise HumanML3DError(f"start and end must be seconds, got {parts[-2]!r} and {parts[-1]!r}", path, n) \
                from None
        start, end = (0.0 if math.isnan(v) else v for v in (start, end))
        if math.isinf(start) or math.isinf(end) or start < 0 or end < 0 or (end < start and (start, end) != (0, 0)):
            raise HumanML3DError(f"the range {start:g}-{end:g} s is not a range of the clip", path, n)
        out.append(TextLine(caption, start, end, n))
    return out


def read_texts(path: str | os.PathLike) -> list[TextLine]:
    path = os.fspath(path)
    return parse_texts(read_text(path, HumanML3DError), path)
