"""Build a Blender armature for a canonical :class:`core.skeleton.Skeleton`.

The canonical rig is a world-aligned T-pose, Y up, metres, facing +Z with
its left at +X.  Blender is Z up and characters face -Y, so every rest
point goes through the axis change ``C``::

    (x, y, z)_ours -> (x, -z, y)_blender        C = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]

Bone layout (the armature's rest pose is the skeleton's T-pose):

* a bone's head is its joint's rest position;
* its tail is the head of its centre child (``Chest -> Neck``, not a
  shoulder), or of its only child; the bone is *connected* when that child
  is the parent's tail;
* leaves (``Head``, ``Hand_*``, ``Toes_*`` in the Bandai rig, whose End Sites
  have zero length) get their End Site when it has a length, otherwise a
  tail along the incoming bone, half as long as it but at least 6 % of the
  rig's height (a 1.6 m rig gets ~10 cm hands, head and toes);
* rolls: the bone's local X axis is as close as possible to the character's
  left (+X), so spine, legs and feet all bend about their X axis; bones that
  lie along the left-right axis (clavicles, arms, hands) get Z up instead.
  For vertical and lateral bones this equals Blender's default roll 0.

The pose maths in :mod:`.bake` reads the rest frames back from the bones
(``Bone.matrix_local``), so it does not depend on these choices.
"""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Vector

# (x, y, z)_ours -> (x, -z, y)_blender, acting on column vectors.
AXIS_CHANGE = np.array([[1.0, 0.0, 0.0],
                        [0.0, 0.0, -1.0],
                        [0.0, 1.0, 0.0]])

#: Leaves without an End Site get ``max(LEAF_FRACTION * incoming, LEAF_MIN_HEIGHT * height)``.
LEAF_FRACTION = 0.5
LEAF_MIN_HEIGHT = 0.06
#: Shortest bone Blender gets from us (zero-length bones are deleted on leaving edit mode).
MIN_BONE_LENGTH = 1e-3
#: A bone whose direction has ``|x| >`` this lies along the left-right axis.
LATERAL_COS = 0.7

_LEFT = np.array([1.0, 0.0, 0.0])   # the character's left, Blender axes
_UP = np.array([0.0, 0.0, 1.0])     # Blender up


def to_blender(points: np.ndarray) -> np.ndarray:
    """Points or directions ``(..., 3)`` from our axes (Y up, +Z forward) to Blender's."""
    return np.asarray(points, dtype=np.float64) @ AXIS_CHANGE.T


def _centre_child(skeleton, j: int) -> int | None:
    """The child that carries the bone's tail: the centre one, else an only child."""
    from core.skeleton import joint_side

    kids = skeleton.children(j)
    if len(kids) == 1:
        return kids[0]
    centre = [c for c in kids if joint_side(skeleton.names[c]) == 0]
    return centre[0] if centre else None


def bone_layout(skeleton) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rest heads, tails, roll-reference axes and connection flags, Blender axes.

    Args:
        skeleton: canonical rig (world-aligned rest frames, metres).
    Returns:
        ``heads (J, 3)``, ``tails (J, 3)``, ``z_axes (J, 3)`` (the direction the
        bone's local Z should point to, perpendicular to the bone) and
        ``connected (J,)`` bool.
    """
    rest = skeleton.rest_positions()                            # (J, 3), ours
    heads = to_blender(rest)                                    # (J, 3)
    ends = to_blender(skeleton.end_sites)                       # (J, 3), rest frames = world
    J = skeleton.num_joints
    height = float(np.ptp(heads[:, 2])) if J > 1 else 0.0
    height = height if height > 1e-6 else 1.0
    tails = np.zeros((J, 3))
    connected = np.zeros(J, dtype=bool)
    for j in range(J):
        child = _centre_child(skeleton, j)
        if child is not None and np.linalg.norm(heads[child] - heads[j]) > MIN_BONE_LENGTH:
            tails[j] = heads[child]
            continue
        if np.linalg.norm(ends[j]) > MIN_BONE_LENGTH:
            tails[j] = heads[j] + ends[j]
            continue
        p = skeleton.parents[j]
        incoming = heads[j] - heads[p] if p >= 0 else np.zeros(3)
        length_in = float(np.linalg.norm(incoming))
        if length_in > MIN_BONE_LENGTH:
            direction, length = incoming / length_in, LEAF_FRACTION * length_in
        else:
            direction, length = _UP, 0.0
        tails[j] = heads[j] + direction * max(length, LEAF_MIN_HEIGHT * height)
    for j in range(1, J):
        p = skeleton.parents[j]
        connected[j] = bool(np.linalg.norm(tails[p] - heads[j]) < 1e-6)

    y_axes = tails - heads
    y_axes /= np.linalg.norm(y_axes, axis=1, keepdims=True)     # (J, 3)
    lateral = np.abs(y_axes[:, 0]) > LATERAL_COS
    # X as close to +X as possible: Z = X_target x Y (then X = Y x Z).
    z_axes = np.cross(_LEFT, y_axes)                            # (J, 3)
    z_axes[lateral] = _UP
    return heads, tails, z_axes, connected


def _view_layer_for(scene: bpy.types.Scene) -> bpy.types.ViewLayer:
    context_layer = getattr(bpy.context, "view_layer", None)
    if getattr(bpy.context, "scene", None) == scene and context_layer is not None:
        return context_layer
    return scene.view_layers[0]


def _scene_of(context_or_scene) -> bpy.types.Scene:
    if isinstance(context_or_scene, bpy.types.Scene):
        return context_or_scene
    scene = getattr(context_or_scene, "scene", None)
    if scene is None:
        raise TypeError("build_armature needs a bpy.types.Context or bpy.types.Scene")
    return scene


def build_armature(context_or_scene, skeleton, name: str = "DiffusionPhase") -> bpy.types.Object:
    """A new armature object whose rest pose is ``skeleton``'s T-pose in Blender axes.

    The object is linked to the scene's master collection and left
    selected and active, in Object mode.  The bones are written in Edit
    mode, entered and left here through ``bpy.ops.object.mode_set`` under
    ``context.temp_override`` (works headless).  A previously active object
    in Edit/Pose/... mode is first returned to Object mode, as Blender's own
    *Add > Armature* does.  On failure nothing new is left behind and the
    previous object is active again.

    Args:
        context_or_scene: a ``bpy.types.Context`` or the ``bpy.types.Scene`` to add to.
        skeleton: canonical rig (``core.skeleton.Skeleton``, metres).
        name: object and armature data name (Blender adds ``.001`` if taken).
    Returns:
        The armature object; bones are named as the joints.
    """
    scene = _scene_of(context_or_scene)
    view_layer = _view_layer_for(scene)
    heads, tails, z_axes, connected = bone_layout(skeleton)

    previous = view_layer.objects.active
    previous_mode = previous.mode if previous is not None else "OBJECT"
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    try:
        scene.collection.objects.link(obj)
        if previous is not None and previous_mode != "OBJECT":
            with bpy.context.temp_override(scene=scene, view_layer=view_layer,
                                           active_object=previous, object=previous):
                bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = obj
        for other in view_layer.objects:
            if other.select_get(view_layer=view_layer):
                other.select_set(False, view_layer=view_layer)
        obj.select_set(True, view_layer=view_layer)
        with bpy.context.temp_override(scene=scene, view_layer=view_layer,
                                       active_object=obj, object=obj,
                                       selected_objects=[obj], selected_editable_objects=[obj]):
            bpy.ops.object.mode_set(mode="EDIT")
            try:
                _write_edit_bones(data, skeleton, heads, tails, z_axes, connected)
            finally:
                bpy.ops.object.mode_set(mode="OBJECT")
        missing = armature_problems(obj, skeleton)
        if missing:
            raise RuntimeError("Blender did not keep the bones: " + "; ".join(missing))
    except BaseException:
        remove_armature(obj)
        if previous is not None and previous.name in view_layer.objects:
            view_layer.objects.active = previous
        raise
    obj.show_in_front = True
    return obj


def remove_armature(obj: bpy.types.Object) -> None:
    """Delete an armature object and its armature datablock from ``bpy.data``.

    For an armature we built and no longer want (a bake that failed); the
    datablock goes too, so no orphan ``Armature`` is left behind.
    """
    data = obj.data
    bpy.data.objects.remove(obj)
    bpy.data.armatures.remove(data)


def _write_edit_bones(data: bpy.types.Armature, skeleton, heads, tails, z_axes, connected) -> None:
    """Create the edit bones (the armature must be in Edit mode)."""
    edit_bones = data.edit_bones
    made = []
    for j, joint in enumerate(skeleton.names):
        eb = edit_bones.new(joint)
        eb.head = Vector(heads[j])
        eb.tail = Vector(tails[j])
        eb.align_roll(Vector(z_axes[j]))
        made.append(eb)
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            made[j].parent = made[p]
            made[j].use_connect = bool(connected[j])


def armature_problems(obj: bpy.types.Object, skeleton, rest_tolerance: float | None = None) -> list[str]:
    """What keeps ``obj`` from carrying motion of ``skeleton`` (empty if nothing).

    Args:
        obj: any object (a non-armature gives one message).
        skeleton: canonical rig.
        rest_tolerance: when given, also report bones whose rest head (in
            armature space, metres) is farther than this from the joint's
            rest position in Blender axes.
    Returns:
        Human-readable mismatch descriptions: missing or extra bones, wrong
        parents, moved heads.
    """
    if obj is None or obj.type != "ARMATURE":
        kind = "nothing" if obj is None else f"a {obj.type.lower()} object"
        return [f"expected an armature, got {kind}"]
    bones = obj.data.bones
    problems: list[str] = []
    names = set(skeleton.names)
    missing = [n for n in skeleton.names if n not in bones]
    extra = sorted(b.name for b in bones if b.name not in names)
    if missing:
        problems.append(f"missing bones: {', '.join(missing)}")
    if extra:
        problems.append(f"extra bones: {', '.join(extra)}")
    heads = to_blender(skeleton.rest_positions()) if rest_tolerance is not None else None
    for j, joint in enumerate(skeleton.names):
        bone = bones.get(joint)
        if bone is None:
            continue
        p = skeleton.parents[j]
        want = skeleton.names[p] if p >= 0 else None
        have = bone.parent.name if bone.parent is not None else None
        if want != have:
            problems.append(f"bone {joint!r} has parent {have!r}, expected {want!r}")
        if heads is not None:
            gap = float(np.linalg.norm(np.array(bone.head_local) - heads[j]))
            if gap > rest_tolerance:
                problems.append(f"bone {joint!r} rest head is {gap * 1000:.1f} mm from the joint")
    return problems
