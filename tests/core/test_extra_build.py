"""One cache from several sources: a Bandai-layout folder plus the extra-motion layout (a BVH of
another skeleton, a tiny ASF/AMC, a tiny DeepMimic clip), as a folder and as a tar.xz archive; the
splits of action-labelled takes.  The captions of the extra clips come from
``core.data.captions.extra_captions`` (another branch); a stand-in is put there here."""

from __future__ import annotations

import io
import json
import re
import tarfile
from dataclasses import dataclass

import numpy as np
import pytest

import synth
from core.data.build import BuildConfig, DatasetBuild, assign_action_splits
from core.data.dataset import MotionDataset
from core.train.common import licence_note
from core.data.sources import count_source
from core.errors import DatasetError
from core.motion import Motion
from core.retarget import retarget
from test_extra_readers import _amc, _asf, _character, _frame, _motion


@dataclass(frozen=True)
class _StandIn:
    actions: tuple[str, ...]
    captions: tuple[str, ...]


def _stand_in(source, name, description=None, sentences=(), n=8, seed=0):
    """CamelCase words of the name's last part as actions (ACCAD), the description's first word (CMU)."""
    if source == "accad":
        words = re.findall(r"[A-Z][a-z]+", name.split("_")[-1])
        actions = tuple(w.lower() for w in words if w not in ("To", "T"))
    elif source == "cmu":
        actions = ((description or "move").split()[0].strip(",").lower(),)
    else:
        actions = (name[len("humanoid3d_"):].split("_")[0],)
    return _StandIn(actions, tuple(sentences) + (f"a person does {' then '.join(actions)}",))


@pytest.fixture
def captions_stand_in(monkeypatch):
    import core.data.captions as captions

    monkeypatch.setattr(captions, "extra_captions", _stand_in, raising=False)


def _walk_on_mixamo(frames: int = 30, turn: float = 20.0) -> str:
    """A walk on a Mixamo-named A-pose rig (centimetres): another skeleton than the canonical one."""
    from core.bvh import format_bvh

    walk = Motion.from_bvh(synth.bandai_like_bvh(frames=frames, turn_deg=turn))
    rig = synth.mixamo_rig_bvh()
    on_rig = retarget(walk, rig.skeleton())
    return format_bvh(rig.with_motion(on_rig.rotations, on_rig.root_positions, 1.0 / on_rig.fps))


def _extra_folder(root):
    (root / "accad").mkdir(parents=True)
    (root / "accad" / "Male1_B03_Walk.bvh").write_text(_walk_on_mixamo(30))
    (root / "accad" / "Male1_B04_WalkT2.bvh").write_text(_walk_on_mixamo(33, -10.0))
    (root / "accad" / "Male1_C19_RunToHopToWalk.bvh").write_text(_walk_on_mixamo(36, 5.0))
    (root / "cmu" / "02").mkdir(parents=True)
    (root / "cmu" / "02" / "02.asf").write_text(_asf())
    (root / "cmu" / "02" / "02_01.amc").write_text(_amc(80, {"root": (0, 20, 0, 0, 10, 0)}))
    cut = _amc(80)
    (root / "cmu" / "02" / "02_02.amc").write_text(cut[: cut.rindex("ltoes")])  # cut short: skipped, reported
    (root / "cmu" / "descriptions.csv").write_text('trial,description\n02_01,"walk, stop"\n02_02,walk\n')
    (root / "cmu" / "kitml-sentences-subjects-02.json").write_text(
        json.dumps({"02_01": [{"text": ["A person walks forward."], "start": 0.0}]}))
    (root / "deepmimic").mkdir()
    (root / "deepmimic" / "humanoid3d_character.txt").write_text(_character())
    rows = [_frame(root=(0.03 * k, 0.85, 0)) for k in range(30)]
    (root / "deepmimic" / "humanoid3d_jog.txt").write_text(_motion(rows))


def _tar_xz(folder, path, prefix="extra-motion"):
    with tarfile.open(path, "w:xz") as tar:
        tar.add(folder, arcname=prefix)
    return str(path)


@pytest.mark.parametrize("as_archive", [False, True])
def test_one_cache_of_a_bandai_folder_and_the_extra_layout(tmp_path, captions_stand_in, as_archive):
    bandai = tmp_path / "bandai"
    synth.bandai_folder(bandai, takes=4)
    _extra_folder(tmp_path / "extra")
    extra = _tar_xz(tmp_path / "extra", tmp_path / "extra.tar.xz") if as_archive else str(tmp_path / "extra")
    assert count_source(extra) == 6  # 3 BVH, 2 AMC, 1 DeepMimic clip (not the character file)
    build = DatasetBuild([str(bandai), extra], str(tmp_path / "cache"), workers=1)
    list(build.run())
    ds = MotionDataset(str(tmp_path / "cache"))
    records = {r["name"]: r for r in ds.records}
    assert {r["corpus"] for r in ds.records} == {"dataset-2", "accad", "cmu", "deepmimic"}
    # every extra clip on the canonical rig, through the retargeter, its actions as content, no style
    hop = records["accad_Male1_C19_RunToHopToWalk"]
    assert hop["actions"] == ["run", "hop", "walk"] and hop["content"] == "run+hop+walk" and hop["style"] == ""
    assert hop["retargeted"]["family"] == "mixamo"
    cmu = records["cmu_02_01"]
    assert cmu["retargeted"]["family"] == "cmu-asf" and cmu["actions"] == ["walk"]
    assert "A person walks forward." in cmu["captions"]  # the KIT-ML sentence reached the captions
    assert records["deepmimic_jog"]["retargeted"]["family"] == "deepmimic"
    assert records["deepmimic_jog"]["source_fps"] == 30.0 and cmu["source_fps"] == 120.0
    # the truncated AMC is reported, with its file and line, and counted
    [reason] = build.skipped
    assert "02_02.amc, line " in reason and "cut short" in reason
    assert build.summary["skipped"] == 1
    # one rig, the Bandai clips' own
    assert ds.skeleton.names[0] == "Hips"
    # meta records every source with its sha256 (None for a folder) and the licences
    assert [s["path"] for s in ds.meta["sources"]] == [str(bandai), extra]
    assert (ds.meta["sources"][1]["sha256"] is not None) == as_archive
    assert any("CC BY 3.0" in t for t in ds.meta["licences"]) and any("MIT" in t for t in ds.meta["licences"])
    # a model card of this cache: non-commercial (Bandai is in it), every source with its credit line
    note = licence_note(ds)
    assert "non-commercial" in note
    for credit in ("ACCAD Motion Capture Lab, The Ohio State University", "mocap.cs.cmu.edu",
                   "github.com/xbpeng/DeepMimic", "Bandai Namco Research Inc."):
        assert credit in note, credit
    # figures per corpus and per action
    s = build.summary
    assert s["corpus"]["accad"]["clips"] == 3 and s["corpus"]["cmu"]["clips"] == 1
    assert s["action"]["walk"]["clips"] >= 4 and "accad" in s["action"]["walk"]["corpora"]
    assert s["action"]["hop"]["clips"] == 1
    # splits: the hop (one take) stays in train; walk (several takes) has one in test
    assert hop["split"] == "train"
    walk_takes = [r for r in ds.records if "walk" in r.get("actions", [])]
    assert sum(r["split"] == "test" for r in walk_takes) == 1
    # the extra clips stand on the floor at the canonical rig's height
    for name in ("accad_Male1_B03_Walk", "cmu_02_01", "deepmimic_jog"):
        clip = next(c for c in ds.clips() if c.name == name)
        P = ds.motion(clip).positions()
        hips = P[:, ds.skeleton.names.index("Hips"), 1]
        assert 0.6 < np.median(hips) < 1.2, (name, np.median(hips))


def _leaf_angle(rotations: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Degrees ``(T,)`` between each of ``rotations (T, 3, 3)`` and ``frame (3, 3)``."""
    c = (np.trace(np.swapaxes(rotations, -1, -2) @ frame, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def test_retargeted_clips_hold_their_leaves_in_the_rig_s_own_frames(tmp_path, captions_stand_in):
    """The Bandai rig rolls its right toe 172 degrees in every frame; a clip retargeted onto it must
    hold its toe (and hand) the same way, or the two sources read as two poses of one joint."""
    from core.skeleton import leaf_joints, leaf_rest_of

    bandai = tmp_path / "bandai"
    synth.bandai_folder(bandai, takes=4, leaf_roll_deg=170.0)
    _extra_folder(tmp_path / "extra")
    list(DatasetBuild([str(bandai), str(tmp_path / "extra")], str(tmp_path / "cache"), workers=1).run())
    ds = MotionDataset(str(tmp_path / "cache"))
    rig = ds.skeleton
    frames = leaf_rest_of(ds.meta, rig)
    assert set(ds.meta["rig_leaf_rest"]) == {rig.names[k] for k in leaf_joints(rig)}
    toe, hand = rig.names.index("Toes_R"), rig.names.index("Hand_L")
    assert _leaf_angle(frames[[toe]], np.eye(3))[0] > 160.0  # the rig's convention was found
    assert _leaf_angle(frames[[hand]], np.eye(3))[0] > 160.0
    for clip in ds.clips():
        R = ds.motion(clip).rotations
        for k in (toe, hand):
            worst = float(_leaf_angle(R[:, k], frames[k]).max())
            assert worst < 25.0, (clip.name, rig.names[k], worst)  # retargeted or not, one convention


def test_extra_layout_needs_the_captions_of_the_other_branch(tmp_path, monkeypatch):
    import core.data.captions as captions

    monkeypatch.delattr(captions, "extra_captions", raising=False)
    _extra_folder(tmp_path / "extra")
    synth.bandai_folder(tmp_path / "bandai", takes=2)
    with pytest.raises(DatasetError, match="extra_captions"):
        list(DatasetBuild([str(tmp_path / "bandai"), str(tmp_path / "extra")], str(tmp_path / "c"), workers=1).run())
    assert not (tmp_path / "c").exists()


def test_a_source_given_twice_is_refused(tmp_path):
    with pytest.raises(DatasetError, match="given twice"):
        DatasetBuild([str(tmp_path), str(tmp_path)], str(tmp_path / "c"))


def test_cli_takes_repeated_sources(tmp_path, captions_stand_in, capsys):
    from core.cli import main

    synth.bandai_folder(tmp_path / "bandai", takes=2)
    _extra_folder(tmp_path / "extra")
    assert main(["data", "build", "--source", str(tmp_path / "bandai"), "--source", str(tmp_path / "extra"),
                 "--out", str(tmp_path / "c"), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "-- corpus" in out and "deepmimic" in out and "1 file skipped" in out


def test_action_splits_keep_every_action_in_train_and_test_one_take_of_each():
    cfg = BuildConfig()
    actions = {
        "a_walk1": ["walk"], "a_walk2": ["walk"], "a_walk3": ["walk"],
        "a_run2hop2walk": ["run", "hop", "walk"],  # the only hop: stays in train
        "a_run1": ["run"],
        "a_cartwheel": ["cartwheel"],  # one take: train
        "a_kick1": ["kick"], "a_kick2": ["kick"],
        **{f"b_jump{k}": ["jump"] for k in range(12)},  # ten or more: one in val too
    }
    splits = assign_action_splits(actions, cfg)
    by_action: dict[str, list[str]] = {}
    for name, acts in actions.items():
        for a in acts:
            by_action.setdefault(a, []).append(name)
    for a, names in by_action.items():
        assert any(splits[n] == "train" for n in names), a
        if len(names) >= 2:
            assert sum(splits[n] == "test" for n in names) >= 1, a
    assert splits["a_run2hop2walk"] == "train" and splits["a_cartwheel"] == "train"
    assert splits["a_run1"] == "test"  # run's test take: its other take holds the only hop, so stays in train
    assert sum(splits[n] == "val" for n in by_action["jump"]) == 1
    # stable: adding clips of another action changes nothing else
    more = dict(actions, c_crawl1=["crawl"], c_crawl2=["crawl"])
    again = assign_action_splits(more, cfg)
    assert all(again[n] == s for n, s in splits.items())
