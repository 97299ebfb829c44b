"""Start from the character (headless, tiny random models): the target rig's pose at the start
frame, or at the end of its action, is what reaches the synthesizer as its start pose, and
Continue Action bakes into a new action that holds the old keys first.

The models are random, so the start pose is checked where it enters core (a spy on
``core.synthesis.Synthesis`` keeps its options): FK of its last frame lands on the posed
armature's bone heads within 1 mm (our rig), or points the rig's bones' way within 2 degrees
(a Mixamo-named A-pose rig, through ``core.retarget.to_canonical``).
"""

from __future__ import annotations

import bpy
import numpy as np
import pytest
from mathutils import Quaternion

import core.synthesis
from diffusionphase_addon import generate as gen_mod
from diffusionphase_addon.armature import build_armature
from test_retarget_bake import TO_BLENDER, all_keys, mixamo_armature, ready, registered, slot_pairs  # noqa: F401


@pytest.fixture
def captured(monkeypatch):
    """The SynthesisOptions every Synthesis is made with."""
    seen = []

    class Spy(core.synthesis.Synthesis):
        def __init__(self, generator, segments, options):
            seen.append(options)
            super().__init__(generator, segments, options)

    monkeypatch.setattr(core.synthesis, "Synthesis", Spy)
    return seen


def our_rig(scene, generator):
    obj = build_armature(scene, generator.autoencoder.skeleton)
    scene.diffusionphase.target = obj
    return obj


POSE = {"Spine": (0.3, (1, 0, 0)), "UpperArm_L": (-0.8, (0, 1, 0)), "LowerArm_L": (0.6, (0, 0, 1)),
        "UpperLeg_R": (0.5, (1, 0, 0)), "LowerLeg_R": (-0.7, (1, 0, 0))}


def pose(obj, bones, scale=1.0, root_shift=(0.1, 0.2, 0.0)):
    for name, (angle, axis) in bones.items():
        pb = obj.pose.bones[name]
        pb.rotation_mode = "QUATERNION"
        pb.rotation_quaternion = Quaternion(axis, scale * angle)
    root = obj.pose.bones[0]
    root.location = tuple(scale * v for v in root_shift)
    bpy.context.view_layer.update()


def heads(obj, names):
    return np.array([np.array(obj.pose.bones[n].head) for n in names])


def test_current_pose_on_our_rig_is_the_start_pose(ready, captured, tiny_generator):
    scene = ready
    obj = our_rig(scene, tiny_generator)
    pose(obj, POSE)
    want = heads(obj, tiny_generator.autoencoder.skeleton.names)
    scene.diffusionphase.start_from = "CURRENT_POSE"
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    (options,) = captured
    start = options.start_pose
    assert start.num_frames == 2 and start.skeleton.names == tiny_generator.autoencoder.skeleton.names
    np.testing.assert_allclose(start.positions()[-1] @ TO_BLENDER.T, want, atol=1e-3)
    np.testing.assert_allclose(start.positions()[0], start.positions()[-1], atol=1e-9)  # frame 1: read twice
    action = obj.animation_data.action
    assert action.name == "walk forward" and tuple(action.frame_range) == (1, 30)
    # The motion starts where the character stands (on the ground: Blender X and Y).
    scene.frame_set(1)
    np.testing.assert_allclose(heads(obj, ["Hips"])[0, :2], want[0, :2], atol=1e-6)


def test_current_pose_on_a_mixamo_rig_points_the_bones_its_way(ready, captured):
    scene = ready
    obj = mixamo_armature()
    from diffusionphase_addon import rig as rig_mod

    bone_map = rig_mod.auto_map(obj)
    bones = {bone_map["UpperArm_L"]: (0.7, (1, 0, 0)), bone_map["LowerArm_R"]: (0.9, (0, 0, 1)),
             bone_map["UpperLeg_L"]: (-0.5, (1, 0, 0)), bone_map["Spine"]: (0.2, (0, 0, 1))}
    pose(obj, bones)
    posed = {n: np.array(pb.head) for n, pb in obj.pose.bones.items()}  # before the bake moves it
    scene.diffusionphase.target = obj
    scene.diffusionphase.start_from = "CURRENT_POSE"
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    assert_points_like(captured[0].start_pose, posed, bone_map)


def assert_points_like(start, posed, bone_map, degrees=2.0):
    """The start pose's last frame points each mapped chain the way the rig's bones (``posed``:
    name -> head) did, within ``degrees``."""
    names = start.skeleton.names
    P = start.positions()[-1] @ TO_BLENDER.T
    pairs = slot_pairs(bone_map)
    assert len(pairs) > 10
    for a, b in pairs:
        vt = posed[bone_map[b]] - posed[bone_map[a]]
        vc = P[names.index(b)] - P[names.index(a)]
        cos = vt @ vc / np.linalg.norm(vt) / np.linalg.norm(vc)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < degrees, (a, b)


def test_continue_action_on_a_mixamo_rig(ready, captured):
    from diffusionphase_addon import rig as rig_mod

    scene = ready
    obj = mixamo_armature()
    bone_map = rig_mod.auto_map(obj)
    bones = {bone_map["UpperArm_L"]: (0.7, (1, 0, 0)), bone_map["LowerLeg_R"]: (0.9, (1, 0, 0)),
             bone_map["Chest"]: (0.3, (0, 0, 1))}
    obj.animation_data_create()
    for f in range(1, 21):
        pose(obj, bones, scale=f / 20)
        for name in bones:
            obj.pose.bones[name].keyframe_insert("rotation_quaternion", frame=f)
    old = obj.animation_data.action
    old_keys = all_keys(old)
    scene.frame_set(20)
    posed = {n: np.array(pb.head) for n, pb in obj.pose.bones.items()}
    scene.frame_set(1)
    scene.diffusionphase.target = obj
    scene.diffusionphase.start_from = "CONTINUE"
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    assert_points_like(captured[0].start_pose, posed, bone_map)
    new = obj.animation_data.action
    assert new != old and all(np.array_equal(all_keys(old)[k], v) for k, v in old_keys.items())
    assert old.use_fake_user  # kept in the file, though nothing plays it now
    keys = all_keys(new)
    for k, co in old_keys.items():
        np.testing.assert_array_equal(keys[k][: len(co)], co)
    assert all(list(co[0::2][-30:]) == list(range(21, 51)) for k, co in keys.items() if k not in old_keys)


def test_an_euler_rig_is_continued_in_euler(ready, captured, tiny_generator):
    """A rig animated in Euler rotation (Mixamo's FBX imports are): Continue Action goes on in
    Euler on the same curves, the bones stay in their mode, and the new frames show the motion."""
    from mathutils import Euler

    from core.synthesis import SynthesisOptions, generate
    from diffusionphase_addon import rig as rig_mod
    from test_retarget_bake import worst_angle

    scene = ready
    obj = mixamo_armature()
    bone_map = rig_mod.auto_map(obj)
    for pb in obj.pose.bones:
        pb.rotation_mode = "ZXY"
    arm = obj.pose.bones[bone_map["UpperArm_L"]]
    obj.animation_data_create()
    for f in range(1, 11):
        arm.rotation_euler = Euler((0.05 * f, 0.0, 3.0 + 0.01 * f), "ZXY")  # near a half turn: continuity matters
        arm.keyframe_insert("rotation_euler", frame=f)
    old_keys = all_keys(obj.animation_data.action)
    scene.diffusionphase.target = obj
    scene.diffusionphase.start_from = "CONTINUE"
    scene.diffusionphase.cleanup = False
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    new = obj.animation_data.action
    keys = all_keys(new)
    assert not [k for k in keys if k[0].endswith("rotation_quaternion")]
    assert all(pb.rotation_mode == "ZXY" for pb in obj.pose.bones)
    euler_path = f'pose.bones["{arm.name}"].rotation_euler'
    for i in range(3):  # the old keys first, then the new ones on the same curve, no turn-sized jump
        co = keys[euler_path, i]
        np.testing.assert_array_equal(co[: len(old_keys[euler_path, i])], old_keys[euler_path, i])
        assert np.abs(np.diff(co[1::2][9:])).max() < np.pi  # the tiny random model is jerky, not a turn off
    # The new frames (11 on) point the bones as the motion does (the fade-in is over by frame 11 + blend).
    ref = generate([("walk forward", 1.0)], SynthesisOptions(fps=30.0, seed=0, cleanup=False,
                                                              start_pose=captured[0].start_pose),
                   tiny_generator).motion
    from core.continuation import place

    ref = place(ref, captured[0].start_pose, one_step=True)
    blend = int(round(scene.diffusionphase.blend * 30))
    assert worst_angle(obj, bone_map, ref, frame_start=11, frames=range(blend + 1, ref.num_frames, 5)) < 2.0


def _keyed_action(obj, frames=20):
    """The user's own animation: frames 1..``frames`` keyed on a few bones and the root."""
    scene = bpy.context.scene
    for f in range(1, frames + 1):
        scene.frame_set(f)
        pose(obj, POSE, scale=f / frames, root_shift=(0.0, 0.02 * f, 0.0))
        for name in POSE:
            obj.pose.bones[name].keyframe_insert("rotation_quaternion", frame=f)
        obj.pose.bones[0].keyframe_insert("location", frame=f)
    action = obj.animation_data.action
    action.name = "users walk"
    return action


def test_continue_action_extends_a_copy_of_it(ready, captured, tiny_generator):
    scene = ready
    obj = our_rig(scene, tiny_generator)
    old = _keyed_action(obj)
    old_keys = all_keys(old)
    names = tiny_generator.autoencoder.skeleton.names
    scene.frame_set(19)
    at_19 = heads(obj, names)
    scene.frame_set(20)
    at_20 = heads(obj, names)
    scene.frame_set(7)
    scene.diffusionphase.start_from = "CONTINUE"
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    assert scene.frame_current == 7
    # The start pose is the action's last two frames.
    start = captured[0].start_pose
    np.testing.assert_allclose(start.positions()[-1] @ TO_BLENDER.T, at_20, atol=1e-3)
    np.testing.assert_allclose(start.positions()[0] @ TO_BLENDER.T, at_19, atol=1e-3)
    # A new action plays: the old keys on 1..20, the new motion's from 21.
    new = obj.animation_data.action
    assert new != old and new.name == "users walk + walk forward"
    assert (scene.frame_start, scene.frame_end) == (1, 250) and scene.diffusionphase.frame_start == 21  # 1-50 held
    keys = all_keys(new)
    assert len(keys) == 4 * len(names) + 3
    for k, co in keys.items():
        frames = co[0::2]
        if k in old_keys:
            np.testing.assert_array_equal(co[: len(old_keys[k])], old_keys[k], err_msg=str(k))
            assert list(frames[:20]) == list(range(1, 21))
        assert list(frames[-30:]) == list(range(21, 51)), k
    # The old action is as it was.
    assert bpy.data.actions.get("users walk") == old
    after = all_keys(old)
    assert after.keys() == old_keys.keys()
    assert all(np.array_equal(after[k], v) for k, v in old_keys.items())
    assert sorted(m.frame for m in scene.timeline_markers) == [21]
    # Blended in: frame 21's bone rotations are nearly frame 20's (the first blend weight is
    # about 0.01), and the root stands one step on.
    for name in names:
        path = f'pose.bones["{name}"].rotation_quaternion'
        q20 = np.array([keys[path, i][2 * 19 + 1] for i in range(4)]) if (path, 0) in old_keys else np.array([1, 0, 0, 0])
        q21 = np.array([keys[path, i][-2 * 30 + 1] for i in range(4)])
        assert min(np.abs(q21 - q20).max(), np.abs(q21 + q20).max()) < 0.05, name
    scene.frame_set(21)
    np.testing.assert_allclose(heads(obj, ["Hips"])[0, :2], (2 * at_20 - at_19)[0, :2], atol=1e-6)


def test_continue_without_an_action_is_refused_and_changes_nothing(ready, helpers, tiny_generator):
    scene = ready
    our_rig(scene, tiny_generator)
    scene.diffusionphase.start_from = "CONTINUE"
    before = helpers.snapshot(scene)
    with pytest.raises(RuntimeError, match="'DiffusionPhase' has no action to continue"):
        bpy.ops.diffphase.generate_bake()
    assert helpers.snapshot(scene) == before


def test_starting_from_the_character_needs_an_armature(ready, helpers):
    ready.diffusionphase.start_from = "CURRENT_POSE"
    before = helpers.snapshot(ready)
    with pytest.raises(RuntimeError, match="needs the armature to start from"):
        bpy.ops.diffphase.generate_bake()
    assert helpers.snapshot(ready) == before


def test_a_failure_after_continuing_puts_everything_back(ready, helpers, tiny_generator, monkeypatch):
    scene = ready
    obj = our_rig(scene, tiny_generator)
    old = _keyed_action(obj)
    scene.frame_set(1)
    scene.diffusionphase.start_from = "CONTINUE"
    before, actions = helpers.snapshot(scene), len(bpy.data.actions)

    def failing(scene):
        raise RuntimeError("markers broke")

    monkeypatch.setattr(gen_mod, "sync_markers", failing)
    with pytest.raises(RuntimeError, match="markers broke"):
        bpy.ops.diffphase.generate_bake()
    assert helpers.snapshot(scene) == before and len(bpy.data.actions) == actions
    assert obj.animation_data.action == old and scene.diffusionphase.frame_start == 1


def test_the_panel_shows_start_from_under_the_armature(registered, monkeypatch, tiny_generator):
    import types

    import diffusionphase_addon as addon
    from diffusionphase_addon import ui
    from mock_layout import MockLayout

    monkeypatch.setattr(addon, "core_status", lambda: (True, ""))
    settings = registered.diffusionphase

    def draw():
        log = []
        ui.DIFFPHASE_PT_main.draw(types.SimpleNamespace(layout=MockLayout(log)), bpy.context)
        props = [a[1] for name, a, _kw in log if name == "prop"]
        labels = [kw.get("text") for name, _a, kw in log if name == "label"]
        return props, labels

    props, labels = draw()
    assert props.index("start_from") == props.index("target") + 1
    settings.start_from = "CONTINUE"
    obj = our_rig(registered, tiny_generator)
    props, labels = draw()
    assert "DiffusionPhase has no action to continue" in labels
    _keyed_action(obj, frames=3)
    props, labels = draw()
    assert "Continues 'users walk'; the start frame follows its last key" in labels
