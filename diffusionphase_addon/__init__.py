"""DiffusionPhase for Blender: the add-on's Blender side.

Installed as an extension, the repository root is the extension package
(``bl_ext.<repo>.diffusionphase``): its ``__init__.py`` forwards
:func:`register` / :func:`unregister` to this package, and ``core/`` sits
beside ``diffusionphase_addon/``.

How ``core`` is found.  ``core`` imports itself absolutely
(``from core.errors import ...``), so it must be the top-level package
``core``, both inside Blender and when the repository is used with the
``bpy`` module.  This package therefore puts the extension root (the
folder holding ``core/`` and ``diffusionphase_addon/``) at the front of
``sys.path`` on import and on :func:`register`, and takes it out again on
:func:`unregister` if it put it there.  :func:`import_core` checks that the
``core`` it gets is ours, not another package of that name.

``core`` needs torch and the rest of ``requirements-runtime.txt``
(:mod:`.deps`).  Nothing here imports it at module level, so a Blender
without torch can still enable the add-on; the preferences and the
operators name what is missing, and the preferences' *Install
Dependencies* button installs it.
"""

from __future__ import annotations

import os
import sys
import traceback

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

EXTENSION_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_added_to_path = False


def _ensure_core_importable() -> None:
    """Put the extension root first on ``sys.path`` (once) so ``import core`` finds ours."""
    global _added_to_path
    if EXTENSION_ROOT not in sys.path:
        sys.path.insert(0, EXTENSION_ROOT)
        _added_to_path = True


_ensure_core_importable()


class CoreUnavailableError(Exception):
    """``core`` cannot be imported (torch missing, or a foreign ``core`` package)."""


def import_core():
    """Import and return the ``core`` package, or raise :class:`CoreUnavailableError`.

    First puts the folder *Install Dependencies* fills on ``sys.path`` (if it
    exists) and checks ``requirements-runtime.txt`` by import name, so the
    message names exactly the packages that are missing; then checks that
    the ``core`` it gets is ours, not another package of that name.
    """
    from . import deps, prefs

    _ensure_core_importable()
    prefs.add_installed_dependencies()
    try:
        absent = deps.missing()
    except deps.DependencyError as err:
        raise CoreUnavailableError(str(err)) from None
    if absent:
        raise CoreUnavailableError(deps.missing_message(absent))
    try:
        import core
        import core.motion  # noqa: F401  (pulls numpy, torch, roma, scipy)
    except ImportError as err:
        raise CoreUnavailableError(
            f"a Python package DiffusionPhase needs does not import in Blender's Python ({err}); "
            "press Install Dependencies in the add-on's preferences and restart Blender") from err
    here = os.path.realpath(os.path.join(EXTENSION_ROOT, "core"))
    found = os.path.realpath(os.path.dirname(core.__file__ or ""))
    if found != here:
        raise CoreUnavailableError(
            f"another Python package named 'core' ({found}) is loaded and hides "
            f"DiffusionPhase's ({here}); disable the add-on that brings it and restart Blender"
        )
    global _threads_applied
    if not _threads_applied:  # torch's threads for Blender (.threads), once core is there
        _threads_applied = True
        from .threads import apply_preference

        apply_preference()
    return core


_core_status: tuple[bool, str] | None = None
_threads_applied = False


def core_status() -> tuple[bool, str]:
    """``(ok, message)``: can ``core`` (torch and all) be imported and do the shipped models exist?

    Cached (the panel draws often); :func:`forget_core_status` clears it after a settings change.
    """
    global _core_status
    if _core_status is None:
        try:
            import_core()
            from core.checkpoint import shipped

            missing = [k for k in ("autoencoder", "diffusion")
                       if not os.path.isfile(os.path.join(shipped(k), "model.safetensors"))]
            _core_status = (False, f"the shipped model(s) {', '.join(missing)} are missing from "
                                   f"{os.path.dirname(shipped('diffusion'))}; reinstall the extension") \
                if missing else (True, "")
        except CoreUnavailableError as err:
            _core_status = (False, str(err))
    return _core_status


def forget_core_status() -> None:
    global _core_status
    _core_status = None


class DIFFPHASE_OperatorBase:
    """Mixin with a hardened ``execute``: subclasses implement ``run(context)``.

    ``core`` errors (``DiffusionPhaseError``) are reported with their own
    text; anything else is reported with its type and printed with a
    traceback.  Either way the operator returns ``{'CANCELLED'}``, and
    ``run`` is responsible for leaving the scene as it was.
    """

    def run(self, context: bpy.types.Context) -> set[str]:
        raise NotImplementedError

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            import_core()
        except CoreUnavailableError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        from core.errors import DiffusionPhaseError

        try:
            return self.run(context)
        except DiffusionPhaseError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        except Exception as err:  # noqa: BLE001  (an operator must not leak exceptions)
            traceback.print_exc()
            self.report({"ERROR"}, f"DiffusionPhase failed ({type(err).__name__}: {err}); "
                                   "see the system console")
            return {"CANCELLED"}


_AXIS_ITEMS = [(a, a, "") for a in ("X", "Y", "Z", "-X", "-Y", "-Z")]


def _opposite(axis: str) -> str:
    return axis[1:] if axis.startswith("-") else f"-{axis}"


def file_axes(bvh, axis_up: str, axis_forward: str) -> tuple[str, str]:
    """``(up, facing)`` of a BVH for :meth:`core.motion.Motion.from_bvh`: the import options, or what the
    rest pose says where they are ``AUTO`` (:func:`core.bvh.detect_orientation`); where it says nothing,
    Blender's importer's defaults (Y up, forward -Z).

    Blender's ``axis_forward`` is the file axis that becomes Blender's +Y; a figure faces Blender's -Y,
    so the figure faces the opposite of ``axis_forward``.

    Raises:
        core.errors.BVHError: Forward and Up are the same axis.
    """
    from core.bvh import detect_orientation
    from core.errors import BVHError

    if "AUTO" not in (axis_up, axis_forward) and axis_up[-1] == axis_forward[-1]:
        raise BVHError(f"Forward ({axis_forward}) and Up ({axis_up}) must be different axes")
    up = None if axis_up == "AUTO" else axis_up
    facing = None if axis_forward == "AUTO" else _opposite(axis_forward)
    if up is None or facing is None:
        found = detect_orientation(bvh, up=up)
        if up is None:  # the detected up, unless it runs along a Forward given
            up = found.up if found.up and (facing is None or found.up[-1] != facing[-1]) else \
                ("Y" if facing is None or facing[-1] != "Y" else "Z")
        if facing is None:
            facing = found.facing if found.facing and found.facing[-1] != up[-1] else \
                ("Z" if up[-1] != "Z" else "-Y")
    return up, facing


class DIFFPHASE_OT_import_bvh(DIFFPHASE_OperatorBase, bpy.types.Operator, ImportHelper):
    """Read a BVH file into the canonical rig and bake it onto an armature"""

    bl_idname = "diffphase.import_bvh"
    bl_label = "Import BVH through DiffusionPhase"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh", options={"HIDDEN"})  # type: ignore[valid-type]
    filepath: StringProperty(  # type: ignore[valid-type]
        name="File Path", description="BVH file to import", subtype="FILE_PATH")
    frame_start: IntProperty(  # type: ignore[valid-type]
        name="Start Frame", description="Scene frame of the clip's first frame", default=1)
    update_scene_fps: BoolProperty(  # type: ignore[valid-type]
        name="Set Scene Frame Rate", description="Set the scene's frame rate to the clip's",
        default=True)
    use_fps_scale: BoolProperty(  # type: ignore[valid-type]
        name="Scale FPS", description="Resample the clip to the scene's frame rate, so it plays at its own "
        "speed (used when Set Scene Frame Rate is off; else one clip frame per scene frame)", default=False)
    unit: EnumProperty(  # type: ignore[valid-type]
        name="Unit", description="Length unit of the file",
        items=[("auto", "Automatic", "Guess from the skeleton's size (a human is 1 to 3 m tall)"),
               ("m", "Metres", ""), ("cm", "Centimetres", ""), ("mm", "Millimetres", ""), ("inch", "Inches", "")],
        default="auto")
    global_scale: FloatProperty(  # type: ignore[valid-type]
        name="Scale", description="Scale the figure by this, after the unit", default=1.0,
        min=0.0001, max=1000.0, soft_min=0.01, soft_max=100.0)
    axis_forward: EnumProperty(  # type: ignore[valid-type]
        name="Forward", description="The file axis that becomes Blender's +Y, as Blender's BVH importer "
        "means it (a figure facing the file's +Z needs -Z)",
        items=[("AUTO", "Automatic", "From the rest pose: where its toes point"), *_AXIS_ITEMS], default="AUTO")
    axis_up: EnumProperty(  # type: ignore[valid-type]
        name="Up", description="The file axis that points up",
        items=[("AUTO", "Automatic", "From the rest pose: the axis from its feet to its head"), *_AXIS_ITEMS],
        default="AUTO")

    def run(self, context: bpy.types.Context) -> set[str]:
        """Read, check, then build / bake / set the frame rate as one step: all or nothing."""
        from core.bvh import read_bvh
        from core.errors import MotionError
        from core.motion import Motion

        from .armature import armature_problems, build_armature
        from .bake import SceneRecord, bake_motion, frame_range_problem

        bvh = read_bvh(self.filepath)
        up, facing = file_axes(bvh, self.axis_up, self.axis_forward)
        motion = Motion.from_bvh(bvh, self.unit, up, facing)
        if self.global_scale != 1.0:
            motion = motion.scaled(self.global_scale)
        scene = context.scene
        if not self.update_scene_fps and self.use_fps_scale:
            motion = motion.resampled(scene.render.fps / scene.render.fps_base)
        filename = os.path.basename(self.filepath)
        problem = frame_range_problem(self.frame_start, motion.num_frames, filename)
        if problem:
            raise MotionError(problem)
        if self.update_scene_fps:
            problem = scene_fps_problem(motion.fps)
            if problem:
                raise MotionError(f"{filename} runs at {_rate(motion.fps)} fps, {problem}; import it with "
                                  "Set Scene Frame Rate off to key one clip frame per scene frame")
        obj = context.active_object
        name = os.path.splitext(filename)[0] or "DiffusionPhase"
        with SceneRecord(scene) as record:
            if obj is None or armature_problems(obj, motion.skeleton, rest_tolerance=1e-4):
                obj = record.built = build_armature(context, motion.skeleton)
            record.keep(obj)
            action = record.action = bake_motion(obj, motion, name, frame_start=self.frame_start, scene=scene)
            if self.update_scene_fps:
                set_scene_fps(scene, motion.fps)
        self.report({"INFO"}, f"Imported {motion.num_frames} frames onto {obj.name!r} "
                              f"as action {action.name!r} (file {up} up, facing {facing})")
        return {"FINISHED"}


def _rate(fps: float) -> str:
    """A frame rate for a message: ``100000``, ``29.97``, never ``1e+05``."""
    return f"{fps:.3f}".rstrip("0").rstrip(".") if fps >= 0.01 else f"{fps:.3g}"


def _scene_fps_settings(fps: float) -> tuple[int, float]:
    """``(render.fps, render.fps_base)`` for ``fps`` (after core's snapping of near-whole rates)."""
    from core.motion import snap_fps

    fps = snap_fps(fps)
    whole = max(1, int(round(fps)))
    return whole, 1.0 if fps == whole else whole / fps


def scene_fps_problem(fps: float) -> str | None:
    """Why a Blender scene cannot run at ``fps`` as :func:`set_scene_fps` sets it, or None.

    The scene's rate is a whole ``render.fps`` (at most 32767, its hard
    maximum) over ``render.fps_base``; :func:`set_scene_fps` keeps the base
    near 1, so the fastest rate it sets is 32767 fps.  (Generation has its
    own, lower cap: ``core.synthesis.MAX_FPS``, 240 fps.)
    """
    props = bpy.types.RenderSettings.bl_rna.properties
    whole, base = _scene_fps_settings(fps)
    if whole > props["fps"].hard_max:
        return f"faster than the {props['fps'].hard_max} fps a Blender scene can play"
    if base > props["fps_base"].hard_max:
        slowest = props["fps"].hard_min / props["fps_base"].hard_max
        return f"slower than the {_rate(slowest)} fps a Blender scene can play"
    return None


def set_scene_fps(scene: bpy.types.Scene, fps: float) -> None:
    """Set ``render.fps`` / ``fps_base`` so that ``fps / fps_base`` equals ``fps``
    (after core's rounding of near-whole rates such as 30.00003).

    Raises:
        core.errors.MotionError: a scene cannot hold ``fps`` (:func:`scene_fps_problem`);
            nothing is changed.
    """
    from core.errors import MotionError

    problem = scene_fps_problem(fps)
    if problem:
        raise MotionError(f"cannot set the scene to {_rate(fps)} fps, {problem}")
    scene.render.fps, scene.render.fps_base = _scene_fps_settings(fps)


def _menu_import(self, context: bpy.types.Context) -> None:
    self.layout.operator(DIFFPHASE_OT_import_bvh.bl_idname,
                         text="BVH through DiffusionPhase (.bvh)")


def _classes() -> tuple:
    from . import generate, prefs, rig, ui

    return (DIFFPHASE_OT_import_bvh, *prefs.classes, *generate.classes, *rig.classes, *ui.classes)


def register() -> None:
    """Register the add-on's classes, settings and menu entries (safe to call twice).

    Nothing here needs torch: without it the panel says what to install.
    """
    from . import prefs, props

    _ensure_core_importable()
    props.register()
    for cls in _classes():
        if not getattr(cls, "is_registered", False):
            bpy.utils.register_class(cls)
    user = prefs.preferences()
    if user is not None and user.site_packages:
        prefs.add_site_packages(user.site_packages)
    forget_core_status()
    bpy.types.TOPBAR_MT_file_import.remove(_menu_import)
    bpy.types.TOPBAR_MT_file_import.append(_menu_import)


def unregister() -> None:
    """Undo :func:`register` (safe to call when not registered)."""
    global _added_to_path
    from . import props

    bpy.types.TOPBAR_MT_file_import.remove(_menu_import)
    for cls in reversed(_classes()):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
    props.unregister()
    if _added_to_path and EXTENSION_ROOT in sys.path:
        sys.path.remove(EXTENSION_ROOT)
        _added_to_path = False
