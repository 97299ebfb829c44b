"""The add-on's settings: one PropertyGroup on the Scene, and the add-on preferences.

``scene.diffusionphase`` holds the chain of segments (prompt, seconds, mode,
loop, play), the seed, the guidance scale, the target armature, what the motion
starts from (free, the armature's current pose, or the end of its action), the
start frame and whether the feet are cleaned up.  The frame rate is the scene's (``render.fps / render.fps_base``).
Each segment shows on the timeline as a marker named by its prompt at its
start frame; editing a segment's length or prompt moves and renames the
markers after it (:func:`sync_markers`).
"""

from __future__ import annotations

import functools

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

#: Timeline markers the add-on owns start with this (so the user's own markers are never touched).
MARKER_PREFIX = "DP: "
MAX_SECONDS = 3600.0
#: A segment's Play setting as :attr:`core.synthesis.Segment.once` (None: as the model reads the prompt).
PLAY_ONCE = {"auto": None, "once": True, "cycle": False}


def play_name(once: bool | None) -> str:
    """The Play setting of a :attr:`core.synthesis.Segment.once` value."""
    return "auto" if once is None else ("once" if once else "cycle")


def scene_fps(scene: bpy.types.Scene) -> float:
    """The scene's frame rate, ``render.fps / render.fps_base``."""
    return scene.render.fps / scene.render.fps_base


def segment_frames(settings, fps: float) -> list[tuple[int, int]]:
    """``(start_frame, frames)`` of each segment on the scene's timeline (core's placement)."""
    from core.timeline import segment_frames as place

    return place([seg.seconds for seg in settings.segments], fps, settings.frame_start)


@functools.lru_cache(maxsize=1)
def model_guidance() -> float | None:
    """The shipped diffusion model's default guidance scale (read from its ``config.json``
    without torch), or None when the model cannot be read (the panel then says what is wrong)."""
    try:
        from core.checkpoint import read_config, shipped

        return float(read_config(shipped("diffusion"), "diffusion")["config"]["guidance"])
    except Exception:  # noqa: BLE001  (a broken install must not stop the add-on registering)
        return None


def sync_markers(scene: bpy.types.Scene) -> None:
    """Make the add-on's timeline markers match the segments (the user's markers stay)."""
    settings = scene.diffusionphase
    settings.marker_fps = scene_fps(scene)
    ours = [m for m in scene.timeline_markers if m.name.startswith(MARKER_PREFIX)]
    frames = segment_frames(settings, scene_fps(scene))
    wanted = [(MARKER_PREFIX + (seg.prompt.strip() or "(empty prompt)"), start)
              for seg, (start, _n) in zip(settings.segments, frames)]
    for marker in ours[len(wanted):]:
        scene.timeline_markers.remove(marker)
    for i, (name, frame) in enumerate(wanted):
        if i < len(ours):
            ours[i].name, ours[i].frame = name, frame
        else:
            scene.timeline_markers.new(name, frame=frame)


def _changed(self, context) -> None:
    scene = getattr(context, "scene", None)
    if scene is not None and hasattr(scene, "diffusionphase"):
        sync_markers(scene)


def _prompt_changed(self, context) -> None:
    self.understood = ""  # what the last bake read belongs to the old prompt
    _changed(self, context)


@bpy.app.handlers.persistent
def follow_frame_rate(scene=None, depsgraph=None) -> None:
    """After a change of a scene's frame rate, its segment markers move to where the segments now
    fall (``depsgraph_update_post``, which a frame-rate change sets off): no new bake needed."""
    for sc in bpy.data.scenes:
        settings = getattr(sc, "diffusionphase", None)
        if settings is None or not len(settings.segments) or settings.running:
            continue
        if abs(settings.marker_fps - scene_fps(sc)) > 1e-6 * scene_fps(sc):
            sync_markers(sc)


def _is_armature(self, obj) -> bool:
    return obj.type == "ARMATURE"


def _is_curve(self, obj) -> bool:
    return obj.type == "CURVE"


class DIFFPHASE_PG_segment(bpy.types.PropertyGroup):
    """One prompt on the timeline."""

    prompt: StringProperty(  # type: ignore[valid-type]
        name="Prompt", description="What the character does, e.g. 'a person walks forward'",
        default="a person walks forward", update=_prompt_changed)
    understood: StringProperty(  # type: ignore[valid-type]
        name="Read as", description="The caption the model read this prompt as at the last bake (the nearest of "
                                    "those it trained on); empty until a bake, or where it read the prompt as typed",
        default="")
    seconds: FloatProperty(  # type: ignore[valid-type]
        name="Seconds", description="How long this segment lasts", default=4.0, min=0.05,
        max=MAX_SECONDS, soft_max=120.0, unit="TIME_ABSOLUTE", update=_changed)
    mode: EnumProperty(  # type: ignore[valid-type]
        name="Mode", description="How the motion is made longer than one cycle",
        items=[("repeat", "Repeat", "Sample one cycle and repeat it (smooth, exactly periodic)"),
               ("generate", "Generate", "Sample each cycle anew, each from the pose the last one ends in")],
        default="repeat")
    loop: BoolProperty(  # type: ignore[valid-type]
        name="Loop", description="Fit whole cycles into the segment, so it ends where it starts "
                                 "(a seamless loop when it is the whole action); Repeat mode only",
        default=False)
    play: EnumProperty(  # type: ignore[valid-type]
        name="Play", description="Whether the action is done once or goes on for the whole segment",
        items=[("auto", "Auto", "As the model reads the prompt: an action done once (a bow, a raise of the hand) "
                                "plays once and holds, one that repeats (a walk, a wave) goes on"),
               ("once", "Once", "Play the action once, then hold the pose it ends in"),
               ("cycle", "Cycle", "Repeat the action's cycle for the whole segment")],
        default="auto", update=_changed)
    path: PointerProperty(  # type: ignore[valid-type]
        name="Path", description="A curve the character walks along, facing along it, at the prompt's own speed "
                                 "(the path's length sets the segment's; the segments around it lead into it and "
                                 "go on from its end); empty: no path", type=bpy.types.Object, poll=_is_curve)


def _slot_edited(self, context) -> None:
    """A bone chosen by hand: the map is the user's now (``BoneMap.family`` ``custom``)."""
    rig = getattr(self.id_data, "diffusionphase_rig", None)  # the armature object
    if rig is not None and rig.family != "custom":
        rig.family = "custom"


class DIFFPHASE_PG_bone_slot(bpy.types.PropertyGroup):
    """One slot of a bone map: a canonical joint and the rig's bone that fills it ('' for none)."""

    slot: StringProperty(name="Slot", description="Joint of the DiffusionPhase rig")  # type: ignore[valid-type]
    bone: StringProperty(  # type: ignore[valid-type]
        name="Bone", description="Bone of this armature that follows the slot (empty: none)", update=_slot_edited)


class DIFFPHASE_PG_rig(bpy.types.PropertyGroup):
    """The bone map of one armature (``Object.diffusionphase_rig``): slot -> bone, and how it was found.

    Empty until Auto Map, a loaded preset or the first Generate & Bake onto the armature fills it
    (:func:`.rig.store_map`); Generate & Bake retargets by it.
    """

    slots: CollectionProperty(type=DIFFPHASE_PG_bone_slot)  # type: ignore[valid-type]
    family: StringProperty(name="Rig Family", default="")  # type: ignore[valid-type]
    show_map: BoolProperty(name="Bone Map", description="Show the slot -> bone map", default=False)  # type: ignore[valid-type]


class DIFFPHASE_PG_settings(bpy.types.PropertyGroup):
    """Everything a generation needs, stored with the scene."""

    segments: CollectionProperty(type=DIFFPHASE_PG_segment)  # type: ignore[valid-type]
    active_index: IntProperty(name="Active Segment", default=0, min=0)  # type: ignore[valid-type]
    seed: IntProperty(  # type: ignore[valid-type]
        name="Seed", description="The same seed and segments give the same motion", default=0, min=0)
    use_model_guidance: BoolProperty(  # type: ignore[valid-type]
        name="Model's Guidance", description="Use the guidance scale the model was tuned with", default=True)
    guidance: FloatProperty(  # type: ignore[valid-type]
        name="Guidance", description="Classifier-free guidance scale: higher follows the prompt more "
                                     "closely, lower gives more variety (1 = none)",
        default=model_guidance() or 1.0, min=1.0, max=10.0)
    target: PointerProperty(  # type: ignore[valid-type]
        name="Armature", description="Armature to bake onto: a DiffusionPhase armature or any humanoid rig, "
                                     "which the motion is retargeted to (empty: a new DiffusionPhase armature)",
        type=bpy.types.Object, poll=_is_armature)
    start_from: EnumProperty(  # type: ignore[valid-type]
        name="Start From", description="What the new motion starts from",
        items=[("NONE", "Free", "The motion starts from whatever pose the prompt brings"),
               ("CURRENT_POSE", "Current Pose", "Start from the pose the armature has at the start frame"),
               ("CONTINUE", "Continue Action", "Start after the last key of the armature's action, from its "
                                               "last pose, in a new action that holds the old keys first "
                                               "(the old action is kept as it was)")],
        default="NONE")
    frame_start: IntProperty(  # type: ignore[valid-type]
        name="Start Frame", description="Scene frame of the motion's first frame", default=1,
        update=_changed)
    blend: FloatProperty(  # type: ignore[valid-type]
        name="Blend", description="Seconds of cross-fade across each join between segments",
        default=0.5, min=0.0, max=5.0)
    follow_pose: FloatProperty(  # type: ignore[valid-type]
        name="Follow Pose", description="How strongly a segment with a new prompt starts from the pose the last "
                                        "one ends in: 1 carries the old motion on, lower lets the new prompt take "
                                        "over sooner (the blend keeps the join smooth)",
        default=0.25, min=0.0, max=1.0, subtype="FACTOR")
    cleanup: BoolProperty(  # type: ignore[valid-type]
        name="Clean Up Feet", description="Plant the feet while they touch the ground (two-bone IK), "
                                          "put them on the floor, and take out the slow drift of a figure "
                                          "standing in place; off keeps the generated motion as it is",
        default=True)
    read_as_caption: BoolProperty(  # type: ignore[valid-type]
        name="Read as Nearest Caption", description="Read each prompt as the nearest of the captions the model "
                                                    "trained on, shown under it as 'Read as' after a bake: keeps "
                                                    "more of the style of free phrasings, but can drop a direction "
                                                    "('running backward' read as 'running forward'); off reads "
                                                    "the prompt as typed",
        default=False)
    loop_root: EnumProperty(  # type: ignore[valid-type]
        name="Loop Root", description="What the root does from cycle to cycle of a loop that is the whole action",
        items=[("OFFSET", "Cycle with Offset", "The character carries on each cycle, straight: the turn is taken "
                                               "out and the root's location repeats with offset"),
               ("IN_PLACE", "In Place", "Travel and turn taken out: the cycle stays where it is "
                                        "(for game engines, which move the character themselves)"),
               ("OFFSET_TURN", "Cycle with Offset, Turning", "The character carries on each cycle, turning "
                                                            "as it does: the cycles are written out one "
                                                            "after another (a curve's offset cannot turn)")],
        default="OFFSET")
    loop_cycles: IntProperty(  # type: ignore[valid-type]
        name="Cycles", description="How many cycles a turning loop writes out", default=4, min=1, max=1000)
    frame_range: EnumProperty(  # type: ignore[valid-type]
        name="Scene Range", description="What a bake does to the scene's frame range",
        items=[("EXTEND", "Extend", "Make the scene's range hold the bake, keeping the rest of it"),
               ("EXACT", "Set to Bake", "Set the scene's range to the bake")],
        default="EXTEND")
    marker_fps: FloatProperty(  # type: ignore[valid-type]
        name="Marker Frame Rate", description="The frame rate the segment markers were placed at",
        default=0.0, options={"HIDDEN"})
    # Shown while a generation runs.
    progress: FloatProperty(name="Progress", default=0.0, min=0.0, max=1.0,  # type: ignore[valid-type]
                            subtype="FACTOR")
    status: StringProperty(name="Status", default="")  # type: ignore[valid-type]
    running: BoolProperty(name="Running", default=False)  # type: ignore[valid-type]


classes = (DIFFPHASE_PG_segment, DIFFPHASE_PG_bone_slot, DIFFPHASE_PG_rig, DIFFPHASE_PG_settings)


def register() -> None:
    for cls in classes:
        if not getattr(cls, "is_registered", False):
            bpy.utils.register_class(cls)
    bpy.types.Scene.diffusionphase = PointerProperty(type=DIFFPHASE_PG_settings)
    bpy.types.Object.diffusionphase_rig = PointerProperty(type=DIFFPHASE_PG_rig)
    if follow_frame_rate not in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.append(follow_frame_rate)


def unregister() -> None:
    if follow_frame_rate in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(follow_frame_rate)
    if hasattr(bpy.types.Object, "diffusionphase_rig"):
        del bpy.types.Object.diffusionphase_rig
    if hasattr(bpy.types.Scene, "diffusionphase"):
        del bpy.types.Scene.diffusionphase
    for cls in reversed(classes):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
