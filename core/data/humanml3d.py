"""Reader for motion datasets in the HumanML3D / KIT-ML layout.

Researchers who hold a copy of HumanML3D (Guo et al., CVPR 2022) or KIT-ML
(Plappert et al., 2016, in the HumanML3D processing) can train on it through
this module.  Only ``numpy`` is needed.  The expected layout under ``root``::

    new_joints/<id>.npy      float (T, J, 3) joint positions, Y up
                             (HumanML3D: J=22 SMPL joints, 20 fps, metres;
                             KIT-ML: J=21, 12.5 fps; some copies are in mm)
    new_joint_vecs/<id>.npy  float (T', D) features, T' in {T - 1, T}
                             (HumanML3D: D=263, KIT-ML: D=251)
    texts/<id>.txt           one caption a line: ``caption#tokens#start#end``
    train.txt, val.txt, test.txt (train_val.txt, all.txt ...)
                             one id a line
    Mean.npy, Std.npy        optional (D,) feature statistics

Ids are opaque strings: HumanML3D's mirrored clips (``M000123``) are just
further ids.  Nothing is rescaled: positions are returned exactly as stored
(``humanml3d_summary`` reports when they look like millimetres).

Every problem with the data raises :class:`core.errors.DatasetError` whose
message names the offending file (and line, for captions).
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Sequence, Union

import numpy as np

from core.errors import DatasetError

__all__ = [
    "Caption",
    "HML3DClip",
    "HML3DClips",
    "Layout",
    "HUMANML3D_JOINT_NAMES",
    "HUMANML3D_PARENTS",
    "HUMANML3D_KINEMATIC_CHAIN",
    "KIT_JOINT_NAMES",
    "KIT_PARENTS",
    "KIT_KINEMATIC_CHAIN",
    "LAYOUTS",
    "read_split",
    "read_captions",
    "read_mean_std",
    "load_humanml3d",
    "humanml3d_summary",
]

PathLike = Union[str, "os.PathLike[str]"]

_log = logging.getLogger(__name__)

#: How many offending paths an error message lists before "... and N more".
_MAX_LISTED = 5

#: Coordinates larger than this (in stored units) suggest millimetres.
_MM_THRESHOLD = 50.0


# --------------------------------------------------------------------------
# Skeleton layouts
# --------------------------------------------------------------------------

def _parents_from_chains(chains: Sequence[Sequence[int]], n_joints: int) -> tuple[int, ...]:
    """Turn a kinematic chain list into a parent table (root has parent -1)."""
    parents = [-2] * n_joints
    parents[chains[0][0]] = -1
    for chain in chains:
        for parent, child in zip(chain[:-1], chain[1:]):
            parents[child] = parent
    if -2 in parents:  # pragma: no cover - guards the constants below
        raise AssertionError("kinematic chain does not cover every joint")
    return tuple(parents)


HUMANML3D_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee",
    "spine2", "left_ankle", "right_ankle", "spine3", "left_foot",
    "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)

#: The HumanML3D (t2m) kinematic chain: right leg, left leg, spine, arms.
HUMANML3D_KINEMATIC_CHAIN: tuple[tuple[int, ...], ...] = (
    (0, 2, 5, 8, 11), (0, 1, 4, 7, 10), (0, 3, 6, 9, 12, 15),
    (9, 14, 17, 19, 21), (9, 13, 16, 18, 20),
)

HUMANML3D_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
)

KIT_JOINT_NAMES: tuple[str, ...] = (
    "root", "BP", "BT", "BLN", "BUN", "LS", "LE", "LW", "RS", "RE", "RW",
    "LH", "LK", "LA", "LMrot", "LF", "RH", "RK", "RA", "RMrot", "RF",
)

#: The KIT-ML kinematic chain: left leg, right leg, spine, two arms.
KIT_KINEMATIC_CHAIN: tuple[tuple[int, ...], ...] = (
    (0, 11, 12, 13, 14, 15), (0, 16, 17, 18, 19, 20), (0, 1, 2, 3, 4),
    (3, 5, 6, 7), (3, 8, 9, 10),
)

KIT_PARENTS: tuple[int, ...] = _parents_from_chains(KIT_KINEMATIC_CHAIN, len(KIT_JOINT_NAMES))

assert HUMANML3D_PARENTS == _parents_from_chains(
    HUMANML3D_KINEMATIC_CHAIN, len(HUMANML3D_JOINT_NAMES))


class Layout(NamedTuple):
    """A dataset layout: skeleton, frame rate and feature width.

    Unpacks as ``names, parents, fps, dim``.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    fps: float
    dim: int

    @property
    def n_joints(self) -> int:
        """Number of joints J in ``new_joints`` arrays."""
        return len(self.names)


LAYOUTS: dict[str, Layout] = {
    "humanml3d": Layout(HUMANML3D_JOINT_NAMES, HUMANML3D_PARENTS, 20.0, 263),
    "kit": Layout(KIT_JOINT_NAMES, KIT_PARENTS, 12.5, 251),
}


# --------------------------------------------------------------------------
# Data classes
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class Caption:
    """One line of a ``texts/<id>.txt`` file.

    Attributes:
        text: the caption, e.g. ``"a man kicks something with his left leg."``.
        tokens: ``word/POS`` pairs, e.g. ``("a/DET", "man/NOUN", ...)``;
            may be empty.
        start: start time in seconds.
        end: end time in seconds.  ``start == end == 0.0`` means the caption
            covers the whole clip (NaN in the file is read as 0.0).
    """

    text: str
    tokens: tuple[str, ...]
    start: float
    end: float

    @property
    def whole_clip(self) -> bool:
        """True when the caption applies to the whole clip."""
        return self.start == 0.0 and self.end == 0.0

    @property
    def words(self) -> tuple[str, ...]:
        """The words of ``tokens`` without their POS tags."""
        return tuple(t.rsplit("/", 1)[0] for t in self.tokens)

    @property
    def pos_tags(self) -> tuple[str, ...]:
        """The POS tags of ``tokens``."""
        return tuple(t.rsplit("/", 1)[1] for t in self.tokens)

    def frame_range(self, fps: float, n_frames: int) -> tuple[int, int]:
        """Frames ``[first, stop)`` this caption covers in a clip.

        ``[int(start * fps), int(end * fps))`` clipped to ``n_frames``, or the
        whole clip ``(0, n_frames)`` for a whole-clip caption.
        """
        if self.whole_clip:
            return 0, n_frames
        first = min(int(self.start * fps), n_frames)
        stop = min(int(self.end * fps), n_frames)
        return first, max(first, stop)


@dataclass(frozen=True, eq=False)
class HML3DClip:
    """One clip of a HumanML3D / KIT-ML dataset.

    Attributes:
        id: the clip id from the split file (e.g. ``"000123"``, ``"M000123"``).
        joints: float32 (T, J, 3) joint positions as stored (read-only).
        vecs: float32 (T', D) features with T' in {T - 1, T} (read-only), or
            None when ``new_joint_vecs/<id>.npy`` is absent.
        captions: the clip's captions, in file order.
        fps: frames per second (20.0 for HumanML3D, 12.5 for KIT-ML).
    """

    id: str
    joints: np.ndarray
    vecs: np.ndarray | None
    captions: tuple[Caption, ...]
    fps: float

    @property
    def n_frames(self) -> int:
        """Number of frames T of ``joints``."""
        return int(self.joints.shape[0])

    @property
    def duration(self) -> float:
        """Clip length in seconds (T / fps)."""
        return self.n_frames / self.fps

    def segment(self, caption: Caption | int) -> np.ndarray:
        """Return the (T_seg, J, 3) slice of ``joints`` that ``caption`` covers.

        Args:
            caption: a :class:`Caption` (usually one of ``self.captions``) or
                an index into ``self.captions``.

        Returns:
            ``joints`` for a whole-clip caption, else
            ``joints[int(start * fps):int(end * fps)]`` (clipped to T).  This
            is a view; ``joints`` is read-only.

        Raises:
            DatasetError: the caption's range holds no frame of this clip.
        """
        if isinstance(caption, (int, np.integer)):
            caption = self.captions[int(caption)]
        first, stop = caption.frame_range(self.fps, self.n_frames)
        if stop <= first:
            raise DatasetError(
                f"clip {self.id!r}: caption {caption.text!r} covers "
                f"{caption.start:g}s-{caption.end:g}s, which holds no frame of "
                f"this {self.n_frames}-frame clip at {self.fps:g} fps")
        return self.joints[first:stop]


class HML3DClips(list):
    """The list :func:`load_humanml3d` returns, with what it had to skip.

    Attributes:
        layout: the layout name used ("humanml3d" or "kit").
        skipped_short: ids skipped for having fewer than ``min_frames`` frames.
    """

    def __init__(self, clips: Sequence[HML3DClip] = (), layout: str = "",
                 skipped_short: Sequence[str] = ()):
        super().__init__(clips)
        self.layout = layout
        self.skipped_short = tuple(skipped_short)


# --------------------------------------------------------------------------
# Text files
# --------------------------------------------------------------------------

def _read_lines(path: Path) -> list[str]:
    """Read a UTF-8 text file's lines, raising DatasetError on failure."""
    try:
        with open(path, "r", encoding="utf-8-sig") as fh:
            return fh.read().splitlines()
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found") from None
    except UnicodeDecodeError as err:
        raise DatasetError(f"{path}: not UTF-8 text ({err.reason} at byte {err.start})") from None
    except OSError as err:
        raise DatasetError(f"{path}: cannot read ({err.strerror or err})") from None


def _existing_splits(root: Path) -> list[str]:
    """Names (without .txt) of the text files at ``root``."""
    try:
        return sorted(p.stem for p in root.iterdir() if p.is_file() and p.suffix == ".txt")
    except OSError:
        return []


def _check_root(root: PathLike) -> Path:
    path = Path(root)
    if not path.is_dir():
        what = "is not a folder" if path.exists() else "does not exist"
        raise DatasetError(f"{path}: dataset root {what}")
    return path


def read_split(root: PathLike, split: str) -> list[str]:
    """Read the ids listed in ``<root>/<split>.txt``.

    Args:
        root: the dataset root folder.
        split: split name, e.g. ``"train"``, ``"val"``, ``"test"``,
            ``"train_val"``, ``"all"``.

    Returns:
        Ids in file order; blank lines and surrounding whitespace are dropped,
        and a repeated id is kept only at its first occurrence.

    Raises:
        DatasetError: the root or split file is missing (the message lists the
            split files that do exist), or the split file lists no id.
    """
    root_path = _check_root(root)
    if not split or any(sep in split for sep in ("/", "\\")) or split in (".", ".."):
        raise DatasetError(f"{root_path}: invalid split name {split!r}")
    path = root_path / f"{split}.txt"
    if not path.is_file():
        existing = _existing_splits(root_path)
        found = ", ".join(f"{s}.txt" for s in existing) if existing else "none"
        raise DatasetError(f"{path}: split file not found (split files in {root_path}: {found})")
    ids: list[str] = []
    seen: set[str] = set()
    for line in _read_lines(path):
        item = line.strip()
        if item and item not in seen:
            seen.add(item)
            ids.append(item)
    if not ids:
        raise DatasetError(f"{path}: split file lists no ids")
    return ids


def _parse_time(field: str, name: str, path: Path, lineno: int) -> float:
    try:
        value = float(field.strip())
    except ValueError:
        raise DatasetError(
            f"{path}, line {lineno}: {name} time {field.strip()!r} is not a number "
            f"(expected seconds, e.g. 0.0)") from None
    if math.isnan(value):
        return 0.0
    if math.isinf(value) or value < 0.0:
        raise DatasetError(
            f"{path}, line {lineno}: {name} time {field.strip()!r} must be a finite, "
            f"non-negative number of seconds")
    return value


def read_captions(path: PathLike) -> tuple[Caption, ...]:
    """Read a ``texts/<id>.txt`` captions file.

    Each non-blank line is ``caption#tokens#start#end``: tokens are
    space-separated ``word/POS`` pairs (possibly none); start and end are
    seconds, ``0.0#0.0`` (or NaN) meaning the whole clip.  Trailing
    whitespace and blank lines are ignored.

    Returns:
        The captions in file order.

    Raises:
        DatasetError: naming the file and line number, when a line does not
            have four ``#``-separated fields, has an empty caption, a token
            without ``/POS``, a time that is not a non-negative number, or an
            end not after its start; or when the file holds no caption.
    """
    path = Path(path)
    captions: list[Caption] = []
    for lineno, raw in enumerate(_read_lines(path), start=1):
        line = raw.strip()
        if not line:
            continue
        fields = line.rsplit("#", 3)
        if len(fields) != 4:
            raise DatasetError(
                f"{path}, line {lineno}: expected 4 '#'-separated fields "
                f"(caption#tokens#start#end), found {len(fields)}: {line!r}")
        text, token_field, start_field, end_field = fields
        text = text.strip()
        if not text:
            raise DatasetError(f"{path}, line {lineno}: caption text is empty")
        tokens = tuple(token_field.split())
        for token in tokens:
            word, slash, tag = token.rpartition("/")
            if not slash or not word or not tag:
                raise DatasetError(
                    f"{path}, line {lineno}: token {token!r} is not a word/POS pair")
        start = _parse_time(start_field, "start", path, lineno)
        end = _parse_time(end_field, "end", path, lineno)
        if not (start == 0.0 and end == 0.0) and end <= start:
            raise DatasetError(
                f"{path}, line {lineno}: end time {end:g}s is not after start time "
                f"{start:g}s (use 0.0#0.0 for the whole clip)")
        captions.append(Caption(text, tokens, start, end))
    if not captions:
        raise DatasetError(f"{path}: captions file holds no caption")
    return tuple(captions)


# --------------------------------------------------------------------------
# Arrays
# --------------------------------------------------------------------------

def _load_array(path: Path) -> np.ndarray:
    """Load a numeric, finite .npy array (raising DatasetError naming it)."""
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found") from None
    except (ValueError, OSError, EOFError) as err:
        raise DatasetError(f"{path}: not a readable .npy array ({err})") from None
    if not isinstance(arr, np.ndarray):
        raise DatasetError(f"{path}: expected a single .npy array, found {type(arr).__name__}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise DatasetError(f"{path}: expected a real-valued array, found dtype {arr.dtype}")
    if arr.size and not np.isfinite(arr).all():
        bad = int(arr.size - np.count_nonzero(np.isfinite(arr)))
        raise DatasetError(f"{path}: array holds {bad} NaN or infinite value(s)")
    return arr


def _frozen32(arr: np.ndarray) -> np.ndarray:
    out = np.ascontiguousarray(arr, dtype=np.float32)
    out.setflags(write=False)  # arrays come fresh from np.load: no copy needed
    return out


def _check_joints(arr: np.ndarray, path: Path, layout_name: str, layout: Layout) -> None:
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise DatasetError(
            f"{path}: expected joint positions of shape (T, {layout.n_joints}, 3), "
            f"found shape {arr.shape}")
    if arr.shape[1] != layout.n_joints:
        hint = ""
        for other_name, other in LAYOUTS.items():
            if other_name != layout_name and other.n_joints == arr.shape[1]:
                hint = f"; pass layout={other_name!r} or layout='auto'"
        raise DatasetError(
            f"{path}: has {arr.shape[1]} joints but layout {layout_name!r} expects "
            f"{layout.n_joints}{hint}")


def _check_vecs(arr: np.ndarray, path: Path, layout_name: str, layout: Layout,
                n_frames: int) -> None:
    if arr.ndim != 2:
        raise DatasetError(
            f"{path}: expected features of shape (T, {layout.dim}), found shape {arr.shape}")
    if arr.shape[1] != layout.dim:
        raise DatasetError(
            f"{path}: has {arr.shape[1]} features per frame but layout {layout_name!r} "
            f"expects {layout.dim}")
    if arr.shape[0] not in (n_frames - 1, n_frames):
        raise DatasetError(
            f"{path}: has {arr.shape[0]} frames but its new_joints file has {n_frames} "
            f"(expected {n_frames - 1} or {n_frames})")


def _guess_layout(path: Path) -> str:
    arr = _load_array(path)
    if arr.ndim == 3 and arr.shape[2] == 3:
        for name, layout in LAYOUTS.items():
            if arr.shape[1] == layout.n_joints:
                return name
    known = ", ".join(f"{n} ({l.n_joints} joints)" for n, l in LAYOUTS.items())
    raise DatasetError(
        f"{path}: cannot guess the layout from shape {arr.shape}; expected (T, J, 3) "
        f"with J for one of: {known}")


def read_mean_std(root: PathLike,
                  layout: str | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """Read the optional ``Mean.npy`` / ``Std.npy`` feature statistics.

    Args:
        root: the dataset root folder.
        layout: "humanml3d" or "kit" to check the width D, or None.

    Returns:
        ``(mean, std)`` as float32 (D,) arrays, or None when neither exists.

    Raises:
        DatasetError: only one of them exists, or one is not a finite (D,)
            array (of the layout's D, when given).
    """
    root_path = _check_root(root)
    mean_path, std_path = root_path / "Mean.npy", root_path / "Std.npy"
    if not mean_path.is_file() and not std_path.is_file():
        return None
    for present, absent in ((mean_path, std_path), (std_path, mean_path)):
        if present.is_file() and not absent.is_file():
            raise DatasetError(f"{absent}: file not found (but {present.name} exists)")
    dim = None
    if layout is not None:
        dim = _layout(layout).dim
    out = []
    for path in (mean_path, std_path):
        arr = _load_array(path)
        if arr.ndim != 1 or (dim is not None and arr.shape[0] != dim):
            want = f"({dim},)" if dim is not None else "(D,)"
            raise DatasetError(f"{path}: expected shape {want}, found shape {arr.shape}")
        out.append(_frozen32(arr))
    if out[0].shape != out[1].shape:
        raise DatasetError(
            f"{std_path}: shape {out[1].shape} does not match {mean_path.name} {out[0].shape}")
    return out[0], out[1]


def _layout(name: str) -> Layout:
    try:
        return LAYOUTS[name]
    except KeyError:
        raise DatasetError(
            f"unknown layout {name!r}; expected 'auto' or one of {sorted(LAYOUTS)}") from None


def _listing(paths: Sequence[Path]) -> str:
    shown = ", ".join(str(p) for p in paths[:_MAX_LISTED])
    if len(paths) > _MAX_LISTED:
        shown += f", ... and {len(paths) - _MAX_LISTED} more"
    return shown


# --------------------------------------------------------------------------
# Loader
# --------------------------------------------------------------------------

def load_humanml3d(root: PathLike, split: str = "train", layout: str = "auto",
                   require_vecs: bool = False, min_frames: int = 1) -> HML3DClips:
    """Load one split of a HumanML3D / KIT-ML dataset.

    Args:
        root: the dataset root (holding ``new_joints/``, ``texts/``, split
            files and optionally ``new_joint_vecs/``, ``Mean.npy``, ``Std.npy``).
        split: split file name without ``.txt``.
        layout: "humanml3d", "kit", or "auto" to guess from the joint count J
            of the split's first ``new_joints`` file.
        require_vecs: when True, a missing ``new_joint_vecs/<id>.npy`` is an
            error; when False such clips get ``vecs=None``.
        min_frames: clips with fewer frames T are skipped (see
            ``HML3DClips.skipped_short``).

    Returns:
        An :class:`HML3DClips` list of :class:`HML3DClip` in split-file
        order: joints float32 (T, J, 3), vecs float32 (T', D) or None.

    Raises:
        DatasetError: the root or split file is missing; ids lack their
            ``new_joints`` / ``texts`` (or, if required, ``new_joint_vecs``)
            file (all are collected: the message gives the count and the
            first few); an array has the wrong rank, J or D for the layout,
            or NaN/inf values; a captions file is malformed; or no clip is
            left.  Messages name the file.
    """
    if isinstance(min_frames, bool) or not isinstance(min_frames, (int, np.integer)) \
            or min_frames < 1:
        raise ValueError(f"min_frames must be an integer >= 1, got {min_frames!r}")
    if layout != "auto":
        _layout(layout)
    root_path = _check_root(root)
    ids = read_split(root_path, split)
    split_path = root_path / f"{split}.txt"

    joints_dir = root_path / "new_joints"
    vecs_dir = root_path / "new_joint_vecs"
    texts_dir = root_path / "texts"
    for folder, needed in ((joints_dir, True), (texts_dir, True), (vecs_dir, require_vecs)):
        if needed and not folder.is_dir():
            raise DatasetError(f"{folder}: folder not found (needed by {split_path})")

    missing: list[Path] = []
    missing_ids: set[str] = set()
    for clip_id in ids:
        wanted = [joints_dir / f"{clip_id}.npy", texts_dir / f"{clip_id}.txt"]
        if require_vecs:
            wanted.append(vecs_dir / f"{clip_id}.npy")
        for path in wanted:
            if not path.is_file():
                missing.append(path)
                missing_ids.add(clip_id)
    if missing:
        raise DatasetError(
            f"{split_path}: {len(missing_ids)} of {len(ids)} ids have missing files "
            f"({len(missing)} files): {_listing(missing)}")

    layout_name = _guess_layout(joints_dir / f"{ids[0]}.npy") if layout == "auto" else layout
    spec = LAYOUTS[layout_name]

    clips = HML3DClips(layout=layout_name)
    skipped: list[str] = []
    max_abs = 0.0
    for clip_id in ids:
        joints_path = joints_dir / f"{clip_id}.npy"
        joints = _load_array(joints_path)
        _check_joints(joints, joints_path, layout_name, spec)
        n_frames = int(joints.shape[0])
        vecs_path = vecs_dir / f"{clip_id}.npy"
        vecs = None
        if vecs_path.is_file():
            vecs = _load_array(vecs_path)
            _check_vecs(vecs, vecs_path, layout_name, spec, n_frames)
        captions = read_captions(texts_dir / f"{clip_id}.txt")
        if n_frames < min_frames:
            skipped.append(clip_id)
            continue
        max_abs = max(max_abs, float(np.abs(joints).max()))
        clips.append(HML3DClip(
            id=clip_id,
            joints=_frozen32(joints),
            vecs=None if vecs is None else _frozen32(vecs),
            captions=captions,
            fps=spec.fps,
        ))
    clips.skipped_short = tuple(skipped)
    if skipped:
        _log.info("%s: skipped %d of %d clips shorter than %d frames",
                  split_path, len(skipped), len(ids), min_frames)
    if not clips:
        raise DatasetError(
            f"{split_path}: no usable clips ({len(ids)} listed, {len(skipped)} shorter "
            f"than min_frames={min_frames})")
    if max_abs > _MM_THRESHOLD:
        _log.warning("%s: joint coordinates reach %.1f; the data look like millimetres "
                     "(not rescaled)", split_path, max_abs)
    return clips


def humanml3d_summary(clips: Sequence[HML3DClip]) -> dict:
    """Summarise loaded clips.

    Returns:
        ``{"clips": int, "captions": int, "minutes": float, "frames": int,
        "max_abs_coordinate": float, "likely_millimetres": bool}``; the last
        two report the positions' scale (nothing is rescaled).
    """
    frames = sum(c.n_frames for c in clips)
    seconds = sum(c.duration for c in clips)
    max_abs = max((float(np.abs(c.joints).max()) for c in clips if c.joints.size), default=0.0)
    return {
        "clips": len(clips),
        "captions": sum(len(c.captions) for c in clips),
        "minutes": seconds / 60.0,
        "frames": frames,
        "max_abs_coordinate": max_abs,
        "likely_millimetres": max_abs > _MM_THRESHOLD,
    }
