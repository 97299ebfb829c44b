"""A BVH written by ``core`` reads back through Blender's own BVH importer.

This pins our BVH writer (channel order, Euler convention, End Sites,
metres) to an independent reader: after ``frame_set`` the importer's pose
bone heads equal our forward kinematics, in Blender axes, to 0.1 mm.
"""

from __future__ import annotations

import addon_utils
import bpy
import numpy as np
import pytest


@pytest.fixture(autouse=True)
def bvh_importer():
    if not hasattr(bpy.ops.import_anim, "bvh") or "io_anim_bvh" not in bpy.context.preferences.addons:
        addon_utils.enable("io_anim_bvh", default_set=True)
    assert "io_anim_bvh" in bpy.context.preferences.addons


@pytest.mark.parametrize("order", ["ZXY", "XYZ"])
def test_core_bvh_imports_into_blender_with_fk_positions(tmp_path, motion, helpers, order):
    path = tmp_path / f"clip_{order}.bvh"
    motion.write_bvh(path, order=order, unit="m")
    result = bpy.ops.import_anim.bvh(
        filepath=str(path),
        axis_forward="-Z", axis_up="Y",   # BVH Y up, +Z forward -> Blender Z up, -Y forward
        global_scale=1.0,                 # written in metres
        rotate_mode="NATIVE",             # keep the file's Euler order
        frame_start=1, use_fps_scale=False, update_scene_fps=True, update_scene_duration=True,
    )
    assert result == {"FINISHED"}
    obj = bpy.context.active_object
    assert obj.type == "ARMATURE"
    names = motion.skeleton.names
    assert set(b.name for b in obj.data.bones) == set(names)

    expected = helpers.to_blender(motion.positions())          # (T, J, 3)
    scene = bpy.context.scene
    # update_scene_duration only ever extends the range, so check the action's.
    assert tuple(obj.animation_data.action.frame_range) == (1, motion.num_frames)
    for frame in (0, 1, motion.num_frames // 2, motion.num_frames - 1):
        scene.frame_set(frame + 1)                             # BVH frame 0 is scene frame 1
        got = helpers.pose_heads(obj, names)
        np.testing.assert_allclose(got, expected[frame], atol=1e-4)
