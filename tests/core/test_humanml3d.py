"""HumanML3D reader (``core/humanml3d.py``) and source (``core/data/sources.py``): clips made here by
forward kinematics of a known SMPL-like skeleton (smooth joint angles, walking forward), read back by
inverse kinematics, put on the canonical rig, and built into a cache alone and beside a Bandai folder."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

import rigs
import synth
from core.data.build import BuildConfig, DatasetBuild
from core.data.dataset import MotionDataset
from core.data.sources import RawClip, SkippedFile, count_source, iter_source
from core.errors import MotionError
from core.humanml3d import (FPS, JOINT_NAMES, PARENTS, HumanML3DError, parse_texts, positions_motion,
                            read_humanml3d)
from core.motion import Motion
from core.retarget import is_canonical, motion_to_canonical
from core.rotations import axis_angle_to_matrix
from core.skeleton import Skeleton, forward_kinematics
from core.train.common import licence_note

#: SMPL-like rest joint positions (metres, Y up, facing +Z, left at +X): hips below and beside the
#: pelvis, collars above and beside spine3, a sloping foot, the head forward of the neck.
_REST = {
    "pelvis": (0, 0.93, 0), "left_hip": (0.06, 0.84, -0.01), "right_hip": (-0.06, 0.84, -0.01),
    "spine1": (0, 1.04, -0.01), "left_knee": (0.1, 0.46, 0.0), "right_knee": (-0.1, 0.46, 0.0),
    "spine2": (0, 1.17, 0.01), "left_ankle": (0.09, 0.08, -0.04), "right_ankle": (-0.09, 0.08, -0.04),
    "spine3": (0, 1.22, 0.02), "left_foot": (0.11, 0.02, 0.08), "right_foot": (-0.11, 0.02, 0.08),
    "neck": (0, 1.43, -0.01), "left_collar": (0.07, 1.34, 0.0), "right_collar": (-0.07, 1.34, 0.0),
    "head": (0, 1.5, 0.04), "left_shoulder": (0.17, 1.36, -0.01), "right_shoulder": (-0.17, 1.36, -0.01),
    "left_elbow": (0.43, 1.35, -0.03), "right_elbow": (-0.43, 1.35, -0.03),
    "left_wrist": (0.68, 1.36, -0.03), "right_wrist": (-0.68, 1.36, -0.03),
}


def _skeleton() -> Skeleton:
    pos = np.array([_REST[n] for n in JOINT_NAMES], np.float64)
    offsets = pos.copy()
    offsets[1:] -= pos[list(PARENTS[1:])]
    return Skeleton(JOINT_NAMES, PARENTS, offsets)


def _positions(frames: int = 40, seed: int = 0, heading: float = 0.0, speed: float = 1.0) -> np.ndarray:
    """``(T, 22, 3)`` float32: FK of :func:`_skeleton` with every joint turning smoothly (sines of
    0.1-0.4 rad about all three axes, twist included), the body walking ``speed`` m/s along ``heading``
    (radians about +Y from +Z) and bobbing 2 cm."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / FPS
    amp, freq, phase = rng.uniform(0.1, 0.4, (22, 3)), rng.uniform(0.5, 2.0, (22, 3)), rng.uniform(0, 6.3, (22, 3))
    rotvec = amp * np.sin(2 * np.pi * freq * t[:, None, None] + phase)  # (T, 22, 3)
    rotvec[:, 0] = 0.3 * rotvec[:, 0] + np.array([0.0, heading, 0.0])
    forward = np.array([np.sin(heading), 0.0, np.cos(heading)])
    root = np.array([0.0, 0.93, 0.0]) + speed * t[:, None] * forward + 0.02 * np.sin(4 * np.pi * t)[:, None] * [0, 1, 0]
    return forward_kinematics(_skeleton(), axis_angle_to_matrix(rotvec), root)[0].astype(np.float32)


def _humanml3d_folder(root, lists: bool = True):
    """new_joints/ + texts/: 000001 (a whole-clip line, a time-range line), 000002 (two whole-clip
    lines, one a repeat after cleaning), 000003, M000001 (HumanML3D's mirror copy), 000004 (a NaN),
    000005 (21 joints); train/test lists when ``lists``."""
    (root / "new_joints").mkdir(parents=True)
    (root / "texts").mkdir()
    for k, clip_id in enumerate(("000001", "000002", "000003", "M000001")):
        np.save(root / "new_joints" / f"{clip_id}.npy", _positions(40, seed=k))
    nan = _positions(40, seed=4)
    nan[7, 3, 1] = np.nan
    np.save(root / "new_joints" / "000004.npy", nan)
    np.save(root / "new_joints" / "000005.npy", _positions(40, seed=5)[:, :21])
    (root / "texts" / "000001.txt").write_text(
        "A person walks forward.#a/DET person/NOUN walk/VERB forward/ADV#0.0#0.0\n"
        "person kicks with the LEFT leg#person/NOUN kick/VERB#0.5#1.5\n")
    (root / "texts" / "000002.txt").write_text(
        "someone strolls  ahead#someone/PRON stroll/VERB#0.0#0.0\n"
        "Someone strolls ahead!#someone/PRON stroll/VERB#nan#nan\n"
        "a man jumps#a/DET man/NOUN jump/VERB#10.0#12.0\n")  # after the clip's end: reported
    for clip_id in ("000003", "M000001", "000004", "000005"):
        (root / "texts" / f"{clip_id}.txt").write_text("a person walks#a/DET person/NOUN walk/VERB#0.0#0.0\n")
    if lists:
        (root / "train.txt").write_text("000001\nM000001\n000002\n000004\n000005\n")
        (root / "test.txt").write_text("000003\n")
    (root / "Mean.npy").write_bytes(b"ignored")
    return str(root)


@pytest.fixture(scope="module")
def canonical_rig():
    """The canonical rig of the synthetic Bandai-like clips (tests/synth.py)."""
    return Motion.from_bvh(synth.bandai_like_bvh(frames=2)).skeleton


# --- the reader --------------------------------------------------------------------------------

def test_reading_a_clip_reproduces_its_joint_positions(tmp_path):
    P = _positions(60, seed=1)
    np.save(tmp_path / "000001.npy", P)
    motion = read_humanml3d(tmp_path / "000001.npy")
    assert motion.skeleton.names == JOINT_NAMES and motion.fps == 20.0 and motion.num_frames == 60
    err = np.linalg.norm(motion.positions() - P, axis=-1)  # (T, 22) metres
    assert err.max() < 1e-3, err.max()  # 1 mm asked; float32 input gives 3.9e-7 m (measured)
    # the skeleton is the clip's: bone lengths of the FK skeleton, the rest pose standing on y = 0
    sk = _skeleton()
    assert np.allclose(np.linalg.norm(motion.skeleton.offsets[1:], axis=-1),
                       np.linalg.norm(sk.offsets[1:], axis=-1), atol=1e-5)
    rest = motion.skeleton.rest_positions()
    assert abs(rest[:, 1].min()) < 1e-9 and rest[0, 1] > 0.8
    assert rest[JOINT_NAMES.index("left_wrist"), 0] > 0.5 > -0.5 > rest[JOINT_NAMES.index("right_wrist"), 0]


def test_one_child_joints_turn_by_a_swing_and_leaves_keep_their_parents_frame():
    motion = positions_motion(_positions(20, seed=2))
    L, off = motion.rotations, motion.skeleton.offsets
    for j, name in enumerate(JOINT_NAMES):
        kids = [c for c, p in enumerate(PARENTS) if p == j]
        if not kids:  # feet, head, wrists: no direction of their own, no turn
            assert np.allclose(L[:, j], np.eye(3)), name
        elif len(kids) == 1 and j != 0:  # the axis of a swing is at right angles to the rest bone: no twist
            axis = np.stack([L[:, j, 2, 1] - L[:, j, 1, 2], L[:, j, 0, 2] - L[:, j, 2, 0],
                             L[:, j, 1, 0] - L[:, j, 0, 1]], axis=-1)  # (T, 3): 2 sin(angle) * axis
            assert np.abs(axis @ off[kids[0]]).max() < 1e-9, name


@pytest.mark.parametrize("heading_deg", [0.0, 90.0])
def test_on_the_canonical_rig_it_stands_up_and_faces_where_it_walks(canonical_rig, heading_deg):
    h = np.radians(heading_deg)
    motion = positions_motion(_positions(40, seed=3, heading=h))
    canon, bone_map = motion_to_canonical(motion, canonical_rig)
    assert bone_map.family == "smpl" and bone_map.unfilled == ()
    assert bone_map["UpperArm_L"] == "left_shoulder" and bone_map["Shoulder_L"] == "left_collar"
    assert bone_map["Toes_R"] == "right_foot" and bone_map["Chest"] == "spine3"
    # faces its heading (the canonical forward, +Z, turned by it) and walks that way
    yaw = np.degrees(canon.heading())
    assert np.abs((yaw - heading_deg + 180) % 360 - 180).max() < 10, yaw
    P = canon.positions()
    N = canon.skeleton.names
    travel = (P[-1, 0] - P[0, 0])[[0, 2]]  # 39 steps of 1/20 s at 1 m/s = 1.95 m, scaled by the ratio of leg lengths
    assert np.allclose(travel / np.linalg.norm(travel), [np.sin(h), np.cos(h)], atol=0.02), travel
    assert 1.6 < np.linalg.norm(travel) < 2.4
    # upright: the head well above the hips, the feet below them, the left hip on the body's left
    assert ((P[:, N.index("Head"), 1] - P[:, 0, 1]) > 0.3).all()
    assert (P[:, N.index("Foot_L"), 1] < P[:, 0, 1] - 0.5).all()
    left = np.array([np.cos(h), 0.0, -np.sin(h)])  # the body's left (+X when facing +Z)
    assert ((P[:, N.index("UpperLeg_L")] - P[:, N.index("UpperLeg_R")]) @ left > 0.05).all()
    # every mapped bone points where the clip's does
    pairs = [("UpperLeg_L", "LowerLeg_L"), ("LowerLeg_L", "Foot_L"), ("Foot_R", "Toes_R"), ("Chest", "Neck"),
             ("Shoulder_L", "UpperArm_L"), ("UpperArm_L", "LowerArm_L"), ("LowerArm_R", "Hand_R"), ("Neck", "Head")]
    angles = rigs.direction_angles(motion, bone_map, canon, pairs)
    assert len(angles) == len(pairs) and max(a.max() for a in angles.values()) < 1.0


def test_a_standing_rest_pose_stands_on_the_floor_of_the_canonical_rig(canonical_rig):
    P = np.repeat(_skeleton().rest_positions()[None], 5, axis=0)
    canon, _ = motion_to_canonical(positions_motion(P), canonical_rig)
    Pc = canon.positions()[0]
    N = canon.skeleton.names
    for side in "LR":  # a flat foot: ankle above the toes, both near the floor
        assert 0.0 < Pc[N.index(f"Toes_{side}"), 1] < Pc[N.index(f"Foot_{side}"), 1] < 0.15
    assert 0.8 < Pc[0, 1] < 1.05


@pytest.mark.parametrize("array, says", [
    (np.zeros((10, 21, 3), np.float32), "shape (10, 21, 3)"),
    (np.zeros((10, 22), np.float32), "shape (10, 22)"),
    (np.zeros((10, 22, 3), np.int64), "int64"),
    (np.zeros((1, 22, 3), np.float32), "1 frame"),
])
def test_a_file_that_is_not_a_clip_is_refused_naming_it(tmp_path, array, says):
    np.save(tmp_path / "bad.npy", array)
    with pytest.raises(HumanML3DError, match=re.escape(says)) as info:
        read_humanml3d(tmp_path / "bad.npy")
    assert isinstance(info.value, MotionError) and str(tmp_path / "bad.npy") in str(info.value)


def test_nan_and_a_file_that_is_not_numpy_are_refused(tmp_path):
    P = _positions(10)
    P[3, 5, 0] = np.inf
    np.save(tmp_path / "inf.npy", P)
    with pytest.raises(HumanML3DError, match="inf.npy: frame 3 has a NaN or infinite value"):
        read_humanml3d(tmp_path / "inf.npy")
    (tmp_path / "text.npy").write_text("not an array")
    with pytest.raises(HumanML3DError, match="text.npy: not a numpy array file"):
        read_humanml3d(tmp_path / "text.npy")


def test_caption_lines():
    lines = parse_texts("a man walks#a/DET man/NOUN walk/VERB#0.0#0.0\n\n"
                        "he turns#he/PRON turn/VERB#1.25#3.0\n"
                        "he waits#he/PRON wait/VERB#nan#nan\n")
    assert [(tl.caption, tl.whole, tl.line) for tl in lines] == [("a man walks", True, 1), ("he turns", False, 3),
                                                                 ("he waits", True, 4)]
    assert lines[1].frames() == (25, 60)
    for bad, says in (("no fields here", "expected caption#tokens#start#end"),
                      ("a man#tok#one#2.0", "start and end must be seconds"), ("a man#tok#3.0#2.0", "the range 3-2 s is not"),
                      ("#tok#0.0#0.0", "has no caption")):
        with pytest.raises(HumanML3DError, match=re.escape(f"t.txt, line 2: {says}")):
            parse_texts("ok#ok/ADJ#0.0#0.0\n" + bad, "t.txt")


# --- the source and the build ------------------------------------------------------------------

def test_the_source_yields_whole_clips_ranges_and_skips(tmp_path):
    root = _humanml3d_folder(tmp_path / "HumanML3D")
    items = list(iter_source(str(tmp_path)))  # the folder above HumanML3D/ works too
    clips = {c.name: c for c in items if isinstance(c, RawClip)}
    skipped = [str(s) for s in items if isinstance(s, SkippedFile)]
    assert sorted(clips) == ["humanml3d_000001", "humanml3d_000001_2", "humanml3d_000002", "humanml3d_000003"]
    assert count_source(root) == len(items) == 7
    whole, kick = clips["humanml3d_000001"], clips["humanml3d_000001_2"]
    assert whole.captions == ["a person walks forward"] and whole.positions.shape == (40, 22, 3)
    assert kick.captions == ["a person kicks with the left leg"]
    assert kick.positions.shape == (20, 22, 3) and np.array_equal(kick.positions, whole.positions[10:30])
    assert clips["humanml3d_000002"].captions == ["someone strolls ahead"]  # the repeat dropped
    for c in clips.values():
        assert (c.corpus, c.content, c.style, c.format, c.group) == ("humanml3d", "", "", "humanml3d", "humanml3d")
    assert {c.name: (c.split, c.take) for c in clips.values()} == {
        "humanml3d_000001": ("train", "humanml3d_000001"), "humanml3d_000001_2": ("train", "humanml3d_000001"),
        "humanml3d_000002": ("train", "humanml3d_000002"), "humanml3d_000003": ("test", "humanml3d_000003")}
    assert len(skipped) == 3
    assert any("000002.txt, line 3: its range 10-12 s holds fewer than 2" in s for s in skipped)
    assert any("000004.npy: frame 7 has a NaN" in s for s in skipped)
    assert any("000005.npy: holds an array of shape (40, 21, 3)" in s for s in skipped)
    assert not any("M000001" in s for s in skipped)


def test_build_a_humanml3d_cache_with_the_command(tmp_path, capsys):
    from core.cli import main

    hml = _humanml3d_folder(tmp_path / "hml")
    assert main(["data", "build", "--source", hml, "--out", str(tmp_path / "c"), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "3 files skipped" in out and "000004.npy" in out and "000005.npy" in out
    ds = MotionDataset(str(tmp_path / "c"))
    records = {r["name"]: r for r in ds.records}
    assert sorted(records) == ["humanml3d_000001", "humanml3d_000001_2", "humanml3d_000002", "humanml3d_000003"]
    assert is_canonical(ds.skeleton.names, ds.skeleton.parents)  # the shipped autoencoder's rig
    assert records["humanml3d_000001_2"]["length"] == 20 and records["humanml3d_000001"]["length"] == 40
    assert records["humanml3d_000001_2"]["captions"] == ["a person kicks with the left leg"]
    assert {n: r["split"] for n, r in records.items()} == {"humanml3d_000001": "train", "humanml3d_000001_2": "train",
                                                            "humanml3d_000002": "train", "humanml3d_000003": "test"}
    for r in records.values():
        assert r["corpus"] == "humanml3d" and r["content"] == "" and r["style"] == ""
        assert r["retargeted"] == {"family": "smpl", "unfilled": []} and r["source_fps"] == 20.0
    assert ds.meta["summary"]["skipped"] == 3 and len(ds.meta["skipped"]) == 3
    assert ds.meta["licences"] == [next(t for t in ds.meta["licences"] if t.startswith("HumanML3D"))]
    note = licence_note(ds)
    assert "github.com/EricGuo5513/HumanML3D" in note and "Bandai" not in note
    clip = next(c for c in ds.clips() if c.name == "humanml3d_000003")
    hips = ds.motion(clip).positions()[:, 0, 1]
    assert 0.7 < np.median(hips) < 1.1


def test_without_split_lists_a_clip_and_its_ranges_share_a_split(tmp_path):
    hml = _humanml3d_folder(tmp_path / "hml", lists=False)
    (tmp_path / "hml" / "texts" / "000003.txt").write_text("a person walks#x#0.0#0.0\nhe steps#x#0.2#1.6\n")
    config = BuildConfig(min_group_for_split=2, test_fraction=0.5, val_fraction=0.0)
    build = DatasetBuild(hml, str(tmp_path / "c"), config, workers=1)
    list(build.run())
    with open(tmp_path / "c" / "clips.json") as fh:
        split = {r["name"]: r["split"] for r in json.load(fh)}
    assert split["humanml3d_000001_2"] == split["humanml3d_000001"]
    assert split["humanml3d_000003_2"] == split["humanml3d_000003"]
    # int(3 takes * 0.5) = 1 take in test, with its sub-range; the other two train
    assert len({name.split("_")[1] for name, s in split.items() if s == "test"}) == 1
    assert {s for s in split.values()} == {"train", "test"}


def test_one_cache_of_a_bandai_folder_and_humanml3d(tmp_path):
    synth.bandai_folder(tmp_path / "bandai", takes=2)
    hml = _humanml3d_folder(tmp_path / "hml")
    build = DatasetBuild([str(tmp_path / "bandai"), hml], str(tmp_path / "c"), workers=1)
    list(build.run())
    ds = MotionDataset(str(tmp_path / "c"))
    assert ds.skeleton.names[0] == "Hips"  # the Bandai clips' rig
    assert {r["corpus"] for r in ds.records} == {"dataset-2", "humanml3d"}
    assert sum(r["corpus"] == "humanml3d" for r in ds.records) == 4 and build.summary["skipped"] == 3
    assert any(t.startswith("HumanML3D") for t in ds.meta["licences"])
    note = licence_note(ds)
    assert "non-commercial" in note and "Bandai Namco Research Inc." in note and "EricGuo5513" in note
    for corpus in ("humanml3d", "dataset-2"):  # both stand on the floor at the rig's height
        name = next(r["name"] for r in ds.records if r["corpus"] == corpus)
        clip = next(c for c in ds.clips() if c.name == name)
        assert 0.6 < np.median(ds.motion(clip).positions()[:, 0, 1]) < 1.2, name
