"""BVH that lands right, both ways between us and Blender's own BVH add-on (issue 17, point 4).

* A BVH written by Blender's exporter (``export_anim.bvh``: Blender's axes, Z up, a figure facing -Y)
  goes through our import operator at its defaults and stands as the armature it came from: every
  bone head where it was, frame by frame (the exporter prints 6 decimals, so 0.1 mm).
* What ``python -m core generate`` writes by default goes through Blender's importer at *its*
  defaults (``global_scale=1``, ``axis_forward='-Z'``, ``axis_up='Y'``) at the motion's size, upright.
"""

from __future__ import annotations

import types

import addon_utils
import bpy
import numpy as np
import pytest
from mathutils import Vector

import diffusionphase_addon as addon
from core import cli
from core.motion import Motion


@pytest.fixture(autouse=True)
def bvh_addon():
    if "io_anim_bvh" not in bpy.context.preferences.addons:
        addon_utils.enable("io_anim_bvh", default_set=True)


@pytest.fixture
def registered():
    addon.register()
    yield
    addon.unregister()


def blender_armature(skeleton, helpers, frames=8):
    """An armature made in Blender (Z up, facing -Y) from ``skeleton``'s rest pose, animated: the hips
    walk along -Y and bob, every bone turns a little (quaternions), ``frames`` keys from frame 1.

    Returns ``(object, {frame: (J, 3) world bone heads})``.
    """
    rest = helpers.to_blender(skeleton.rest_positions())           # (J, 3), Blender axes
    data = bpy.data.armatures.new("Rig")
    obj = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    names = skeleton.names
    with bpy.context.temp_override(active_object=obj, object=obj):
        bpy.ops.object.mode_set(mode="EDIT")
        bones = []
        for j, n in enumerate(names):
            kids = skeleton.children(j)
            head = rest[j]
            tail = rest[kids[0]] if kids else head + 0.5 * (head - rest[skeleton.parents[j]])
            eb = data.edit_bones.new(n)
            eb.head, eb.tail = Vector(head), Vector(tail)
            bones.append(eb)
        for j, p in enumerate(skeleton.parents):
            if p >= 0:
                bones[j].parent = bones[p]
        bpy.ops.object.mode_set(mode="OBJECT")
    rng = np.random.default_rng(1)
    axes = rng.normal(size=(len(names), 3))
    scene = bpy.context.scene
    for f in range(frames):
        for j, n in enumerate(names):
            pb = obj.pose.bones[n]
            pb.rotation_quaternion = (1.0, *(0.15 * np.sin(0.4 * f + j) * axes[j]))
            pb.keyframe_insert("rotation_quaternion", frame=f + 1)
        obj.pose.bones["Hips"].location = (0.0, 0.02 * np.sin(f), -0.05 * f)   # bone axes: local y is up
        obj.pose.bones["Hips"].keyframe_insert("location", frame=f + 1)
    heads = {}
    for f in range(1, frames + 1):
        scene.frame_set(f)
        heads[f] = helpers.pose_heads(obj, names)
    return obj, heads


def test_a_bvh_from_blenders_exporter_stands_as_it_was(registered, tmp_path, skeleton, helpers):
    obj, heads = blender_armature(skeleton, helpers)
    path = tmp_path / "from_blender.bvh"
    with bpy.context.temp_override(active_object=obj, object=obj, selected_objects=[obj]):
        assert bpy.ops.export_anim.bvh(filepath=str(path), frame_start=1, frame_end=len(heads)) == {"FINISHED"}
    assert 0.9 < heads[1][0, 2] < 1.0                           # the source's hips: 0.93 m up (Z)
    bpy.data.objects.remove(obj)
    for action in list(bpy.data.actions):
        bpy.data.actions.remove(action)

    assert bpy.ops.diffphase.import_bvh(filepath=str(path)) == {"FINISHED"}
    got = bpy.context.active_object
    assert got.type == "ARMATURE" and got.animation_data.action.name == "from_blender"
    scene = bpy.context.scene
    for f, want in heads.items():
        scene.frame_set(f)
        np.testing.assert_allclose(helpers.pose_heads(got, skeleton.names), want, atol=2e-4)
    # Upright and facing -Y, not on its back: head above the hips above the feet, toes ahead (-Y).
    scene.frame_set(1)
    p = dict(zip(skeleton.names, helpers.pose_heads(got, skeleton.names)))
    assert p["Head"][2] > p["Hips"][2] > p["Foot_L"][2]
    assert p["Toes_L"][1] < p["Foot_L"][1]


def test_forward_and_up_options_override_the_detection(registered, tmp_path, motion, helpers):
    # Our file is Y up, facing +Z. Told it is Z up (forward Y), it must lie as Blender's importer lays it.
    path = tmp_path / "ours.bvh"
    motion.write_bvh(path)
    assert bpy.ops.diffphase.import_bvh(filepath=str(path), axis_up="Z", axis_forward="Y") == {"FINISHED"}
    ours = bpy.context.active_object
    bpy.context.view_layer.objects.active = None
    assert bpy.ops.import_anim.bvh(filepath=str(path), axis_up="Z", axis_forward="Y") == {"FINISHED"}
    theirs = bpy.context.active_object
    bpy.context.scene.frame_set(1)
    names = motion.skeleton.names
    np.testing.assert_allclose(helpers.pose_heads(ours, names), helpers.pose_heads(theirs, names), atol=1e-4)
    # And at Automatic it stands (Y up detected): hips at the motion's height, on Blender's Z.
    bpy.context.view_layer.objects.active = None
    assert bpy.ops.diffphase.import_bvh(filepath=str(path)) == {"FINISHED"}
    upright = helpers.pose_heads(bpy.context.active_object, names)
    np.testing.assert_allclose(upright, helpers.to_blender(motion.positions()[0]), atol=1e-4)


def test_scale_unit_and_frame_rate_options(registered, tmp_path, motion, helpers):
    path = tmp_path / "ours_cm.bvh"
    motion.write_bvh(path, unit="cm")
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 60, 1.0
    assert bpy.ops.diffphase.import_bvh(filepath=str(path), global_scale=2.0, update_scene_fps=False,
                                        use_fps_scale=True) == {"FINISHED"}
    obj = bpy.context.active_object
    assert (scene.render.fps, scene.render.fps_base) == (60, 1.0)              # the scene's rate kept
    # 12 frames at 30 fps span 11/30 s: 23 frames at 60 fps, the clip at its own speed.
    assert tuple(obj.animation_data.action.frame_range) == (1, 23)
    scene.frame_set(1)
    np.testing.assert_allclose(helpers.pose_heads(obj, motion.skeleton.names),
                               2.0 * helpers.to_blender(motion.positions()[0]), atol=1e-4)
    # A unit given is taken as given: the centimetre file read as metres is 100 times the size.
    bpy.context.view_layer.objects.active = None
    assert bpy.ops.diffphase.import_bvh(filepath=str(path), unit="m") == {"FINISHED"}
    hips = helpers.pose_heads(bpy.context.active_object, ["Hips"])[0]
    assert hips[2] == pytest.approx(100.0 * motion.root_positions[0, 1], rel=1e-6)


@pytest.mark.parametrize("content,message", [
    ("not a bvh\n", "expected HIERARCHY"),
    (None, "cannot read the file"),
])
def test_an_unreadable_file_is_refused_and_the_scene_kept(registered, tmp_path, helpers, content, message):
    path = tmp_path / "bad.bvh"
    if content is not None:
        path.write_text(content)
    before = helpers.snapshot()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.diffphase.import_bvh(filepath=str(path))
    assert helpers.snapshot() == before and len(bpy.data.armatures) == 0


def test_the_same_axis_for_forward_and_up_is_refused(registered, bvh_path, helpers):
    before = helpers.snapshot()
    with pytest.raises(RuntimeError, match=r"Forward \(-Z\) and Up \(Z\) must be different axes"):
        bpy.ops.diffphase.import_bvh(filepath=str(bvh_path), axis_up="Z", axis_forward="-Z")
    assert helpers.snapshot() == before


# --- what the CLI writes, through Blender's importer at its defaults ------------------------------


def cli_generate(monkeypatch, motion, *argv):
    """``python -m core generate ... --out`` in-process with ``motion`` as the synthesizer's result
    (no model): the CLI's own writing of the file, flags and defaults."""
    import core.synthesis

    class Fake:
        def __init__(self, generator, segments, options):
            self.generator = types.SimpleNamespace(autoencoder=types.SimpleNamespace(contact_rule=None))
            self.result = types.SimpleNamespace(motion=motion, segments=[])

        def run(self):
            yield 1, 1

    monkeypatch.setattr(cli, "generator_from_args", lambda args: None)
    monkeypatch.setattr(core.synthesis, "Synthesis", Fake)
    assert cli.main(["generate", "a person walks forward", "--seconds", "1", *argv]) == 0


def test_the_clis_default_bvh_lands_right_in_blenders_importer(tmp_path, monkeypatch, motion, helpers):
    path = tmp_path / "walk.bvh"
    cli_generate(monkeypatch, motion, "--out", str(path))
    defaults = {p.identifier: p.default for p in bpy.ops.import_anim.bvh.get_rna_type().properties
                if p.identifier in ("global_scale", "axis_forward", "axis_up")}
    assert defaults == {"global_scale": 1.0, "axis_forward": "-Z", "axis_up": "Y"}
    assert bpy.ops.import_anim.bvh(filepath=str(path)) == {"FINISHED"}      # every option at its default
    obj = bpy.context.active_object
    bpy.context.scene.frame_set(1)
    got = helpers.pose_heads(obj, motion.skeleton.names)
    hips_height = motion.root_positions[0, 1]                                  # 0.93 m (conftest's rig)
    assert abs(got[0, 2] - hips_height) < 0.02
    np.testing.assert_allclose(got, helpers.to_blender(motion.positions()[0]), atol=1e-4)
    # Our own reader reads it back (unit auto) as it was.
    np.testing.assert_allclose(Motion.read(path).positions(), motion.positions(), atol=1e-6)


def test_the_clis_centimetre_bvh_reads_at_scale_001(tmp_path, monkeypatch, motion, helpers):
    path = tmp_path / "walk_cm.bvh"
    cli_generate(monkeypatch, motion, "--out", str(path), "--unit", "cm")
    assert bpy.ops.import_anim.bvh(filepath=str(path), global_scale=0.01) == {"FINISHED"}
    bpy.context.scene.frame_set(1)
    got = helpers.pose_heads(bpy.context.active_object, motion.skeleton.names)
    np.testing.assert_allclose(got, helpers.to_blender(motion.positions()[0]), atol=1e-4)
    np.testing.assert_allclose(Motion.read(path).positions(), motion.positions(), atol=1e-6)
