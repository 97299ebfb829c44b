"""Armature building, baking and the import operator, headless.

The reference is always our own forward kinematics (``Motion.positions``)
converted to Blender axes; pose bone heads must match it to 0.1 mm.
"""

from __future__ import annotations

import os
import subprocess
import sys
import types

import bpy
import numpy as np
import pytest

import diffusionphase_addon as addon
from core.errors import MotionError, SkeletonError
from core.motion import Motion
from core.skeleton import Skeleton
from diffusionphase_addon import bake
from diffusionphase_addon.armature import (AXIS_CHANGE, armature_problems, bone_layout, build_armature,
                                           remove_armature)
from diffusionphase_addon.bake import bake_motion, count_keys, pose_keys, pose_rotations, root_locations


def _channelbag(action):
    (layer,) = action.layers
    (strip,) = layer.strips
    (channelbag,) = strip.channelbags
    return channelbag


# --- armature ---------------------------------------------------------


def test_armature_rest_pose_is_the_tpose_in_blender_axes(skeleton, helpers):
    obj = build_armature(bpy.context, skeleton)
    assert obj.type == "ARMATURE" and obj.mode == "OBJECT"
    assert armature_problems(obj, skeleton, rest_tolerance=1e-6) == []
    bones = obj.data.bones
    heads = np.array([np.array(bones[n].head_local) for n in skeleton.names])
    np.testing.assert_allclose(heads, helpers.to_blender(skeleton.rest_positions()), atol=1e-6)
    # Tails: centre child (Chest -> Neck), connected; leaves get a length along the incoming bone.
    np.testing.assert_allclose(bones["Chest"].tail_local, bones["Neck"].head_local, atol=1e-6)
    assert bones["Neck"].use_connect and not bones["Shoulder_L"].use_connect
    assert not bones["UpperLeg_L"].use_connect and bones["LowerLeg_L"].use_connect
    for leaf, parent in [("Head", "Neck"), ("Hand_L", "LowerArm_L"), ("Toes_R", "Foot_R")]:
        b, p = bones[leaf], bones[parent]
        assert b.length > 0.05
        incoming = np.array(b.head_local) - np.array(p.head_local)
        along = np.array(b.tail_local) - np.array(b.head_local)
        cos = incoming @ along / np.linalg.norm(incoming) / np.linalg.norm(along)
        assert cos == pytest.approx(1.0, abs=1e-6)
    # Rolls: X to the character's left on spine and legs, Z up on arms.
    x_axis = lambda name: np.array(bones[name].matrix_local.to_3x3().col[0])  # noqa: E731
    z_axis = lambda name: np.array(bones[name].matrix_local.to_3x3().col[2])  # noqa: E731
    for name in ("Spine", "UpperLeg_R", "LowerLeg_L", "Foot_L", "Toes_R"):
        np.testing.assert_allclose(x_axis(name), [1, 0, 0], atol=1e-6)
    for name in ("UpperArm_L", "Hand_R"):
        np.testing.assert_allclose(z_axis(name), [0, 0, 1], atol=1e-6)


def test_armature_problems_reports_mismatches(skeleton):
    obj = build_armature(bpy.context.scene, skeleton)
    names = list(skeleton.names)
    names[4] = "Skull"
    renamed = Skeleton(names, skeleton.parents, skeleton.offsets)
    problems = armature_problems(obj, renamed)
    assert any("missing bones: Skull" in p for p in problems)
    assert any("extra bones: Head" in p for p in problems)
    parents = list(skeleton.parents)
    parents[5] = 1   # Shoulder_L under Spine
    problems = armature_problems(obj, Skeleton(skeleton.names, parents, skeleton.offsets))
    assert problems == ["bone 'Shoulder_L' has parent 'Chest', expected 'Spine'"]
    assert armature_problems(obj, skeleton.scaled(1.1), rest_tolerance=1e-4)
    assert armature_problems(None, skeleton) == ["expected an armature, got nothing"]


def test_build_armature_from_another_objects_edit_mode(skeleton):
    mesh = bpy.data.objects.new("Cube", bpy.data.meshes.new("Cube"))
    bpy.context.scene.collection.objects.link(mesh)
    bpy.context.view_layer.objects.active = mesh
    bpy.ops.object.mode_set(mode="EDIT")
    assert mesh.mode == "EDIT"
    obj = build_armature(bpy.context, skeleton)
    assert obj.mode == "OBJECT" and mesh.mode == "OBJECT"
    assert bpy.context.view_layer.objects.active == obj and bpy.context.mode == "OBJECT"
    assert len(obj.data.bones) == skeleton.num_joints


def test_remove_armature_removes_the_object_and_its_data(skeleton):
    obj = build_armature(bpy.context, skeleton, name="Doomed")
    obj_name, data_name = obj.name, obj.data.name
    assert obj_name in bpy.data.objects and data_name in bpy.data.armatures
    remove_armature(obj)
    assert obj_name not in bpy.data.objects
    assert data_name not in bpy.data.armatures


def test_bone_layout_of_a_single_joint_has_a_length():
    heads, tails, z_axes, connected = bone_layout(Skeleton(["Root"], [-1], np.zeros((1, 3))))
    assert np.linalg.norm(tails[0] - heads[0]) > 1e-3 and not connected[0]


# --- pure numpy key maths ---------------------------------------------


def test_pose_rotations_identity_rest_is_the_axis_change(motion):
    A = np.broadcast_to(AXIS_CHANGE, (motion.skeleton.num_joints, 3, 3))
    # A bone whose rest frame is C itself: B = C^T C L C^T C = L.
    np.testing.assert_allclose(pose_rotations(motion.rotations, A), motion.rotations, atol=1e-12)
    loc = root_locations(motion.root_positions, AXIS_CHANGE, np.zeros(3))
    np.testing.assert_allclose(loc, motion.root_positions, atol=1e-12)


def test_pose_keys_are_unit_and_sign_continuous(motion):
    A = np.broadcast_to(np.eye(3), (motion.skeleton.num_joints, 3, 3))
    quats, loc = pose_keys(motion, A, np.zeros(3))
    assert quats.shape == (motion.num_frames, motion.skeleton.num_joints, 4)
    assert loc.shape == (motion.num_frames, 3)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=1e-9)
    assert (np.sum(quats[1:] * quats[:-1], axis=-1) >= 0).all()


# --- baking -----------------------------------------------------------


def test_bake_matches_forward_kinematics(skeleton, motion, helpers):
    obj = build_armature(bpy.context, skeleton)
    action = bake_motion(obj, motion, "clip", frame_start=1)
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (1, motion.num_frames)
    assert obj.animation_data.action == action
    assert obj.animation_data.action_slot == action.slots[0]
    assert all(pb.rotation_mode == "QUATERNION" for pb in obj.pose.bones)
    expected = helpers.to_blender(motion.positions())          # (T, J, 3)
    for frame in range(motion.num_frames):
        scene.frame_set(frame + 1)
        np.testing.assert_allclose(helpers.pose_heads(obj, skeleton.names), expected[frame], atol=1e-4)


def test_bake_onto_a_reused_armature_resets_unkeyed_channels(skeleton, motion, helpers):
    obj = build_armature(bpy.context, skeleton)
    obj.pose.bones["LowerArm_L"].location = (0.1, 0.0, 0.0)
    obj.pose.bones["Spine"].scale = (2.0, 2.0, 2.0)
    obj.pose.bones["Head"].rotation_mode = "XYZ"
    bake_motion(obj, motion, "clip")
    bpy.context.scene.frame_set(4)
    np.testing.assert_allclose(helpers.pose_heads(obj, skeleton.names),
                               helpers.to_blender(motion.positions()[3]), atol=1e-4)


def test_bake_key_counts_groups_and_frame_offset(skeleton, motion):
    obj = build_armature(bpy.context, skeleton)
    action = bake_motion(obj, motion, "clip", frame_start=10)
    T, J = motion.num_frames, skeleton.num_joints
    assert count_keys(action) == T * (4 * J + 3)
    channelbag = _channelbag(action)
    assert len(channelbag.fcurves) == 4 * J + 3
    assert [g.name for g in channelbag.groups] == list(skeleton.names)
    loc = [fc for fc in channelbag.fcurves if fc.data_path.endswith(".location")]
    assert [fc.data_path for fc in loc] == ['pose.bones["Hips"].location'] * 3
    assert tuple(action.frame_range) == (10, 10 + T - 1)
    assert (bpy.context.scene.frame_start, bpy.context.scene.frame_end) == (10, 10 + T - 1)
    assert all(kp.interpolation == "LINEAR" for fc in channelbag.fcurves for kp in fc.keyframe_points)


def test_bake_escapes_bone_names(motion, helpers):
    names = list(motion.skeleton.names)
    names[4] = 'He"ad'
    sk = Skeleton(names, motion.skeleton.parents, motion.skeleton.offsets)
    m = Motion(sk, motion.rotations, motion.root_positions, motion.fps)
    obj = build_armature(bpy.context, sk)
    bake_motion(obj, m, "quoted")
    bpy.context.scene.frame_set(5)
    np.testing.assert_allclose(helpers.pose_heads(obj, names),
                               helpers.to_blender(m.positions()[4]), atol=1e-4)


def test_bake_never_overwrites_an_existing_action(skeleton, motion):
    obj = build_armature(bpy.context, skeleton)
    existing = bpy.data.actions.new("walk")
    existing.use_fake_user = True
    first = bake_motion(obj, motion, "walk")
    assert first.name == "walk.001" and first != existing
    assert len(existing.layers) == 0
    second = bake_motion(obj, motion, "walk")
    assert second.name == "walk.002"
    assert count_keys(first) == count_keys(second)
    assert obj.animation_data.action == second


def test_bake_rejects_a_mismatched_skeleton_and_changes_nothing(skeleton, motion):
    obj = build_armature(bpy.context, skeleton)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 5, 50
    names = list(skeleton.names)
    names[8] = "Wrist_L"
    other = Skeleton(names, skeleton.parents, skeleton.offsets)
    actions_before = set(bpy.data.actions)
    with pytest.raises(SkeletonError, match="missing bones: Wrist_L"):
        bake_motion(obj, Motion(other, motion.rotations, motion.root_positions, motion.fps), "bad")
    assert set(bpy.data.actions) == actions_before
    assert obj.animation_data is None
    assert (scene.frame_start, scene.frame_end) == (5, 50)


def test_bake_failure_midway_restores_the_scene(skeleton, motion, monkeypatch):
    obj = build_armature(bpy.context, skeleton)
    good = bake_motion(obj, motion, "good")
    obj.pose.bones["Spine"].rotation_mode = "XYZ"
    obj.pose.bones["Neck"].scale = (1.5, 1.5, 1.5)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 3, 40
    actions_before = set(bpy.data.actions)
    real, calls = bake._add_fcurve, []

    def failing(*args, **kwargs):
        calls.append(args)
        if len(calls) == 20:
            raise RuntimeError("disk on fire")
        return real(*args, **kwargs)

    monkeypatch.setattr(bake, "_add_fcurve", failing)
    with pytest.raises(RuntimeError, match="disk on fire"):
        bake_motion(obj, motion, "broken")
    assert set(bpy.data.actions) == actions_before
    assert "broken" not in bpy.data.actions
    assert obj.animation_data.action == good
    assert obj.animation_data.action_slot == good.slots[0]
    assert obj.pose.bones["Spine"].rotation_mode == "XYZ"
    assert tuple(obj.pose.bones["Neck"].scale) == (1.5, 1.5, 1.5)
    assert (scene.frame_start, scene.frame_end) == (3, 40)


# --- the add-on and its operator --------------------------------------


@pytest.fixture
def registered():
    addon.register()
    yield
    addon.unregister()


def test_register_unregister_register(registered):
    assert hasattr(bpy.types, "DIFFPHASE_OT_import_bvh")
    addon.register()      # twice is harmless
    addon.unregister()
    assert not hasattr(bpy.types, "DIFFPHASE_OT_import_bvh")
    addon.unregister()    # and so is unregistering twice
    addon.register()
    assert bpy.ops.diffphase.import_bvh.idname() == "DIFFPHASE_OT_import_bvh"


def test_import_operator_bakes_a_good_bvh(registered, bvh_path, motion, helpers):
    result = bpy.ops.diffphase.import_bvh(filepath=str(bvh_path))
    assert result == {"FINISHED"}
    obj = bpy.context.active_object
    assert obj.type == "ARMATURE"
    action = obj.animation_data.action
    assert action.name == "synthetic_clip"
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (1, motion.num_frames)
    assert (scene.render.fps, scene.render.fps_base) == (30, 1.0)
    scene.frame_set(7)
    read_back = Motion.read(bvh_path)
    np.testing.assert_allclose(helpers.pose_heads(obj, motion.skeleton.names),
                               helpers.to_blender(read_back.positions()[6]), atol=1e-4)
    # A second import reuses the active armature and adds a second action.
    assert bpy.ops.diffphase.import_bvh(filepath=str(bvh_path)) == {"FINISHED"}
    assert len(bpy.data.objects) == 1 and obj.animation_data.action.name == "synthetic_clip.001"


def test_import_operator_cancels_on_a_truncated_bvh(registered, bvh_path, tmp_path):
    lines = bvh_path.read_text().splitlines()
    broken = tmp_path / "truncated.bvh"
    broken.write_text("\n".join(lines[:-3]) + "\n")
    with pytest.raises(RuntimeError, match="truncated"):
        bpy.ops.diffphase.import_bvh(filepath=str(broken))
    assert len(bpy.data.objects) == 0 and len(bpy.data.actions) == 0
    # The same through execute itself, to see the return value and the report.
    reports = []
    fake = types.SimpleNamespace(filepath=str(broken), frame_start=1, update_scene_fps=True,
                                 report=lambda kind, msg: reports.append((kind, msg)))
    fake.run = types.MethodType(addon.DIFFPHASE_OT_import_bvh.run, fake)
    assert addon.DIFFPHASE_OT_import_bvh.execute(fake, bpy.context) == {"CANCELLED"}
    ((kind, msg),) = reports
    assert kind == {"ERROR"} and "truncated.bvh" in msg and "truncated?" in msg
    assert len(bpy.data.objects) == 0 and len(bpy.data.actions) == 0


#: The import operator's other options at their defaults (DIFFPHASE_OT_import_bvh).
IMPORT_DEFAULTS = dict(use_fps_scale=False, unit="auto", global_scale=1.0, axis_forward="AUTO", axis_up="AUTO")


def import_bvh(context, filepath, frame_start=1, update_scene_fps=True) -> tuple[set[str], list]:
    """The import operator's ``execute`` itself: ``(result, reports)``."""
    reports = []
    op = types.SimpleNamespace(filepath=str(filepath), frame_start=frame_start, update_scene_fps=update_scene_fps,
                               report=lambda kind, msg: reports.append((kind, msg)), **IMPORT_DEFAULTS)
    op.run = types.MethodType(addon.DIFFPHASE_OT_import_bvh.run, op)
    return addon.DIFFPHASE_OT_import_bvh.execute(op, context), reports


def test_bake_refuses_keys_blender_cannot_hold(skeleton, motion, helpers):
    last = bpy.types.Scene.bl_rna.properties["frame_end"].hard_max
    obj = build_armature(bpy.context, skeleton)
    before = helpers.snapshot()
    with pytest.raises(MotionError, match=r"^the motion \(12 frames from frame 1048570\) would end on frame "
                                          r"1048581, past frame 1048574, the last frame Blender allows; "
                                          r"set the start frame to 1048563 or earlier$"):
        bake_motion(obj, motion, "late", frame_start=last - 4)
    with pytest.raises(MotionError, match=r"would start on frame -3, before frame 0, the first frame a Blender "
                                          r"scene's range can start on; set the start frame to 0 or later$"):
        bake_motion(obj, motion, "early", frame_start=-3)
    assert helpers.snapshot() == before and obj.animation_data is None
    bake_motion(obj, motion, "last", frame_start=last - 11)          # ending on the last frame is fine
    assert (bpy.context.scene.frame_start, bpy.context.scene.frame_end) == (last - 11, last)


def test_import_refuses_keys_past_the_last_frame(registered, bvh_path, helpers):
    before = helpers.snapshot()
    result, reports = import_bvh(bpy.context, bvh_path, frame_start=1_048_570)
    assert result == {"CANCELLED"}
    assert reports == [({"ERROR"}, "synthetic_clip.bvh (12 frames from frame 1048570) would end on frame 1048581, "
                                   "past frame 1048574, the last frame Blender allows; set the start frame to "
                                   "1048563 or earlier")]
    assert helpers.snapshot() == before and len(bpy.data.armatures) == 0


@pytest.mark.parametrize("fps", [24.0, 25.0, 30.0, 60.0, 120.0, 240.0, 1000.0, 12.5])
def test_import_sets_the_scene_to_the_clips_rate(registered, tmp_path, skeleton, helpers, fps):
    path = tmp_path / "clip.bvh"
    helpers.smooth_motion(skeleton, frames=12, fps=fps).write_bvh(path, unit="m")
    assert bpy.ops.diffphase.import_bvh(filepath=str(path)) == {"FINISHED"}
    scene = bpy.context.scene
    assert scene.render.fps / scene.render.fps_base == pytest.approx(Motion.read(path).fps, rel=1e-6)
    assert scene.render.fps == round(fps) and (scene.render.fps_base == 1.0) == (fps == round(fps))


def test_import_refuses_a_frame_rate_blender_cannot_hold(registered, tmp_path, skeleton, helpers):
    assert bpy.types.RenderSettings.bl_rna.properties["fps"].hard_max == 32767
    path = tmp_path / "fast.bvh"
    helpers.smooth_motion(skeleton, frames=12, fps=100_000.0).write_bvh(path, unit="m")
    assert Motion.read(path).fps == 100_000.0
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 25, 1.0
    scene.timeline_markers.new("mine", frame=4)
    before = helpers.snapshot()
    result, reports = import_bvh(bpy.context, path)
    assert result == {"CANCELLED"}
    assert reports == [({"ERROR"}, "fast.bvh runs at 100000 fps, faster than the 32767 fps a Blender scene can "
                                   "play; import it with Set Scene Frame Rate off to key one clip frame per "
                                   "scene frame")]
    assert helpers.snapshot() == before
    with pytest.raises(RuntimeError, match="faster than the 32767 fps"):
        bpy.ops.diffphase.import_bvh(filepath=str(path))
    assert helpers.snapshot() == before
    # With the scene's own rate kept, the clip is keyed frame by frame.
    assert bpy.ops.diffphase.import_bvh(filepath=str(path), update_scene_fps=False) == {"FINISHED"}
    assert (scene.render.fps, scene.render.fps_base) == (25, 1.0) and (scene.frame_start, scene.frame_end) == (1, 12)


@pytest.mark.parametrize("onto", ["new", "reused"])
def test_a_failure_setting_the_frame_rate_leaves_the_scene_as_it_was(registered, bvh_path, helpers, monkeypatch,
                                                                     onto):
    scene = bpy.context.scene
    if onto == "reused":
        assert bpy.ops.diffphase.import_bvh(filepath=str(bvh_path)) == {"FINISHED"}
        bpy.context.active_object.pose.bones["Spine"].rotation_mode = "XYZ"
    scene.frame_start, scene.frame_end = 5, 80
    scene.render.fps, scene.render.fps_base = 25, 1.0
    before = helpers.snapshot()

    def failing(scene, fps):
        scene.render.fps, scene.render.fps_base = 7, 2.0
        raise RuntimeError("fps broke")

    monkeypatch.setattr(addon, "set_scene_fps", failing)
    result, reports = import_bvh(bpy.context, bvh_path)
    assert result == {"CANCELLED"}
    assert reports == [({"ERROR"}, "DiffusionPhase failed (RuntimeError: fps broke); see the system console")]
    assert helpers.snapshot() == before


_NO_TORCH = r"""
import sys
sys.modules["torch"] = None          # any "import torch" now raises ImportError
import bpy
sys.path.insert(0, sys.argv[1])
import diffusionphase_addon as addon
addon.register()
bpy.ops.wm.read_homefile(use_empty=True)
try:
    bpy.ops.diffphase.import_bvh(filepath=sys.argv[2])
except RuntimeError as err:
    print("REPORTED", err)
addon.unregister()
print("CLEAN", hasattr(bpy.types, "DIFFPHASE_OT_import_bvh"), len(bpy.data.objects))
"""


def test_register_works_without_torch_and_the_operator_says_why(bvh_path, tmp_path):
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    proc = subprocess.run([sys.executable, "-c", _NO_TORCH, repo, str(bvh_path)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "REPORTED" in proc.stdout and "needs the Python package torch" in proc.stdout
    assert "CLEAN False 0" in proc.stdout
