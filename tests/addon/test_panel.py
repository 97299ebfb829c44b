"""The N-panel, the segment list, the timeline markers and the settings (headless)."""

from __future__ import annotations

import types

import bpy
import pytest

import diffusionphase_addon as addon
from diffusionphase_addon import props, ui
from mock_layout import MockLayout


@pytest.fixture
def registered():
    addon.register()
    yield
    addon.unregister()


def markers(scene):
    return sorted((m.frame, m.name) for m in scene.timeline_markers)


def test_register_adds_the_settings_and_unregister_removes_them(registered):
    scene = bpy.context.scene
    assert len(scene.diffusionphase.segments) == 0 and scene.diffusionphase.seed == 0
    assert hasattr(bpy.types, "DIFFPHASE_PT_main") and hasattr(bpy.types, "DIFFPHASE_OT_generate_bake")
    addon.unregister()
    assert not hasattr(bpy.types.Scene, "diffusionphase") and not hasattr(bpy.types, "DIFFPHASE_PT_main")
    addon.register()
    assert hasattr(bpy.types.Scene, "diffusionphase")


def test_defaults_are_the_synthesizers(registered):
    from core.synthesis import SWITCH_POSE_WEIGHT

    settings = bpy.context.scene.diffusionphase
    assert settings.follow_pose == pytest.approx(SWITCH_POSE_WEIGHT)
    assert settings.blend == pytest.approx(0.5)
    assert settings.cleanup is True  # SynthesisOptions' default: the feet are cleaned up


def test_guidance_shown_is_the_shipped_models(registered):
    from core.checkpoint import read_config, shipped
    from core.generator import PhaseGenerator

    shipped_scale = read_config(shipped("diffusion"), "diffusion")["config"]["guidance"]
    settings = bpy.context.scene.diffusionphase
    assert settings.guidance == pytest.approx(shipped_scale)  # unticking "Model's Guidance" starts there
    assert PhaseGenerator.resolve_guidance(types.SimpleNamespace(denoiser=types.SimpleNamespace(
        config=types.SimpleNamespace(guidance=shipped_scale))), None) == pytest.approx(shipped_scale)
    log = []
    settings.segments.add()
    ui.DIFFPHASE_PT_main.draw(types.SimpleNamespace(layout=MockLayout(log)), bpy.context)
    labels = [kw.get("text", "") for name, _, kw in log if name == "label"]
    assert f"Guidance {shipped_scale:g}" in labels  # the model's scale, not a number of the panel's own
    settings.use_model_guidance = False
    log.clear()
    ui.DIFFPHASE_PT_main.draw(types.SimpleNamespace(layout=MockLayout(log)), bpy.context)
    assert any(name == "prop" and args[1:] == ("guidance",) for name, args, _ in log)


def test_segment_operators_and_markers(registered):
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    s = scene.diffusionphase
    scene.timeline_markers.new("my own marker", frame=5)
    assert bpy.ops.diffphase.segment_add() == {"FINISHED"}
    assert bpy.ops.diffphase.segment_add() == {"FINISHED"}
    s.segments[0].prompt, s.segments[0].seconds = "walk forward", 2.0
    s.segments[1].prompt, s.segments[1].seconds = "wave", 1.5
    assert markers(scene) == [(1, "DP: walk forward"), (5, "my own marker"), (49, "DP: wave")]
    s.segments[0].seconds = 3.0  # a longer first segment moves the markers after it
    assert markers(scene) == [(1, "DP: walk forward"), (5, "my own marker"), (73, "DP: wave")]
    s.frame_start = 10
    assert markers(scene)[-1] == (82, "DP: wave")
    s.active_index = 1
    assert bpy.ops.diffphase.segment_move(direction="UP") == {"FINISHED"}
    assert [x.prompt for x in s.segments] == ["wave", "walk forward"] and s.active_index == 0
    assert markers(scene) == [(5, "my own marker"), (10, "DP: wave"), (46, "DP: walk forward")]
    assert bpy.ops.diffphase.segment_move(direction="UP") == {"CANCELLED"}  # warned: already first
    assert bpy.ops.diffphase.segment_remove() == {"FINISHED"}
    assert bpy.ops.diffphase.segment_remove() == {"FINISHED"}
    assert markers(scene) == [(5, "my own marker")]
    assert bpy.ops.diffphase.segment_remove() == {"CANCELLED"}


def test_segment_frames_follow_the_scene_rate(registered):
    scene = bpy.context.scene
    s = scene.diffusionphase
    for seconds in (2.0, 1.25):
        s.segments.add().seconds = seconds
    for fps, base, want in [(24, 1.0, [(1, 48), (49, 30)]), (30, 1.001, [(1, 60), (61, 37)]),
                            (60, 1.0, [(1, 120), (121, 75)])]:
        scene.render.fps, scene.render.fps_base = fps, base
        assert props.segment_frames(s, props.scene_fps(scene)) == want




def test_panel_draw_with_a_mock_layout(registered):
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    scene.diffusionphase.segments.add().prompt = "a person walks forward"  # 4 s by default
    log = []
    panel = types.SimpleNamespace(layout=MockLayout(log))
    ui.DIFFPHASE_PT_main.draw(panel, bpy.context)
    called = {name for name, _, _ in log}
    assert {"template_list", "operator", "prop", "label"} <= called
    ops = [args[0] for name, args, _ in log if name == "operator"]
    assert "diffphase.generate_bake" in ops and "diffphase.segment_add" in ops
    assert any(name == "prop" and args[1:] == ("cleanup",) for name, args, _ in log)  # "Clean Up Feet"
    labels = [kw.get("text", args[0] if args else "") for name, args, kw in log if name == "label"]
    assert any("1 segment(s), 120 frames" in t for t in labels)
    # While a generation runs the button gives way to a progress bar.
    scene.diffusionphase.running, scene.diffusionphase.progress = True, 0.5
    log.clear()
    ui.DIFFPHASE_PT_main.draw(panel, bpy.context)
    assert any(name == "progress" for name, _, _ in log)
    assert "diffphase.generate_bake" not in [args[0] for name, args, _ in log if name == "operator"]


def test_panel_says_what_to_do_without_core(registered, monkeypatch):
    monkeypatch.setattr(addon, "core_status", lambda: (False, "DiffusionPhase needs the Python package 'torch'"))
    log = []
    ui.DIFFPHASE_PT_main.draw(types.SimpleNamespace(layout=MockLayout(log)), bpy.context)
    text = " ".join(kw.get("text", "") for name, _, kw in log if name == "label")
    assert "needs the Python package" in text and "Site-packages" in text
