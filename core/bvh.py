"""BVH in and out.

Reads any channel order, 3 or 6 channels per joint (position channels on any
joint), End Sites and any frame time; writes files that Blender's own
importer reads.  The file's channel values are kept as read
(:attr:`BVH.values`), so write -> read is exact to the printed precision.

Conversion to arrays in file units (:meth:`BVH.to_arrays`: the skeleton,
local rotation matrices and root trajectory) and back (:meth:`BVH.from_motion`)
goes through rotation matrices; the BVH meaning of a rotation channel order
``Zrotation Xrotation Yrotation`` is the intrinsic product ``R = Rz @ Rx @ Ry``
(see :mod:`core.rotations`).  The canonical :class:`core.motion.Motion`
(metres, T-pose rig) is :meth:`core.motion.Motion.from_bvh`, built on
:meth:`BVH.to_arrays`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from core.errors import BVHError, MotionError
from core.rotations import euler_to_matrix, matrix_to_euler
from core.skeleton import Skeleton, forward_kinematics

_CHANNEL_NAMES = {
    "xposition": "Xposition", "yposition": "Yposition", "zposition": "Zposition",
    "xrotation": "Xrotation", "yrotation": "Yrotation", "zrotation": "Zrotation",
}


def _frames(rotations, root_positions, J: int, article: str, what: str) -> tuple[np.ndarray, np.ndarray]:
    """``(rotations (T, J, 3, 3), root_positions (T, 3))`` as float64, checked to fit ``J`` joints
    and to be finite (:class:`MotionError` naming ``article what``, e.g. "this BVH", otherwise)."""
    rotations = np.asarray(rotations, dtype=np.float64)
    root_positions = np.asarray(root_positions, dtype=np.float64)
    T = rotations.shape[0] if rotations.ndim else 0
    if rotations.shape != (T, J, 3, 3) or root_positions.shape != (T, 3):
        raise MotionError(
            f"rotations {rotations.shape} and root positions {root_positions.shape} "
            f"do not fit {article} {J}-joint {what}: expected ({T}, {J}, 3, 3) and ({T}, 3)"
        )
    if not (np.isfinite(rotations).all() and np.isfinite(root_positions).all()):
        raise MotionError("motion contains NaN or infinite values; nothing was written")
    return rotations, root_positions


@dataclass(eq=False)
class BVH:
    """The contents of a BVH file.

    Attributes:
        names: ``J`` joint names (End Sites are not joints).
        parents: ``J`` parent indices, ``-1`` for the root.
        offsets: ``(J, 3)`` OFFSET of each joint, file units.
        channels: per joint, its channel names in file order
            (e.g. ``("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")``).
        end_sites: ``(J, 3)`` End Site OFFSET of each joint (zeros where none).
        has_end_site: ``(J,)`` bool, which joints carry an End Site.
        frame_time: seconds per frame.
        values: ``(T, C)`` channel values in file order, degrees and file units.
        path: where it was read from, for messages.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: np.ndarray
    has_end_site: np.ndarray
    frame_time: float
    values: np.ndarray
    path: str | None = None

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def channel_slices(self) -> list[tuple[int, int]]:
        """``[start, stop)`` column range of each joint's channels in :attr:`values`."""
        out, start = [], 0
        for ch in self.channels:
            out.append((start, start + len(ch)))
            start += len(ch)
        return out

    def skeleton(self) -> Skeleton:
        """The hierarchy with OFFSETs as rest offsets (file units)."""
        return Skeleton(self.names, self.parents, self.offsets, self.end_sites)

    def folds_root(self) -> bool:
        """Whether :meth:`to_arrays` folds the root into its child: the root has one child, joint 1,
        which has translation channels of its own, and no End Site (the Bandai corpus's ``joint_Root``)."""
        kids = [c for c, p in enumerate(self.parents) if p == 0]
        return len(self.names) > 1 and kids == [1] and not self.has_end_site[0] \
            and any(c.endswith("position") for c in self.channels[1])

    def topology(self) -> tuple[tuple[str, ...], tuple[int, ...]]:
        """``(names, parents)`` of the skeleton :meth:`to_arrays` gives (the dummy root folded), without
        reading the frames."""
        if self.folds_root():
            return tuple(self.names[1:]), tuple(p - 1 for p in self.parents[1:])
        return tuple(self.names), tuple(self.parents)

    # --- to and from motion arrays -------------------------------------

    def to_arrays(self, fold_dummy_root: bool = True) -> tuple[Skeleton, np.ndarray, np.ndarray]:
        """The skeleton, local rotations and root trajectory of every frame, in file units.

        Not a :class:`core.motion.Motion`: no unit scaling, no T-pose rig
        (that is :meth:`core.motion.Motion.from_bvh`, which starts here).

        Position channels below the root replace that joint's OFFSET (the
        first frame's value is used; BVH exporters such as Maya's write the
        OFFSET again there every frame).

        Args:
            fold_dummy_root: when the root has a single child that carries
                its own translation channels (the Bandai corpus's
                ``joint_Root`` -> ``Hips``), fold the root's transform into
                that child, which becomes the root.
        Returns:
            ``(skeleton, rotations (T, J, 3, 3), root_positions (T, 3))`` in file units.
        """
        T, J = self.num_frames, len(self.names)
        if T == 0:
            raise MotionError(f"{self.path or 'BVH'}: the file has no frames")
        rotations = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
        translations = np.broadcast_to(self.offsets, (T, J, 3)).copy()  # (T, J, 3)
        for j, ((start, _), chans) in enumerate(zip(self.channel_slices(), self.channels)):
            rot_cols = [start + i for i, c in enumerate(chans) if c.endswith("rotation")]
            pos_cols = {c[0]: start + i for i, c in enumerate(chans) if c.endswith("position")}
            if rot_cols:
                order = "".join(chans[i - start][0] for i in rot_cols)
                rotations[:, j] = euler_to_matrix(self.values[:, rot_cols], order)
            if pos_cols:
                if j == 0:
                    translations[:, 0] = 0.0  # root channels are the world position
                for axis, col in pos_cols.items():
                    translations[:, j, "XYZ".index(axis)] = self.values[:, col]
        names, parents, end_sites = self.names, self.parents, self.end_sites
        if fold_dummy_root and self.folds_root():
            # p_child = p_root + R_root t_child;  G_child = R_root L_child
            root_pos = translations[:, 0] + (rotations[:, 0] @ translations[:, 1, :, None])[..., 0]
            rotations = np.concatenate([(rotations[:, 0] @ rotations[:, 1])[:, None], rotations[:, 2:]], 1)
            translations = np.concatenate([root_pos[:, None], translations[:, 2:]], 1)
            names, parents = names[1:], tuple(p - 1 for p in parents[1:])
            end_sites = end_sites[1:]
        offsets = translations[0].copy()
        skeleton = Skeleton(names, parents, offsets, end_sites)
        return skeleton, rotations, translations[:, 0].copy()

    @classmethod
    def from_motion(
        cls,
        skeleton: Skeleton,
        rotations: np.ndarray,
        root_positions: np.ndarray,
        frame_time: float,
        order: str = "ZXY",
    ) -> "BVH":
        """Build a BVH with 6 channels on the root and 3 rotation channels elsewhere.

        Args:
            skeleton: hierarchy; leaves get an End Site (their ``end_sites``
                offset, or a copy of the incoming bone's offset when zero,
                so viewers draw a bone).
            rotations: ``(T, J, 3, 3)`` local rotations.
            root_positions: ``(T, 3)`` root positions (same units as the skeleton).
            frame_time: seconds per frame.
            order: rotation channel order for every joint.
        """
        rotations, root_positions = _frames(rotations, root_positions, skeleton.num_joints, "a", "skeleton")
        T, J = rotations.shape[0], skeleton.num_joints
        order = order.upper()
        rot_names = tuple(f"{a}rotation" for a in order)
        channels = [("Xposition", "Yposition", "Zposition") + rot_names]
        channels += [rot_names] * (J - 1)
        euler = matrix_to_euler(rotations, order)  # (T, J, 3)
        values = np.concatenate([root_positions, euler.reshape(T, J * 3)], axis=1)
        has_end = np.array([skeleton.is_leaf(j) for j in range(J)])
        ends = skeleton.end_sites.copy()
        for j in np.nonzero(has_end)[0]:
            if np.linalg.norm(ends[j]) < 1e-12 and j > 0:
                ends[j] = skeleton.offsets[j] * 0.25
        return cls(skeleton.names, skeleton.parents, skeleton.offsets.copy(), tuple(channels),
                   ends, has_end, float(frame_time), values)

    def with_motion(self, rotations: np.ndarray, root_positions: np.ndarray, frame_time: float) -> "BVH":
        """This file's hierarchy, OFFSETs, End Sites and channels, with other frames.

        Each joint keeps its channels in their order (its own rotation order); position channels
        below the root hold the joint's OFFSET on every frame (as Maya writes them).  A root without
        position channels gets ``Xposition Yposition Zposition`` first, so that it can travel.

        Args:
            rotations: ``(T, J, 3, 3)`` local rotations of :meth:`skeleton` (all joints, no fold).
            root_positions: ``(T, 3)`` root positions, file units.
            frame_time: seconds per frame.
        """
        rotations, root_positions = _frames(rotations, root_positions, len(self.names), "this", "BVH")
        T, J = rotations.shape[0], len(self.names)
        channels = list(self.channels)
        if not any(c.endswith("position") for c in channels[0]):
            channels[0] = ("Xposition", "Yposition", "Zposition") + tuple(channels[0])
        columns = []  # (T,) each, in file order
        for j, chans in enumerate(channels):
            order = "".join(c[0] for c in chans if c.endswith("rotation"))
            euler = matrix_to_euler(rotations[:, j], order)  # (T, 3) in channel order
            position = root_positions if j == 0 else np.broadcast_to(self.offsets[j], (T, 3))
            turns = iter(euler.T)
            for c in chans:
                columns.append(next(turns) if c.endswith("rotation") else position[:, "XYZ".index(c[0])])
        return BVH(self.names, self.parents, self.offsets.copy(), tuple(channels), self.end_sites.copy(),
                   self.has_end_site.copy(), float(frame_time), np.stack(columns, axis=1))


# --- reading --------------------------------------------------------------


class _Lines:
    """Tokenised lines with their 1-based numbers, for precise error messages."""

    def __init__(self, text: str, path: str):
        self.path = path
        self.items = [(i + 1, line.split()) for i, line in enumerate(text.splitlines())]
        self.items = [(n, toks) for n, toks in self.items if toks]
        self.pos = 0

    def next(self, what: str) -> tuple[int, list[str]]:
        if self.pos >= len(self.items):
            last = self.items[-1][0] if self.items else 1
            raise BVHError(f"file ends while {what} was expected (truncated?)", self.path, last)
        item = self.items[self.pos]
        self.pos += 1
        return item

    def error(self, msg: str, line: int) -> BVHError:
        return BVHError(msg, self.path, line)


def _floats(lines: _Lines, toks: list[str], n: int, line: int, what: str) -> np.ndarray:
    if len(toks) != n:
        raise lines.error(f"{what} needs {n} numbers, found {len(toks)}", line)
    try:
        vals = np.array([float(t) for t in toks])
    except ValueError:
        raise lines.error(f"{what} has a value that is not a number: {' '.join(toks)}", line) from None
    if not np.isfinite(vals).all():
        raise lines.error(f"{what} contains NaN or infinite values", line)
    return vals


def parse_bvh(text: str, path: str = "<string>") -> BVH:
    """Parse BVH text.  Errors name ``path`` and the line."""
    lines = _Lines(text, path)
    n, toks = lines.next("HIERARCHY")
    if toks[0].upper() != "HIERARCHY":
        raise lines.error(f"expected HIERARCHY, found {toks[0]!r} (is this a BVH file?)", n)
    names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    channels: list[tuple[str, ...]] = []
    ends: dict[int, np.ndarray] = {}

    n, toks = lines.next("ROOT")
    if toks[0].upper() != "ROOT" or len(toks) < 2:
        raise lines.error("expected 'ROOT <name>'", n)
    stack: list[int] = []  # joint index per open brace; -2 marks an End Site block

    def start_joint(name: str, line: int) -> None:
        if name in names:
            raise lines.error(f"joint name {name!r} is used twice", line)
        parents.append(stack[-1] if stack else -1)
        names.append(name)
        offsets.append(np.zeros(3))
        channels.append(())
        n2, t2 = lines.next("'{'")
        if t2 != ["{"]:
            raise lines.error(f"expected '{{' after joint {name!r}", n2)
        stack.append(len(names) - 1)

    start_joint(" ".join(toks[1:]), n)
    while stack:
        n, toks = lines.next("'}' closing a joint")
        key = toks[0].upper()
        if key == "OFFSET":
            vals = _floats(lines, toks[1:], 3, n, "OFFSET")
            if stack[-1] == -2:
                ends[stack[-2]] = vals
            else:
                offsets[stack[-1]] = vals
        elif key == "CHANNELS":
            if stack[-1] == -2:
                raise lines.error("an End Site cannot have CHANNELS", n)
            try:
                count = int(toks[1])
            except (IndexError, ValueError):
                raise lines.error("CHANNELS needs a count, then the channel names", n) from None
            if count not in (3, 6):
                raise lines.error(f"joint {names[stack[-1]]!r} has {count} channels; "
                                  "BVH joints have 3 or 6", n)
            if len(toks) - 2 != count:
                raise lines.error(f"CHANNELS says {count} but names {len(toks) - 2} channels", n)
            chans = []
            for t in toks[2:]:
                canon = _CHANNEL_NAMES.get(t.lower())
                if canon is None:
                    raise lines.error(f"unknown channel {t!r}; expected X/Y/Z position or rotation", n)
                chans.append(canon)
            rot = [c[0] for c in chans if c.endswith("rotation")]
            pos = [c[0] for c in chans if c.endswith("position")]
            if len(rot) != 3 or len(set(rot)) != 3 or len(set(pos)) != len(pos):
                raise lines.error(f"unknown rotation order {' '.join(toks[2:])!r}: a joint needs "
                                  "exactly one X, Y and Z rotation channel", n)
            channels[stack[-1]] = tuple(chans)
        elif key == "JOINT":
            if stack[-1] == -2:
                raise lines.error("an End Site cannot have child joints", n)
            if len(toks) < 2:
                raise lines.error("JOINT needs a name", n)
            start_joint(" ".join(toks[1:]), n)
        elif key == "END":
            if stack[-1] == -2:
                raise lines.error("End Site inside an End Site", n)
            n2, t2 = lines.next("'{'")
            if t2 != ["{"]:
                raise lines.error("expected '{' after End Site", n2)
            stack.append(-2)
        elif toks == ["}"]:
            stack.pop()
        else:
            raise lines.error(f"unexpected {' '.join(toks)!r} in the hierarchy", n)

    for j, ch in enumerate(channels):
        if not ch:
            raise BVHError(f"joint {names[j]!r} has no CHANNELS line", path)

    n, toks = lines.next("MOTION")
    if toks[0].upper() != "MOTION":
        raise lines.error(f"expected MOTION after the hierarchy, found {toks[0]!r}", n)
    n, toks = lines.next("'Frames:'")
    if toks[0].lower() != "frames:" or len(toks) != 2:
        raise lines.error("expected 'Frames: <count>'", n)
    try:
        num_frames = int(toks[1])
    except ValueError:
        raise lines.error(f"frame count {toks[1]!r} is not an integer", n) from None
    if num_frames < 0:
        raise lines.error("frame count is negative", n)
    n, toks = lines.next("'Frame Time:'")
    if [t.lower() for t in toks[:2]] != ["frame", "time:"] or len(toks) != 3:
        raise lines.error("expected 'Frame Time: <seconds>'", n)
    try:
        frame_time = float(toks[2])
    except ValueError:
        raise lines.error(f"frame time {toks[2]!r} is not a number", n) from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise lines.error(f"frame time must be a positive number of seconds, got {toks[2]}", n)

    width = sum(len(c) for c in channels)
    rows = lines.items[lines.pos:]
    if len(rows) < num_frames:
        last = rows[-1][0] if rows else n
        raise BVHError(f"file ends after {len(rows)} of {num_frames} frames (truncated?)", path, last)
    if len(rows) > num_frames:
        raise BVHError(f"{len(rows) - num_frames} more frame lines than 'Frames: {num_frames}'",
                       path, rows[num_frames][0])
    values = np.empty((num_frames, width))
    for f, (line_no, toks) in enumerate(rows):
        if len(toks) != width:
            raise BVHError(f"frame {f} has {len(toks)} values, the hierarchy needs {width}"
                           f"{' (truncated?)' if f == num_frames - 1 and len(toks) < width else ''}",
                           path, line_no)
        try:
            values[f] = [float(t) for t in toks]
        except ValueError:
            bad = next(t for t in toks if not _is_float(t))
            raise BVHError(f"frame {f} has a value that is not a number: {bad!r}", path, line_no) from None
        if not np.isfinite(values[f]).all():
            col = int(np.nonzero(~np.isfinite(values[f]))[0][0])
            joint, chan = _column_owner(channels, col)
            raise BVHError(f"frame {f} has a NaN or infinite value in channel {chan} of joint "
                           f"{names[joint]!r}", path, line_no)

    J = len(names)
    end_arr = np.zeros((J, 3))
    has_end = np.zeros(J, dtype=bool)
    for j, off in ends.items():
        end_arr[j] = off
        has_end[j] = True
    return BVH(tuple(names), tuple(parents), np.stack(offsets), tuple(channels), end_arr,
               has_end, frame_time, values, path)


def _is_float(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


def _column_owner(channels: Iterable[tuple[str, ...]], col: int) -> tuple[int, str]:
    start = 0
    for j, ch in enumerate(channels):
        if col < start + len(ch):
            return j, ch[col - start]
        start += len(ch)
    raise IndexError(col)


def read_text(path: str | os.PathLike, error: type[Exception] = BVHError) -> str:
    """The text of a motion file (undecodable bytes replaced); ``error(message, path)`` when it
    cannot be read.  Every reader opens its files through this."""
    try:
        with open(path, "r", encoding="utf-8", errors="replace") as fh:
            return fh.read()
    except OSError as err:
        raise error(f"cannot read the file: {err.strerror or err}", os.fspath(path)) from None


def read_bvh(path: str | os.PathLike) -> BVH:
    """Read a BVH file.  Raises :class:`BVHError` naming the file and line."""
    path = os.fspath(path)
    return parse_bvh(read_text(path), path)


# --- writing --------------------------------------------------------------


def format_bvh(bvh: BVH, precision: int = 9) -> str:
    """BVH text for ``bvh``; numbers printed with ``precision`` significant digits."""
    fmt = f"%.{precision}g"
    num = lambda v: fmt % (0.0 if v == 0 else v)  # noqa: E731  (no "-0")
    out = ["HIERARCHY"]
    children: dict[int, list[int]] = {}
    for j, p in enumerate(bvh.parents):
        children.setdefault(p, []).append(j)

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {bvh.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {' '.join(num(v) for v in bvh.offsets[j])}")
        out.append(f"{ind}\tCHANNELS {len(bvh.channels[j])} {' '.join(bvh.channels[j])}")
        for c in children.get(j, []):
            emit(c, depth + 1)
        if bvh.has_end_site[j]:
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET {' '.join(num(v) for v in bvh.end_sites[j])}")
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    emit(0, 0)
    out.append("MOTION")
    out.append(f"Frames: {bvh.num_frames}")
    out.append(f"Frame Time: {fmt % bvh.frame_time}")
    for row in bvh.values:
        out.append(" ".join(num(v) for v in row))
    return "\n".join(out) + "\n"


def write_bvh(bvh: BVH, path: str | os.PathLike, precision: int = 9) -> None:
    """Write ``bvh`` to ``path`` atomically: the text goes to ``<path>.part``, renamed when complete.

    A failed or interrupted write (``KeyboardInterrupt`` included) removes the ``.part`` file and
    leaves ``path`` as it was.
    """
    path = os.fspath(path)
    if not np.isfinite(bvh.values).all():
        raise BVHError("motion contains NaN or infinite values; nothing was written", path)
    text = format_bvh(bvh, precision)
    tmp = f"{path}.part"
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException as err:
        if os.path.exists(tmp):
            os.remove(tmp)
        if isinstance(err, OSError):
            raise BVHError(f"cannot write the file: {err.strerror}", path) from None
        raise


# --- units and axes -------------------------------------------------------

#: Metres per file unit.
UNIT_SCALES = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}

#: The axis names an axis option takes (Blender's importer's spelling).
AXES = ("X", "Y", "Z", "-X", "-Y", "-Z")

_NAME_WORDS_HEAD = ("head",)
_NAME_WORDS_FEET = ("foot", "ankle", "toe")


def axis_vector(axis: str) -> np.ndarray:
    """``(3,)`` unit vector of an axis name such as ``"Y"`` or ``"-Z"``."""
    if axis not in AXES:
        raise BVHError(f"unknown axis {axis!r}; use one of {', '.join(AXES)}")
    v = np.zeros(3)
    v["XYZ".index(axis[-1])] = -1.0 if axis.startswith("-") else 1.0
    return v


def _snap(v: np.ndarray, cos_min: float = 0.7) -> str | None:
    """The axis name ``v`` points along, or None when it is short or more than ~45 degrees off every axis."""
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        return None
    i = int(np.argmax(np.abs(v)))
    if abs(v[i]) < cos_min * n:
        return None
    return ("-" if v[i] < 0 else "") + "XYZ"[i]


def axes_matrix(up: str, facing: str) -> np.ndarray:
    """Rotation ``C`` ``(3, 3)`` taking file coordinates to ours (Y up, the rest pose facing +Z).

    ``C @ up = +Y``, ``C @ facing = +Z`` and ``C @ (up x facing) = +X``, so ``C`` is a proper rotation.
    """
    u, f = axis_vector(up), axis_vector(facing)
    if abs(float(u @ f)) > 0.5:
        raise BVHError(f"the up axis ({up}) and the forward axis ({facing}) must be different axes")
    return np.stack([np.cross(u, f), u, f])  # rows: C^T e_x = u x f, C^T e_y = u, C^T e_z = f


def guess_unit(skeleton: Skeleton) -> str | None:
    """The length unit a rest pose's size suggests: ``"m"`` (spans under 3 units), ``"cm"`` (50 to 500),
    ``"mm"`` (500 and more), or None in between (a 3 to 50 units tall figure is no human in any unit)."""
    height = float(np.ptp(skeleton.rest_positions(), axis=0).max())
    if height > 50.0:
        return "cm" if height < 500.0 else "mm"
    if height < 3.0:
        return "m"
    return None


def _subtree(skeleton: Skeleton, j: int) -> list[int]:
    out, todo = [], [j]
    while todo:
        k = todo.pop()
        out.append(k)
        todo.extend(skeleton.children(k))
    return out


def _body_parts(skeleton: Skeleton) -> tuple[list[int], list[int]]:
    """``(head-side joints, foot-side joints)`` of a humanoid rest pose, by name, else by structure.

    By name: joints named ``head`` / ``foot``, ``ankle``, ``toe``.  By structure: below the first joint
    with more than one child (the hips), the child with the largest subtree is the torso (its leaves:
    head and hands) and the other children are the legs (their leaves: the feet).  ``([], [])`` when
    neither says.
    """
    low = [n.lower() for n in skeleton.names]
    head = [j for j, n in enumerate(low) if any(w in n for w in _NAME_WORDS_HEAD)]
    feet = [j for j, n in enumerate(low) if any(w in n for w in _NAME_WORDS_FEET)]
    if head and feet:
        return head, feet
    hips = 0
    while len(skeleton.children(hips)) == 1:
        hips = skeleton.children(hips)[0]
    kids = skeleton.children(hips)
    if len(kids) < 2:
        return [], []
    trees = sorted((_subtree(skeleton, c) for c in kids), key=len, reverse=True)
    leaves = lambda tree: [j for j in tree if skeleton.is_leaf(j)]  # noqa: E731
    return leaves(trees[0]), [j for t in trees[1:] for j in leaves(t)]


@dataclass(frozen=True)
class Orientation:
    """How a BVH file's rest pose stands: which file axis points up, which way the figure faces, its unit.

    Attributes:
        up: the file axis from the feet to the head (``"Y"``, ``"Z"``, ``"-X"``...), None when the rest
            pose does not say (too far from every axis, or no head / feet found).
        facing: the file axis the figure faces (its toes point along it), perpendicular to ``up``; None
            when it does not say (no toes or sides, or no ``up``).
        unit: :func:`guess_unit` of the rest pose (``"m"``, ``"cm"``, ``"mm"`` or None).
    """

    up: str | None
    facing: str | None
    unit: str | None


def _pose_up(points: np.ndarray, head: list[int], feet: list[int]) -> str | None:
    return _snap(points[head].mean(0) - points[feet].mean(0)) if head and feet else None


def _stands(points: np.ndarray, hips: int, feet: list[int], up: str) -> bool:
    """Whether every foot-side joint lies below the hips, within about 60 degrees of straight down."""
    u = axis_vector(up)
    for j in feet:
        v = points[j] - points[hips]
        n = float(np.linalg.norm(v))
        if n < 1e-9 or -(v @ u) < 0.5 * n:
            return False
    return True


def detect_orientation(bvh: BVH, up: str | None = None) -> Orientation:
    """Guess a BVH's up axis, facing axis and unit from its rest pose (pure numpy).

    Up is the direction from the feet to the head; facing is where the toes point, taken
    perpendicular to up (else, with left / right joint names, ``left x up``).  Each is snapped to the
    nearest file axis when within about 45 degrees of it.  The pose read is the zero pose (the
    OFFSETs) when the figure stands in it, both legs below the hips; files whose zero pose is no
    standing figure (the Bandai corpus's: every bone along its own X) are read in their first frame.

    Args:
        bvh: the parsed file.
        up: the up axis when it is known (an import option); only the facing axis is then detected.
    """
    from core.skeleton import joint_side

    skeleton, rotations, root = bvh.to_arrays()
    head, feet = _body_parts(skeleton)
    hips = 0
    while len(skeleton.children(hips)) == 1:
        hips = skeleton.children(hips)[0]
    points = skeleton.rest_positions()  # (J, 3), file units
    tips = skeleton.end_sites  # (J, 3) End Site offsets in the world of the zero pose
    rest_up = up or _pose_up(points, head, feet)
    if rest_up is None or not _stands(points, hips, feet, rest_up):
        P, G = forward_kinematics(skeleton, rotations[:1], root[:1])  # (1, J, 3), (1, J, 3, 3)
        points, tips = P[0], (G[0] @ skeleton.end_sites[..., None])[..., 0]
        frame_up = up or _pose_up(points, head, feet)
        up = frame_up if frame_up is not None else rest_up
    else:
        up = rest_up
    facing = None
    if up is not None:
        u = axis_vector(up)
        flat = lambda v: v - (v @ u) * u  # noqa: E731  (the part of v perpendicular to up)
        toes = np.zeros(3)
        for j in feet:
            if skeleton.is_leaf(j):
                toes += flat(tips[j])
                if j > 0:
                    toes += flat(points[j] - points[skeleton.parents[j]])
        facing = _snap(toes)
        if facing is None:
            sides = np.array([joint_side(n) for n in skeleton.names], dtype=np.float64)
            if (sides > 0).any() and (sides < 0).any():
                left = points[sides > 0].mean(0) - points[sides < 0].mean(0)
                facing = _snap(np.cross(flat(left), u))
        if facing is not None and abs(axis_vector(facing) @ u) > 0.5:
            facing = None
    return Orientation(up, facing, guess_unit(skeleton))
