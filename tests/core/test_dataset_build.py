"""Dataset build from small synthetic sources (no corpus needed)."""

import json
import os

import numpy as np
import pytest

import synth
from core.cli import main as cli_main
from core.data.build import BuildConfig, DatasetBuild, assign_splits
from core.data.dataset import MotionDataset
from core.errors import CaptionError, DatasetError
from synth import bandai_folder


def test_build_bandai_layout(tmp_path):
    src = bandai_folder(tmp_path / "src", takes=24)
    out = tmp_path / "cache"
    build = DatasetBuild(str(src), str(out), BuildConfig(), workers=1)
    steps = list(build.run())
    assert steps[-1][0] == steps[-1][1] == 24
    ds = MotionDataset(str(out))
    assert len(ds.records) == 24 and ds.fps == 20.0
    assert build.summary["content"]["walk"]["clips"] == 12
    splits = {r["split"] for r in ds.records}
    assert splits == {"train", "val", "test"}
    walk = [c for c in ds.clips("train") if c.content == "walk"][0]
    assert walk.features.shape[1] == ds.layout.dim
    assert any("walk" in cap or "stroll" in cap or "step" in cap for cap in walk.captions)
    assert len(walk.segments) >= 1
    # Mirrored copies swap the side in labels and captions.
    wave = [c for c in ds.clips(mirror=True) if c.mirrored and "wave" in c.content][0]
    assert wave.content == "wave-right-hand" and all("left" not in c for c in wave.captions)
    # Round trip error recorded, tiny.
    assert max(r["fk_error_mm"]["max"] for r in ds.records) < 0.01
    assert np.isfinite(ds.normalizer.std).all()


def test_build_captioned_folder_json_and_csv(tmp_path):
    src = tmp_path / "mine"
    (src / "walks").mkdir(parents=True)
    synth.write(synth.bandai_like_bvh(frames=30), src / "walks" / "a.bvh")
    synth.write(synth.bandai_like_bvh(frames=35), src / "b.bvh")
    (src / "captions.json").write_text(json.dumps({
        "walks/a.bvh": ["a person walks forward", "someone strolls"],
        "b.bvh": {"captions": ["a man walks and turns"], "content": "walk", "style": "normal"},
    }))
    out = tmp_path / "cache"
    assert cli_main(["data", "build", "--source", str(src), "--out", str(out), "--workers", "1"]) == 0
    ds = MotionDataset(str(out))
    assert sorted(r["name"] for r in ds.records) == ["b", "walks__a"]
    assert ds.records[1]["captions"] == ["a person walks forward", "someone strolls"]
    os.remove(src / "captions.json")
    (src / "captions.csv").write_text("file,caption\nb.bvh,a man walks\nb.bvh,a woman walks\n")
    list(DatasetBuild(str(src), str(out), workers=1).run())
    assert [r["captions"] for r in MotionDataset(str(out)).records] == [["a man walks", "a woman walks"]]


def test_captions_file_naming_missing_files(tmp_path):
    src = tmp_path / "mine"
    src.mkdir()
    synth.write(synth.bandai_like_bvh(frames=30), src / "a.bvh")
    (src / "captions.json").write_text(json.dumps({"a.bvh": ["x"], "gone.bvh": ["y"]}))
    with pytest.raises(CaptionError, match=r"captions\.json names 1 file.*gone\.bvh"):
        list(DatasetBuild(str(src), str(tmp_path / "cache"), workers=1).run())
    assert not (tmp_path / "cache").exists()


def test_zero_usable_clips_leaves_no_cache(tmp_path):
    src = tmp_path / "mine"
    src.mkdir()
    (src / "bad.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    (src / "captions.json").write_text(json.dumps({"bad.bvh": ["a person walks"]}))
    out = tmp_path / "cache"
    with pytest.raises(DatasetError, match=r"zero usable clips.*bad\.bvh.*line"):
        list(DatasetBuild(str(src), str(out), workers=1).run())
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["mine"]  # no temporary folder left behind


def test_failed_rebuild_keeps_the_old_cache(tmp_path):
    src = bandai_folder(tmp_path / "src", takes=2)
    out = tmp_path / "cache"
    list(DatasetBuild(str(src), str(out), workers=1).run())
    before = (out / "clips.json").read_text()
    for f in (src / "Bandai-Namco-Research-Motiondataset-2" / "data").glob("*.bvh"):
        f.write_text("garbage\n")
    with pytest.raises(DatasetError):
        list(DatasetBuild(str(src), str(out), workers=1).run())
    assert (out / "clips.json").read_text() == before


def test_missing_source_and_cli_error(tmp_path, capsys):
    assert cli_main(["data", "build", "--source", str(tmp_path / "nope"), "--out", str(tmp_path / "c")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_splits_deterministic_by_take():
    groups = {"g": [f"clip_{i:03d}" for i in range(50)], "small": ["s1", "s2"]}
    a = assign_splits(groups, BuildConfig())
    b = assign_splits({"small": ["s2", "s1"], "g": list(reversed(groups["g"]))}, BuildConfig())
    assert a == b
    assert sum(v == "test" for v in a.values()) == 5 and sum(v == "val" for v in a.values()) == 5
    assert a["s1"] == a["s2"] == "train"


def test_read_archive_clip_streams_one_member_out_of_a_tar_xz(tmp_path):
    import io
    import tarfile

    from core.data.sources import read_archive_clip

    bvh_path = tmp_path / "clip_a.bvh"
    synth.write(synth.cmu_like_bvh(frames=3), bvh_path)
    archive = tmp_path / "corpus.tar.xz"
    prefix = "dataset/Bandai-Namco-Research-Motiondataset-2/data/"
    with tarfile.open(archive, "w:xz") as tf:
        for name, data in [("other.json", b"{}"), ("clip_a.bvh", bvh_path.read_bytes())]:
            info = tarfile.TarInfo(prefix + name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    text, label = read_archive_clip(str(archive), "clip_a")
    assert text == bvh_path.read_text()
    assert label == f"{archive}:{prefix}clip_a.bvh"
    assert read_archive_clip(str(archive), "clip_a.bvh")[0] == text
    with pytest.raises(DatasetError, match="no clip named 'clip_b.bvh'"):
        read_archive_clip(str(archive), "clip_b")
    with pytest.raises(DatasetError, match="no such corpus archive"):
        read_archive_clip(str(tmp_path / "missing.tar.xz"), "clip_a")


def test_rebuild_interrupted_while_swapping_keeps_the_old_cache(tmp_path, monkeypatch):
    src = bandai_folder(tmp_path / "src", takes=2)
    out = tmp_path / "cache"
    list(DatasetBuild(str(src), str(out), workers=1).run())
    before = (out / "clips.json").read_text()
    real = os.replace

    def replace(a, b):  # Ctrl-C after the old cache moved aside, before the new one is in place
        if os.path.basename(os.fspath(a)).startswith(".building-"):
            raise KeyboardInterrupt
        return real(a, b)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        list(DatasetBuild(str(src), str(out), workers=1).run())
    assert (out / "clips.json").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache", "src"]  # no .building-* / .old-*


def _no_reading(monkeypatch):
    import core.data.build as build

    fail = lambda *a, **k: pytest.fail("clips were read before the check")  # noqa: E731
    monkeypatch.setattr(build, "count_source", fail)
    monkeypatch.setattr(build, "iter_source", fail)


@pytest.mark.parametrize("where", ["under a file", "a file", "in /proc"])
def test_build_refuses_an_unwritable_out_before_reading_clips(tmp_path, monkeypatch, capsys, where):
    src = bandai_folder(tmp_path / "src", takes=2)
    (tmp_path / "a_file").write_text("x")
    out = {"under a file": tmp_path / "a_file" / "cache", "a file": tmp_path / "a_file",
           "in /proc": "/proc/diffusionphase-cache"}[where]
    if where == "in /proc" and not os.path.isdir("/proc"):
        pytest.skip("no /proc here")
    _no_reading(monkeypatch)
    assert cli_main(["data", "build", "--source", str(src), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and str(out) in err, err


def test_build_counts_and_reports_every_skipped_file(tmp_path, capsys):
    src = tmp_path / "mine"
    (src / "sub").mkdir(parents=True)
    for name in ("a.bvh", "b.bvh", "extra.bvh", "sub/other.bvh"):
        synth.write(synth.bandai_like_bvh(frames=30), src / name)
    synth.write(synth.bandai_like_bvh(frames=5), src / "short.bvh")  # 5 frames at 30 fps: under min_seconds
    (src / "captions.json").write_text(json.dumps({"a.bvh": ["a person walks"], "b.bvh": ["someone walks"],
                                                   "short.bvh": ["a step"]}))
    out = tmp_path / "cache"
    assert cli_main(["data", "build", "--source", str(src), "--out", str(out), "--workers", "1"]) == 0
    printed = capsys.readouterr().out
    reasons = [f"{src / 'extra.bvh'}: not listed in {src / 'captions.json'}",
               f"{src / 'sub' / 'other.bvh'}: not listed in {src / 'captions.json'}",
               f"{src / 'short.bvh'}: shorter than 0.5 s"]
    assert "3 files skipped:" in printed
    for reason in reasons:
        assert f"\n  {reason}\n" in printed + "\n", printed
    meta = json.loads((out / "meta.json").read_text())
    assert meta["summary"]["skipped"] == 3 and sorted(meta["skipped"]) == sorted(reasons)
    assert meta["summary"]["clips"] == 2
    steps = list(DatasetBuild(str(src), str(tmp_path / "again"), workers=1).run())
    assert steps[-1] == (5, 5)  # every file counted


def test_bandai_folder_reports_a_clip_without_its_label_file(tmp_path):
    src = bandai_folder(tmp_path / "src", takes=3)
    data = src / "Bandai-Namco-Research-Motiondataset-2" / "data"
    lonely = sorted(data.glob("*.bvh"))[0]
    os.remove(lonely.with_suffix(".json"))
    build = DatasetBuild(str(src), str(tmp_path / "cache"), workers=1)
    assert list(build.run())[-1] == (3, 3)
    assert build.summary["clips"] == 2 and build.summary["skipped"] == 1
    assert build.skipped == [f"{lonely}: no label file {lonely.stem}.json beside it"]


@pytest.mark.parametrize("fps", ["0", "-5", "nan", "inf"])
def test_build_refuses_a_bad_frame_rate_before_reading_clips(tmp_path, monkeypatch, capsys, fps):
    src = bandai_folder(tmp_path / "src", takes=2)
    _no_reading(monkeypatch)
    assert cli_main(["data", "build", "--source", str(src), "--out", str(tmp_path / "c"), "--fps", fps]) == 2
    err = capsys.readouterr().err
    assert err == f"error: the dataset's frame rate must be a number above 0, got {float(fps):g}\n"
    assert not (tmp_path / "c").exists()


def test_clips_of_other_skeletons_are_retargeted_onto_the_canonical_rig(tmp_path):
    """A captioned folder with two Bandai-shaped clips, clip a's motion on a Mixamo-named A-pose rig
    (sorted first, so the first clip is not on the canonical rig) and a two-bone stick figure.  The
    Mixamo clip is retargeted back onto the canonical rig and gives clip a's features again; the
    Bandai clips, the rig and its bone-twist corrections are what a build without it gives."""
    from core.motion import Motion
    from core.retarget import retarget
    from core.skeleton import Skeleton

    src = tmp_path / "mine"
    src.mkdir()
    synth.write(synth.bandai_like_bvh(frames=30), src / "a.bvh")
    synth.write(synth.bandai_like_bvh(frames=35, turn_deg=-30.0), src / "b.bvh")
    captions = {"a.bvh": ["a person walks"], "b.bvh": ["a person walks and turns"]}
    (src / "captions.json").write_text(json.dumps(captions))
    list(DatasetBuild(str(src), str(tmp_path / "before"), workers=1).run())
    before = MotionDataset(str(tmp_path / "before"))
    a = next(c for c in before.clips() if c.name == "a")

    rig = synth.mixamo_rig_bvh()
    on_rig = retarget(before.motion(a), rig.skeleton())  # cm: the rig's legs over the canonical legs
    synth.write(rig.with_motion(on_rig.rotations, on_rig.root_positions, 1.0 / on_rig.fps), src / "0_mixamo.bvh")
    stick = Skeleton(("Hips", "Head"), (-1, 0), np.array([[0.0, 1.0, 0.0], [0.0, 0.5, 0.0]]))
    Motion(stick, np.tile(np.eye(3), (30, 2, 1, 1)), np.zeros((30, 3)), 30.0).write_bvh(src / "1_stick.bvh")
    captions.update({"0_mixamo.bvh": ["a person walks"], "1_stick.bvh": ["a stick"]})
    (src / "captions.json").write_text(json.dumps(captions))
    build = DatasetBuild(str(src), str(tmp_path / "after"), workers=1)
    list(build.run())
    after = MotionDataset(str(tmp_path / "after"))

    assert after.skeleton.equals(before.skeleton)
    assert after.meta["rig_twist_deg"] == before.meta["rig_twist_deg"]
    records = {r["name"]: r for r in after.records}
    assert sorted(records) == ["0_mixamo", "a", "b"]
    assert records["0_mixamo"]["retargeted"] == {"family": "mixamo", "unfilled": []}
    assert "retargeted" not in records["a"] and "retargeted" not in records["b"]
    clips = {c.name: c for c in after.clips()}
    for name in ("a", "b"):
        np.testing.assert_array_equal(clips[name].features, next(c for c in before.clips() if c.name == name).features)
    # The round trip canonical -> Mixamo BVH -> canonical is exact up to the file's 9 digits.
    assert clips["0_mixamo"].features.shape == a.features.shape
    np.testing.assert_allclose(clips["0_mixamo"].features, a.features, atol=1e-5)
    [reason] = build.skipped
    assert reason.startswith(f"{src / '1_stick.bvh'}: its skeleton (2 joints from 'Hips') is not the dataset's, "
                             "and the retargeter cannot map it: ") and "UpperLeg_L" in reason, reason
