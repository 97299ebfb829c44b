"""Where clips come from: the Bandai archive, a Bandai-layout folder, or any
folder of BVH files with a captions file.

Every source yields :class:`RawClip` records (BVH text plus labels and
captions); the builder (:mod:`core.data.build`) turns them into features.

Captions file for a plain BVH folder (``captions.json`` or ``captions.csv``
at the folder's root; paths relative to it, ``/`` separated)::

    captions.json:  {"walks/w01.bvh": ["a person walks forward", "someone strolls"],
                     "wave.bvh": {"captions": ["a man waves"], "content": "wave", "style": "happy"}}
    captions.csv:   file,caption[,content,style]      (one row per caption)
                    walks/w01.bvh,a person walks forward
                    walks/w01.bvh,someone strolls

A file listed with no caption, or a listed file that does not exist, is an
error naming the captions file; BVH files that are not listed (and, in the
Bandai layout, BVH files with no label file) are yielded as
:class:`SkippedFile` records, which the builder counts and reports.
"""

from __future__ import annotations

import csv
import json
import os
import posixpath
import tarfile
from dataclasses import dataclass, field
from typing import Iterator

from core.data.captions import captions_for
from core.errors import CaptionError, DatasetError

DEFAULT_ARCHIVE = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), os.pardir, "shared", "data", "bandai-namco-motion.tar.xz")


@dataclass
class RawClip:
    """One clip before conversion.

    Attributes:
        name: unique id (file stem), e.g. ``dataset-2_walk_normal_001``.
        path: where it came from (archive member or file), for messages.
        text: BVH text.
        content, style: labels ("" when unknown).
        group: clips of one group share content and style; splits are made per group.
        captions: captions (made from the labels when the source has none).
        corpus: source corpus tag (``dataset-1``, ``dataset-2``, ``folder``).
    """

    name: str
    path: str
    text: str
    content: str = ""
    style: str = ""
    group: str = ""
    captions: list[str] = field(default_factory=list)
    corpus: str = ""


@dataclass
class SkippedFile:
    """A BVH file of a source that gives no clip, and why (``str()``: ``"PATH: REASON"``)."""

    path: str
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


def default_archive() -> str:
    return os.path.normpath(DEFAULT_ARCHIVE)


def count_source(source: str) -> int:
    """Number of BVH clips a source holds (cheap for folders; lists an archive)."""
    if os.path.isdir(source):
        return sum(1 for _ in _walk_bvh(source))
    with _open_tar(source) as tar:
        return sum(1 for m in tar if m.name.endswith(".bvh"))


def iter_source(source: str, captions_per_clip: int = 8) -> Iterator[RawClip | SkippedFile]:
    """Clips of ``source``: a ``.tar``/``.tar.xz`` in Bandai layout, a folder in
    Bandai layout (``*/data/*.json`` + ``cfg/``), or a BVH folder with captions.

    Every BVH file :func:`count_source` counts is yielded once: as a :class:`RawClip`, or as a
    :class:`SkippedFile` saying why it gives none.
    """
    if not os.path.exists(source):
        raise DatasetError(f"motion source {source} does not exist")
    if os.path.isdir(source):
        if _find_captions_file(source) is not None:
            yield from _iter_captioned_folder(source)
        else:
            yield from _iter_bandai_folder(source, captions_per_clip)
    else:
        yield from _iter_bandai_archive(source, captions_per_clip)


# --- Bandai layout ---------------------------------------------------------


def parse_bandai_name(stem: str) -> tuple[str, str, str, str]:
    """``dataset-2_walk-turn-left_normal_012`` -> (corpus, content, style, take)."""
    parts = stem.split("_")
    if len(parts) != 4:
        raise DatasetError(f"{stem}: not a Bandai clip name (dataset-N_content_style_take)")
    return parts[0], parts[1], parts[2], parts[3]


def _bandai_clip(stem: str, path: str, text: str, labels: dict | None, cfg: dict[str, dict],
                 n_captions: int) -> RawClip:
    corpus, content, style, _take = parse_bandai_name(stem)
    if labels is not None and corpus in cfg:
        try:
            content = cfg[corpus]["content"][int(labels["content"])]
            style = cfg[corpus]["style"][int(labels["style"])]
        except (KeyError, IndexError, ValueError, TypeError):
            raise DatasetError(f"{path}: its label file has ids that {corpus}'s cfg/ does not list")
    caps = captions_for(content, style, n=n_captions, seed=0)
    return RawClip(stem, path, text, content, style, f"{corpus}/{content}/{style}", caps, corpus)


def _parse_cfg(text: str, corpus: str) -> list[str]:
    names = [line.strip() for line in text.splitlines() if line.strip()]
    prefix = corpus + "_"
    return [n[len(prefix):] if n.startswith(prefix) else n for n in names]


def _open_tar(path: str) -> tarfile.TarFile:
    try:
        return tarfile.open(path, "r:*")
    except (tarfile.TarError, OSError) as err:
        raise DatasetError(f"cannot open motion archive {path}: {err}") from None


def iter_archive_bvh(archive: str, names: set[str] | None = None) -> Iterator[tuple[str, str, str]]:
    """``(stem, member, text)`` of the BVH members of a tar archive, in archive order.

    Args:
        archive: ``.tar`` / ``.tar.xz`` path; members are streamed, nothing is unpacked.
        names: only these clip names (file stems) when given; the scan stops
            once all of them were found.
    """
    wanted = set(names) if names is not None else None
    with _open_tar(archive) as tar:
        try:
            for member in tar:
                stem, ext = os.path.splitext(os.path.basename(member.name))
                if not member.isfile() or ext != ".bvh" or (wanted is not None and stem not in wanted):
                    continue
                yield stem, member.name, tar.extractfile(member).read().decode("utf-8", errors="replace")
                if wanted is not None:
                    wanted.discard(stem)
                    if not wanted:
                        return
        except (tarfile.TarError, EOFError, OSError) as err:
            raise DatasetError(f"motion archive {archive} is damaged: {err}") from None


def read_archive_clip(archive: str, name: str) -> tuple[str, str]:
    """Text of one clip of a corpus archive, streamed (the scan stops at the clip).

    Args:
        name: the clip's file name with or without ``.bvh`` (``dataset-2_walk_normal_001``).
    Returns:
        ``(text, label)``, the label ``archive:member`` for messages.
    """
    stem = os.path.splitext(os.path.basename(name))[0] if name.endswith(".bvh") else os.path.basename(name)
    if not os.path.isfile(archive):
        raise DatasetError(f"{archive}: no such corpus archive (give one with --corpus)")
    for _stem, member, text in iter_archive_bvh(archive, {stem}):
        return text, f"{archive}:{member}"
    raise DatasetError(f"{archive} has no clip named {stem + '.bvh'!r}")


def _iter_bandai_archive(path: str, n_captions: int) -> Iterator[RawClip]:
    cfg: dict[str, dict] = {}
    pending_bvh: dict[str, tuple[str, str]] = {}
    pending_json: dict[str, dict] = {}
    with _open_tar(path) as tar:
        try:
            for member in tar:
                if not member.isfile():
                    continue
                base = os.path.basename(member.name)
                stem, ext = os.path.splitext(base)
                if member.name.endswith("cfg/content_label.txt") or member.name.endswith("cfg/style_label.txt"):
                    corpus = "dataset-" + member.name.split("Motiondataset-")[1].split("/")[0]
                    kind = "content" if "content" in base else "style"
                    text = tar.extractfile(member).read().decode("utf-8")
                    cfg.setdefault(corpus, {})[kind] = _parse_cfg(text, corpus)
                elif ext == ".bvh":
                    text = tar.extractfile(member).read().decode("utf-8", errors="replace")
                    pending_bvh[stem] = (f"{path}:{member.name}", text)
                elif ext == ".json" and "/data/" in member.name:
                    try:
                        pending_json[stem] = json.loads(tar.extractfile(member).read())
                    except json.JSONDecodeError as err:
                        raise DatasetError(f"{path}:{member.name}: label file is not JSON ({err})") from None
                else:
                    continue
                # Emit clips whose BVH, labels and cfg have all arrived.
                for s in list(pending_bvh):
                    corpus = s.split("_")[0]
                    if s in pending_json and len(cfg.get(corpus, {})) == 2:
                        where, text = pending_bvh.pop(s)
                        yield _bandai_clip(s, where, text, pending_json.pop(s), cfg, n_captions)
        except (tarfile.TarError, EOFError, OSError) as err:
            raise DatasetError(f"motion archive {path} is damaged: {err}") from None
    # Clips without a label file: labels come from the file name.
    for s, (where, text) in pending_bvh.items():
        yield _bandai_clip(s, where, text, None, cfg, n_captions)


def _walk_bvh(root: str) -> Iterator[str]:
    for dirpath, dirnames, files in os.walk(root):
        dirnames.sort()
        for f in sorted(files):
            if f.lower().endswith(".bvh"):
                yield os.path.join(dirpath, f)


def _read_text(path: str) -> str:
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            return fh.read()
    except OSError as err:
        raise DatasetError(f"cannot read {path}: {err.strerror}") from None


def _iter_bandai_folder(root: str, n_captions: int) -> Iterator[RawClip]:
    cfg: dict[str, dict] = {}
    for dirpath, _dirs, files in os.walk(root):
        if os.path.basename(dirpath) == "cfg" and "Motiondataset-" in dirpath:
            corpus = "dataset-" + dirpath.split("Motiondataset-")[1].split(os.sep)[0]
            for kind in ("content", "style"):
                f = os.path.join(dirpath, f"{kind}_label.txt")
                if os.path.exists(f):
                    cfg.setdefault(corpus, {})[kind] = _parse_cfg(_read_text(f), corpus)
    found = False
    for path in _walk_bvh(root):
        stem = os.path.splitext(os.path.basename(path))[0]
        label_path = os.path.splitext(path)[0] + ".json"
        if not os.path.exists(label_path):
            yield SkippedFile(path, f"no label file {os.path.basename(label_path)} beside it")
            continue
        try:
            labels = json.loads(_read_text(label_path))
        except json.JSONDecodeError as err:
            raise DatasetError(f"{label_path}: label file is not JSON ({err})") from None
        found = True
        yield _bandai_clip(stem, path, _read_text(path), labels, cfg, n_captions)
    if not found:
        raise DatasetError(
            f"{root} has neither a captions file (captions.json or captions.csv) nor Bandai-style "
            "label files (<clip>.json beside each <clip>.bvh); see core/data/sources.py for the format"
        )


# --- plain folder with a captions file ---------------------------------------


def _find_captions_file(root: str) -> str | None:
    for name in ("captions.json", "captions.csv"):
        p = os.path.join(root, name)
        if os.path.exists(p):
            return p
    return None


def read_captions_file(path: str) -> dict[str, dict]:
    """``{relative_path: {"captions": [...], "content": str, "style": str}}``."""
    entries: dict[str, dict] = {}
    if path.endswith(".json"):
        try:
            data = json.loads(_read_text(path))
        except json.JSONDecodeError as err:
            raise CaptionError(f"{path}: not valid JSON ({err})") from None
        if not isinstance(data, dict):
            raise CaptionError(f"{path}: expected an object mapping file -> captions")
        for key, value in data.items():
            if isinstance(value, str):
                value = [value]
            if isinstance(value, list):
                value = {"captions": value}
            if not isinstance(value, dict) or not isinstance(value.get("captions", []), list):
                raise CaptionError(f"{path}: entry {key!r} must be a caption list or an object with 'captions'")
            entries[key] = {"captions": [str(c) for c in value.get("captions", [])],
                            "content": str(value.get("content", "")), "style": str(value.get("style", ""))}
    else:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or not {"file", "caption"} <= set(reader.fieldnames):
                raise CaptionError(f"{path}: the first row must name the columns file,caption[,content,style]")
            for row_no, row in enumerate(reader, start=2):
                if not row.get("file"):
                    raise CaptionError(f"{path}, line {row_no}: empty file column")
                e = entries.setdefault(row["file"], {"captions": [], "content": "", "style": ""})
                if (row.get("caption") or "").strip():
                    e["captions"].append(row["caption"])
                e["content"] = row.get("content") or e["content"]
                e["style"] = row.get("style") or e["style"]
    for key, e in entries.items():
        e["captions"] = [" ".join(c.split()) for c in e["captions"] if c.strip()]
        if not e["captions"]:
            raise CaptionError(f"{path}: {key!r} has no caption")
    if not entries:
        raise CaptionError(f"{path}: lists no clips")
    return entries


def _iter_captioned_folder(root: str) -> Iterator[RawClip | SkippedFile]:
    cap_path = _find_captions_file(root)
    entries = read_captions_file(cap_path)
    missing = [k for k in entries if not os.path.isfile(os.path.join(root, k))]
    if missing:
        raise CaptionError(
            f"{cap_path} names {len(missing)} file(s) that do not exist under {root}: "
            + ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
        )
    listed = {posixpath.normpath(k.replace("\\", "/")) for k in entries}
    for path in _walk_bvh(root):
        if os.path.relpath(path, root).replace(os.sep, "/") not in listed:
            yield SkippedFile(path, f"not listed in {cap_path}")
    for key in sorted(entries):
        e = entries[key]
        path = os.path.join(root, key)
        stem = os.path.splitext(key.replace("\\", "/"))[0].replace("/", "__")
        group = f"{e['content']}/{e['style']}" if e["content"] else "all"
        yield RawClip(stem, path, _read_text(path), e["content"], e["style"], group,
                      list(e["captions"]), "folder")
