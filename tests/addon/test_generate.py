"""Generate & Bake headless, with small random models in place of the shipped ones.

The models are random (fast), so these tests check the plumbing: what is
baked is what core made, key counts follow the scene's rate, loops get a
Cycles modifier, and a cancelled or failed generation changes nothing.
"""

from __future__ import annotations

import types

import bpy
import numpy as np
import pytest

import diffusionphase_addon as addon
from diffusionphase_addon import generate as gen_mod
from core.synthesis import SynthesisOptions, generate
from diffusionphase_addon.bake import action_fcurves


@pytest.fixture
def ready(tiny_generator):
    addon.register()
    gen_mod.set_generator(tiny_generator)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    s = scene.diffusionphase
    for prompt, seconds in [("walk forward", 1.0), ("wave", 0.5)]:
        seg = s.segments.add()
        seg.prompt, seg.seconds = prompt, seconds
    yield scene
    gen_mod.set_generator(None)
    addon.unregister()


def run_operator(context, path: str = "execute") -> tuple[set[str], list]:
    """Generate & Bake as a button press runs it: ``(result, reports)``.

    ``path`` "execute" is the background path (``execute`` -> ``run``), "modal" the
    windowed one, its timer ticks driven by hand until it ends.
    """
    reports = []
    cls = gen_mod.DIFFPHASE_OT_generate_bake
    op = types.SimpleNamespace(report=lambda kind, msg: reports.append((kind, msg)), _timer=None, _job=None)
    for name in ("run", "modal", "_stop", "_finish", "_failed"):
        setattr(op, name, types.MethodType(getattr(cls, name), op))
    if path == "execute":
        return cls.execute(op, context), reports
    op._job = gen_mod.Job(context)
    tick = types.SimpleNamespace(type="TIMER")
    for _ in range(100):
        result = op.modal(context, tick)
        if result != {"RUNNING_MODAL"}:
            return result, reports
    raise AssertionError("the modal operator never ended")


@pytest.mark.parametrize("fps, frames", [(24, 36), (30, 45), (60, 90)])
def test_generate_and_bake_at_the_scene_rate(ready, fps, frames, tiny_generator, helpers):
    scene = ready
    scene.render.fps = fps
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    obj = scene.diffusionphase.target
    assert obj is not None and obj.type == "ARMATURE" and obj.name.startswith("DiffusionPhase")
    action = obj.animation_data.action
    assert action.name == "walk forward + wave"
    J = len(obj.data.bones)
    assert tuple(action.frame_range) == (1, frames)
    assert (scene.frame_start, scene.frame_end) == (1, max(250, frames))  # the new file's 1-250, extended
    from diffusionphase_addon.bake import count_keys

    assert count_keys(action) == frames * (4 * J + 3)
    assert sorted((m.frame, m.name) for m in scene.timeline_markers) == [(1, "DP: walk forward"),
                                                                          (1 + frames * 2 // 3, "DP: wave")]
    # What is baked is core's motion: bone heads after frame_set equal its FK.
    ref = generate([("walk forward", 1.0), ("wave", 0.5)], SynthesisOptions(fps=fps, seed=0), tiny_generator).motion
    for f in (0, frames // 2, frames - 1):
        scene.frame_set(1 + f)
        np.testing.assert_allclose(helpers.pose_heads(obj, ref.skeleton.names),
                                   helpers.to_blender(ref.positions()[f]), atol=1e-4)


def keyframes(action):
    """Every F-curve's keys of ``action``: {(data path, index): (K, 2) array of (frame, value)}."""
    from test_retarget_bake import all_keys

    out = {k: co.reshape(-1, 2) for k, co in all_keys(action).items()}
    return out


def test_a_second_bake_reuses_the_armature_and_keeps_the_first_action(ready):
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    obj = ready.diffusionphase.target
    first = obj.animation_data.action
    assert first.users == 2 and first.use_fake_user  # the armature plays it, and the take is kept
    first_keys = keyframes(first)
    ready.diffusionphase.seed = 3
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    # The same armature object carries the new bake; no second one is built.
    assert [o for o in bpy.data.objects if o.type == "ARMATURE"] == [obj]
    assert ready.diffusionphase.target == obj
    second = obj.animation_data.action
    assert second != first and second.name == "walk forward + wave.001"
    # The first action is still there under its name, no longer played, its keys untouched
    # (it was neither removed, reused nor overwritten by the second bake).
    assert bpy.data.actions.get("walk forward + wave") == first and first.name == "walk forward + wave"
    assert first.users - first.use_fake_user == 0  # nothing plays it any more
    after = keyframes(first)
    assert after.keys() == first_keys.keys() and len(after) == 4 * len(obj.data.bones) + 3
    for key, co in first_keys.items():
        np.testing.assert_array_equal(after[key], co, err_msg=str(key))
    # The second bake is another motion (seed 3), on the same channels.
    second_keys = keyframes(second)
    assert second_keys.keys() == first_keys.keys()
    assert any(not np.array_equal(second_keys[k], first_keys[k]) for k in first_keys)


def test_one_undo_takes_the_whole_bake_back_and_redo_brings_it_again(ready, helpers):
    bpy.ops.ed.undo_push(message="before the bake")
    before = helpers.snapshot(ready)
    # As a button press does: the operator runs with an undo push (its UNDO option).
    assert bpy.ops.diffphase.generate_bake("EXEC_DEFAULT", True) == {"FINISHED"}
    after = helpers.snapshot(bpy.context.scene)
    assert after != before and "walk forward + wave" in after[1]
    bpy.ops.ed.undo()
    assert helpers.snapshot(bpy.context.scene) == before
    assert bpy.context.scene.diffusionphase.target is None
    bpy.ops.ed.redo()
    assert helpers.snapshot(bpy.context.scene) == after
    assert bpy.context.scene.diffusionphase.target.animation_data.action.name == "walk forward + wave"


def test_the_panel_settings_reach_the_synthesizer(ready):
    s = ready.diffusionphase
    assert s.cleanup is True and gen_mod.Job(bpy.context).synthesis.options.cleanup is True  # on by default
    s.follow_pose, s.blend, s.seed, s.use_model_guidance, s.guidance = 0.3, 0.25, 7, False, 3.5
    s.cleanup = False
    job = gen_mod.Job(bpy.context)
    syn = job.synthesis
    assert syn.switch_pose_weight == pytest.approx(0.3) and syn.blend == pytest.approx(0.25 * syn.base)
    assert syn.seed == 7 and syn.guidance == pytest.approx(3.5) and syn.fps == 30
    assert syn.options.cleanup is False


def test_each_segment_s_play_setting_reaches_the_synthesizer(ready):
    s = ready.diffusionphase
    assert [seg.play for seg in s.segments] == ["auto", "auto"]  # as the model reads the prompt, by default
    assert [seg.once for seg in gen_mod.Job(bpy.context).synthesis.segments] == [None, None]
    s.segments[0].play, s.segments[1].play = "once", "cycle"
    job = gen_mod.Job(bpy.context)
    assert [seg.once for seg in job.synthesis.segments] == [True, False]
    assert [seg["play"] for seg in job.request["segments"]] == ["once", "cycle"]


def test_a_looped_segment_bakes_with_cycles(ready):
    s = ready.diffusionphase
    s.segments.remove(1)
    s.segments[0].loop = True
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    action = s.target.animation_data.action
    fcurves = list(action_fcurves(action))
    assert fcurves and all(any(m.type == "CYCLES" for m in fc.modifiers) for fc in fcurves)


@pytest.mark.parametrize("change, message", [
    (lambda s, scene: s.segments.clear(), "list of prompts is empty"),
    (lambda s, scene: setattr(s.segments[1], "prompt", "   "), "prompt is empty"),
    (lambda s, scene: setattr(scene.render, "fps", 1000), "frame rate"),
])
def test_bad_requests_leave_the_scene_as_it_was(ready, change, message, helpers):
    change(ready.diffusionphase, ready)
    bpy.context.view_layer.update()  # what the change itself sets off (markers follow a frame rate)
    before = helpers.snapshot(ready)
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.diffphase.generate_bake()
    assert helpers.snapshot(ready) == before


def test_a_mismatched_armature_is_refused(ready, helpers):
    bpy.ops.object.armature_add()
    other = bpy.context.active_object
    ready.diffusionphase.target = other
    before = helpers.snapshot(ready)
    with pytest.raises(RuntimeError, match="cannot carry DiffusionPhase motion"):
        bpy.ops.diffphase.generate_bake()
    assert helpers.snapshot(ready) == before and other.animation_data is None


def test_cancelling_midway_changes_nothing(ready, helpers):
    """The modal path, driven by hand: a few timer ticks, then ESC."""
    before = helpers.snapshot(ready)
    op = types.SimpleNamespace(report=lambda *a: None, _timer=None)
    for name in ("modal", "_stop", "_finish"):
        setattr(op, name, types.MethodType(getattr(gen_mod.DIFFPHASE_OT_generate_bake, name), op))
    op._job = gen_mod.Job(bpy.context)
    tick = types.SimpleNamespace(type="TIMER")
    assert op.modal(bpy.context, tick) == {"RUNNING_MODAL"}
    assert op.modal(bpy.context, types.SimpleNamespace(type="ESC")) == {"CANCELLED"}
    assert helpers.snapshot(ready) == before and not ready.diffusionphase.running
    # Driven to the end instead, it bakes.
    op._job = gen_mod.Job(bpy.context)
    for ticks in range(1, 20):
        result = op.modal(bpy.context, tick)
        if result != {"RUNNING_MODAL"}:
            break
    assert result == {"FINISHED"} and ticks == 5  # start, two samples, the decode, the end: then the bake
    assert ready.diffusionphase.target.animation_data.action.name == "walk forward + wave"


# --- all or nothing after the synthesis: every step of the bake is rolled back ---------


def _bake_once_then_change_the_scene(scene):
    """A first bake, then the user's own edits: the armature now plays an action of its own."""
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    obj = scene.diffusionphase.target
    obj.pose.bones["Spine"].rotation_mode = "XYZ"
    scene.frame_start, scene.frame_end = 5, 80
    scene.diffusionphase.seed = 4
    return obj


@pytest.mark.parametrize("path", ["execute", "modal"])
@pytest.mark.parametrize("onto", ["new", "reused"])
def test_a_failure_adding_cycles_leaves_the_scene_as_it_was(ready, helpers, monkeypatch, onto, path):
    s = ready.diffusionphase
    if onto == "reused":
        _bake_once_then_change_the_scene(ready)
    else:  # the armature built for the bake is made active and selected: that is undone too
        cube = bpy.data.objects.new("Cube", bpy.data.meshes.new("Cube"))
        ready.collection.objects.link(cube)
        bpy.context.view_layer.objects.active = cube
        cube.select_set(True)
    s.segments.remove(1)
    s.segments[0].loop = True
    ready.timeline_markers.new("mine", frame=12)
    before = helpers.snapshot(ready)
    real = gen_mod.add_cycles

    def failing(action, **kw):
        real(action, **kw)
        raise RuntimeError("cycles broke")

    monkeypatch.setattr(gen_mod, "add_cycles", failing)
    result, reports = run_operator(bpy.context, path)
    assert result == {"CANCELLED"}
    assert reports == [({"ERROR"}, "DiffusionPhase failed (RuntimeError: cycles broke); see the system console")]
    assert helpers.snapshot(ready) == before
    assert "walk forward" not in bpy.data.actions and not bpy.data.armatures.get("DiffusionPhase.001")


@pytest.mark.parametrize("onto", ["new", "target"])
def test_a_failure_placing_the_markers_leaves_the_scene_as_it_was(ready, helpers, monkeypatch, onto):
    s = ready.diffusionphase
    obj = _bake_once_then_change_the_scene(ready) if onto == "target" else None
    ready.timeline_markers.new("mine", frame=12)
    before = helpers.snapshot(ready)
    assert [m.name for m in ready.timeline_markers if m.name.startswith("DP: ")] == ["DP: walk forward", "DP: wave"]

    def failing(scene):
        """Half the work, then a failure: one marker gone, one renamed and moved, one new."""
        first, second = [m for m in scene.timeline_markers if m.name.startswith("DP: ")]
        scene.timeline_markers.remove(first)
        second.name, second.frame = "DP: waved", 99
        scene.timeline_markers.new("DP: extra", frame=3)
        raise RuntimeError("markers broke")

    monkeypatch.setattr(gen_mod, "sync_markers", failing)
    result, reports = run_operator(bpy.context)
    assert result == {"CANCELLED"}
    assert reports == [({"ERROR"}, "DiffusionPhase failed (RuntimeError: markers broke); see the system console")]
    assert helpers.snapshot(ready) == before
    assert s.target == obj
    if obj is not None:
        assert obj.animation_data.action.name == "walk forward + wave"


def test_keys_past_blenders_last_frame_are_refused_up_front(ready, helpers, monkeypatch):
    last = bpy.types.Scene.bl_rna.properties["frame_end"].hard_max
    assert last == 1_048_574
    s = ready.diffusionphase
    s.segments[0].seconds = 3.0               # 3.5 s at 30 fps: 105 frames
    s.frame_start = 1_048_500                 # would end on 1,048,604
    before = helpers.snapshot(ready)
    with monkeypatch.context() as m:
        m.setattr(gen_mod, "shared_generator", lambda *a: pytest.fail("the models were loaded"))
        result, reports = run_operator(bpy.context)
    assert result == {"CANCELLED"}
    assert reports == [({"ERROR"}, "the motion (105 frames from frame 1048500) would end on frame 1048604, "
                                   "past frame 1048574, the last frame Blender allows; set the start frame "
                                   "to 1048470 or earlier")]
    assert helpers.snapshot(ready) == before
    # Ending exactly on the last frame is fine.
    s.frame_start = 1_048_470
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    assert (ready.frame_start, ready.frame_end) == (1, last)  # extended to hold the bake
    assert tuple(s.target.animation_data.action.frame_range) == (1_048_470, last)


def test_the_panel_shows_what_each_prompt_was_read_as(ready, tiny_generator):
    from core.denoiser import PhaseDenoiser
    from core.generator import PhaseGenerator
    from core.phrasings import Phrasings

    model = PhaseDenoiser(tiny_generator.denoiser.config).eval()
    texts = ["a person walks forward", "a person waves a hand"]
    model.phrasings = Phrasings.build(texts, tiny_generator.text.encode(texts))
    gen_mod.set_generator(PhaseGenerator(model, tiny_generator.autoencoder, fps=20.0))
    scene = ready
    segs = scene.diffusionphase.segments
    result, reports = run_operator(bpy.context)  # as typed, the default: nothing is read as a caption
    assert result == {"FINISHED"}
    assert [s.understood for s in segs] == ["", ""]
    assert "read as" not in [m for kind, m in reports if "INFO" in kind][-1]
    assert scene.diffusionphase.target.animation_data.action["diffusionphase"]["read_as_caption"] in (0, False)
    scene.diffusionphase.read_as_caption = True
    result, reports = run_operator(bpy.context)
    assert result == {"FINISHED"}
    assert [s.understood for s in segs] == ["a person walks forward", "a person waves a hand"]
    info = [m for kind, m in reports if "INFO" in kind][-1]
    assert "'wave' read as 'a person waves a hand'" in info and "'walk forward' read as" in info
    assert scene.diffusionphase.target.animation_data.action["diffusionphase"]["read_as_caption"] in (1, True)
    segs[1].prompt = "jump"  # a new prompt: what the last bake read belongs to the old one
    assert segs[1].understood == "" and segs[0].understood == "a person walks forward"
