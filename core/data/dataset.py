"""Read a dataset cache made by :mod:`core.data.build`."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from core.data.build import FORMAT_VERSION
from core.data.captions import mirror_caption, mirror_label
from core.errors import DatasetError
from core.features import FeatureLayout, Normalizer, decode, mirror_features
from core.motion import Motion
from core.skeleton import Skeleton


@dataclass(frozen=True, eq=False)
class Clip:
    """One clip of the cache (or its mirror image).

    Attributes:
        features: ``(T, D)`` float32, unnormalised.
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

    def clips(self, split: str | None = None, mirror: bool = False) -> list[Clip]:
        """Clips of ``split`` (all when None); ``mirror`` adds each clip's mirror image."""
        out = []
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
                                mirror_features(f, self.skeleton), segs, True))
        return out

    def motion(self, clip: Clip) -> Motion:
        return decode(clip.features, self.skeleton, self.fps)
