"""The N-panel (3D view sidebar, tab "DiffusionPhase") and the segment list operators."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty

from .props import model_guidance, scene_fps, segment_frames, sync_markers


class DIFFPHASE_UL_segments(bpy.types.UIList):
    """One row per segment: prompt, seconds, mode."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.prop(item, "prompt", text="", emboss=False, icon="OUTLINER_OB_ARMATURE")
        sub = row.row(align=True)
        sub.scale_x = 0.55
        sub.prop(item, "seconds", text="")
        row.label(text="", icon="FILE_REFRESH" if item.loop else
                  ("MOD_ARRAY" if item.mode == "repeat" else "SHADERFX"))


class DIFFPHASE_OT_segment_add(bpy.types.Operator):
    """Add a segment after the selected one"""

    bl_idname = "diffphase.segment_add"
    bl_label = "Add Segment"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        settings = context.scene.diffusionphase
        seg = settings.segments.add()
        if len(settings.segments) > 1:
            seg.prompt = "a person waves"
        new = len(settings.segments) - 1
        at = min(settings.active_index + 1, new) if len(settings.segments) > 1 else 0
        settings.segments.move(new, at)
        settings.active_index = at
        sync_markers(context.scene)
        return {"FINISHED"}


class DIFFPHASE_OT_segment_remove(bpy.types.Operator):
    """Remove the selected segment"""

    bl_idname = "diffphase.segment_remove"
    bl_label = "Remove Segment"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        settings = context.scene.diffusionphase
        if not len(settings.segments):
            self.report({"WARNING"}, "There is no segment to remove")
            return {"CANCELLED"}
        settings.segments.remove(min(settings.active_index, len(settings.segments) - 1))
        settings.active_index = max(0, min(settings.active_index, len(settings.segments) - 1))
        sync_markers(context.scene)
        return {"FINISHED"}


class DIFFPHASE_OT_segment_move(bpy.types.Operator):
    """Move the selected segment up or down the chain"""

    bl_idname = "diffphase.segment_move"
    bl_label = "Move Segment"
    bl_options = {"REGISTER", "UNDO"}

    direction: EnumProperty(items=[("UP", "Up", ""), ("DOWN", "Down", "")])  # type: ignore[valid-type]

    def execute(self, context):
        settings = context.scene.diffusionphase
        i = settings.active_index
        j = i - 1 if self.direction == "UP" else i + 1
        if not (0 <= i < len(settings.segments) and 0 <= j < len(settings.segments)):
            self.report({"WARNING"}, f"The segment cannot move {self.direction.lower()}")
            return {"CANCELLED"}
        settings.segments.move(i, j)
        settings.active_index = j
        sync_markers(context.scene)
        return {"FINISHED"}


class DIFFPHASE_PT_main(bpy.types.Panel):
    bl_label = "DiffusionPhase"
    bl_idname = "DIFFPHASE_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "DiffusionPhase"

    def draw(self, context):
        from . import core_status

        layout = self.layout
        scene = context.scene
        settings = scene.diffusionphase
        ok, message = core_status()
        if not ok:
            box = layout.box()
            box.label(text="DiffusionPhase cannot run yet:", icon="ERROR")
            for line in _wrap(message, 48):
                box.label(text=line)
            box.label(text="Install Dependencies (or set Site-packages) in the add-on's preferences.")
        else:
            from .loading import draw_status

            draw_status(layout, context)
        row = layout.row()
        row.template_list("DIFFPHASE_UL_segments", "", settings, "segments", settings, "active_index", rows=4)
        col = row.column(align=True)
        col.operator("diffphase.segment_add", icon="ADD", text="")
        col.operator("diffphase.segment_remove", icon="REMOVE", text="")
        col.separator()
        col.operator("diffphase.segment_move", icon="TRIA_UP", text="").direction = "UP"
        col.operator("diffphase.segment_move", icon="TRIA_DOWN", text="").direction = "DOWN"
        if len(settings.segments) and 0 <= settings.active_index < len(settings.segments):
            seg = settings.segments[settings.active_index]
            box = layout.box()
            box.prop(seg, "prompt")
            if seg.understood and seg.understood != seg.prompt:
                box.label(text=f"Read as: {seg.understood}", icon="INFO")
            box.prop(seg, "seconds")
            r = box.row()
            r.prop(seg, "mode", expand=True)
            box.row().prop(seg, "play", expand=True)
            r = box.row()
            r.enabled = seg.mode == "repeat"
            r.prop(seg, "loop")
            r = box.row()
            r.enabled = seg.mode == "repeat" and not seg.loop
            r.prop(seg, "path", icon="CURVE_DATA")
        fps = scene_fps(scene)
        frames = segment_frames(settings, fps)
        total = sum(n for _, n in frames)
        layout.label(text=f"{len(frames)} segment(s), {total} frames at {fps:g} fps", icon="TIME")
        col = layout.column(align=True)
        col.prop(settings, "target")
        draw_start_from(col, settings)
        if ok and settings.target is not None and settings.target.type == "ARMATURE":
            draw_bone_map(layout, settings.target)
        col = layout.column(align=True)
        col.prop(settings, "frame_start")
        col.prop(settings, "seed")
        col.prop(settings, "blend")
        col.prop(settings, "follow_pose")
        col.prop(settings, "cleanup")
        col.prop(settings, "read_as_caption")
        r = col.row(align=True)
        r.prop(settings, "use_model_guidance")
        sub = r.row(align=True)
        if settings.use_model_guidance:
            shipped = model_guidance()
            sub.label(text=f"Guidance {shipped:g}" if shipped is not None else "Guidance: the model's")
        else:
            sub.prop(settings, "guidance")
        if settings.running:
            layout.progress(factor=settings.progress, text=f"{settings.status} (ESC cancels)")
        else:
            r = layout.row()
            r.scale_y = 1.4
            r.enabled = ok and len(settings.segments) > 0
            r.operator("diffphase.generate_bake", icon="PLAY")
            again = r.row(align=True)
            again.enabled = r.enabled
            again.operator("diffphase.generate_bake", text="Regenerate", icon="FILE_REFRESH").new_seed = True
            if len(settings.segments) == 1 and settings.segments[0].loop:
                box = layout.box()
                box.prop(settings, "loop_root")
                if settings.loop_root == "OFFSET_TURN":
                    box.prop(settings, "loop_cycles")
            layout.prop(settings, "frame_range")
            if settings.status:
                layout.label(text=settings.status, icon="INFO")


def draw_start_from(layout, settings) -> None:
    """Start From, under the Armature field: greyed out without an armature; Continue Action
    says so when the armature has no action to continue."""
    from .start import current_action

    obj = settings.target
    row = layout.row(align=True)
    row.enabled = obj is not None and obj.type == "ARMATURE"
    row.prop(settings, "start_from")
    if not row.enabled:
        return
    if settings.start_from == "CONTINUE":
        action, _slot = current_action(obj)
        if action is None:
            layout.label(text=f"{obj.name} has no action to continue", icon="ERROR")
        else:
            layout.label(text=f"Continues {action.name!r}; the start frame follows its last key", icon="INFO")


def draw_bone_map(layout, obj) -> None:
    """The target rig's bone map: Auto Map, presets, one line of what is mapped, a warning for the
    slots no bone fills, and (unfolded) every slot with a bone search field.  Nothing for a
    DiffusionPhase armature, which is baked directly."""
    from .rig import is_ours, preview_map, stored_map

    if is_ours(obj):
        return
    rig = obj.diffusionphase_rig
    box = layout.box()
    row = box.row(align=True)
    row.operator("diffphase.auto_map", icon="AUTO")
    row.operator("diffphase.load_map_preset", icon="IMPORT", text="Load")
    row.operator("diffphase.save_map_preset", icon="EXPORT", text="Save")
    try:
        bone_map = stored_map(obj)
    except Exception as err:  # noqa: BLE001  (an edit gave one bone to two slots: say so)
        box.label(text=str(err), icon="ERROR")
        bone_map = None
    if bone_map is None and not len(rig.slots):
        auto = preview_map(obj)
        if isinstance(auto, str):
            for line in _wrap(auto, 60):
                box.label(text=line, icon="ERROR")
            return
        box.label(text="Automatic map: " + auto.describe().split(";")[0], icon="BONE_DATA")
        if auto.unfilled:
            box.label(text="No bone for " + ", ".join(auto.unfilled), icon="ERROR")
        box.label(text="Auto Map to see and edit it", icon="INFO")
        return
    if bone_map is not None:
        box.label(text=bone_map.describe().split(";")[0], icon="BONE_DATA")
        if bone_map.unfilled:
            box.label(text="No bone for " + ", ".join(bone_map.unfilled), icon="ERROR")
    box.prop(rig, "show_map", icon="TRIA_DOWN" if rig.show_map else "TRIA_RIGHT", emboss=False)
    if rig.show_map:
        col = box.column(align=True)
        for item in rig.slots:
            col.prop_search(item, "bone", obj.data, "bones", text=item.slot)


def _wrap(text: str, width: int) -> list[str]:
    words, lines, line = text.split(), [], ""
    for w in words:
        if line and len(line) + 1 + len(w) > width:
            lines.append(line)
            line = w
        else:
            line = f"{line} {w}".strip()
    return lines + ([line] if line else [])


classes = (DIFFPHASE_UL_segments, DIFFPHASE_OT_segment_add, DIFFPHASE_OT_segment_remove,
           DIFFPHASE_OT_segment_move, DIFFPHASE_PT_main)
