"""Other skeletons on the command line: ``python -m core retarget`` and ``generate --start-bvh``.

The rig written onto is the Mixamo-named A-pose rig of ``tests/synth.py`` (centimetres, a channel
order of its own on every joint), written to ``tmp_path``; the motion is the synthetic walk on the
canonical rig (``tests/synth.py``), written as ``python -m core generate`` writes it (centimetres).
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import synth
from core import cli
from core.bvh import read_bvh
from core.features import encode
from core.motion import Motion
from core.retarget import CENTRE, LIMBS, map_skeleton
from core.skeleton import Skeleton, forward_kinematics

ARMS_AND_SPINE = [p for chain in (CENTRE, LIMBS["Arm_L"], LIMBS["Arm_R"]) for p in zip(chain[:-1], chain[1:])]
LEGS = [p for chain in (LIMBS["Leg_L"], LIMBS["Leg_R"]) for p in zip(chain[:-1], chain[1:])
        if not p[0].startswith("Foot")]  # a foot keeps its rest pitch against the floor (core.retarget)


@pytest.fixture
def files(tmp_path):
    """``IN.bvh`` (the walk on the canonical rig, cm) and ``RIG.bvh`` (the Mixamo rig) in ``tmp_path``."""
    walk = tmp_path / "walk.bvh"
    Motion.from_bvh(synth.bandai_like_bvh(frames=40)).write_bvh(walk, unit="cm")
    rig = tmp_path / "mixamo.bvh"
    synth.write(synth.mixamo_rig_bvh(), rig)
    return walk, rig


def stick_bvh(path):
    """A two-bone stick figure: no legs, no arms, nothing a retargeter can map."""
    stick = Skeleton(("Hips", "Head"), (-1, 0), np.array([[0.0, 1.0, 0.0], [0.0, 0.5, 0.0]]))
    Motion(stick, np.tile(np.eye(3), (30, 2, 1, 1)), np.zeros((30, 3)), 30.0).write_bvh(path)
    return path


def world_positions(path):
    """``(names, (T, J, 3))`` joint positions of a BVH file, every joint of its hierarchy."""
    sk, rotations, root = read_bvh(path).to_arrays(fold_dummy_root=False)
    return sk.names, forward_kinematics(sk, rotations, root)[0]


def direction_errors(names_a, P_a, map_a, names_b, P_b, map_b, pairs):
    """Per slot pair, the largest angle (degrees) over frames between two motions' world bone
    directions; ``map_*`` give each slot's joint name (None: the canonical names)."""
    ia, ib = {n: i for i, n in enumerate(names_a)}, {n: i for i, n in enumerate(names_b)}
    out = {}
    for a, b in pairs:
        va = P_a[:, ia[map_a[b] if map_a else b]] - P_a[:, ia[map_a[a] if map_a else a]]
        vb = P_b[:, ib[map_b[b] if map_b else b]] - P_b[:, ib[map_b[a] if map_b else a]]
        if np.linalg.norm(va, axis=-1).max() < 1e-9 or np.linalg.norm(vb, axis=-1).max() < 1e-9:
            continue  # a bone with no length (CMU's LowerBack)
        cos = np.sum(va * vb, -1) / np.linalg.norm(va, axis=-1) / np.linalg.norm(vb, axis=-1)
        out[(a, b)] = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max())
    return out


def rig_map(rig_path):
    sk = read_bvh(rig_path).skeleton()
    return map_skeleton(sk.names, sk.parents, sk.rest_positions())


# --- python -m core retarget -------------------------------------------------------------------

@pytest.mark.parametrize("cleanup", [False, True])
def test_retarget_writes_the_motion_on_the_rigs_own_skeleton(files, tmp_path, capsys, cleanup):
    """OUT has RIG's joints, hierarchy, OFFSETs, End Sites and channel orders, IN's frames and frame
    time, and its bones point where IN's do: every mapped bone within 2 degrees on every frame
    without the clean-up; with it (the default), the legs are the clean-up's to bend, the arms and
    spine still within 2 degrees."""
    walk, rig = files
    out = tmp_path / "out" / "walk_mixamo.bvh"
    assert cli.main(["retarget", str(walk), "--to", str(rig), "--out", str(out)]
                    + ([] if cleanup else ["--no-cleanup"])) == 0
    printed = capsys.readouterr().out
    assert f"{rig}: mapped 21 of 21 slots (mixamo)" in printed and f"{out}: 40 frames" in printed, printed
    written, want = read_bvh(out), read_bvh(rig)
    assert written.names == want.names and written.parents == want.parents and written.channels == want.channels
    np.testing.assert_array_equal(written.offsets, want.offsets)
    np.testing.assert_array_equal(written.has_end_site, want.has_end_site)
    np.testing.assert_array_equal(written.end_sites, want.end_sites)
    source = read_bvh(walk)
    assert written.num_frames == source.num_frames and written.frame_time == pytest.approx(source.frame_time)
    names, P = world_positions(out)
    canon = Motion.read(walk)
    pairs = ARMS_AND_SPINE + ([] if cleanup else LEGS)
    errors = direction_errors(names, P, rig_map(rig), canon.skeleton.names, canon.positions(), None, pairs)
    assert len(errors) == len(pairs) and max(errors.values()) < 2.0, errors
    # The measure can fail: the walk played backwards is far off.
    back = direction_errors(names, P[::-1], rig_map(rig), canon.skeleton.names, canon.positions(), None, pairs)
    assert max(back.values()) > 20.0
    assert sorted(os.listdir(out.parent)) == ["walk_mixamo.bvh"]  # no .part left


def test_retarget_reads_a_motion_of_another_skeleton(files, tmp_path, capsys):
    """IN on a CMU-shaped skeleton (tests/synth.py, random poses, its own unit) goes to the canonical
    rig of the checkpoint ``--autoencoder`` names, then onto RIG: the limbs point where CMU's do."""
    _, rig = files
    cmu = tmp_path / "cmu.bvh"
    synth.write(synth.cmu_like_bvh(frames=12), cmu)
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    canonical = Motion.from_bvh(synth.bandai_like_bvh(frames=2)).skeleton
    (ckpt / "config.json").write_text(json.dumps({"kind": "autoencoder", "skeleton": canonical.to_dict()}))
    out = tmp_path / "out.bvh"
    assert cli.main(["retarget", str(cmu), "--to", str(rig), "--out", str(out), "--no-cleanup",
                     "--autoencoder", str(ckpt)]) == 0
    printed = capsys.readouterr().out
    assert f"{cmu}: 12 frames at 120 fps, mapped 21 of 21 slots (mocap)" in printed, printed
    names, P = world_positions(out)
    cmu_names, P_cmu = world_positions(cmu)
    sk = read_bvh(cmu).skeleton()
    cmu_map = map_skeleton(sk.names, sk.parents, sk.rest_positions())
    pairs = [p for p in ARMS_AND_SPINE + LEGS if p[0] not in CENTRE]
    errors = direction_errors(names, P, rig_map(rig), cmu_names, P_cmu, cmu_map, pairs)
    assert len(errors) == len(pairs) and max(errors.values()) < 2.0, errors


def test_retarget_takes_a_saved_bone_map(files, tmp_path, capsys):
    """``--map``: the map in the file, not the one found (here Chest on Spine1, the automatic map's
    Spine2 left to share the spine's turn); a map naming a bone RIG lacks is refused."""
    walk, rig = files
    edited = rig_map(rig).with_bone("Chest", "mixamorig:Spine1")
    edited.save(tmp_path / "map.json")
    out = tmp_path / "out.bvh"
    assert cli.main(["retarget", str(walk), "--to", str(rig), "--out", str(out), "--map", str(tmp_path / "map.json"),
                     "--no-cleanup"]) == 0
    assert f"mapped 21 of 21 slots (custom), from {tmp_path / 'map.json'}" in capsys.readouterr().out
    names, P = world_positions(out)
    canon = Motion.read(walk)
    chest = names.index("mixamorig:Spine1")
    head = names.index("mixamorig:Head")
    ci = canon.skeleton.names.index
    v, vc = P[:, head] - P[:, chest], canon.positions()[:, ci("Head")] - canon.positions()[:, ci("Chest")]
    cos = np.sum(v * vc, -1) / np.linalg.norm(v, axis=-1) / np.linalg.norm(vc, axis=-1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 5.0  # the chest's turn is on Spine1 now
    edited.with_bone("Head", "mixamorig:Skull").save(tmp_path / "bad.json")
    os.remove(out)
    bad = ["--map", str(tmp_path / "bad.json")]
    assert cli.main(["retarget", str(walk), "--to", str(rig), "--out", str(out), *bad]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {rig}: the bone map names bones this skeleton lacks: 'mixamorig:Skull'\n", err
    assert not out.exists()


def test_an_unmappable_rig_exits_with_one_line_and_writes_nothing(files, tmp_path, capsys):
    walk, _ = files
    stick = stick_bvh(tmp_path / "stick.bvh")
    before = sorted(os.listdir(tmp_path))
    out = tmp_path / "out.bvh"
    assert cli.main(["retarget", str(walk), "--to", str(stick), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {stick}: this skeleton (2 bones) is not a humanoid") and err.count("\n") == 1, err
    assert "found no UpperLeg_L" in err
    # ... and an unmappable IN, the same way.
    assert cli.main(["retarget", str(stick), "--to", str(files[1]), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {stick}: this skeleton (2 bones)") and err.count("\n") == 1, err
    assert sorted(os.listdir(tmp_path)) == before


@pytest.mark.parametrize("case", ["missing IN", "missing RIG", "OUT under a file", "OUT a folder", "OUT not .bvh"])
def test_bad_files_exit_with_one_line_and_write_nothing(files, tmp_path, monkeypatch, capsys, case):
    walk, rig = files
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "folder.bvh").mkdir()
    out = {"OUT under a file": tmp_path / "a_file" / "out.bvh", "OUT a folder": tmp_path / "folder.bvh",
           "OUT not .bvh": tmp_path / "out.fbx"}.get(case, tmp_path / "out.bvh")
    src = tmp_path / "nope.bvh" if case == "missing IN" else walk
    to = tmp_path / "nope.bvh" if case == "missing RIG" else rig
    if case.startswith("OUT"):  # refused before any file is read
        monkeypatch.setattr("core.bvh.read_bvh", lambda path: pytest.fail("a file was read before the check"))
    before = sorted(os.listdir(tmp_path))
    assert cli.main(["retarget", str(src), "--to", str(to), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert {"missing IN": f"{src}: cannot read the file", "missing RIG": f"{to}: cannot read the file",
            "OUT under a file": "a_file is a file, not a folder", "OUT a folder": "is a folder",
            "OUT not .bvh": "the output must be a .bvh file"}[case] in err, err
    assert sorted(os.listdir(tmp_path)) == before


def test_an_interrupted_write_leaves_nothing(files, tmp_path, monkeypatch, capsys):
    walk, rig = files
    real = os.replace

    def replace(src, dst, *a, **kw):
        if os.fspath(dst).endswith("out.bvh"):
            raise KeyboardInterrupt
        return real(src, dst, *a, **kw)

    monkeypatch.setattr(os, "replace", replace)
    before = sorted(os.listdir(tmp_path))
    assert cli.main(["retarget", str(walk), "--to", str(rig), "--out", str(tmp_path / "out.bvh")]) == 130
    assert capsys.readouterr().err == "interrupted; nothing was written\n"
    assert sorted(os.listdir(tmp_path)) == before


# --- python -m core generate --start-bvh -------------------------------------------------------

@pytest.fixture
def tiny_generate(tiny_generator, monkeypatch):
    """``python -m core generate`` in-process with the tiny test generator; returns the run's start
    pose features too (what the first piece is conditioned on)."""
    from core.synthesis import Synthesis

    starts = []
    real = Synthesis._start_features

    def start_features(self, pose):
        f = real(self, pose)
        starts.append(None if f is None else f.numpy())
        return f

    monkeypatch.setattr(Synthesis, "_start_features", start_features)
    monkeypatch.setattr(cli, "generator_from_args", lambda args: tiny_generator)

    def run(*argv):
        starts.clear()
        rc = cli.main(["generate", "a person walks forward", "--seconds", "1", "--fps", "20", *argv])
        return rc, (starts[0] if starts else None)
    return run


def start_features(gen, pose):
    """The ``(D,)`` features a request conditions its first piece on, for ``start_pose=pose``."""
    from core.synthesis import Synthesis, SynthesisOptions

    return Synthesis(gen, [("a person walks forward", 1.0)], SynthesisOptions(start_pose=pose)).start_pose.numpy()


def test_start_bvh_of_a_mixamo_rig_starts_from_its_pose(tiny_dataset, tiny_generator, tiny_generate, tmp_path, capsys):
    """A clip retargeted onto the Mixamo rig (``python -m core retarget --no-cleanup``) as the start
    clip: the start pose is the clip's own last frame on the model's rig (its features, velocities
    included), and the motion differs from one with no start pose."""
    motion = tiny_dataset.motion(tiny_dataset.clips("train")[3])  # 20 fps, the model's rate
    clip, rig = tmp_path / "clip.bvh", tmp_path / "mixamo.bvh"
    motion.write_bvh(clip, unit="cm")
    synth.write(synth.mixamo_rig_bvh(), rig)
    on_rig = tmp_path / "clip_mixamo.bvh"
    model = tmp_path / "tiny_ae"  # the clip is in the tiny model's leaf frames (none), not the shipped one's
    tiny_generator.autoencoder.save(str(model))
    assert cli.main(["retarget", str(clip), "--to", str(rig), "--out", str(on_rig), "--no-cleanup",
                     "--autoencoder", str(model)]) == 0
    rc, start = tiny_generate("--start-bvh", str(on_rig), "--out", str(tmp_path / "a.bvh"))
    assert rc == 0, capsys.readouterr().err
    np.testing.assert_allclose(start, start_features(tiny_generator, motion), atol=1e-5)
    np.testing.assert_allclose(start, encode(motion)[-1], atol=1e-4)
    rc, free = tiny_generate("--out", str(tmp_path / "free.bvh"))
    assert rc == 0 and free is None
    assert (tmp_path / "a.bvh").read_text() != (tmp_path / "free.bvh").read_text()


def test_start_bvh_on_the_models_rig_goes_the_way_it_went(tiny_dataset, tiny_generator, tiny_generate, tmp_path,
                                                           monkeypatch):
    """A clip on the model's own skeleton is not retargeted: its start pose is the one of its T-pose
    rig with the model's proportions (Motion.retargeted), exactly."""
    import core.retarget

    monkeypatch.setattr(core.retarget, "bvh_to_canonical", lambda *a, **k: pytest.fail("retargeted"))
    clip = tmp_path / "clip.bvh"
    tiny_dataset.motion(tiny_dataset.clips("train")[3]).write_bvh(clip, unit="cm")
    rc, start = tiny_generate("--start-bvh", str(clip), "--out", str(tmp_path / "a.bvh"))
    assert rc == 0
    want = start_features(tiny_generator, Motion.read(clip).retargeted(tiny_dataset.skeleton))
    np.testing.assert_array_equal(start, want)


def test_an_unmappable_start_bvh_is_refused_before_the_model_loads(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "generator_from_args", lambda args: pytest.fail("the model loaded before the check"))
    stick = stick_bvh(tmp_path / "stick.bvh")
    out = tmp_path / "out.bvh"
    assert cli.main(["generate", "a person walks forward", "--start-bvh", str(stick), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {stick}: its skeleton (2 joints) is not the model's, and the retargeter "
                          "cannot map it: ") and "found no UpperLeg_L" in err and err.count("\n") == 1, err
    assert not out.exists()
