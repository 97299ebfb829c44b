"""Where clips come from: the Bandai archive, a Bandai-layout folder, the extra-motion layout, a
HumanML3D folder, or any folder of BVH files with a captions file.

Every source yields :class:`RawClip` records (BVH text, or another format's motion, plus labels and
captions); the builder (:mod:`core.data.build`) turns them into features.

Captions file for a plain BVH folder (``captions.json`` or ``captions.csv``
at the folder's root; paths relative to it, ``/`` separated)::

    captions.json:  {"walks/w01.bvh": ["a person walks forward", "someone strolls"],
                     "wave.bvh": {"captions": ["a man waves"], "content": "wave", "style": "happy"}}
    captions.csv:   file,caption[,content,style]      (one row per caption)
                    walks/w01.bvh,a person walks forward
                    walks/w01.bvh,someone strolls

**The extra-motion layout** (``extra-motion.tar.xz``, or a folder holding ``accad/``, ``cmu/`` and/or
``deepmimic/``, directly or under ``extra-motion/``): other skeletons, retargeted onto the canonical
rig by the builder, with their actions and captions from :func:`core.data.captions.extra_captions`::

    accad/<Performer>_<Take>_<Action>.bvh        BVH; the action in the file name (corpus "accad")
    cmu/<subject>/<subject>.asf + <trial>.amc     ASF/AMC at 120 fps (corpus "cmu"); descriptions.csv
                                                  (trial,description) and kitml-sentences-*.json
                                                  ({trial: [{"text": [...]}, ...]}) feed the captions
    deepmimic/humanoid3d_character.txt + humanoid3d_<name>.txt   DeepMimic JSON (corpus "deepmimic")

Each clip is its own take (its own split group, :func:`core.data.build.assign_action_splits`); the
style is "" (these sources have none).  An AMC with no ASF beside it, or a DeepMimic clip with no
character file, is a :class:`SkippedFile`.

**A HumanML3D folder** (the released dataset, github.com/EricGuo5513/HumanML3D, with ``new_joints.zip``
and ``texts.zip`` unpacked; the folder itself or one holding ``HumanML3D/``)::

    new_joints/<id>.npy    (T, 22, 3) SMPL joint positions, metres, Y up, 20 fps
    texts/<id>.txt         caption#tokens#start#end, one description a line (start, end in seconds)
    train.txt, val.txt, test.txt   one id a line (optional)

Each clip is read by :mod:`core.humanml3d` (inverse kinematics from the positions onto a 22-joint
SMPL skeleton; twist about a bone cannot be seen in positions and is zero) and retargeted onto the
canonical rig by the builder (bone-map preset ``smpl``).  Corpus "humanml3d", name
``humanml3d_<id>``, captions the description lines cleaned as CMU's KIT-ML sentences are (lower case,
no final stop, repeats dropped); the whole clip has the ``0.0#0.0`` lines, and each other time range is
a clip of its own, ``humanml3d_<id>_<line>`` (the line of its first description; lines with the same
range share it), with those captions.  No content and no style: like the clips of a captions file
with no content, they are one split group (``humanml3d``); a clip and its ranges are one take and
share a split, HumanML3D's own where its lists name the id (``test.txt`` over ``val.txt`` over
``train.txt``), else the builder's.  Ids starting with ``M`` are HumanML3D's mirrored copies and are
left out (not reported: the dataset mirrors every clip itself); ``new_joint_vecs/``, ``Mean.npy`` and
``Std.npy`` are not read.  A motion file that cannot be read (not ``(T, 22, 3)`` float, a NaN, fewer
than 2 frames), a missing or malformed captions file, or a range outside the clip is a
:class:`SkippedFile` naming the file (and line).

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
import zlib
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from core.data.captions import _clean_sentence, captions_for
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
        corpus: source corpus tag (``dataset-1``, ``dataset-2``, ``folder``, ``accad``, ``cmu``,
            ``deepmimic``, ``humanml3d``).
        format: ``bvh`` (``text`` is BVH), ``asf-amc`` (``text`` is the AMC, ``skeleton_text`` the ASF),
            ``deepmimic`` (``text`` the motion JSON, ``skeleton_text`` the character file) or
            ``humanml3d`` (``positions`` the joint positions).
        skeleton_text, skeleton_path: the skeleton file of the non-BVH formats.
        actions: the clip's canonical action words in order (the extra sources), else empty.
        positions: ``(T, 22, 3)`` joint positions of a ``humanml3d`` clip (``text`` is empty), else None.
        split: the split the source gives the clip (HumanML3D's lists), else "" (the builder assigns one).
        take: clips of one take share a split (a HumanML3D clip and its sub-ranges); "": the clip's name.
    """

    name: str
    path: str
    text: str
    content: str = ""
    style: str = ""
    group: str = ""
    captions: list[str] = field(default_factory=list)
    corpus: str = ""
    format: str = "bvh"
    skeleton_text: str = ""
    skeleton_path: str = ""
    actions: list[str] = field(default_factory=list)
    positions: np.ndarray | None = None
    split: str = ""
    take: str = ""


@dataclass
class SkippedFile:
    """A BVH file of a source that gives no clip, and why (``str()``: ``"PATH: REASON"``)."""

    path: str
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


#: The corpora of the extra-motion layout.
EXTRA_CORPORA = ("accad", "cmu", "deepmimic")
DEEPMIMIC_CHARACTER = "humanoid3d_character.txt"


def default_archive() -> str:
    return os.path.normpath(DEFAULT_ARCHIVE)


def default_extra_archive() -> str:
    """``../shared/data/extra-motion.tar.xz`` beside the corpus archive."""
    return os.path.join(os.path.dirname(default_archive()), "extra-motion.tar.xz")


def count_source(source: str) -> int:
    """Number of clips a source holds (cheap for folders; lists an archive).  For a HumanML3D folder:
    the clips its captions files give (a motion file that turns out unreadable is one skip for all)."""
    if os.path.isdir(source):
        hml = humanml3d_root(source)
        if hml is not None:
            return sum(len(_humanml3d_plan(hml, i)) for i in _humanml3d_ids(hml))
        root = _extra_root(source)
        if root is not None:
            return sum(1 for rel in _extra_files_in_folder(root) if _extra_clip_kind(rel))
        return sum(1 for _ in _walk_bvh(source))
    with _open_tar(source) as tar:
        names = [m.name for m in tar if m.isfile()]
    extra = _extra_prefix(names)
    if extra is not None:
        return sum(1 for n in names if n.startswith(extra) and _extra_clip_kind(n[len(extra):]))
    return sum(1 for n in names if n.endswith(".bvh"))


def iter_source(source: str, captions_per_clip: int = 8) -> Iterator[RawClip | SkippedFile]:
    """Clips of ``source``: a ``.tar``/``.tar.xz`` in Bandai layout or the extra-motion layout, a
    folder in one of those layouts (Bandai: ``*/data/*.json`` + ``cfg/``), a HumanML3D folder
    (``new_joints/`` + ``texts/``), or a BVH folder with captions.

    Every clip file :func:`count_source` counts is yielded once: as a :class:`RawClip`, or as a
    :class:`SkippedFile` saying why it gives none.
    """
    if not os.path.exists(source):
        raise DatasetError(f"motion source {source} does not exist")
    if os.path.isdir(source):
        root = _extra_root(source)
        if humanml3d_root(source) is not None:
            yield from _iter_humanml3d(humanml3d_root(source), captions_per_clip)
        elif root is not None:
            files = {rel: (lambda p=os.path.join(root, rel): _read_bytes(p)) for rel in _extra_files_in_folder(root)}
            yield from _iter_extra(files, root + os.sep, captions_per_clip)
        elif _find_captions_file(source) is not None:
            yield from _iter_captioned_folder(source)
        else:
            yield from _iter_bandai_folder(source, captions_per_clip)
    elif _is_extra_archive(source):
        yield from _iter_extra_archive(source, captions_per_clip)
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
    corpus, content, style, take = parse_bandai_name(stem)
    if labels is not None and corpus in cfg:
        try:
            content = cfg[corpus]["content"][int(labels["content"])]
            style = cfg[corpus]["style"][int(labels["style"])]
        except (KeyError, IndexError, ValueError, TypeError):
            raise DatasetError(f"{path}: its label file has ids that {corpus}'s cfg/ does not list")
    # Each take its own draw (seeded by its number), so the takes of one label pair
    # together carry many phrasings rather than the same n.
    caps = captions_for(content, style, n=n_captions, seed=int(take) if take.isdigit() else zlib.crc32(take.encode()))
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


# --- the extra-motion layout (ACCAD BVH, CMU ASF/AMC, DeepMimic JSON) ------------------------------


def _extra_clip_kind(rel: str) -> str | None:
    """The corpus of a clip file of the layout (``rel`` below the layout root), or None (not a clip)."""
    parts = rel.split("/")
    if parts[0] == "accad" and rel.lower().endswith(".bvh"):
        return "accad"
    if parts[0] == "cmu" and rel.lower().endswith(".amc"):
        return "cmu"
    if parts[0] == "deepmimic" and rel.endswith(".txt") and parts[-1] != DEEPMIMIC_CHARACTER:
        return "deepmimic"
    return None


def _extra_prefix(names: list[str]) -> str | None:
    """The member-name prefix of the layout root in an archive (``"extra-motion/"``, ``""``), or None."""
    for n in names:
        parts = n.split("/")
        for i, part in enumerate(parts[:-1]):
            if part in EXTRA_CORPORA and i <= 1:
                return "/".join(parts[:i]) + ("/" if i else "")
    return None


def _is_extra_archive(path: str) -> bool:
    with _open_tar(path) as tar:
        for k, member in enumerate(tar):  # the layout's folders come first; a Bandai archive's never do
            if _extra_prefix([member.name + ("/x" if member.isdir() else "")]) is not None:
                return True
            if k >= 20:
                return False
    return False


def _extra_root(folder: str) -> str | None:
    for root in (folder, os.path.join(folder, "extra-motion")):
        if any(os.path.isdir(os.path.join(root, c)) for c in EXTRA_CORPORA):
            return root
    return None


def _extra_files_in_folder(root: str) -> list[str]:
    out = []
    for corpus in EXTRA_CORPORA:
        base = os.path.join(root, corpus)
        for dirpath, dirnames, files in os.walk(base):
            dirnames.sort()
            for f in sorted(files):
                out.append(os.path.relpath(os.path.join(dirpath, f), root).replace(os.sep, "/"))
    return out


def _read_bytes(path: str) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read()
    except OSError as err:
        raise DatasetError(f"cannot read {path}: {err.strerror}") from None


def _iter_extra_archive(path: str, n_captions: int) -> Iterator[RawClip | SkippedFile]:
    data: dict[str, bytes] = {}
    with _open_tar(path) as tar:
        try:
            members = [m for m in tar if m.isfile()]
            extra = _extra_prefix([m.name for m in members]) or ""
            for m in members:
                if m.name.startswith(extra):
                    data[m.name[len(extra):]] = tar.extractfile(m).read()
        except (tarfile.TarError, EOFError, OSError) as err:
            raise DatasetError(f"motion archive {path} is damaged: {err}") from None
    yield from _iter_extra({k: (lambda v=v: v) for k, v in data.items()}, f"{path}:{extra}", n_captions)


def _extra_captions():
    """:func:`core.data.captions.extra_captions`, imported when first needed (it lives in the captions
    module, which another branch brings)."""
    try:
        from core.data.captions import extra_captions
    except ImportError:
        raise DatasetError("core.data.captions has no extra_captions yet: the captions of the ACCAD, CMU "
                           "and DeepMimic clips come from it") from None
    return extra_captions


def _text(blob: bytes) -> str:
    return blob.decode("utf-8", errors="replace")


def _cmu_texts(files: dict, where: str) -> tuple[dict[str, str], dict[str, tuple[str, ...]]]:
    """CMU's ``descriptions.csv`` (trial -> description) and KIT-ML sentences (trial -> sentences)."""
    descriptions: dict[str, str] = {}
    sentences: dict[str, tuple[str, ...]] = {}
    if "cmu/descriptions.csv" in files:
        label = f"{where}cmu/descriptions.csv"
        reader = csv.DictReader(_text(files["cmu/descriptions.csv"]()).splitlines())
        if reader.fieldnames is None or not {"trial", "description"} <= set(reader.fieldnames):
            raise CaptionError(f"{label}: the first row must name the columns trial,description")
        for row_no, row in enumerate(reader, start=2):
            if not row.get("trial"):
                raise CaptionError(f"{label}, line {row_no}: empty trial column")
            descriptions[row["trial"].strip()] = " ".join((row.get("description") or "").split())
    for rel in sorted(files):
        if rel.startswith("cmu/") and "sentences" in rel and rel.endswith(".json"):
            label = f"{where}{rel}"
            try:
                data = json.loads(files[rel]())
            except json.JSONDecodeError as err:
                raise CaptionError(f"{label}, line {err.lineno}: not valid JSON ({err.msg})") from None
            if not isinstance(data, dict):
                raise CaptionError(f"{label}: expected an object trial -> [{{'text': [...]}}, ...]")
            for trial, entries in data.items():
                texts = []
                for e in entries if isinstance(entries, list) else []:
                    t = e.get("text", []) if isinstance(e, dict) else []
                    texts += [t] if isinstance(t, str) else [str(x) for x in t]
                sentences[trial] = tuple(" ".join(t.split()) for t in texts if t.strip())
    return descriptions, sentences


def _extra_clip(corpus: str, name: str, path: str, text: str, caption, n: int, **kw) -> RawClip:
    actions = [str(a) for a in caption.actions]
    content = "+".join(actions)
    return RawClip(f"{corpus}_{name}", path, text, content, "", f"{corpus}/{name}",
                   list(caption.captions)[:n] if n else list(caption.captions), corpus, actions=actions, **kw)


def _iter_extra(files: dict, where: str, n_captions: int) -> Iterator[RawClip | SkippedFile]:
    """Clips of the extra-motion layout: ``files`` maps paths below its root (``cmu/02/02_01.amc``) to
    functions that read them; ``where`` is put before those paths in messages."""
    captions = None
    descriptions, sentences = _cmu_texts(files, where)
    character = files.get(f"deepmimic/{DEEPMIMIC_CHARACTER}")
    for rel in sorted(files):
        corpus = _extra_clip_kind(rel)
        if corpus is None:
            continue
        if captions is None:
            captions = _extra_captions()
        path = f"{where}{rel}"
        stem = os.path.splitext(os.path.basename(rel))[0]

        def caption(*args, **kw):
            try:
                return captions(*args, n=n_captions, **kw), None
            except (CaptionError, ValueError) as err:  # one clip's name or text: it is reported, not fatal
                return None, SkippedFile(path, f"no captions: {err}")

        if corpus == "accad":
            cap, skip = caption("accad", stem)
            yield skip or _extra_clip("accad", stem, path, _text(files[rel]()), cap, n_captions)
        elif corpus == "cmu":
            folder = rel.rsplit("/", 1)[0]
            asfs = sorted(k for k in files if k.rsplit("/", 1)[0] == folder and k.lower().endswith(".asf"))
            if len(asfs) != 1:
                why = "no ASF skeleton beside it" if not asfs else f"{len(asfs)} ASF files beside it"
                yield SkippedFile(path, why)
                continue
            cap, skip = caption("cmu", stem, descriptions.get(stem), sentences.get(stem, ()))
            if skip is not None:
                yield skip
                continue
            yield _extra_clip("cmu", stem, path, _text(files[rel]()), cap, n_captions, format="asf-amc",
                              skeleton_text=_text(files[asfs[0]]()), skeleton_path=f"{where}{asfs[0]}")
        else:
            if character is None:
                yield SkippedFile(path, f"no {DEEPMIMIC_CHARACTER} beside it")
                continue
            name = stem[len("humanoid3d_"):] if stem.startswith("humanoid3d_") else stem
            cap, skip = caption("deepmimic", stem)
            if skip is not None:
                yield skip
                continue
            yield _extra_clip("deepmimic", name, path, _text(files[rel]()), cap, n_captions, format="deepmimic", skeleton_text=_text(character()),
                              skeleton_path=f"{where}deepmimic/{DEEPMIMIC_CHARACTER}")


# --- HumanML3D (SMPL joint positions and free-text captions) -----------------------------------

HUMANML3D_CORPUS = "humanml3d"


def humanml3d_root(folder: str) -> str | None:
    """The HumanML3D folder (``new_joints/`` and ``texts/`` in it) at ``folder`` or ``folder/HumanML3D``."""
    for root in (folder, os.path.join(folder, "HumanML3D")):
        if os.path.isdir(os.path.join(root, "new_joints")) and os.path.isdir(os.path.join(root, "texts")):
            return root
    return None


def _humanml3d_ids(root: str) -> list[str]:
    """The clip ids of ``new_joints/*.npy``, HumanML3D's own mirrored copies (``M...``) left out."""
    folder = os.path.join(root, "new_joints")
    return sorted(f[:-4] for f in os.listdir(folder)
                  if f.endswith(".npy") and not f.startswith(("M", ".")) and os.path.isfile(os.path.join(folder, f)))


def _humanml3d_splits(root: str) -> dict[str, str]:
    """``{id: split}`` of ``train.txt`` / ``val.txt`` / ``test.txt`` (those that exist); an id listed
    twice takes the later of train, val, test (a test clip never trains)."""
    out: dict[str, str] = {}
    for split in ("train", "val", "test"):
        path = os.path.join(root, f"{split}.txt")
        if os.path.isfile(path):
            for line in _read_text(path).splitlines():
                if line.strip():
                    out[line.strip()] = split
    return out


def _humanml3d_plan(root: str, clip_id: str) -> list:
    """The clips of one id by its captions file: ``[(first TextLine, [captions])]``, the whole clip
    first (if a line gives it), then one per distinct time range; or ``[SkippedFile]``."""
    from core.humanml3d import HumanML3DError, read_texts

    npy = os.path.join(root, "new_joints", f"{clip_id}.npy")
    txt = os.path.join(root, "texts", f"{clip_id}.txt")
    if not os.path.isfile(txt):
        return [SkippedFile(npy, f"no captions file texts/{clip_id}.txt beside it")]
    try:
        lines = read_texts(txt)
    except HumanML3DError as err:
        where = txt if err.line is None else f"{txt}, line {err.line}"
        return [SkippedFile(where, err.detail)]
    if not lines:
        return [SkippedFile(txt, "has no caption")]
    ranges: dict[tuple[float, float], tuple] = {}
    for tl in sorted(lines, key=lambda tl: not tl.whole):  # the whole clip first; stable
        ranges.setdefault((tl.start, tl.end), (tl, []))[1].append(tl.caption)
    return list(ranges.values())


def _humanml3d_captions(captions: list[str], n: int) -> list[str]:
    """Free-text captions in the caption convention (as CMU's KIT-ML sentences), repeats dropped, at most ``n``."""
    out = list(dict.fromkeys(c for c in (_clean_sentence(c) for c in captions) if c))
    return out[:n] if n else out


def _iter_humanml3d(root: str, n_captions: int) -> Iterator[RawClip | SkippedFile]:
    """The clips of a HumanML3D folder: per id, the whole clip (its ``0#0`` captions) and one clip per
    time range of its captions (``<name>_<line>``), all of one take."""
    from core.humanml3d import FPS, HumanML3DError, read_positions

    splits = _humanml3d_splits(root)
    for clip_id in _humanml3d_ids(root):
        plan = _humanml3d_plan(root, clip_id)
        if isinstance(plan[0], SkippedFile):
            yield plan[0]
            continue
        npy = os.path.join(root, "new_joints", f"{clip_id}.npy")
        try:
            positions = read_positions(npy)
        except HumanML3DError as err:
            yield SkippedFile(npy, err.detail)
            continue
        name = f"{HUMANML3D_CORPUS}_{clip_id}"
        T = positions.shape[0]
        labels = dict(group=HUMANML3D_CORPUS, corpus=HUMANML3D_CORPUS, format="humanml3d",
                      split=splits.get(clip_id, ""), take=name)
        for first, captions in plan:
            caps = _humanml3d_captions(captions, n_captions)
            if first.whole:
                yield RawClip(name, npy, "", captions=caps, positions=positions, **labels)
                continue
            a, b = first.frames(FPS)
            b = min(b, T)
            where = f"{os.path.join(root, 'texts', clip_id)}.txt, line {first.line}"
            if b - a < 2:
                yield SkippedFile(where, f"its range {first.start:g}-{first.end:g} s holds fewer than 2 of the "
                                         f"clip's frames ({T} frames, {T / FPS:g} s at {FPS:g} fps)")
                continue
            yield RawClip(f"{name}_{first.line}", f"{npy}, frames {a}-{b}", "", captions=caps,
                          positions=positions[a:b], **labels)
