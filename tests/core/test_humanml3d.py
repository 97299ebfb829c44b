"""Tests for core.data.humanml3d on a tiny synthetic dataset in the real layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.data.humanml3d import (
    HUMANML3D_JOINT_NAMES,
    HUMANML3D_PARENTS,
    KIT_JOINT_NAMES,
    KIT_PARENTS,
    LAYOUTS,
    Caption,
    HML3DClip,
    humanml3d_summary,
    load_humanml3d,
    read_captions,
    read_mean_std,
    read_split,
)
from core.errors import DatasetError

WHOLE = "a man kicks something with his left leg.#a/DET man/NOUN kick/VERB something/PRON " \
        "with/ADP his/DET left/ADJ leg/NOUN#0.0#0.0"
PART = "the person waves.#the/DET person/NOUN wave/VERB#0.5#1.5"

SPLITS = {"train": ["000001", "M000001"], "val": ["000002"], "test": ["000003"]}
FRAMES = {"000001": 40, "M000001": 40, "000002": 30, "000003": 50}


def make_dataset(root: Path, layout: str = "humanml3d", splits=None, frames=None,
                 seed: int = 0) -> Path:
    """Write a tiny dataset in the HumanML3D / KIT-ML layout under ``root``."""
    splits = SPLITS if splits is None else splits
    frames = FRAMES if frames is None else frames
    n_joints, dim = len(LAYOUTS[layout].names), LAYOUTS[layout].dim
    rng = np.random.default_rng(seed)
    for sub in ("new_joints", "new_joint_vecs", "texts"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for clip_id, t in frames.items():
        np.save(root / "new_joints" / f"{clip_id}.npy",
                rng.standard_normal((t, n_joints, 3)).astype(np.float32))
        np.save(root / "new_joint_vecs" / f"{clip_id}.npy",
                rng.standard_normal((t - 1, dim)).astype(np.float32))
        (root / "texts" / f"{clip_id}.txt").write_text(
            f"{WHOLE}   \n\n{PART}\n  \n", encoding="utf-8")
    for name, ids in splits.items():
        (root / f"{name}.txt").write_text("\n".join(ids) + "\n", encoding="utf-8")
    all_ids = [i for ids in splits.values() for i in ids]
    (root / "all.txt").write_text("\n".join(all_ids) + "\n", encoding="utf-8")
    np.save(root / "Mean.npy", np.zeros(dim, np.float32))
    np.save(root / "Std.npy", np.ones(dim, np.float32))
    return root


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return make_dataset(tmp_path / "HumanML3D")


# -- constants ---------------------------------------------------------------

def test_layout_constants():
    assert len(HUMANML3D_JOINT_NAMES) == 22 and len(HUMANML3D_PARENTS) == 22
    assert HUMANML3D_PARENTS == (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9,
                                 12, 13, 14, 16, 17, 18, 19)
    assert HUMANML3D_JOINT_NAMES[15] == "head" and HUMANML3D_JOINT_NAMES[21] == "right_wrist"
    assert len(KIT_JOINT_NAMES) == 21 and len(KIT_PARENTS) == 21
    assert KIT_PARENTS == (-1, 0, 1, 2, 3, 3, 5, 6, 3, 8, 9, 0, 11, 12, 13, 14,
                           0, 16, 17, 18, 19)
    names, parents, fps, dim = LAYOUTS["humanml3d"]
    assert (names, parents, fps, dim) == (HUMANML3D_JOINT_NAMES, HUMANML3D_PARENTS, 20.0, 263)
    assert LAYOUTS["kit"].fps == 12.5 and LAYOUTS["kit"].dim == 251
    for parents in (HUMANML3D_PARENTS, KIT_PARENTS):
        assert all(p < j for j, p in enumerate(parents))


# -- splits and captions -----------------------------------------------------

def test_read_split(root):
    assert read_split(root, "train") == ["000001", "M000001"]
    assert read_split(str(root), "test") == ["000003"]
    assert read_split(root, "all") == ["000001", "M000001", "000002", "000003"]


def test_missing_split_lists_existing(root):
    with pytest.raises(DatasetError) as info:
        read_split(root, "train_val")
    msg = str(info.value)
    assert "train_val.txt" in msg and "train.txt" in msg and "val.txt" in msg


def test_missing_root(tmp_path):
    with pytest.raises(DatasetError, match="nope"):
        load_humanml3d(tmp_path / "nope")


def test_read_captions(root):
    caps = read_captions(root / "texts" / "000001.txt")
    assert len(caps) == 2
    whole, part = caps
    assert whole.text == "a man kicks something with his left leg."
    assert whole.tokens[:3] == ("a/DET", "man/NOUN", "kick/VERB")
    assert len(whole.tokens) == 8 and whole.words[2] == "kick" and whole.pos_tags[2] == "VERB"
    assert (whole.start, whole.end) == (0.0, 0.0) and whole.whole_clip
    assert part == Caption("the person waves.", ("the/DET", "person/NOUN", "wave/VERB"), 0.5, 1.5)
    assert not part.whole_clip


def test_nan_times_mean_whole_clip(tmp_path):
    path = tmp_path / "x.txt"
    path.write_text("someone walks.#someone/PRON walk/VERB#nan#nan\n", encoding="utf-8")
    (cap,) = read_captions(path)
    assert cap.whole_clip


@pytest.mark.parametrize("line, what", [
    ("a man walks.#a/DET man/NOUN walk/VERB#0.0", "4 '#'-separated"),
    ("a man walks.#a/DET man/NOUN#zero#1.0", "not a number"),
    ("a man walks.#a/DET man/NOUN#2.0#1.0", "not after"),
    ("a man walks.#a/DET man#0.0#0.0", "word/POS"),
    ("#a/DET#0.0#0.0", "empty"),
])
def test_malformed_caption_line(tmp_path, line, what):
    path = tmp_path / "000009.txt"
    path.write_text(f"{WHOLE}\n\n{line}\n", encoding="utf-8")
    with pytest.raises(DatasetError) as info:
        read_captions(path)
    msg = str(info.value)
    assert str(path) in msg and "line 3" in msg and what in msg


def test_empty_captions_file(tmp_path):
    path = tmp_path / "000009.txt"
    path.write_text("\n  \n", encoding="utf-8")
    with pytest.raises(DatasetError, match="000009.txt"):
        read_captions(path)


# -- loading -----------------------------------------------------------------

@pytest.mark.parametrize("split", ["train", "val", "test"])
def test_load_each_split(root, split):
    clips = load_humanml3d(root, split)
    assert [c.id for c in clips] == SPLITS[split]
    assert clips.layout == "humanml3d"
    for clip in clips:
        assert isinstance(clip, HML3DClip)
        t = FRAMES[clip.id]
        assert clip.joints.shape == (t, 22, 3) and clip.joints.dtype == np.float32
        assert clip.vecs.shape == (t - 1, 263) and clip.vecs.dtype == np.float32
        assert clip.fps == 20.0 and len(clip.captions) == 2
        assert not clip.joints.flags.writeable
    stored = np.load(root / "new_joints" / f"{SPLITS[split][0]}.npy")
    np.testing.assert_array_equal(clips[0].joints, stored)


def test_segment_slices_with_fps(root):
    clip = load_humanml3d(root, "train")[0]
    whole, part = clip.captions
    assert clip.segment(whole).shape == (40, 22, 3)
    seg = clip.segment(part)
    np.testing.assert_array_equal(seg, clip.joints[10:30])  # 0.5 s..1.5 s at 20 fps
    np.testing.assert_array_equal(clip.segment(1), seg)
    beyond = Caption("late.", (), 5.0, 6.0)
    with pytest.raises(DatasetError, match="000001"):
        clip.segment(beyond)


def test_summary_and_mean_std(root):
    clips = load_humanml3d(root, "all")
    summary = humanml3d_summary(clips)
    assert summary["clips"] == 4 and summary["captions"] == 8
    assert summary["minutes"] == pytest.approx(sum(FRAMES.values()) / 20.0 / 60.0)
    assert summary["likely_millimetres"] is False
    mean, std = read_mean_std(root, "humanml3d")
    assert mean.shape == std.shape == (263,)


def test_vecs_optional_and_required(root):
    (root / "new_joint_vecs" / "000002.npy").unlink()
    (clip,) = load_humanml3d(root, "val")
    assert clip.vecs is None
    with pytest.raises(DatasetError, match="000002.npy"):
        load_humanml3d(root, "val", require_vecs=True)


def test_vecs_same_length_accepted(root):
    np.save(root / "new_joint_vecs" / "000002.npy", np.zeros((30, 263), np.float32))
    assert load_humanml3d(root, "val")[0].vecs.shape == (30, 263)


def test_min_frames_skips_and_counts(root):
    clips = load_humanml3d(root, "all", min_frames=35)
    assert [c.id for c in clips] == ["000001", "M000001", "000003"]
    assert clips.skipped_short == ("000002",)
    with pytest.raises(DatasetError, match="val.txt"):
        load_humanml3d(root, "val", min_frames=100)


def test_kit_layout_and_auto_detection(tmp_path):
    frames = {"00001": 25, "00002": 13}
    root = make_dataset(tmp_path / "KIT-ML", layout="kit",
                        splits={"train": ["00001", "00002"]}, frames=frames)
    for layout in ("auto", "kit"):
        clips = load_humanml3d(root, "train", layout=layout, require_vecs=True)
        assert clips.layout == "kit"
        assert clips[0].joints.shape == (25, 21, 3) and clips[0].vecs.shape == (24, 251)
        assert clips[0].fps == 12.5
    # 0.5 s..1.5 s at 12.5 fps -> frames [6, 18)
    np.testing.assert_array_equal(clips[0].segment(clips[0].captions[1]), clips[0].joints[6:18])
    with pytest.raises(DatasetError) as info:
        load_humanml3d(root, "train", layout="humanml3d")
    assert "00001.npy" in str(info.value) and "21 joints" in str(info.value)


# -- bad input ---------------------------------------------------------------

def test_missing_npy_and_text_are_collected(root):
    (root / "new_joints" / "000001.npy").unlink()
    (root / "texts" / "M000001.txt").unlink()
    with pytest.raises(DatasetError) as info:
        load_humanml3d(root, "train")
    msg = str(info.value)
    assert "2 of 2 ids" in msg and "000001.npy" in msg and "M000001.txt" in msg


def test_nan_values(root):
    bad = np.zeros((30, 22, 3), np.float32)
    bad[3, 4, 1] = np.nan
    np.save(root / "new_joints" / "000002.npy", bad)
    with pytest.raises(DatasetError) as info:
        load_humanml3d(root, "val")
    assert "000002.npy" in str(info.value) and "NaN" in str(info.value)


def test_nan_in_vecs(root):
    bad = np.zeros((29, 263), np.float32)
    bad[0, 0] = np.inf
    np.save(root / "new_joint_vecs" / "000002.npy", bad)
    with pytest.raises(DatasetError, match="new_joint_vecs.*000002.npy"):
        load_humanml3d(root, "val")


def test_missing_split_file_on_load(root):
    with pytest.raises(DatasetError) as info:
        load_humanml3d(root, "dev")
    assert "dev.txt" in str(info.value) and "test.txt" in str(info.value)


def test_wrong_joint_count(root):
    np.save(root / "new_joints" / "M000001.npy", np.zeros((40, 21, 3), np.float32))
    with pytest.raises(DatasetError) as info:
        load_humanml3d(root, "train")
    msg = str(info.value)
    assert "M000001.npy" in msg and "21 joints" in msg and "22" in msg


@pytest.mark.parametrize("shape", [(40, 66), (40, 22, 2)])
def test_wrong_joint_rank(root, shape):
    np.save(root / "new_joints" / "M000001.npy", np.zeros(shape, np.float32))
    with pytest.raises(DatasetError, match="M000001.npy"):
        load_humanml3d(root, "train")


def test_wrong_feature_dim_and_length(root):
    np.save(root / "new_joint_vecs" / "000003.npy", np.zeros((49, 251), np.float32))
    with pytest.raises(DatasetError, match=r"000003\.npy.*251.*263"):
        load_humanml3d(root, "test")
    np.save(root / "new_joint_vecs" / "000003.npy", np.zeros((45, 263), np.float32))
    with pytest.raises(DatasetError, match=r"000003\.npy.*45 frames"):
        load_humanml3d(root, "test")


def test_malformed_text_through_loader(root):
    (root / "texts" / "000003.txt").write_text(f"{WHOLE}\nbroken line\n", encoding="utf-8")
    with pytest.raises(DatasetError) as info:
        load_humanml3d(root, "test")
    assert "000003.txt" in str(info.value) and "line 2" in str(info.value)


def test_unguessable_layout(root):
    np.save(root / "new_joints" / "000001.npy", np.zeros((40, 17, 3), np.float32))
    with pytest.raises(DatasetError, match="000001.npy"):
        load_humanml3d(root, "train")


def test_unknown_layout(root):
    with pytest.raises(DatasetError, match="unknown layout"):
        load_humanml3d(root, "train", layout="amass")
