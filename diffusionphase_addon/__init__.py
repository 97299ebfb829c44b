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

``core`` needs numpy and torch.  Nothing here imports it at module level,
so a Blender without torch can still enable the add-on; the operators say
what is missing when they run.
"""

from __future__ import annotations

import os
import sys
import traceback

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty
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

    The message says what to install or what shadows ours.
    """
    _ensure_core_importable()
    try:
        import core
        import core.motion  # noqa: F401  (pulls numpy, torch, roma, scipy)
    except ImportError as err:
        missing = getattr(err, "name", None) or str(err)
        raise CoreUnavailableError(
            f"DiffusionPhase needs the Python package {missing!r} in Blender's Python "
            f"({err}); install torch, roma and scipy there and restart Blender"
        ) from err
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

    def run(self, context: bpy.types.Context) -> set[str]:
        """Read, check, then build / bake / set the frame rate as one step: all or nothing."""
        from core.errors import MotionError
        from core.motion import Motion

        from .armature import armature_problems, build_armature
        from .bake import SceneRecord, bake_motion, frame_range_problem

        motion = Motion.read(self.filepath)
        filename = os.path.basename(self.filepath)
        problem = frame_range_problem(self.frame_start, motion.num_frames, filename)
        if problem:
            raise MotionError(problem)
        if self.update_scene_fps:
            problem = scene_fps_problem(motion.fps)
            if problem:
                raise MotionError(f"{filename} runs at {_rate(motion.fps)} fps, {problem}; import it with "
                                  "Set Scene Frame Rate off to key one clip frame per scene frame")
        scene = context.scene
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
                              f"as action {action.name!r}")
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
