"""Generate & Bake: the synthesizer's progress generator driven from Blender.

With a window the operator is modal: a timer takes one synthesis step per
tick (one diffusion sample, or the final decode), the panel and the window's
progress bar follow, and ESC cancels.  In background mode (``blender -b``,
the ``bpy`` module) it runs to the end inside ``execute``.  Nothing in the
scene changes until the motion is complete: then the armature is made or
reused (or, for a target that is not a DiffusionPhase armature, the motion is
retargeted onto it by its bone map, :mod:`.rig`), the motion is baked into a new Action named after the prompts,
the frame range is set and the segment markers are placed — one undo step.
A cancelled or failed generation leaves the scene as it was.

The motion can start from the character (``Start From``, :mod:`.start`): the target's pose at the
start frame, or the end of its action, which the bake then extends in a new action that holds the
old keys first.
"""

from __future__ import annotations

import dataclasses
import functools
import os

import bpy
from bpy.props import BoolProperty

from . import DIFFPHASE_OperatorBase, import_core
from .props import PLAY_ONCE, play_name, scene_fps, segment_frames, sync_markers

@functools.lru_cache(maxsize=1)
def addon_version() -> str:
    """This add-on's version as its ``blender_manifest.toml`` gives it (stored with every take)."""
    import tomllib

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "blender_manifest.toml")
    try:
        with open(path, "rb") as fh:
            return str(tomllib.load(fh).get("version", "unknown"))
    except (OSError, tomllib.TOMLDecodeError):
        return "unknown"

#: How far (m) a bone's rest head may be from the model's rig for an armature to be baked as ours.
OUR_REST_TOLERANCE = 1e-3


def shared_generator(clip_weights: str | None = None):
    """The (cached) :class:`core.generator.PhaseGenerator` of the shipped models: the one the
    panel's background load made (waited for while it runs), or loaded now (:mod:`.loading`)."""
    from .loading import MODELS

    return MODELS.get(clip_weights)


def set_generator(generator) -> None:
    """Use ``generator`` instead of the shipped models (tests, custom checkpoints); None resets."""
    from .loading import MODELS

    MODELS.set(generator)


def action_name(prompts: list[str], limit: int = 60) -> str:
    """A readable Action name from the prompts (Blender adds ``.001`` when it is taken)."""
    name = " + ".join(p.strip() for p in prompts)
    return name if len(name) <= limit else name[: limit - 1] + "…"


class Job:
    """One generation: the request read from the scene, the synthesis, and where to bake."""

    def __init__(self, context: bpy.types.Context, new_seed: bool = False):
        """Read the request from the scene (``new_seed``: the next seed after the scene's, for
        Regenerate; the scene's seed becomes it only when the bake succeeds)."""
        from core.errors import SynthesisError
        from core.synthesis import Segment, Synthesis, SynthesisOptions, check_request

        from .armature import armature_problems
        from .bake import frame_range_problem

        scene = context.scene
        settings = scene.diffusionphase
        if not len(settings.segments):
            raise SynthesisError("add a segment first: the list of prompts is empty")
        segments = [Segment(s.prompt, s.seconds, s.mode, s.loop, once=PLAY_ONCE[s.play]) for s in settings.segments]
        self.prompts = [s.prompt for s in settings.segments]
        self.loop_whole = len(segments) == 1 and segments[0].loop
        self.loop_root = settings.loop_root.lower()
        self.loop_cycles = settings.loop_cycles
        self.frame_range = settings.frame_range
        self.seed = next_seed(settings.seed) if new_seed else settings.seed
        options = SynthesisOptions(fps=scene_fps(scene), seed=self.seed,
                                   guidance=None if settings.use_model_guidance else settings.guidance,
                                   blend=settings.blend, switch_pose_weight=settings.follow_pose,
                                   cleanup=settings.cleanup)
        check_request(segments, options.fps)  # a bad request fails before the models load
        self.request = {"segments": [{"prompt": sg.prompt, "seconds": float(sg.seconds), "mode": sg.mode,
                                      "loop": bool(sg.loop), "play": play_name(sg.once)} for sg in segments],
                        "seed": int(self.seed), "guidance": options.guidance, "blend": float(options.blend),
                        "follow_pose": float(options.switch_pose_weight), "fps": float(options.fps),
                        "cleanup": bool(options.cleanup), "read_as_caption": bool(settings.read_as_caption),
                        "start_from": settings.start_from,
                        "loop_root": settings.loop_root if self.loop_whole else ""}
        self.target = settings.target
        self.start_from = settings.start_from
        self.continued = None  # (action, slot) a Continue Action bake extends, and its last key
        self.last_key = None
        self.frame_start = settings.frame_start
        if self.start_from != "NONE":
            self.frame_start = self._start_frame(settings)
        frames = sum(n for _start, n in segment_frames(settings, options.fps))
        problem = frame_range_problem(self.frame_start, frames)
        if problem:
            raise SynthesisError(problem)
        generator = shared_generator(_preferences_clip_weights(context)).reading(settings.read_as_caption)
        self.generator = generator
        self.skeleton = generator.autoencoder.skeleton
        self.leaf_rest = generator.autoencoder.leaf_rest  # the model's hand and toe frames (None: rest)
        self.cleanup = settings.cleanup
        self.rig = self.bone_map = None  # set for a rig that is not ours (retargeted onto)
        if self.target is not None:
            if self.target.type != "ARMATURE":
                raise SynthesisError(f"{self.target.name!r} is not an armature")
            # Not our rig, or our bones in another rest pose (an A-pose copy): retarget onto it.
            if armature_problems(self.target, self.skeleton, rest_tolerance=OUR_REST_TOLERANCE):
                from .rig import checked_map, read_rig

                self.rig = read_rig(self.target)
                self.bone_map = checked_map(self.target, self.skeleton, self.rig)
                # The feet are planted once, on the rig's own legs (_bake_retargeted), not first
                # on the model's rig as well.
                options = dataclasses.replace(options, cleanup=False)
        self.contact_rule = generator.autoencoder.contact_rule
        self.start_motion = None  # the rig's pose the motion starts from, on the model's rig
        self.blend_frames = int(round(settings.blend * options.fps))
        if self.start_from != "NONE":
            self.start_motion = self._start_pose(scene, options.fps)
            options = dataclasses.replace(options, start_pose=self.start_motion)
        self.paths = self._paths(settings)
        if self.paths is None:
            self.synthesis = Synthesis(generator, segments, options)
        else:
            from core.paths import PathSynthesis

            self.synthesis = PathSynthesis(generator, segments, self.paths, options)
            self.request["segments"] = [dict(r, path=s.path.name if s.path else "")
                                        for r, s in zip(self.request["segments"], settings.segments)]
        self.steps = self.synthesis.run()

    def _paths(self, settings):
        """Each segment's Path curve as a ``core.paths.RootPath`` in the space the motion is baked in
        (None for a segment without one); None when no segment has a path."""
        if not any(s.path for s in settings.segments):
            return None
        from .armature import AXIS_CHANGE
        from .paths import root_path

        axes, scale = AXIS_CHANGE, 1.0
        if self.rig is not None:
            from core.retarget import root_scale

            axes = self.rig.axes
            scale = root_scale(self.skeleton, self.rig.skeleton, self.bone_map, self.rig.rest_rotations)
        return [None if s.path is None else root_path(s.path, self.target, axes, scale) for s in settings.segments]

    def _start_frame(self, settings) -> int:
        """The scene frame the new motion starts on when it starts from the character (and, for
        Continue Action, the action it extends).

        Raises:
            core.errors.SynthesisError: no armature, or nothing to continue.
        """
        from core.errors import SynthesisError

        from .start import current_action, last_key

        what = "Start from Current Pose" if self.start_from == "CURRENT_POSE" else "Continue Action"
        obj = self.target
        if obj is None or obj.type != "ARMATURE":
            raise SynthesisError(f"{what} needs the armature to start from: pick it in the Armature field")
        if self.start_from == "CURRENT_POSE":
            return settings.frame_start
        action, slot = current_action(obj)
        if action is None:
            raise SynthesisError(f"{obj.name!r} has no action to continue (key it, or start from "
                                 "its current pose instead)")
        last = last_key(action, slot)
        if last is None:
            raise SynthesisError(f"{obj.name!r} has no action to continue: its action "
                                 f"{action.name!r} has no keys")
        self.continued = (action, slot)
        self.last_key = last
        return last + 1

    def _start_pose(self, scene, fps: float):
        """The rig's pose where the new motion starts, as a short Motion on the model's rig: the
        start frame and the one before it (Current Pose), or the action's last two frames (Continue)."""
        from .start import read_pose, start_frames

        frame = self.frame_start if self.continued is None else self.last_key
        return read_pose(self.target, scene, start_frames(frame), fps, self.skeleton,
                         rig=self.rig, bone_map=self.bone_map, leaf_rest=self.leaf_rest)

    def bake(self, context: bpy.types.Context) -> tuple[bpy.types.Object, bpy.types.Action]:
        """Put the finished motion into the scene (all or nothing).

        Every step (building the armature, the bake, the Cycles modifiers, the
        target, the markers) runs inside one :class:`.bake.SceneRecord`: if any
        of them fails, the scene is put back as it was and the error goes on up.
        """
        from .armature import armature_problems, build_armature
        from .bake import SceneRecord, bake_motion

        scene = context.scene
        motion = self.placed_motion()
        settings = scene.diffusionphase
        obj = self.target
        if obj is None:
            reuse = [o for o in scene.objects if o.type == "ARMATURE" and o.name.startswith("DiffusionPhase")
                     and not armature_problems(o, self.skeleton, rest_tolerance=OUR_REST_TOLERANCE)]
            obj = reuse[0] if reuse else None
        with SceneRecord(scene) as record:
            if obj is None:
                obj = record.built = build_armature(context, self.skeleton)
            record.keep(obj)
            before = record.frame_range
            if self.rig is None:
                action = record.action = bake_motion(obj, motion, action_name(self.prompts),
                                                     frame_start=self.frame_start, scene=scene)
            else:
                action = record.action = self._bake_retargeted(obj, motion, scene)
            frames = motion.num_frames - (1 if self.loop_offset is not None else 0)  # the closing key is the next cycle's
            if self.continued is not None:
                action = record.action = self._extend(obj, action, record)
                settings.frame_start = self.frame_start  # the markers follow the new motion
            elif self.loop_offset is not None:
                add_cycles(action, offset=[self._root_location_path()] if self.loop_root == "offset" else ())
            self._hold_range(scene, before, frames)
            self._keep_take(action)
            settings.target = obj
            sync_markers(scene)
            if self.rig is not None:
                self._keep_map(obj)
            if self.paths is not None:  # a path segment lasts as long as its path took: the timeline says so
                for seg, path, seconds in zip(settings.segments, self.paths, self.synthesis.segment_seconds):
                    if path is not None:
                        seg.seconds = seconds
            settings.seed = self.seed
        return obj, action

    def _root_location_path(self) -> str:
        """The data path of the location that carries the character: the root bone's, or a control
        rig's master control's."""
        if self.rig is None:
            bone = self.skeleton.names[0]
        elif self.rig.controls is not None:
            bone = self.rig.controls.located[0]
        else:
            bone = self.rig.names[0]
        return f'pose.bones["{bpy.utils.escape_identifier(bone)}"].location'

    def _hold_range(self, scene, before: tuple[int, int], frames: int) -> None:
        """The scene's range holds the bake (Extend), or is the bake (Set to Bake)."""
        first = scene.frame_start if self.continued is not None else self.frame_start
        last = self.frame_start + frames - 1
        if self.frame_range == "EXACT":
            scene.frame_start, scene.frame_end = first, last
        else:
            scene.frame_start, scene.frame_end = min(before[0], first), max(before[1], last)

    def _keep_take(self, action) -> None:
        """Every take stays in the file (a fake user: the next bake takes the armature's slot) and
        says how it was made (:func:`provenance`)."""
        action.use_fake_user = True
        action[PROVENANCE_KEY] = provenance(self.request, self.generator)

    def _keep_map(self, obj) -> None:
        """The automatic map a bake went by is stored on the rig (the panel shows it, the next bake
        uses it until the user edits it); a map already stored is left as it is."""
        from .rig import store_map, stored_map

        if stored_map(obj) is None:
            store_map(obj, self.bone_map)


    def placed_motion(self):
        """The motion to key: the synthesized one; a loop that is the whole action with its root
        as Loop Root says and a closing frame (:mod:`core.loops`: ``self.loop_offset`` is then the
        closing frame's ground offset from the first); starting from the character, standing where
        the character does (:func:`core.continuation.place`), and continuing an action, faded in
        from its last pose over the Blend time (:func:`core.continuation.blend_in`)."""
        result = self.synthesis.result
        motion = result.motion
        self.loop_offset = None
        if self.loop_whole and self.continued is None:
            from core.loops import closed, loop_root

            motion, offset = loop_root(motion, result.loop_next_root, self.loop_root, self.loop_cycles)
            if offset is not None:
                motion = closed(motion, offset)
        if self.start_motion is None:
            return self._loop_offset_of(motion)
        from core.continuation import blend_in, place

        if self.paths is None:  # a path says where the character goes: it is not moved to where it stands
            motion = place(motion, self.start_motion, one_step=self.continued is not None)
        if self.continued is not None:
            motion = blend_in(motion, self.start_motion, self.blend_frames)
        return self._loop_offset_of(motion)

    def _loop_offset_of(self, motion):
        """Note the closing frame's ground offset (after any placement turned it); pass ``motion`` on."""
        if self.loop_whole and self.continued is None and self.loop_root != "offset_turn":
            offset = motion.root_positions[-1] - motion.root_positions[0]
            offset[1] = 0.0
            self.loop_offset = offset
        return motion

    def _extend(self, obj, baked: bpy.types.Action, record) -> bpy.types.Action:
        """Continue Action: a new action holding the continued action's keys, then the ``baked``
        motion's; it becomes the active one, and the continued action is left as it was (given a
        fake user, so that it is still saved with the file)."""
        from .bake import action_fcurves
        from .start import extend_action

        old, old_slot = self.continued
        merged, slot = extend_action(old, old_slot, baked, action_name([old.name] + self.prompts))
        record.action = merged  # the rollback removes it now; the bake's own is removed here
        bpy.data.actions.remove(baked)
        anim = obj.animation_data
        anim.action = merged
        anim.action_slot = slot
        scene = record.scene
        first = min(int(round(fc.keyframe_points[0].co[0])) for fc in action_fcurves(merged)
                    if len(fc.keyframe_points))
        scene.frame_start = min(first, self.frame_start)
        old.use_fake_user = True  # the user's own action has no user left: keep it in the file
        return merged

    def _bake_retargeted(self, obj, motion, scene) -> bpy.types.Action:
        """Retarget the canonical motion onto the user's rig (feet planted when Clean Up Feet is
        on) and key it into a new action there."""
        from core.cleanup import CleanupConfig, detect_contacts
        from core.retarget import retarget

        from .rig import bake_retargeted

        config = contacts = None
        closing = self.loop_offset is not None
        if closing:  # retarget the period; its closing frame is its first, moved by the offset
            motion = motion.slice(0, motion.num_frames - 1)
        loop = self.loop_whole and self.loop_root != "offset_turn" and self.continued is None
        if self.cleanup:  # found on the model's rig by its calibrated contact rule, planted on the user's
            config = CleanupConfig(remove_drift=self.paths is None)  # a path says where the root goes
            contacts = detect_contacts(motion, config, loop=loop, rule=self.contact_rule)
        out = retarget(motion, self.rig.skeleton, self.bone_map, rest_rotations=self.rig.rest_rotations,
                       cleanup=config, contacts=contacts, loop=loop, leaf_rest=self.leaf_rest)
        if closing:
            from core.loops import closed
            from core.retarget import root_scale

            ratio = root_scale(self.skeleton, self.rig.skeleton, self.bone_map, self.rig.rest_rotations)
            out = closed(out, ratio * self.loop_offset)
        return bake_retargeted(obj, out, self.rig, self.bone_map, action_name(self.prompts),
                               frame_start=self.frame_start, scene=scene)


def add_cycles(action: bpy.types.Action, offset=()) -> None:
    """A Cycles F-modifier on every F-curve: the action plays on as the loop it is.  The curves of
    the data paths in ``offset`` repeat with offset (each cycle goes on from where the last ended:
    the root's location of a loop that travels)."""
    from .bake import action_fcurves

    for fc in action_fcurves(action):
        mod = next((m for m in fc.modifiers if m.type == "CYCLES"), None) or fc.modifiers.new("CYCLES")
        mod.mode_before = mod.mode_after = "REPEAT_OFFSET" if fc.data_path in offset else "REPEAT"


#: The custom property of a baked action that says how it was made (:func:`provenance`).
PROVENANCE_KEY = "diffusionphase"


def next_seed(seed: int) -> int:
    """The seed after ``seed`` (Regenerate), wrapping at core's largest."""
    from core.synthesis import MAX_SEED

    return (int(seed) + 1) % (MAX_SEED + 1)


def provenance(request: dict, generator) -> dict:
    """What a take was made from, as an action's custom property: the segments (prompt, seconds,
    mode, loop), seed, guidance (None: the model's), blend, follow pose, fps, clean-up, start and
    loop settings, and the models (name, version, training data) and text encoder it came from."""
    import json

    def model(m) -> str:  # "autoencoder format 2, weights d386031f587e, data 9aca9ae2039d"
        meta = getattr(m, "meta", None) or {}
        if not meta:
            return f"{type(m).__name__} (not from a checkpoint)"
        data = (meta.get("dataset") or {}).get("source_sha256") or "unknown"
        return (f"{meta.get('kind', type(m).__name__)} format {meta.get('format_version', '?')}, "
                f"weights {str(meta.get('weights_sha256', 'unknown'))[:12]}, data {data[:12]}")

    guidance = request["guidance"] if request["guidance"] is not None else generator.resolve_guidance(None)
    return {**{k: v for k, v in request.items() if k not in ("segments", "guidance")},
            "guidance": float(guidance), "segments": json.dumps(request["segments"]),
            "autoencoder": model(generator.autoencoder), "diffusion": model(generator.denoiser),
            "text_encoder": getattr(generator.text, "name", "") or type(generator.text).__name__,
            "addon_version": addon_version()}


def _preferences_clip_weights(context) -> str | None:
    from .prefs import preferences

    prefs = preferences(context)
    return getattr(prefs, "clip_weights", None) or None


class DIFFPHASE_OT_generate_bake(DIFFPHASE_OperatorBase, bpy.types.Operator):
    """Generate the segments' motion with DiffusionPhase and bake it onto an armature"""

    bl_idname = "diffphase.generate_bake"
    bl_label = "Generate & Bake"
    bl_options = {"REGISTER", "UNDO"}

    new_seed: BoolProperty(  # type: ignore[valid-type]
        name="New Seed", description="Make the next take: the same segments with the seed after the scene's "
                                     "(the scene's seed becomes it when the bake succeeds)",
        default=False, options={"SKIP_SAVE"})

    _job: Job | None = None
    _timer = None

    @classmethod
    def description(cls, context, properties):
        if properties.new_seed:
            return "Generate the same segments again with the next seed, as a new take (the others stay)"
        return cls.__doc__

    def run(self, context: bpy.types.Context) -> set[str]:
        """Background / scripted path: the whole generation inside ``execute``."""
        job = Job(context, new_seed=getattr(self, "new_seed", False))
        for _ in job.steps:
            pass
        return self._finish(context, job)

    def invoke(self, context: bpy.types.Context, event) -> set[str]:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            import_core()
            from core.errors import DiffusionPhaseError
        except Exception as err:  # noqa: BLE001  (CoreUnavailableError: say what to install)
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        from .loading import LOADING, MODELS

        self._job = None
        if MODELS.state().state != LOADING:  # else the modal waits for the models, the window live
            try:
                self._job = Job(context, new_seed=getattr(self, "new_seed", False))
            except DiffusionPhaseError as err:
                self.report({"ERROR"}, str(err))
                return {"CANCELLED"}
        settings = context.scene.diffusionphase
        settings.running, settings.progress, settings.status = True, 0.0, "starting"
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(0.02, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context: bpy.types.Context, event) -> set[str]:
        from core.errors import DiffusionPhaseError

        if event.type == "ESC":
            self._stop(context, "cancelled; the scene is unchanged")
            self.report({"WARNING"}, "DiffusionPhase: generation cancelled; nothing was changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if self._job is None:  # the models are still loading in the background
            from .loading import LOADING, MODELS

            state = MODELS.state()
            if state.state == LOADING:
                context.scene.diffusionphase.status = f"loading models… {state.seconds:.1f} s"
                return {"RUNNING_MODAL"}
        try:
            if self._job is None:  # the models are there now
                self._job = Job(context, new_seed=getattr(self, "new_seed", False))
                return {"RUNNING_MODAL"}
            done, total = next(self._job.steps)
        except StopIteration:
            job, self._job = self._job, None
            self._stop(context, "")
            try:
                return self._finish(context, job)
            except DiffusionPhaseError as err:
                self.report({"ERROR"}, str(err))
                return {"CANCELLED"}
            except Exception as err:  # noqa: BLE001  (the bake rolled the scene back)
                return self._failed(err)
        except DiffusionPhaseError as err:
            self._stop(context, "failed")
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        except Exception as err:  # noqa: BLE001
            self._stop(context, "failed")
            return self._failed(err)
        settings = context.scene.diffusionphase
        settings.progress = done / max(total, 1)
        settings.status = f"sampling {done}/{total - 1}" if done < total - 1 else "decoding"
        context.window_manager.progress_update(int(1000 * settings.progress))
        for area in context.screen.areas if context.screen else []:
            if area.type == "VIEW_3D":
                area.tag_redraw()
        return {"RUNNING_MODAL"}

    def _stop(self, context, status: str) -> None:
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        settings = context.scene.diffusionphase
        settings.running, settings.progress, settings.status = False, 0.0, status

    def _failed(self, err: Exception) -> set[str]:
        """Report an unexpected error as the operator base class does, and cancel."""
        import traceback

        traceback.print_exception(err)
        self.report({"ERROR"}, f"DiffusionPhase failed ({type(err).__name__}: {err}); see the system console")
        return {"CANCELLED"}

    def _finish(self, context, job: Job) -> set[str]:
        obj, action = job.bake(context)
        result = job.synthesis.result
        motion = result.motion
        read = show_understood(context.scene.diffusionphase, result.segments)
        self.report({"INFO"}, f"DiffusionPhase: {motion.num_frames} frames at {motion.fps:g} fps baked onto "
                              f"{obj.name!r} as action {action.name!r}"
                              + "".join(f"; {p!r} read as {u!r}" for p, u in read))
        return {"FINISHED"}


def show_understood(settings, segments: list[dict]) -> list[tuple[str, str]]:
    """Put what the model read each segment's prompt as into the panel's segments (``understood``);
    returns the ``(prompt, caption)`` pairs where the two differ."""
    read = []
    for item, seg in zip(settings.segments, segments):
        item.understood = seg.get("understood") or ""
        if item.understood and item.understood != seg["prompt"]:
            read.append((seg["prompt"], item.understood))
    return read


classes = (DIFFPHASE_OT_generate_bake,)
