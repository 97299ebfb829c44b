"""DeepMimic reference clips (Peng et al. 2018): a character file and JSON motions.  Pure numpy.

**The character file** (``humanoid3d_character.txt``, JSON): ``Skeleton.Joints``, each with
``ID`` (its row), ``Name``, ``Type`` (``none`` for the root, ``spherical``, ``revolute``,
``fixed``), ``Parent`` (-1 for the root) and ``AttachX/Y/Z``: its offset from the parent joint in
metres, in the parent's rest frame.  Every joint's rest frame is the world's (``AttachTheta*`` are
0; a file where they are not is refused, not misread).  DeepMimic's world is Y up with the figure
facing +X (its right hip at +Z).

**A motion** (JSON): ``Frames``, one row per frame: ``[duration, root position (3), root rotation
(4, w x y z, world), then per joint in ID order a local quaternion (4, w x y z; spherical joints),
one angle about the joint's z axis in radians (revolute: knees, elbows), nothing (fixed)]``.  A
frame's duration is the time to the next frame (the last row's is often 0), so the frame rate is
``1 / duration`` of the rows before the last.

:func:`deepmimic_motion` gives a :class:`core.motion.Motion` on the character's own skeleton in
our axes (Y up, rest facing +Z: the file's +X becomes +Z, its -Z our +X), metres, world-aligned
rest frames, ready for :func:`core.retarget.to_canonical`.  Errors are :class:`DeepMimicError`
(a :class:`core.errors.MotionError`) naming the file and, where it is one row's fault, the line.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from core.bvh import axes_matrix, read_text
from core.errors import MotionError, MotionFileError
from core.rotations import quat_to_matrix
from core.skeleton import Skeleton

#: Values per joint type in a frame row.
DOF = {"none": 0, "spherical": 4, "revolute": 1, "fixed": 0}
#: DeepMimic's axes -> ours: Y stays up, its +X (where the figure faces) becomes our +Z.
AXES = axes_matrix("Y", "X")


class DeepMimicError(MotionFileError):
    """A DeepMimic character or motion file cannot be read (names the file and line)."""


@dataclass(frozen=True)
class Character:
    """A DeepMimic skeleton in its own axes: names, parents, offsets ``(J, 3)`` metres, types."""

    path: str
    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    types: tuple[str, ...]

    @property
    def row_length(self) -> int:
        """Values in one frame row: duration, root position and rotation, then the joints'."""
        return 1 + 3 + 4 + sum(DOF[t] for t in self.types[1:])

    def skeleton(self) -> Skeleton:
        """In our axes (:data:`AXES`): Y up, rest facing +Z."""
        return Skeleton(self.names, self.parents, self.offsets @ AXES.T)


def _json(text: str, path: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise DeepMimicError(f"not valid JSON ({err.msg}; is the file cut short?)", path, err.lineno) from None


def parse_character(text: str, path: str = "<string>") -> Character:
    data = _json(text, path)
    try:
        joints = data["Skeleton"]["Joints"]
    except (KeyError, TypeError):
        raise DeepMimicError("no Skeleton.Joints (is this a DeepMimic character file?)", path) from None
    if not isinstance(joints, list) or not joints:
        raise DeepMimicError("Skeleton.Joints is empty", path)
    names, parents, offsets, types = [], [], [], []
    for row, j in enumerate(joints):
        try:
            jid, name, kind, parent = int(j["ID"]), str(j["Name"]), str(j["Type"]).lower(), int(j["Parent"])
            offset = [float(j[k]) for k in ("AttachX", "AttachY", "AttachZ")]
            theta = [float(j.get(k, 0.0)) for k in ("AttachThetaX", "AttachThetaY", "AttachThetaZ")]
        except (KeyError, TypeError, ValueError) as err:
            raise DeepMimicError(f"joint {row} lacks or has a bad {err}", path) from None
        if jid != row:
            raise DeepMimicError(f"joint {name!r} has ID {jid} in row {row}; IDs must count from 0", path)
        if kind not in DOF:
            raise DeepMimicError(f"joint {name!r} has an unknown Type {kind!r} (one of {', '.join(DOF)})", path)
        if not (parent == -1 if row == 0 else 0 <= parent < row):
            raise DeepMimicError(f"joint {name!r} has Parent {parent}; the root (row 0) has -1, the others "
                                 "a joint listed before them", path)
        if not np.isfinite(offset).all():
            raise DeepMimicError(f"joint {name!r} has a NaN or infinite offset", path)
        if any(abs(t) > 1e-9 for t in theta):
            raise DeepMimicError(f"joint {name!r} has a rest rotation (AttachTheta); only 0 is read", path)
        names.append(name), parents.append(parent), offsets.append(offset), types.append(kind)
    if len(set(names)) != len(names):
        raise DeepMimicError("joint names repeat", path)
    return Character(path, tuple(names), tuple(parents), np.array(offsets), tuple(types))


def read_character(path: str | os.PathLike) -> Character:
    return parse_character(_read(path), os.fspath(path))


def _read(path) -> str:
    return read_text(path, DeepMimicError)


def _row_lines(text: str) -> list[int]:
    """The line on which each row of ``Frames`` starts (1-based), for messages."""
    at = text.find('"Frames"')
    out: list[int] = []
    if at < 0:
        return out
    line, depth = text.count("\n", 0, at) + 1, 0
    for ch in text[at:]:
        if ch == "\n":
            line += 1
        elif ch == "[":
            depth += 1
            if depth == 2:
                out.append(line)
        elif ch == "]":
            depth -= 1
            if depth == 0:
                break
    return out


def parse_motion(text: str, character: Character, path: str = "<string>"):
    """``(durations (T,), values (T, V))`` of a motion file, every row checked."""
    data = _json(text, path)
    frames = data.get("Frames") if isinstance(data, dict) else None
    if not isinstance(frames, list) or not frames:
        raise DeepMimicError("no Frames (is this a DeepMimic motion file?)", path)
    lines = _row_lines(text)
    V = character.row_length
    rows = []
    for k, row in enumerate(frames):
        line = lines[k] if k < len(lines) else None
        if not isinstance(row, list) or len(row) != V:
            n = len(row) if isinstance(row, list) else "not a list"
            raise DeepMimicError(f"frame {k} has {n} values; {os.path.basename(character.path)} needs {V} "
                                 f"(duration, root position 3, root rotation 4, then the joints')", path, line)
        try:
            vals = np.array(row, dtype=np.float64)
        except (TypeError, ValueError):
            raise DeepMimicError(f"frame {k} holds something that is not a number", path, line) from None
        if not np.isfinite(vals).all():
            raise DeepMimicError(f"frame {k} has a NaN or infinite value", path, line)
        rows.append(vals)
    values = np.stack(rows)  # (T, V)
    return values[:, 0], values[:, 1:]


def deepmimic_motion(text: str, character: Character, path: str = "<string>"):
    """The :class:`core.motion.Motion` of a motion file on ``character`` (module docstring)."""
    from core.motion import Motion, snap_fps

    durations, values = parse_motion(text, character, path)
    T = values.shape[0]
    steps = durations[:-1] if T > 1 else durations
    if (steps <= 0).any():
        raise DeepMimicError("a frame duration is 0 or negative; the frame rate cannot be told", path)
    fps = snap_fps(1.0 / float(np.median(steps)))
    uneven = np.ptp(steps) > 1e-3 * steps.mean()  # (roll): resampled at the median step's rate below
    J = len(character.names)
    rotations = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
    col = 3
    quats = {0: values[:, col:col + 4]}
    col += 4
    for j, kind in enumerate(character.types[1:], start=1):
        if kind == "spherical":
            quats[j] = values[:, col:col + 4]
        elif kind == "revolute":  # about the joint's z axis
            half = 0.5 * values[:, col]
            quats[j] = np.stack([np.cos(half), np.zeros(T), np.zeros(T), np.sin(half)], axis=-1)
        col += DOF[kind]
    for j, q in quats.items():
        norm = np.linalg.norm(q, axis=-1)
        if (norm < 1e-6).any():
            k = int(np.argmax(norm < 1e-6))
            lines = _row_lines(text)
            raise DeepMimicError(f"frame {k}: joint {character.names[j]!r} has a zero quaternion", path,
                                 lines[k] if k < len(lines) else None)
        rotations[:, j] = quat_to_matrix(q / norm[:, None])  # (w, x, y, z)
    if uneven:
        rotations, values = _resample(np.concatenate([[0.0], np.cumsum(steps)])[:T], rotations, values, fps)
    # The whole clip turned into our axes: offsets and the root by C, every rotation as C R C^T.
    rotations = AXES @ rotations @ AXES.T  # (T, J, 3, 3)
    root = values[:, :3] @ AXES.T
    try:
        return Motion(character.skeleton(), rotations, root, fps)
    except MotionError as err:
        raise DeepMimicError(str(err), path) from None


def _resample(times: np.ndarray, rotations: np.ndarray, values: np.ndarray, fps: float):
    """Rows at ``times (T,)`` seconds -> rows every ``1 / fps`` s: rotations ``(T, J, 3, 3)`` by slerp,
    the root (``values[:, :3]``) linearly."""
    import torch

    from core.rotations import matrix_to_quat, quat_slerp

    n = int(np.floor(times[-1] * fps + 1e-6)) + 1
    t = np.arange(n) / fps
    i0 = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)
    i1 = np.clip(i0 + 1, 0, len(times) - 1)
    span = np.where(i1 > i0, times[i1] - times[i0], 1.0)
    w = np.clip((t - times[i0]) / span, 0.0, 1.0)
    q = torch.from_numpy(matrix_to_quat(rotations))
    wt = torch.from_numpy(np.broadcast_to(w[:, None], (n, rotations.shape[1])).copy())
    rot = quat_to_matrix(quat_slerp(q[i0], q[i1], wt).numpy())
    out = values[i0].copy()
    out[:, :3] = (1 - w)[:, None] * values[i0, :3] + w[:, None] * values[i1, :3]
    return rot, out


def read_deepmimic(motion_path: str | os.PathLike, character_path: str | os.PathLike):
    character = read_character(character_path)
    return deepmimic_motion(_read(motion_path), character, os.fspath(motion_path))
