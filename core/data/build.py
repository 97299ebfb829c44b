"""Build the motion dataset cache: ``python -m core data build``.

The cache is a folder (outside git; default ``$DIFFPHASE_CACHE`` or
``~/.cache/diffusionphase/<name>``):

``meta.json``
    format version, source and its sha256, frame rate, rig (skeleton),
    feature layout and configs, build time, counts, skipped clips.
``clips.json``
    one record per clip: name, corpus, content, style, group, split,
    captions, ``start``/``length`` (rows of ``features.npy``), the top-W
    primary segments ``[t_s, t_e, cost]`` and the feature round-trip error.
``features.npy``
    ``(N, D)`` float32, every clip's frames one after another.
``stats.npz``
    ``mean``/``std`` ``(D,)`` over the train split and its mirror image.

The rig is the T-pose rig of the first clip (of the first clip on the
canonical rig, ``core.retarget.CANONICAL_SLOTS``, among the first
``TWIST_CLIPS`` where the first is not on it).  Clips of the rig's skeleton
are put on it as they always were; where the rig is the canonical one, clips
of any other humanoid skeleton (Mixamo, CMU, ...) go through the retargeter
(``core.retarget.bvh_to_canonical``), and their records say so
(``"retargeted": {"family", "unfilled"}``).  Where the first clip is of a format with no rig of its
own (ASF/AMC, DeepMimic, HumanML3D joint positions), the rig is the canonical one: of the first
BVH clip on it, else the shipped autoencoder's.

Splits are made per group and by take (:func:`assign_splits`; clips of one take, a HumanML3D clip
and its sub-ranges, share one), by action for the extra-motion corpora
(:func:`assign_action_splits`), or given by the source (HumanML3D's ``train.txt`` / ``val.txt`` /
``test.txt``: records with ``split`` and ``take`` from the source keep them).

It is written to a temporary sibling folder and moved into place at the
end, so an interrupted or failed build never leaves a half-written cache.
An interrupted or failed build terminates its worker processes at once
(they leave Ctrl-C and SIGTERM to the parent process).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import numbers
import os
import shutil
import signal
import tempfile
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from typing import Iterator

import numpy as np

from core.bvh import parse_bvh
from core.data.sources import (EXTRA_CORPORA, RawClip, SkippedFile, count_source, default_archive,
                               default_extra_archive, iter_source)
from core.errors import DatasetError, DiffusionPhaseError, RetargetError
from core.features import FeatureConfig, Normalizer, encode, layout_for, mirror_features, round_trip
from core.motion import Motion
from core.retarget import CANONICAL_SLOTS, BoneMap, bvh_to_canonical, is_canonical, motion_to_canonical
from core.segments import SegmentConfig, pose_descriptors, primary_segments
from core.skeleton import Skeleton, apply_twist, leaf_joints, leaf_rest_frames, twist_corrections

#: 2: local rotations carry the rig's bone-twist corrections (``meta["rig_twist_deg"]``).
FORMAT_VERSION = 2
#: How many clips from the start of the source fix the bone-twist corrections.
TWIST_CLIPS = 32


@dataclass(frozen=True)
class BuildConfig:
    """What the builder makes.

    Attributes:
        fps: frame rate of the representation (HumanML3D's 20 by default).
        unit: length unit of the BVH files (``auto`` guesses).
        val_fraction, test_fraction: share of takes per content/style group.
        min_group_for_split: groups with fewer takes go to train entirely.
        min_seconds: shorter clips are skipped.
        captions_per_clip: captions made from labels per clip.
    """

    fps: float = 20.0
    unit: str = "auto"
    val_fraction: float = 0.1
    test_fraction: float = 0.1
    min_group_for_split: int = 10
    min_seconds: float = 0.5
    captions_per_clip: int = 8
    features: FeatureConfig = field(default_factory=FeatureConfig)
    segments: SegmentConfig = field(default_factory=SegmentConfig)


def default_cache_root() -> str:
    env = os.environ.get("DIFFPHASE_CACHE")
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "diffusionphase")


def default_dataset_dir() -> str:
    return os.path.join(default_cache_root(), "bandai-20fps")


def assign_splits(groups: dict[str, list[str]], config: BuildConfig) -> dict[str, str]:
    """``{clip: split}``: per group, takes ordered by a CRC of their name (stable
    when clips are added) give the test share first, then val; the rest train."""
    out = {}
    for _group, names in sorted(groups.items()):
        ordered = sorted(names, key=lambda n: (zlib.crc32(n.encode()), n))
        n = len(ordered)
        n_test = int(n * config.test_fraction) if n >= config.min_group_for_split else 0
        n_val = int(n * config.val_fraction) if n >= config.min_group_for_split else 0
        for i, name in enumerate(ordered):
            out[name] = "test" if i < n_test else "val" if i < n_test + n_val else "train"
    return out


def assign_action_splits(actions: dict[str, list[str]], config: BuildConfig) -> dict[str, str]:
    """``{clip: split}`` for clips labelled by actions (the extra sources: each clip is its own take and may
    show several actions, ``RunToHopToWalk``).

    Every action stays in train: a clip goes to test or val only while each of its actions keeps a train
    clip.  Each action with at least two clips gets one in test, and each with at least
    ``config.min_group_for_split`` (10) clips one more in val, more where the fractions ask for more
    (``test_fraction``, ``val_fraction`` of its clips).  Actions are taken rarest first, and an action's
    candidates in order of a CRC of their name (stable when clips are added), clips of fewer actions first.
    """
    out = {name: "train" for name in actions}
    by_action: dict[str, list[str]] = {}
    for name, acts in actions.items():
        for a in dict.fromkeys(acts):
            by_action.setdefault(a, []).append(name)

    def train_left(a: str) -> int:
        return sum(1 for n in by_action[a] if out[n] == "train")

    for a in sorted(by_action, key=lambda a: (len(by_action[a]), a)):
        names = by_action[a]
        n = len(names)
        want = {"test": max(1, int(n * config.test_fraction)) if n >= 2 else 0,
                "val": max(1, int(n * config.val_fraction)) if n >= config.min_group_for_split else 0}
        order = sorted(names, key=lambda c: (len(set(actions[c])), zlib.crc32(c.encode()), c))
        for split in ("test", "val"):
            have = sum(1 for c in names if out[c] == split)
            for c in order:
                if have >= want[split]:
                    break
                if out[c] != "train" or any(train_left(b) < 2 for b in set(actions[c])):
                    continue
                out[c] = split
                have += 1
    return out


def _rig_motion(raw: RawClip, config: BuildConfig, rig: Skeleton | None, twist: np.ndarray | None) -> Motion:
    """A clip on the dataset's rig, in the rig's bone-twist convention (:func:`_clip_motion`)."""
    return _clip_motion(raw, config, rig, twist)[0]


def _clip_motion(raw: RawClip, config: BuildConfig, rig: Skeleton | None,
                 twist: np.ndarray | None, leaf_rest: np.ndarray | None = None) -> tuple[Motion, BoneMap | None]:
    """A clip on the dataset's rig, and the bone map it was retargeted by (None: not retargeted).

    A clip of the rig's own skeleton is put on its T-pose rig (:meth:`Motion.from_bvh`), given the
    rig's proportions (:meth:`Motion.retargeted`) and its bone-twist corrections ``twist``.  A clip
    of another humanoid skeleton, where the rig is the canonical one, goes through the retargeter
    (:func:`core.retarget.bvh_to_canonical`: world-space bone rotations, root motion scaled by the
    ratio of leg lengths, so ``config.unit`` plays no part); its motion is already in the convention
    of the rig's corrected rotations (the one :func:`core.retarget.retarget` reads), so ``twist`` is
    not applied to it, but its leaves are turned to the rig's own leaf frames ``leaf_rest``
    (:func:`core.skeleton.leaf_rest_frames`; None: left at rest).
    """
    if raw.format != "bvh":
        return _own_motion_to_rig(raw, rig, leaf_rest)
    bvh = parse_bvh(raw.text, raw.path)
    if rig is not None and bvh.topology() != (rig.names, rig.parents) and is_canonical(rig.names, rig.parents):
        try:
            return bvh_to_canonical(bvh, rig, leaf_rest=leaf_rest)
        except RetargetError as err:
            names = bvh.topology()[0]
            raise DatasetError(f"{raw.path}: its skeleton ({len(names)} joints from {names[0]!r}) is not the "
                               f"dataset's, and the retargeter cannot map it: {err}") from None
    motion = Motion.from_bvh(bvh, config.unit)
    if rig is not None:
        if not rig.same_topology(motion.skeleton):
            raise DatasetError(f"{raw.path}: its skeleton ({motion.skeleton.num_joints} joints "
                               f"from {motion.skeleton.names[0]!r}) differs from the dataset's "
                               f"({rig.num_joints} joints); a dataset needs one skeleton (clips of other skeletons "
                               f"are retargeted only onto the canonical rig: {', '.join(CANONICAL_SLOTS[:3])}, ...)")
        motion = motion.retargeted(rig)
    if twist is not None:
        motion = Motion(motion.skeleton, apply_twist(motion.skeleton, motion.rotations, twist),
                        motion.root_positions, motion.fps)
    return motion, None


def _own_motion_to_rig(raw: RawClip, rig: Skeleton | None,
                       leaf_rest: np.ndarray | None = None) -> tuple[Motion, BoneMap]:
    """An ASF/AMC, DeepMimic or HumanML3D clip: its motion on its own skeleton, retargeted onto the
    canonical rig."""
    if raw.format == "asf-amc":
        from core.asfamc import asf_amc_motion, parse_amc, parse_asf

        asf = parse_asf(raw.skeleton_text, raw.skeleton_path)
        motion = asf_amc_motion(asf, parse_amc(raw.text, asf, raw.path))
    elif raw.format == "deepmimic":
        from core.deepmimic import deepmimic_motion, parse_character

        motion = deepmimic_motion(raw.text, parse_character(raw.skeleton_text, raw.skeleton_path), raw.path)
    elif raw.format == "humanml3d":
        from core.humanml3d import positions_motion

        motion = positions_motion(raw.positions, raw.path)
    else:
        raise DatasetError(f"{raw.path}: unknown clip format {raw.format!r}")
    if rig is None or not is_canonical(rig.names, rig.parents):
        raise DatasetError(f"{raw.path}: its skeleton is retargeted only onto the canonical rig "
                           f"({', '.join(CANONICAL_SLOTS[:3])}, ...), and this dataset's rig is not it")
    try:
        return motion_to_canonical(motion, rig, leaf_rest=leaf_rest)
    except RetargetError as err:
        raise DatasetError(f"{raw.path}: the retargeter cannot map its skeleton: {err}") from None


def _convert(raw: RawClip, config: BuildConfig, rig: Skeleton | None, twist: np.ndarray | None = None,
             leaf_rest: np.ndarray | None = None) -> dict:
    """Worker: BVH text -> features and per-clip records (or an error record)."""
    try:
        motion, bone_map = _clip_motion(raw, config, rig, twist, leaf_rest)
        source_frames, source_fps = motion.num_frames, motion.fps
        motion = motion.resampled(config.fps).canonicalized()
        if motion.seconds < config.min_seconds:
            return {"name": raw.name, "skipped": f"{raw.path}: shorter than {config.min_seconds} s"}
        feats = encode(motion, config.features)
        _, err = round_trip(motion, config.features)
        layout = layout_for(motion.skeleton)
        segs = primary_segments(pose_descriptors(feats, layout, motion.fps, config.segments),
                                motion.fps, config.segments)
        retargeted = {} if bone_map is None else \
            {"retargeted": {"family": bone_map.family, "unfilled": list(bone_map.unfilled)}}
        return {
            "name": raw.name, "features": feats, "skeleton": motion.skeleton.to_dict(),
            "record": {
                "name": raw.name, "corpus": raw.corpus, "content": raw.content, "style": raw.style,
                **({"actions": list(raw.actions)} if raw.actions else {}),
                **({"split": raw.split} if raw.split else {}), **({"take": raw.take} if raw.take else {}),
                "group": raw.group, "captions": raw.captions, "length": int(feats.shape[0]),
                "source": raw.path, "source_frames": source_frames, "source_fps": source_fps,
                "segments": [[a, b, round(c, 5)] for a, b, c in segs],
                "fk_error_mm": {"mean": float(err.mean()), "max": float(err.max())}, **retargeted,
            },
        }
    except DiffusionPhaseError as e:
        return {"name": raw.name, "skipped": str(e)}


def _worker_init() -> None:
    """In a worker process: leave Ctrl-C to the parent, which ends the workers, and die of SIGTERM
    (a forked worker would otherwise inherit the parent's handlers and print tracebacks)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _stop_workers(executor: ProcessPoolExecutor) -> None:
    """Cancel the queued clips and terminate the worker processes now (an interrupted or failed build)."""
    terminate = getattr(executor, "terminate_workers", None)  # Python 3.14+
    if terminate is not None:
        terminate()
        return
    processes = list((getattr(executor, "_processes", None) or {}).values())  # what 3.14's method does
    executor.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        if proc.is_alive():
            proc.terminate()
    for proc in processes:
        proc.join(timeout=5)


def reference_rig(raw: RawClip, config: BuildConfig) -> Skeleton:
    """The dataset's rig, from its first clip: T-pose, metres, root above the origin."""
    return Motion.from_bvh(parse_bvh(raw.text, raw.path), config.unit).skeleton


def _canonical_rig(head: list, config: BuildConfig) -> Skeleton | None:
    """The rig of the first clip among ``head`` that is on the canonical rig, or None."""
    for raw in head:
        if isinstance(raw, SkippedFile):
            continue
        try:
            if is_canonical(*parse_bvh(raw.text, raw.path).topology()):
                return reference_rig(raw, config)
        except DiffusionPhaseError:
            continue
    return None


#: Licence lines, by corpus key (``bandai``: the Bandai-Namco corpus, corpora ``dataset-N``).
LICENCES = (
    ("bandai", "Bandai-Namco-Research-Motiondataset: CC BY-NC 4.0 (non-commercial use only)"),
    ("accad", "ACCAD Motion Capture Lab, The Ohio State University: CC BY 3.0"),
    ("cmu", "CMU Graphics Lab Motion Capture Database, mocap.cs.cmu.edu: free for all uses, not to be resold as data"),
    ("deepmimic", "DeepMimic reference motions (Peng et al. 2018): MIT"),
    ("humanml3d", "HumanML3D (Guo et al. 2022): its motion is derived from AMASS and HumanAct12 and stays under "
                  "their own licences (AMASS: non-commercial research only); obtain it under those terms"),
)
#: The credit line each source's licence asks for, by the same keys (README and model cards print them).
CREDITS = {
    "bandai": "Bandai-Namco-Research-Motiondataset 1 and 2, Bandai Namco Research Inc. "
              "(github.com/BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset)",
    "accad": "ACCAD Motion Capture Lab, The Ohio State University",
    "cmu": "CMU Graphics Lab Motion Capture Database, mocap.cs.cmu.edu",
    "deepmimic": "DeepMimic reference motions, Xue Bin Peng, Pieter Abbeel, Sergey Levine and Michiel van de Panne "
                 "(2018), github.com/xbpeng/DeepMimic",
    "humanml3d": "HumanML3D, Chuan Guo, Shihao Zou, Xinxin Zuo, Sen Wang, Wei Ji, Xingyu Li and Li Cheng, "
                 "\"Generating Diverse and Natural 3D Human Motions from Text\" (CVPR 2022), "
                 "github.com/EricGuo5513/HumanML3D; motion from AMASS and HumanAct12",
}


def _source_path(source: str) -> str:
    """``bandai`` and ``extra`` name the two shared archives; anything else is a path."""
    return {"bandai": default_archive(), "extra": default_extra_archive()}.get(source, source)


def _shipped_canonical_rig() -> Skeleton | None:
    """The canonical rig of the shipped autoencoder (a build whose sources hold no clip on it), or None."""
    try:
        from core.checkpoint import read_config, shipped

        meta = read_config(shipped("autoencoder"), "autoencoder")
        return Skeleton.from_dict(meta["skeleton"])
    except (DiffusionPhaseError, KeyError, TypeError, OSError):
        return None


def _sha256(path: str) -> str | None:
    if not os.path.isfile(path):
        return None
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class DatasetBuild:
    """A dataset build, run step by step: ``for done, total in build.run(): ...``.

    After the run, :attr:`summary` holds the figures, :attr:`skipped` a ``"PATH: REASON"`` line per
    file that gave no clip, and :attr:`out_dir` the cache.
    """

    def __init__(self, source: str | list[str] | tuple[str, ...] | None = None, out_dir: str | None = None,
                 config: BuildConfig = BuildConfig(), workers: int | None = None, strict: bool = False):
        sources = [source] if isinstance(source, str) else list(source or [])
        self.sources = [os.path.abspath(_source_path(s)) for s in sources] or [default_archive()]
        if len(set(self.sources)) != len(self.sources):
            raise DatasetError("a source is given twice: " + next(s for s in self.sources
                                                                     if self.sources.count(s) > 1))
        self.source = self.sources[0]
        self.out_dir = os.path.abspath(out_dir or default_dataset_dir())
        self.config = config
        self.workers = workers if workers is not None else min(2, os.cpu_count() or 1)
        self.strict = strict
        self.summary: dict = {}
        self.skipped: list[str] = []
        self.twist: np.ndarray | None = None
        self.leaf_rest: np.ndarray | None = None  # (J, 3, 3) the rig's leaf frames, for retargeted clips

    def check(self) -> None:
        """Refuse, before any clip is read, a build that cannot succeed: a frame rate that is not a number
        above 0, no source, a cache folder that cannot be written (a file, a path below a file, a folder
        where nothing can be made)."""
        fps = self.config.fps
        if not (isinstance(fps, numbers.Real) and not isinstance(fps, bool) and 0 < fps < math.inf):  # nan fails
            shown = f"{fps:g}" if isinstance(fps, numbers.Real) else repr(fps)
            raise DatasetError(f"the dataset's frame rate must be a number above 0, got {shown}")
        for source in self.sources:
            if not os.path.exists(source):
                raise DatasetError(f"motion source {source} does not exist; pass --source PATH "
                                   "(a Bandai archive, the extra-motion archive, a HumanML3D folder, or a folder of "
                                   "BVH files with captions.json)")
        out = self.out_dir
        if os.path.exists(out) and not os.path.isdir(out):
            raise DatasetError(f"cache folder {out} is a file; give a folder to write the dataset to")
        existing = os.path.dirname(out)
        while not os.path.exists(existing):  # the folders still to make go below this one
            existing = os.path.dirname(existing)
        if not os.path.isdir(existing):
            raise DatasetError(f"cannot write the cache folder {out}: {existing} is a file, not a folder")
        try:  # tried, not read off permission bits, which do not stop root
            os.rmdir(tempfile.mkdtemp(prefix=".building-", dir=existing))
        except OSError as err:
            raise DatasetError(f"cannot write the cache folder {out}: no folder can be made in {existing} "
                               f"({err.strerror})") from None

    def run(self) -> Iterator[tuple[int, int]]:
        t0 = time.time()
        self.check()
        counts = [count_source(source) for source in self.sources]
        for source, n in zip(self.sources, counts):
            if n == 0:
                raise DatasetError(f"{source} holds no motion clips")
        total = sum(counts)
        self._counts = counts
        yield 0, total
        clips = iter(itertools.chain.from_iterable(iter_source(source, self.config.captions_per_clip)
                                                   for source in self.sources))
        results: list[dict] = []
        skipped: list[str] = []
        rig: Skeleton | None = None
        pending: list = []
        # The first clips fix the rig and its bone-twist corrections, the same for every clip.
        head = list(itertools.islice(clips, TWIST_CLIPS))
        executor = ProcessPoolExecutor(self.workers, initializer=_worker_init) if self.workers > 1 else None
        converted = False
        try:
            for raw in itertools.chain(head, clips):
                if isinstance(raw, SkippedFile):  # counted and reported like a clip that fails
                    skipped.append(str(raw))
                    yield len(results) + len(skipped), total
                    continue
                if rig is None and raw.format != "bvh":  # no rig of its own: the canonical one
                    rig = _canonical_rig(head, self.config) or _shipped_canonical_rig()
                    if rig is None:
                        raise DatasetError(f"{raw.path}: its clips are retargeted onto the canonical rig, and "
                                           "neither a BVH clip of the sources nor the shipped autoencoder "
                                           "(models/autoencoder) gives one; put a source on it first")
                    self.twist, self.leaf_rest = self._convention(head, rig)
                if rig is None:
                    try:
                        rig = reference_rig(raw, self.config)
                    except DiffusionPhaseError as e:
                        if self.strict:
                            raise
                        skipped.append(str(e))
                        continue
                    if not is_canonical(rig.names, rig.parents):  # the others are retargeted onto the canonical rig
                        rig = _canonical_rig(head, self.config) or (
                            _shipped_canonical_rig() if any(getattr(r, "format", "bvh") != "bvh" or
                                                            getattr(r, "corpus", "") in EXTRA_CORPORA
                                                            for r in head) else None) or rig
                    self.twist, self.leaf_rest = self._convention(head, rig)
                if executor is None:
                    results.append(_convert(raw, self.config, rig, self.twist, self.leaf_rest))
                    yield len(results) + len(skipped), total
                else:
                    pending.append(executor.submit(_convert, raw, self.config, rig, self.twist, self.leaf_rest))
                    while len(pending) > 4 * self.workers:
                        results.append(pending.pop(0).result())
                        yield len(results) + len(skipped), total
            for fut in pending:
                results.append(fut.result())
                yield len(results) + len(skipped), total
            converted = True
        finally:
            if executor is not None:
                if converted:
                    executor.shutdown()
                else:  # interrupted (Ctrl-C, SIGTERM via the CLI) or failed: end the workers with it
                    _stop_workers(executor)
        good = []
        for r in results:
            if "skipped" in r:
                if self.strict:
                    raise DatasetError(r["skipped"])
                skipped.append(r["skipped"])
            else:
                good.append(r)
        if not good:
            detail = f"; first problem: {skipped[0]}" if skipped else ""
            raise DatasetError(f"{self.source}: zero usable clips{detail}")
        good.sort(key=lambda r: r["name"])
        self.skipped = skipped
        self._write(good, skipped, rig, time.time() - t0)
        yield total, total

    def _convention(self, head: list[RawClip], rig: Skeleton) -> tuple[np.ndarray, np.ndarray | None]:
        """The rig's bone-twist corrections ``(J,)`` and leaf frames ``(J, 3, 3)`` (None: no clip of
        its own), from the usable clips of the rig's own skeleton among ``head``."""
        rotations = []
        for raw in head:
            if isinstance(raw, SkippedFile) or raw.format != "bvh":  # the other formats are retargeted
                continue
            try:
                motion, bone_map = _clip_motion(raw, self.config, rig, None)
            except DiffusionPhaseError:
                continue
            if bone_map is None:  # a retargeted clip is in the corrected convention already
                rotations.append(motion.rotations)
        if not rotations:
            return np.zeros(rig.num_joints), None
        twist = twist_corrections(rig, rotations)
        return twist, leaf_rest_frames(rig, [apply_twist(rig, r, twist) for r in rotations])

    def _write(self, good: list[dict], skipped: list[str], rig: Skeleton, seconds: float) -> None:
        config = self.config
        takes: dict[str, dict[str, list[str]]] = {}  # group -> take -> clips
        actions: dict[str, list[str]] = {}
        for r in good:
            rec = r["record"]
            if rec.get("split"):  # given by the source (HumanML3D's train/val/test lists)
                continue
            if rec["corpus"] in EXTRA_CORPORA:
                actions[r["name"]] = rec.get("actions") or [rec["content"]]
            else:  # a take's clips share its split (a HumanML3D clip and its sub-ranges)
                takes.setdefault(rec["group"], {}).setdefault(rec.get("take") or r["name"], []).append(r["name"])
        take_splits = assign_splits({g: list(t) for g, t in takes.items()}, config)
        splits = {n: take_splits[take] for t in takes.values() for take, names in t.items() for n in names}
        splits.update(assign_action_splits(actions, config))
        splits.update({r["name"]: r["record"]["split"] for r in good if r["record"].get("split")})
        records, start = [], 0
        for r in good:
            rec = dict(r["record"], split=splits[r["name"]], start=start)
            start += rec["length"]
            records.append(rec)
        features = np.concatenate([r["features"] for r in good], axis=0)
        train = [r["features"] for r, rec in zip(good, records) if rec["split"] == "train"]
        if not train:
            train = [r["features"] for r in good]
        train += [mirror_features(f, rig) for f in train]
        stats = Normalizer.fit(train)
        layout = layout_for(rig)
        self.summary = summarize(records, config.fps)
        self.summary.update({"build_seconds": round(seconds, 1), "skipped": len(skipped)})
        corpora = {r["corpus"] for r in records}
        sources = [{"path": src, "sha256": _sha256(src), "files": n}
                   for src, n in zip(self.sources, getattr(self, "_counts", [None] * len(self.sources)))]
        keys = [key for key, _ in LICENCES if key in corpora or
                (key == "bandai" and any(c.startswith("dataset-") for c in corpora))]
        licences = [text for key, text in LICENCES if key in keys]
        meta = {
            "format_version": FORMAT_VERSION,
            "source": self.source,
            "source_sha256": sources[0]["sha256"],
            "sources": sources,
            "fps": config.fps,
            "skeleton": rig.to_dict(),
            "rig_twist_deg": [round(float(np.degrees(t)), 4) for t in
                              (self.twist if self.twist is not None else np.zeros(rig.num_joints))],
            "rig_leaf_rest": None if self.leaf_rest is None else
            {rig.names[k]: np.round(self.leaf_rest[k], 6).tolist() for k in leaf_joints(rig)},
            "layout": layout.to_dict(),
            "config": asdict(config),
            "summary": self.summary,
            "skipped": skipped,
            "licence": LICENCES[0][1]
            if "bandai" in self.source.lower() or any(r["corpus"].startswith("dataset-") for r in records)
            else None,
            "licences": licences,
            "credits": [CREDITS[key] for key in keys],
        }
        parent = os.path.dirname(self.out_dir)
        os.makedirs(parent, exist_ok=True)
        tmp = tempfile.mkdtemp(prefix=".building-", dir=parent)
        os.chmod(tmp, 0o755)
        old = None
        try:
            np.save(os.path.join(tmp, "features.npy"), features)
            np.savez(os.path.join(tmp, "stats.npz"), mean=stats.mean, std=stats.std)
            with open(os.path.join(tmp, "clips.json"), "w") as fh:
                json.dump(records, fh)
            with open(os.path.join(tmp, "meta.json"), "w") as fh:
                json.dump(meta, fh, indent=1)
            if os.path.exists(self.out_dir):
                old = tempfile.mkdtemp(prefix=".old-", dir=parent)
                os.replace(self.out_dir, os.path.join(old, "x"))
            os.replace(tmp, self.out_dir)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            if old is not None and os.path.exists(os.path.join(old, "x")) and not os.path.exists(self.out_dir):
                os.replace(os.path.join(old, "x"), self.out_dir)  # stopped mid-swap: the old cache goes back
            raise
        finally:
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)


def summarize(records: list[dict], fps: float) -> dict:
    """Counts and minutes overall, per split, per content, per style, per corpus and per action (a
    clip of several actions counts once for each; a clip without ``actions`` counts for its content)."""
    def minutes(recs):
        return round(sum(r["length"] for r in recs) / fps / 60.0, 2)

    out = {"clips": len(records), "minutes": minutes(records), "splits": {}, "content": {}, "style": {},
           "corpus": {}, "action": {}}
    for key in ("split", "content", "style", "corpus"):
        bucket = "splits" if key == "split" else key
        for value in sorted({r.get(key, "") for r in records}):
            recs = [r for r in records if r.get(key, "") == value]
            out[bucket][value or "(none)"] = {"clips": len(recs), "minutes": minutes(recs)}
    acts = lambda r: set(r.get("actions") or [r["content"]])  # noqa: E731
    for value in sorted(set().union(*[acts(r) for r in records]) if records else ()):
        recs = [r for r in records if value in acts(r)]
        corpora = sorted({r.get("corpus", "") for r in recs})
        out["action"][value or "(none)"] = {"clips": len(recs), "minutes": minutes(recs), "corpora": corpora,
                                            "test": sum(r.get("split") == "test" for r in recs)}
    return out


def format_summary(summary: dict, skipped: list[str] = ()) -> str:
    """A plain-text table of :func:`summarize`'s figures, then each skipped file and why."""
    lines = [f"{'':<24}{'clips':>8}{'minutes':>10}",
             f"{'all':<24}{summary['clips']:>8}{summary['minutes']:>10.1f}"]
    for title, key in (("split", "splits"), ("corpus", "corpus"), ("content", "content"), ("style", "style"),
                       ("action (all corpora; a clip counts for each of its actions)", "action")):
        if key not in summary:
            continue
        lines.append(f"-- {title}")
        for name, v in summary[key].items():
            lines.append(f"{name:<24}{v['clips']:>8}{v['minutes']:>10.1f}")
    if "build_seconds" in summary:
        n = summary.get("skipped", len(skipped))
        lines.append(f"built in {summary['build_seconds']:.0f} s, {n} file{'' if n == 1 else 's'} skipped"
                     + (":" if skipped else ""))
    lines += [f"  {reason}" for reason in skipped]
    return "\n".join(lines)
