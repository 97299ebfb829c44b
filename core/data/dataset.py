"""Read a dataset cache made by :mod:`core.data.build`.

The features are memory-mapped and every clip's are a view of the file (a mirror image's are
made from it a window at a time, :class:`MirroredFeatures`), so the training processes on one
machine share one copy of the cache in the page cache instead of loading one each.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from core.data.build import FORMAT_VERSION
from core.data.captions import mirror_caption, mirror_label
from core.errors import DatasetError
from core.features import FeatureLayout, Normalizer, decode, mirror_indices
from core.motion import Motion
from core.skeleton import Skeleton


class MirroredFeatures:
    """The features ``(T, D)`` of a clip's mirror image (:func:`core.features.mirror_features`),
    made from ``base``, the clip's rows of the memory-mapped cache, when they are read: a window
    ``f[a:b]`` (or a frame, ``f[t]``) mirrors only its frames, so no mirrored copy of the cache is
    held.  It reads like a read-only array: ``len``, ``shape``, ``dtype``, slicing, ``np.asarray``;
    anything else (``f[:, k]``, ``f.mean(0)``) is done on the whole mirrored array.
    """

    def __init__(self, base: np.ndarray, perm: np.ndarray, sign: np.ndarray):
        self.base, self._perm, self._sign = base, perm, sign

    def _mirror(self, f: np.ndarray) -> np.ndarray:
        return (f[..., self._perm] * self._sign).astype(f.dtype)  # as mirror_features does

    @property
    def shape(self) -> tuple[int, ...]:
        return self.base.shape

    @property
    def dtype(self):
        return self.base.dtype

    @property
    def ndim(self) -> int:
        return self.base.ndim

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, key):
        if isinstance(key, (slice, int, np.integer)):
            return self._mirror(self.base[key])
        return np.asarray(self)[key]

    def __array__(self, dtype=None, copy=None):
        out = self._mirror(np.asarray(self.base))
        return out if dtype is None else out.astype(dtype)

    def __getattr__(self, name):
        if name.startswith("_") or name == "base":
            raise AttributeError(name)
        return getattr(np.asarray(self), name)


@dataclass(frozen=True, eq=False)
class Clip:
    """One clip of the cache (or its mirror image).

    Attributes:
        features: ``(T, D)`` float32, unnormalised: a view of the memory-mapped cache, or for a
            mirror image a :class:`MirroredFeatures` of it.
        segments: top-W ``(t_s, t_e)`` frame pairs, best first.
    """

    name: str
    split: str
    content: str
    style: str
    captions: tuple[str, ...]
    features: np.ndarray
    segments: tuple[tuple[int, int], ...]
    mirrored: bool = False


class MotionDataset:
    """Features, captions, splits and statistics of a dataset cache folder."""

    def __init__(self, root: str):
        self.root = root
        meta_path = os.path.join(root, "meta.json")
        if not os.path.exists(meta_path):
            raise DatasetError(f"{root} is not a dataset cache (no meta.json); "
                               "build one with: python -m core data build")
        with open(meta_path) as fh:
            self.meta = json.load(fh)
        if self.meta.get("format_version") != FORMAT_VERSION:
            raise DatasetError(f"{root} was built by another version (format "
                               f"{self.meta.get('format_version')}, need {FORMAT_VERSION}); rebuild it")
        with open(os.path.join(root, "clips.json")) as fh:
            self.records = json.load(fh)
        self.features = np.load(os.path.join(root, "features.npy"), mmap_mode="r")
        with np.load(os.path.join(root, "stats.npz")) as st:
            self.normalizer = Normalizer(st["mean"], st["std"])
        self.skeleton = Skeleton.from_dict(self.meta["skeleton"])
        lay = self.meta["layout"]
        self.layout = FeatureLayout(lay["num_joints"], tuple(lay["contact_joints"]))
        self.fps = float(self.meta["fps"])
        self._mirror = None  # (perm, sign) of mirror_indices, made the first time a mirror image is asked for

    def clips(self, split: str | None = None, mirror: bool = False) -> list[Clip]:
        """Clips of ``split`` (all when None); ``mirror`` adds each clip's mirror image."""
        out = []
        if mirror and self._mirror is None:
            self._mirror = mirror_indices(self.skeleton)
        for r in self.records:
            if split is not None and r["split"] != split:
                continue
            f = np.asarray(self.features[r["start"]: r["start"] + r["length"]])
            segs = tuple((int(a), int(b)) for a, b, _ in r["segments"])
            clip = Clip(r["name"], r["split"], r["content"], r["style"], tuple(r["captions"]), f, segs)
            out.append(clip)
            if mirror:
                out.append(Clip(r["name"] + "#mirror", r["split"],
                                mirror_label(r["content"]) if r["content"] else "", r["style"],
                                tuple(mirror_caption(c) for c in r["captions"]),
                                MirroredFeatures(f, *self._mirror), segs, True))
        return out

    def motion(self, clip: Clip) -> Motion:
        return decode(clip.features, self.skeleton, self.fps)
