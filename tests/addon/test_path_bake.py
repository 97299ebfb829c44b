"""A segment's Path: a curve made in the test, baked headless onto a DiffusionPhase armature; the
root follows the curve, the next segment goes on from its end, and a bad curve changes nothing."""

from __future__ import annotations

import bpy
import numpy as np
import pytest

import core.paths as core_paths
import diffusionphase_addon as addon
from diffusionphase_addon import generate as gen_mod


def _poly_curve(name: str, points) -> bpy.types.Object:
    data = bpy.data.curves.new(name, "CURVE")
    data.dimensions = "3D"
    spline = data.splines.new("POLY")
    spline.points.add(len(points) - 1)
    for p, (x, y) in zip(spline.points, points):
        p.co = (x, y, 0.0, 1.0)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    return obj


@pytest.fixture
def ready(tiny_generator, monkeypatch):
    addon.register()
    gen_mod.set_generator(tiny_generator)
    # the tiny random model's own travel is noise: say its locomotion goes 1.3 m / cycle
    monkeypatch.setattr(core_paths, "decoded_speed", lambda gen, prompt, cycle, seed, guidance=None: 1.3 / cycle)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    yield scene
    gen_mod.set_generator(None)
    addon.unregister()


def _root_track(obj, scene, frames) -> np.ndarray:
    """World positions ``(T, 3)`` of the armature's root bone head, frame by frame."""
    root = obj.pose.bones[0]
    out = []
    for f in frames:
        scene.frame_set(f)
        out.append(np.array(obj.matrix_world @ root.head))
    return np.array(out)


def test_a_segment_follows_its_curve_and_the_next_goes_on_from_its_end(ready, tiny_generator):
    settings = ready.diffusionphase
    curve = _poly_curve("Route", [(1.0, 0.0), (1.0, -5.0), (4.0, -5.0)])  # Blender: Z up, facing -Y
    walk = settings.segments.add()
    walk.prompt, walk.seconds, walk.path = "a person walks", 2.0, curve
    wave = settings.segments.add()
    wave.prompt, wave.seconds = "a person waves", 1.0
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    obj = settings.target
    walked = walk.seconds  # the path's time, written back for the timeline
    cycle = float(tiny_generator.predicted_cycle(["a person walks"])[0])
    from core.paths import distance_to_polyline, rounded

    speed = 1.3 / cycle
    corner = rounded(np.array([[0.0, 0.0], [0.0, 5.0], [3.0, 5.0]]), speed / np.radians(45.0))
    length = float(np.linalg.norm(np.diff(corner, axis=0), axis=1).sum())  # 8 m, its corner rounded
    assert walked == pytest.approx(length / speed, rel=0.02)  # at the locomotion's own speed
    n = int(round(walked * 30))
    track = _root_track(obj, ready, range(settings.frame_start, settings.frame_start + n))

    d = distance_to_polyline(track[:, :2], np.array([[1.0, 0.0], [1.0, -5.0], [4.0, -5.0]]))
    assert d.mean() < 0.15 and d.max() < 0.45
    np.testing.assert_allclose(track[0, :2], [1.0, 0.0], atol=0.05)
    np.testing.assert_allclose(track[-1, :2], [4.0, -5.0], atol=0.1)
    after = _root_track(obj, ready, [settings.frame_start + n + 5])[0]
    assert np.linalg.norm(after[:2] - [4.0, -5.0]) < 0.6  # the wave goes on from where the path ends
    from diffusionphase_addon.bake import action_fcurves

    last = max(k.co[0] for fc in action_fcurves(obj.animation_data.action) for k in fc.keyframe_points)
    assert int(round(last)) == settings.frame_start + n + 30 - 1  # the path's frames, then the wave's


def test_a_curve_too_short_changes_nothing(ready, helpers):
    settings = ready.diffusionphase
    seg = settings.segments.add()
    seg.prompt, seg.seconds, seg.path = "a person walks", 2.0, _poly_curve("Dot", [(0.0, 0.0), (0.0, 0.1)])
    bpy.context.view_layer.update()
    before = helpers.snapshot(ready)
    with pytest.raises(RuntimeError, match="'Dot'.*needs at least 0.5 m"):
        bpy.ops.diffphase.generate_bake()
    assert helpers.snapshot(ready) == before and seg.seconds == 2.0
