"""The user's own rig: read a Blender armature for :mod:`core.retarget`, and bake onto it.

Reading (:func:`read_rig`) follows :mod:`core.retarget`'s recipe for a Blender armature.  With
``C`` the axis change ours -> Blender (:data:`.armature.AXIS_CHANGE`), ``M_j`` a bone's rest
rotation in armature space (``Bone.matrix_local``) and ``k_j`` its rest head (``head_local``), the
bone's frame and head in our axes (Y up) are ``A_j = C^T M_j`` and ``h_j = C^T k_j``, and::

    offsets_j = A_p^T (h_j - h_p)        rest_rotations_j = A_p^T A_j      (root: h_0, A_0)

Lengths stay in the armature's own space (the object's scale not applied): the action moves bones
relative to their object, and :func:`core.retarget.retarget` scales root motion by leg length.
``C`` is the rig's own (:func:`rig_axes`): an armature whose object stands it upright (an FBX import,
Y up inside, the object turned 90 degrees about X and scaled 0.01) walks upright in the scene.

Baking (:func:`bake_retargeted`).  ``core.retarget.retarget`` gives local rotations ``L_j`` in the
target's joint frames, with ``G_j = G_p L_j`` the bone frame's world rotation (our axes), equal to
``A_j`` at rest.  Blender composes ``P_j = P_p (M_p^-1 M_j) B_j`` with ``P_j = C G_j`` the posed
bone frame in armature space, and ``M_p^-1 M_j = A_p^T A_j = rest_rotations_j``, so::

    C G_p L_j = C G_p rest_rotations_j B_j    =>    B_j = rest_rotations_j^T L_j

(no axis change: both sides are in the bone's own axes).  The root head moves to
``k_0 + M_0 loc`` and must be at ``C t``: ``loc = M_0^T (C t - k_0)``
(:func:`.bake.root_locations`).  Only the bones the map drives are keyed: the mapped bones and
the bones on the chains between them and up to the root (a spine bone the map skips gets its
share of the bend); fingers, twist, face and helper bones get no keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import bpy
import numpy as np
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from . import DIFFPHASE_OperatorBase
from .armature import AXIS_CHANGE
from .bake import _scene_for, continuous_quaternions, frame_range_problem, root_locations, write_action

#: Object property holding the bone map of an armature (:class:`.props.DIFFPHASE_PG_rig`).
RIG_PROP = "diffusionphase_rig"


@dataclass(frozen=True)
class Rig:
    """An armature read for retargeting.

    Attributes:
        skeleton: ``core.skeleton.Skeleton`` of ``J`` bones (the root's tree, parents first), offsets
            in the parent bone's frame, armature units.
        rest_rotations: ``(J, 3, 3)`` rest local rotations ``A_p^T A_j`` (our axes).
        names: ``J`` bone names, skeleton order.
        axes: ``(3, 3)`` our axes -> the armature's (:func:`rig_axes`).
        controls: for a control rig (a generated Rigify rig), the
            :class:`.controls.ControlSet` a bake keys instead of the skeleton's bones; else None.
    """

    skeleton: object
    rest_rotations: np.ndarray
    names: tuple[str, ...]
    axes: np.ndarray = field(default_factory=lambda: AXIS_CHANGE)
    controls: object = None


def rig_axes(obj: bpy.types.Object) -> np.ndarray:
    """``(3, 3)``: our axes (Y up) -> ``obj``'s armature space, so the motion is upright in the scene.

    :data:`.armature.AXIS_CHANGE` when the armature's Z is the world's up (a turn of the object
    about Z is where the user placed the character, and the motion turns with it); for an
    armature its object tilts upright (an FBX import keeps Y up inside the armature and turns the
    object 90 degrees about X), the shortest turn taking armature Z to the world's up as the
    object shows it comes first.
    """
    from core.rotations import rotation_between

    R = np.array(obj.matrix_world.to_quaternion().to_matrix())     # the object's turn, no scale
    up = R.T @ np.array([0.0, 0.0, 1.0])                            # world up, armature space
    return rotation_between(np.array([0.0, 0.0, 1.0]), up) @ AXIS_CHANGE


def read_rig(obj: bpy.types.Object) -> Rig:
    """The armature ``obj`` as a :class:`Rig` (module docstring).

    An armature with several root bones keeps the tree of the root with the most bones (the
    others, IK targets or props, are not part of the body).  A control rig (a generated Rigify
    rig, :func:`.controls.control_set`) is read as its ``ORG-`` bones, the meta-rig's skeleton,
    each parented to its nearest ``ORG-`` ancestor; a bake keys its controls.

    Raises:
        core.errors.RetargetError: ``obj`` is not an armature or has no bones.
    """
    from core.errors import RetargetError
    from core.retarget import skeleton_from_rest

    from .controls import control_set, skeleton_parent

    if obj is None or obj.type != "ARMATURE":
        raise RetargetError(f"{getattr(obj, 'name', 'nothing')!r} is not an armature")
    controls = control_set(obj)
    if controls is not None:
        bones = [b for b in obj.data.bones if b.name.startswith(controls.prefix)]
        parent = partial(skeleton_parent, obj.data.bones)
    else:
        bones, parent = list(obj.data.bones), (lambda b: b.parent)
    children: dict[str | None, list] = {}
    for b in bones:
        p = parent(b)
        children.setdefault(p.name if p is not None else None, []).append(b)
    roots = children.get(None, [])
    if not roots:
        raise RetargetError(f"the armature {obj.name!r} has no bones")

    def tree(b):  # parents first
        out, stack = [], [b]
        while stack:
            k = stack.pop()
            out.append(k)
            stack.extend(reversed(children.get(k.name, [])))
        return out

    order = max((tree(r) for r in roots), key=len)
    names = tuple(b.name for b in order)
    index = {n: i for i, n in enumerate(names)}
    parents = tuple(index[parent(b).name] if parent(b) is not None else -1 for b in order)
    C = rig_axes(obj)
    A = np.array([C.T @ np.array(b.matrix_local.to_3x3()) for b in order])   # (J, 3, 3), our axes
    heads = np.array([C.T @ np.array(b.head_local) for b in order])          # (J, 3), Y up
    skeleton, rest = skeleton_from_rest(names, parents, heads, A)
    return Rig(skeleton, rest, names, C, controls)


def is_ours(obj: bpy.types.Object) -> bool:
    """Whether ``obj`` is a DiffusionPhase armature (the canonical rig's bones): baked directly."""
    from core.retarget import is_canonical

    bones = obj.data.bones
    names = [b.name for b in bones]
    return is_canonical(names, [names.index(b.parent.name) if b.parent else -1 for b in bones])


def auto_map(obj: bpy.types.Object, rig: Rig | None = None):
    """``core.retarget.map_skeleton`` of the armature ``obj``.

    Raises:
        core.errors.RetargetError: with one short line naming the slots no bone was found for.
    """
    from core.errors import RetargetError
    from core.retarget import map_skeleton

    rig = rig or read_rig(obj)
    sk = rig.skeleton
    try:
        return map_skeleton(sk.names, sk.parents, sk.rest_positions())
    except RetargetError as err:
        raise RetargetError(short_map_error(obj.name, err), err.slots) from None


_PREVIEW: dict = {}


def preview_map(obj: bpy.types.Object):
    """The automatic map of ``obj`` for the panel to show before anything is stored: a BoneMap, or
    the one-line reason it cannot be mapped (a str).  Cached per armature and bone set, so drawing
    the panel does not map the rig again on every redraw."""
    from core.errors import RetargetError

    key = (obj.name, obj.data.name, tuple((b.name, b.parent.name if b.parent else "") for b in obj.data.bones))
    if key not in _PREVIEW:
        if len(_PREVIEW) > 16:
            _PREVIEW.clear()
        try:
            _PREVIEW[key] = auto_map(obj)
        except RetargetError as err:
            _PREVIEW[key] = str(err)
    return _PREVIEW[key]


def short_map_error(name: str, err) -> str:
    """``map_skeleton``'s refusal (a ``RetargetError``) cut to one line for the status bar, naming
    the slots it found no bone for."""
    if not err.slots:
        return f"{name!r} cannot carry DiffusionPhase motion: {err}"
    return (f"{name!r} cannot carry DiffusionPhase motion: not a humanoid rig, no bone found for "
            f"{', '.join(err.slots)} (map them in the panel)")


def checked_map(obj: bpy.types.Object, canonical, rig: Rig | None = None):
    """The map to retarget onto ``obj`` (:func:`map_for`), checked against the rig and the canonical
    skeleton before anything is generated.

    Raises:
        core.errors.RetargetError: one short line naming the armature and what is wrong.
    """
    from core.errors import RetargetError
    from core.retarget import root_scale

    rig = rig or read_rig(obj)
    bone_map = map_for(obj, rig)
    try:
        root_scale(canonical, rig.skeleton, bone_map, rig.rest_rotations)
    except RetargetError as err:
        raise RetargetError(f"{obj.name!r} cannot carry DiffusionPhase motion: {err}") from None
    return bone_map


# --- the stored map ----------------------------------------------------------------------------


def stored_map(obj: bpy.types.Object):
    """The bone map stored on ``obj`` (:data:`RIG_PROP`), or None when it has none."""
    from core.retarget import BoneMap

    settings = getattr(obj, RIG_PROP, None)
    if settings is None or not len(settings.slots):
        return None
    return BoneMap({s.slot: s.bone or None for s in settings.slots}, settings.family or "custom")


def store_map(obj: bpy.types.Object, bone_map) -> None:
    """Write ``bone_map`` onto ``obj`` (every canonical slot, empty ones as '')."""
    from core.retarget import CANONICAL_SLOTS

    settings = getattr(obj, RIG_PROP)
    settings.slots.clear()
    for slot in CANONICAL_SLOTS:
        item = settings.slots.add()
        item.slot, item.bone = slot, bone_map[slot] or ""
    settings.family = bone_map.family


def map_for(obj: bpy.types.Object, rig: Rig | None = None):
    """The map to retarget onto ``obj`` by: the stored one, else the automatic one."""
    return stored_map(obj) or auto_map(obj, rig)


def keyed_bones(rig: Rig, bone_map) -> list[int]:
    """Skeleton indices of the bones a bake keys: the mapped bones and all their ancestors."""
    index = {n: i for i, n in enumerate(rig.names)}
    out = set()
    for name in bone_map.filled.values():
        j = index.get(name)
        while j is not None and j >= 0 and j not in out:
            out.add(j)
            j = rig.skeleton.parents[j]
    return sorted(out)


# --- baking ------------------------------------------------------------------------------------


def rig_pose_keys(motion, rig: Rig, keyed: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Pose-bone quaternions and root locations of a motion on the rig (module docstring).

    Args:
        motion: ``core.motion.Motion`` on ``rig.skeleton`` (from ``core.retarget.retarget``).
        rig: the rig it was retargeted to.
        keyed: the ``K`` skeleton indices to key.
    Returns:
        ``quaternions (T, K, 4)`` as (w, x, y, z), sign-continuous, and root ``locations (T, 3)``
        in the root bone's rest frame (Blender axes).
    """
    from core.rotations import matrix_to_quat

    R = rig.rest_rotations[keyed]                                          # (K, 3, 3)
    B = np.swapaxes(R, -1, -2)[None] @ motion.rotations[:, keyed]           # (T, K, 3, 3)
    quats = continuous_quaternions(matrix_to_quat(B))                       # (T, K, 4)
    M0 = rig.axes @ rig.rest_rotations[0]                                   # root: matrix_local
    k0 = rig.axes @ rig.skeleton.offsets[0]                                 # root: head_local
    return quats, root_locations(motion.root_positions, M0, k0, rig.axes)


def bake_retargeted(obj: bpy.types.Object, motion, rig: Rig, bone_map, action_name: str,
                    frame_start: int = 1, scene: bpy.types.Scene | None = None) -> bpy.types.Action:
    """Key a motion retargeted onto ``rig`` into a new action on ``obj`` and make it active.

    A control rig's controls are keyed instead (:func:`.controls.bake_controls`).  The keyed
    bones (:func:`keyed_bones`) are keyed in their own rotation mode (an Euler one stays, else
    quaternions: :func:`.bake.write_action`), their other channels (location below the root,
    scale) go to rest; every other bone, and every other action, is left as it was.  The scene's frame range becomes the motion's.  On failure the half-made
    action is removed and the object, its pose and the frame range are restored.

    Returns:
        The new action: ``4 K + 3`` F-curves of ``T`` keys each.
    """
    from core.errors import MotionError

    problem = frame_range_problem(frame_start, motion.num_frames)
    if problem:
        raise MotionError(problem)
    scene = scene or _scene_for(obj)
    if rig.controls is not None:
        from .controls import bake_controls

        return bake_controls(obj, motion, rig, action_name, frame_start, scene)
    keyed = keyed_bones(rig, bone_map)
    quats, loc = rig_pose_keys(motion, rig, keyed)
    names = [rig.names[j] for j in keyed]
    return write_action(obj, scene, action_name, names, rig.names[0], names, quats, loc, frame_start,
                        keep_euler=True)


def retarget_and_bake(obj: bpy.types.Object, motion, action_name: str, *, bone_map=None,
                      cleanup=None, rule=None, loop: bool = False, frame_start: int = 1,
                      scene: bpy.types.Scene | None = None, leaf_rest=None) -> bpy.types.Action:
    """Retarget a canonical ``motion`` onto the armature ``obj`` and bake it (:func:`bake_retargeted`).

    Args:
        bone_map: the map (None: the stored one, else the automatic one).
        cleanup: a ``core.cleanup.CleanupConfig`` to plant the feet on the rig, or None.
        rule: the model's ``core.contacts.ContactRule`` the contacts are found by on ``motion``
            (None: the clean-up's fixed heights).
        loop: the motion is one period of a loop (for the clean-up).
        leaf_rest: the model's leaf frames (``core.retarget.retarget``; None: taken as they are).
    """
    from core.cleanup import detect_contacts
    from core.retarget import retarget

    rig = read_rig(obj)
    bone_map = bone_map or map_for(obj, rig)
    contacts = None if cleanup is None else detect_contacts(motion, cleanup, loop=loop, rule=rule)
    out = retarget(motion, rig.skeleton, bone_map, rest_rotations=rig.rest_rotations,
                   cleanup=cleanup, contacts=contacts, loop=loop, leaf_rest=leaf_rest)
    return bake_retargeted(obj, out, rig, bone_map, action_name, frame_start=frame_start, scene=scene)


# --- operators: the map in the panel -----------------------------------------------------------


def _target(context):
    """The panel's Armature, or a RetargetError saying to pick one."""
    from core.errors import RetargetError

    obj = context.scene.diffusionphase.target
    if obj is None or obj.type != "ARMATURE":
        raise RetargetError("pick the armature to map in the Armature field first")
    return obj


class DIFFPHASE_OT_auto_map(DIFFPHASE_OperatorBase, bpy.types.Operator):
    """Find which bone of the armature fills each slot of the DiffusionPhase rig (by name, else by shape)"""

    bl_idname = "diffphase.auto_map"
    bl_label = "Auto Map"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        obj = _target(context)
        bone_map = auto_map(obj)
        store_map(obj, bone_map)
        self.report({"WARNING"} if bone_map.unfilled else {"INFO"}, f"{obj.name}: {bone_map.describe()}")
        return {"FINISHED"}


class DIFFPHASE_OT_save_map_preset(DIFFPHASE_OperatorBase, bpy.types.Operator, ExportHelper):
    """Save the armature's bone map as a preset (JSON)"""

    bl_idname = "diffphase.save_map_preset"
    bl_label = "Save Map Preset"

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})  # type: ignore[valid-type]
    filepath: StringProperty(name="File Path", subtype="FILE_PATH")  # type: ignore[valid-type]

    def run(self, context):
        obj = _target(context)
        bone_map = map_for(obj)
        bone_map.save(self.filepath)
        self.report({"INFO"}, f"saved the bone map of {obj.name} ({bone_map.describe()}) to {self.filepath}")
        return {"FINISHED"}


class DIFFPHASE_OT_load_map_preset(DIFFPHASE_OperatorBase, bpy.types.Operator, ImportHelper):
    """Load a bone map preset (JSON) onto the armature"""

    bl_idname = "diffphase.load_map_preset"
    bl_label = "Load Map Preset"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})  # type: ignore[valid-type]
    filepath: StringProperty(name="File Path", subtype="FILE_PATH")  # type: ignore[valid-type]

    def run(self, context):
        from core.errors import RetargetError
        from core.retarget import BoneMap

        obj = _target(context)
        bone_map = BoneMap.load(self.filepath)
        absent = [n for n in bone_map.filled.values() if n not in obj.data.bones]
        if absent:
            raise RetargetError(f"the preset names bones {obj.name} lacks: {', '.join(map(repr, absent[:3]))}"
                                + (f" and {len(absent) - 3} more" if len(absent) > 3 else ""))
        store_map(obj, bone_map)
        self.report({"INFO"}, f"{obj.name}: {bone_map.describe()}")
        return {"FINISHED"}


classes = (DIFFPHASE_OT_auto_map, DIFFPHASE_OT_save_map_preset, DIFFPHASE_OT_load_map_preset)
