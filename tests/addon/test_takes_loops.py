"""The animator's workflow (headless, tiny random models): loops that cycle without a skipped
frame, in place or carrying on; takes that stay in the file and say how they were made;
Regenerate; a scene range that holds the bake; markers that follow the frame rate."""

from __future__ import annotations

import json

import bpy
import numpy as np
import pytest

from diffusionphase_addon import generate as gen_mod
from test_retarget_bake import mixamo_armature, ready, registered  # noqa: F401
from diffusionphase_addon.bake import action_fcurves


def loop_scene(scene, root="IN_PLACE", seconds=2.0):
    seg = scene.diffusionphase.segments[0]
    seg.prompt, seg.seconds, seg.mode, seg.loop = "walk forward", seconds, "repeat", True
    scene.diffusionphase.loop_root = root
    scene.diffusionphase.frame_range = "EXACT"


def heads_at(obj, frame):
    bpy.context.scene.frame_set(frame)
    return np.array([np.array(obj.matrix_world @ pb.head) for pb in obj.pose.bones])


def cycles_modes(action):
    out = {}
    for fc in action_fcurves(action):
        mods = [m for m in fc.modifiers if m.type == "CYCLES"]
        out[fc.data_path, fc.array_index] = mods[0].mode_after if mods else None
    return out


def key_count(action):
    return max(len(fc.keyframe_points) for fc in action_fcurves(action))


# --- loops ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("target", ["ours", "mixamo"])
def test_an_in_place_loop_cycles_onto_its_first_frame(ready, target):
    scene = ready
    loop_scene(scene, "IN_PLACE")
    if target == "mixamo":
        scene.diffusionphase.target = mixamo_armature()
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    obj = scene.diffusionphase.target
    action = obj.animation_data.action
    start, end = scene.frame_start, scene.frame_end
    assert end - start + 1 == 60 and key_count(action) == 61  # the closing key is the next cycle's first
    # The frame after the last is exactly the first: nothing skipped, nothing thrown away.
    np.testing.assert_allclose(heads_at(obj, end + 1), heads_at(obj, start), atol=1e-4)
    np.testing.assert_allclose(heads_at(obj, end + 61), heads_at(obj, start), atol=1e-4)
    # The wrap is a step like the others.
    steps = [np.abs(heads_at(obj, f + 1) - heads_at(obj, f)).max() for f in range(start, end + 1)]
    assert steps[-1] <= max(steps[:-1]) + 1e-6
    assert set(cycles_modes(action).values()) == {"REPEAT"}


def test_a_loop_with_offset_carries_on_straight(ready):
    scene = ready
    loop_scene(scene, "OFFSET")
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    obj = scene.diffusionphase.target
    action = obj.animation_data.action
    start, end = scene.frame_start, scene.frame_end
    first, after, twice = heads_at(obj, start), heads_at(obj, end + 1), heads_at(obj, end + 61)
    shift = after[0] - first[0]
    assert abs(shift[2]) < 1e-6  # on the ground
    np.testing.assert_allclose(after, first + shift, atol=1e-4)       # the same pose, moved on
    np.testing.assert_allclose(twice, first + 2 * shift, atol=1e-4)   # and on again, straight
    modes = cycles_modes(action)
    root_loc = {k: v for k, v in modes.items() if k[0] == 'pose.bones["Hips"].location'}
    assert set(root_loc.values()) == {"REPEAT_OFFSET"} and len(root_loc) == 3
    assert {v for k, v in modes.items() if k not in root_loc} == {"REPEAT"}


def test_a_turning_loop_is_written_out_cycle_after_cycle(ready):
    scene = ready
    loop_scene(scene, "OFFSET_TURN")
    scene.diffusionphase.loop_cycles = 3
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    action = scene.diffusionphase.target.animation_data.action
    assert scene.frame_end - scene.frame_start + 1 == 180 and key_count(action) == 180
    assert set(cycles_modes(action).values()) == {None}


# --- takes -----------------------------------------------------------------------------------------


def test_every_take_stays_and_says_how_it_was_made(ready, tmp_path):
    scene = ready
    settings = scene.diffusionphase
    takes = []
    for seed in (3, 4, 5):
        settings.seed = seed
        assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
        takes.append(settings.target.animation_data.action.name)
    assert len(set(takes)) == 3 and settings.target.animation_data.action.name == takes[-1]
    path = str(tmp_path / "takes.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    for name, seed in zip(takes, (3, 4, 5)):
        action = bpy.data.actions[name]  # still in the file after a save and a reload
        info = action["diffusionphase"]
        assert info["seed"] == seed and info["fps"] == 30.0 and info["blend"] == pytest.approx(0.5)
        assert json.loads(info["segments"]) == [{"prompt": "walk forward", "seconds": 1.0, "mode": "repeat",
                                                 "loop": False, "play": "auto"}]
        assert info["guidance"] > 0 and info["diffusion"] and info["autoencoder"] and info["text_encoder"]
        assert info["follow_pose"] == pytest.approx(0.25) and info["cleanup"] in (0, 1, True, False)
        assert info["addon_version"] == gen_mod.addon_version() != "unknown"


def test_regenerate_makes_a_new_take_with_the_next_seed(ready):
    scene = ready
    settings = scene.diffusionphase
    settings.seed = 41
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    first = settings.target.animation_data.action
    assert bpy.ops.diffphase.generate_bake(new_seed=True) == {"FINISHED"}
    second = settings.target.animation_data.action
    assert second != first and settings.seed == 42 and second["diffusionphase"]["seed"] == 42
    assert first.name in bpy.data.actions and first.use_fake_user
    keys = lambda a: np.array([k.co[1] for fc in a.layers[0].strips[0].channelbags[0].fcurves  # noqa: E731
                               for k in fc.keyframe_points])
    assert not np.allclose(keys(first), keys(second))  # another motion


def test_a_failed_regenerate_keeps_the_seed(ready, monkeypatch):
    scene = ready
    scene.diffusionphase.seed = 7

    def broken(scene):
        raise RuntimeError("markers failed")

    monkeypatch.setattr(gen_mod, "sync_markers", broken)
    with pytest.raises(RuntimeError, match="markers failed"):
        bpy.ops.diffphase.generate_bake(new_seed=True)
    assert scene.diffusionphase.seed == 7 and not bpy.data.actions


# --- the scene ---------------------------------------------------------------------------------


@pytest.mark.parametrize("mode, before, want", [("EXTEND", (1, 500), (1, 500)), ("EXTEND", (1, 100), (1, 130)),
                                                ("EXTEND", (120, 400), (101, 400)), ("EXACT", (1, 500), (101, 130))])
def test_the_scene_range_holds_the_bake(ready, mode, before, want):
    scene = ready
    scene.frame_start, scene.frame_end = before
    scene.diffusionphase.frame_start = 101
    scene.diffusionphase.frame_range = mode
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    assert (scene.frame_start, scene.frame_end) == want


def test_markers_follow_a_change_of_frame_rate(ready):
    scene = ready
    seg = scene.diffusionphase.segments.add()
    seg.prompt, seg.seconds = "wave", 2.0
    ours = lambda: sorted(m.frame for m in scene.timeline_markers if m.name.startswith("DP:"))  # noqa: E731
    assert ours() == [1, 31]
    scene.render.fps = 60
    bpy.context.view_layer.update()
    assert ours() == [1, 61]
