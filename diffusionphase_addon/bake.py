"""Bake a :class:`core.motion.Motion` onto an armature as a new Action.

This is the only maths the add-on owns: turning the motion's local joint
rotations (canonical rig, our axes) into pose-bone channels.

Derivation.  Let ``C`` be the axis change ours -> Blender
(:data:`.armature.AXIS_CHANGE`), ``A_j`` the rotation of bone ``j``'s rest
frame in armature space (``Bone.matrix_local``), ``h_j`` its rest head, and
``B_j`` the pose-bone rotation we must key.  Blender composes a pose bone's
armature-space matrix as::

    P_j = P_parent(j) @ (A_parent^-1 @ A_j) @ B_j          (rotation parts)

In the canonical rig every rest frame is the world frame, so the motion's
global rotation ``G_j = G_parent(j) @ L_j`` turns rest directions into posed
ones.  In Blender axes that is ``C G_j C^T``, and the posed bone frame must
be that rotation applied to the rest frame::

    P_j = C G_j C^T A_j

Substituting into Blender's composition and solving for ``B_j``::

    B_j = A_j^-1 A_p P_p^-1 P_j
        = A_j^-1 A_p (A_p^-1 C G_p^T C^T) (C G_j C^T A_j)
        = A_j^-1 C (G_p^T G_j) C^T A_j
        = A_j^-1 C L_j C^T A_j

For the root the same holds with ``G_p = I``.  The root head moves to
``h_root + A_root @ loc`` (``loc`` is in the bone's rest frame), and must
be at ``C t`` for the root trajectory ``t``, so::

    loc = A_root^T (C t - h_root)

Children follow from the hierarchy: their heads sit at ``C o_j`` from the
parent's head in the rest pose, and rotate with ``C G_p C^T``, which is FK.
"""

from __future__ import annotations

import traceback

import bpy
import numpy as np

from .armature import AXIS_CHANGE, _view_layer_for, armature_problems

#: ``FCurve.keyframe_points[i].interpolation`` enum value of 'LINEAR'
#: (``CONSTANT=0, LINEAR=1, BEZIER=2`` in ``rna_curves.cc``).
_LINEAR = 1


# --- pure numpy: the key arrays ---------------------------------------


def pose_rotations(local_rotations: np.ndarray, rest_rotations: np.ndarray) -> np.ndarray:
    """Pose-bone rotation matrices ``B = A^-1 C L C^T A``.

    Args:
        local_rotations: ``(T, J, 3, 3)`` local joint rotations ``L`` (our axes).
        rest_rotations: ``(J, 3, 3)`` bone rest rotations ``A`` in armature space.
    Returns:
        ``(T, J, 3, 3)`` pose rotations in each bone's rest frame.
    """
    L = np.asarray(local_rotations, dtype=np.float64)
    A = np.asarray(rest_rotations, dtype=np.float64)
    C = AXIS_CHANGE
    A_inv = np.swapaxes(A, -1, -2)                   # (J, 3, 3), rotations: inverse = transpose
    return A_inv @ (C @ L @ C.T) @ A                 # (T, J, 3, 3)


def root_locations(root_positions: np.ndarray, root_rest_rotation: np.ndarray,
                   root_head: np.ndarray, axes: np.ndarray = AXIS_CHANGE) -> np.ndarray:
    """Root pose-bone ``location`` ``A_root^T (C t - h_root)``.

    Args:
        root_positions: ``(T, 3)`` root trajectory ``t`` (our axes, metres).
        root_rest_rotation: ``(3, 3)`` rest rotation of the root bone (armature space).
        root_head: ``(3,)`` rest head of the root bone (armature space).
        axes: ``C``, our axes -> the armature's (a user's rig: ``.rig.Rig.axes``).
    Returns:
        ``(T, 3)`` locations in the root bone's rest frame.
    """
    t = np.asarray(root_positions, dtype=np.float64)
    offset = t @ np.asarray(axes).T - np.asarray(root_head, dtype=np.float64)   # (T, 3)
    return offset @ np.asarray(root_rest_rotation, dtype=np.float64)       # rows: A^T @ v


def continuous_quaternions(quats: np.ndarray) -> np.ndarray:
    """Flip signs so consecutive quaternions ``(T, J, 4)`` lie in one hemisphere.

    ``q`` and ``-q`` are the same rotation, but keys interpolate between
    neighbours, so a sign jump would spin a bone the long way round.
    """
    q = np.array(quats, dtype=np.float64, copy=True)
    for t in range(1, q.shape[0]):
        flip = np.sum(q[t] * q[t - 1], axis=-1) < 0.0          # (J,)
        q[t, flip] *= -1.0
    return q


def pose_keys(motion, rest_rotations: np.ndarray, root_head: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Everything that gets keyed, as arrays.

    Args:
        motion: ``core.motion.Motion`` (canonical rig, metres).
        rest_rotations: ``(J, 3, 3)`` bone rest rotations, skeleton order.
        root_head: ``(3,)`` rest head of the root bone.
    Returns:
        ``quaternions (T, J, 4)`` as (w, x, y, z), sign-continuous in time,
        and root ``locations (T, 3)``.
    """
    from core.rotations import matrix_to_quat

    B = pose_rotations(motion.rotations, rest_rotations)            # (T, J, 3, 3)
    quats = continuous_quaternions(matrix_to_quat(B))               # (T, J, 4), (w, x, y, z)
    loc = root_locations(motion.root_positions, rest_rotations[0], root_head)
    return quats, loc


def key_coordinates(values: np.ndarray, frame_start: int) -> np.ndarray:
    """Flat ``(frame, value)`` pairs for ``keyframe_points.foreach_set('co', ...)``.

    Args:
        values: ``(T,)`` one channel's value per frame.
        frame_start: scene frame of the first value.
    Returns:
        ``(2 T,)`` float32: ``f0, v0, f1, v1, ...``.
    """
    T = values.shape[0]
    co = np.empty((T, 2), dtype=np.float32)
    co[:, 0] = frame_start + np.arange(T)
    co[:, 1] = values
    return co.ravel()


# --- Blender state ----------------------------------------------------


def rest_frames(obj: bpy.types.Object, names) -> tuple[np.ndarray, np.ndarray]:
    """Rest rotations ``(J, 3, 3)`` and heads ``(J, 3)`` of the named bones (armature space)."""
    bones = obj.data.bones
    A = np.array([np.array(bones[n].matrix_local.to_3x3()) for n in names])    # (J, 3, 3)
    heads = np.array([np.array(bones[n].head_local) for n in names])           # (J, 3)
    return A, heads


def _add_fcurve(channelbag, data_path: str, index: int, group: str,
                values: np.ndarray, frame_start: int) -> None:
    fc = channelbag.fcurves.new(data_path, index=index, group_name=group)
    points = fc.keyframe_points
    points.add(values.shape[0])
    points.foreach_set("co", key_coordinates(values, frame_start))
    points.foreach_set("interpolation", np.full(values.shape[0], _LINEAR, dtype=np.int32))
    fc.update()


def new_action(obj: bpy.types.Object, name: str):
    """A new, empty action for ``obj``: ``(action, slot, channelbag)`` (one layer, one keyframe
    strip; Blender 5.0 has no ``Action.fcurves``).  It is not assigned to ``obj``."""
    action = bpy.data.actions.new(name)
    slot = action.slots.new(id_type="OBJECT", name=obj.name)
    strip = action.layers.new("Layer").strips.new(type="KEYFRAME")
    return action, slot, strip.channelbag(slot, ensure=True)


def _scene_for(obj: bpy.types.Object) -> bpy.types.Scene:
    scene = getattr(bpy.context, "scene", None)
    if scene is not None and obj.name in scene.objects:
        return scene
    if obj.users_scene:
        return obj.users_scene[0]
    raise ValueError(f"object {obj.name!r} is in no scene")


def frame_range_problem(frame_start: int, num_frames: int, what: str = "the motion") -> str | None:
    """Why ``num_frames`` keys from ``frame_start`` do not fit a Blender scene's frame range, or None.

    A scene's range runs from frame 0 to frame 1,048,574 (``Scene.frame_start``'s
    hard minimum and ``frame_end``'s hard maximum); Blender would clamp the range
    silently and leave keys outside it.  ``what`` names the motion in the message.
    """
    props = bpy.types.Scene.bl_rna.properties
    first, last = props["frame_start"].hard_min, props["frame_end"].hard_max
    end = frame_start + num_frames - 1
    if num_frames > last - first + 1:
        return f"{what} has {num_frames} frames, more than the {last - first + 1} a Blender scene can hold"
    if frame_start < first:
        return (f"{what} would start on frame {frame_start}, before frame {first}, the first frame a "
                f"Blender scene's range can start on; set the start frame to {first} or later")
    if end > last:
        return (f"{what} ({num_frames} frames from frame {frame_start}) would end on frame {end}, past "
                f"frame {last}, the last frame Blender allows; set the start frame to "
                f"{last - num_frames + 1} or earlier")
    return None


def bake_motion(obj: bpy.types.Object, motion, action_name: str, frame_start: int = 1,
                scene: bpy.types.Scene | None = None) -> bpy.types.Action:
    """Key ``motion`` onto the armature ``obj`` as a new Action and assign it.

    Every pose bone is switched to quaternion rotation; all bones'
    ``rotation_quaternion`` (w, x, y, z) and the root's ``location`` are keyed
    on every frame, grouped per bone; the unkeyed channels (other bones'
    ``location``, every ``scale``) are set to rest so that a reused armature
    follows the motion exactly.  The scene's frame range becomes the
    motion's.  If anything fails, the half-made action is removed and the
    object's action, slot, rotation modes and the frame range are restored.

    Args:
        obj: armature whose bones match ``motion.skeleton`` (names, parents).
        motion: ``core.motion.Motion`` with ``T`` frames and ``J`` joints.
        action_name: wanted name; an existing action is never reused or
            overwritten (Blender appends ``.001`` etc. when it is taken).
        frame_start: scene frame of the motion's first frame.
        scene: the scene whose frame range to set (default: the context's
            scene if it holds ``obj``, else the first scene using it).
    Returns:
        The new action: ``4 J + 3`` F-curves of ``T`` keys each.
    Raises:
        core.errors.SkeletonError: the armature does not match the skeleton.
        core.errors.MotionError: the keys would fall outside the frames a
            Blender scene can hold (:func:`frame_range_problem`).
    """
    from core.errors import MotionError, SkeletonError

    problem = frame_range_problem(frame_start, motion.num_frames)
    if problem:
        raise MotionError(problem)
    skeleton = motion.skeleton
    problems = armature_problems(obj, skeleton)
    if problems:
        name = obj.name if obj is not None else "the object"
        raise SkeletonError(f"{name} cannot carry this motion: " + "; ".join(problems))
    scene = scene or _scene_for(obj)
    names = skeleton.names
    A, heads = rest_frames(obj, names)
    quats, loc = pose_keys(motion, A, heads[0])                     # (T, J, 4), (T, 3)

    return write_action(obj, scene, action_name, [pb.name for pb in obj.pose.bones], names[0], names,
                        quats, loc, frame_start)


#: Blender's Euler rotation modes (``PoseBone.rotation_mode``).
EULER_MODES = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def euler_keys(quats: np.ndarray, order: str, compat=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``(T, 3)`` Euler angles in Blender's ``order`` for ``quats (T, 4)`` (w, x, y, z), each frame
    the solution nearest the one before (``compat`` before the first), so keys never jump by a turn."""
    from mathutils import Euler, Quaternion

    out = np.empty((len(quats), 3))
    prev = Euler(tuple(compat), order)
    for t, q in enumerate(quats):
        prev = Quaternion(q).to_euler(order, prev)
        out[t] = prev
    return out


def write_action(obj, scene, action_name: str, reset: list[str], root: str | None, keyed: list[str],
                 quats: np.ndarray, loc: np.ndarray | None, frame_start: int, *,
                 locations: dict[str, np.ndarray] | None = None,
                 properties: list[tuple[str, str, float]] = (), keep_euler: bool = False):
    """Key ``quats (T, K, 4)`` on the bones ``keyed`` (``K`` names) and ``loc (T, 3)`` on ``root``
    into a new action that becomes ``obj``'s active one; the scene's frame range becomes the keys'.

    The bones ``reset`` switch to quaternion rotation, with location (except the located bones')
    and scale at rest.  ``locations`` keys ``(T, 3)`` locations on more bones; ``properties``
    keys ``(bone, custom property, value)`` constant over the action (a rig's IK/FK switch), and
    sets it.  ``keep_euler``: a bone in an Euler rotation mode stays in it and is keyed in it
    (the user's other actions of the rig, keyed that way, still play; a continued action's curves
    go on); otherwise every keyed bone switches to quaternions.  On any failure the half-made
    action is removed and the object, its pose, those properties and the frame range are
    restored (:class:`BakeRecord`).
    """
    pbs = obj.pose.bones
    euler = {n: pbs[n].rotation_mode for n in keyed if keep_euler and pbs[n].rotation_mode in EULER_MODES}
    compat = {n: tuple(pbs[n].rotation_euler) for n in euler}
    located = dict(locations or {})
    if root is not None and loc is not None:
        located[root] = loc
    record = BakeRecord(obj, scene, properties=[(b, k) for b, k, _ in properties])
    action = None
    try:
        for name in reset:
            pb = obj.pose.bones[name]
            if name not in euler:
                pb.rotation_mode = "QUATERNION"
            # Channels the action does not key keep their current value: make them rest.
            if name not in located:
                pb.location = (0.0, 0.0, 0.0)
            pb.scale = (1.0, 1.0, 1.0)
        action, slot, channelbag = new_action(obj, action_name)
        T = quats.shape[0]
        for k, joint in enumerate(keyed):
            bone_path = f'pose.bones["{bpy.utils.escape_identifier(joint)}"]'
            if joint in located:
                for i in range(3):
                    _add_fcurve(channelbag, f"{bone_path}.location", i, joint, located[joint][:, i], frame_start)
            if joint in euler:
                angles = euler_keys(quats[:, k], euler[joint], compat[joint])
                for i in range(3):
                    _add_fcurve(channelbag, f"{bone_path}.rotation_euler", i, joint, angles[:, i], frame_start)
                continue
            for i in range(4):
                _add_fcurve(channelbag, f"{bone_path}.rotation_quaternion", i, joint, quats[:, k, i], frame_start)
        for bone, key, value in properties:
            obj.pose.bones[bone][key] = value
            path = f'pose.bones["{bpy.utils.escape_identifier(bone)}"]["{bpy.utils.escape_identifier(key)}"]'
            _add_fcurve(channelbag, path, 0, bone, np.full(T, float(value)), frame_start)
        anim = obj.animation_data or obj.animation_data_create()
        anim.action = action
        anim.action_slot = slot
        scene.frame_start = frame_start
        scene.frame_end = frame_start + T - 1
    except BaseException:
        record.restore(action)
        raise
    return action


def _attempt(steps) -> None:
    """Run every step of a rollback even when one fails; a failing step goes to the console
    (the error that caused the rollback is the one the user is told about)."""
    for step in steps:
        try:
            step()
        except Exception:  # noqa: BLE001
            traceback.print_exc()


class BakeRecord:
    """What :func:`bake_motion` changes, recorded before it does.

    The object's action and slot, its pose bones' rotation modes, locations
    and scales, and the scene's frame range; :meth:`restore` puts them back.
    """

    def __init__(self, obj: bpy.types.Object, scene: bpy.types.Scene,
                 properties: list[tuple[str, str]] = ()):
        anim = obj.animation_data
        self.obj, self.scene = obj, scene
        self.had_anim = anim is not None
        self.action = anim.action if anim is not None else None
        self.slot = anim.action_slot if anim is not None else None
        self.frame_range = (scene.frame_start, scene.frame_end)
        self.modes = {pb.name: pb.rotation_mode for pb in obj.pose.bones}
        self.pose = {pb.name: (pb.location.copy(), pb.scale.copy()) for pb in obj.pose.bones}
        self.properties = {(b, k): obj.pose.bones[b].get(k) for b, k in properties}

    def restore(self, new_action: bpy.types.Action | None = None) -> None:
        """Undo a bake, whole or half done, and remove its ``new_action`` (every step is tried)."""
        steps = [self._restore_animation, self._restore_pose, self._restore_frame_range]
        if new_action is not None:
            steps.append(lambda: bpy.data.actions.remove(new_action))
        _attempt(steps)

    def _restore_animation(self) -> None:
        obj = self.obj
        if self.had_anim:
            obj.animation_data.action = self.action
            if self.action is not None and self.slot is not None:
                obj.animation_data.action_slot = self.slot
        elif obj.animation_data is not None:
            obj.animation_data_clear()

    def _restore_pose(self) -> None:
        for pb in self.obj.pose.bones:
            if pb.name in self.modes:
                pb.rotation_mode = self.modes[pb.name]
                pb.location, pb.scale = self.pose[pb.name]
        for (bone, key), value in self.properties.items():
            pb = self.obj.pose.bones[bone]
            if value is None:
                pb.pop(key, None)
            else:
                pb[key] = value

    def _restore_frame_range(self) -> None:
        self.scene.frame_start, self.scene.frame_end = self.frame_range


class SceneRecord:
    """The scene as it was before an operator that bakes, and what that operator has made since.

    Use it as ``with SceneRecord(scene) as record:`` around every step
    that changes the scene.  The operator says what it makes as it goes:
    ``record.built`` for an armature it builds, :meth:`keep` before it bakes
    onto an object, ``record.action`` for the action the bake made.  Any
    exception inside the block (Ctrl-C too) puts back what was recorded and
    removes what was made, then goes on up: all or nothing.

    Recorded: the frame range, the frame rate, the timeline markers, the DiffusionPhase
    target armature and start frame (``scene.diffusionphase``), and the active and
    selected objects of the scene's view layer.
    """

    def __init__(self, scene: bpy.types.Scene):
        self.scene = scene
        self.view_layer = _view_layer_for(scene)
        self.frame_range = (scene.frame_start, scene.frame_end)
        self.fps = (scene.render.fps, scene.render.fps_base)
        self.markers = self._markers()
        settings = getattr(scene, "diffusionphase", None)
        self.target = settings.target if settings is not None else None
        self.start = settings.frame_start if settings is not None else None
        self.active = self.view_layer.objects.active
        self.selected = {o.name for o in scene.objects if o.select_get(view_layer=self.view_layer)}
        self.built: bpy.types.Object | None = None
        self.baked: BakeRecord | None = None
        self.action: bpy.types.Action | None = None

    def keep(self, obj: bpy.types.Object) -> None:
        """Record ``obj`` before baking onto it (its action, slot and pose come back on failure)."""
        self.baked = BakeRecord(obj, self.scene)

    def __enter__(self) -> "SceneRecord":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None:
            self.restore()
        return False

    def restore(self) -> None:
        """Put the scene back as recorded and remove what was made (every step is tried)."""
        from .armature import remove_armature

        steps = []
        if self.baked is not None:
            steps.append(lambda: self.baked.restore(self.action))
        elif self.action is not None:
            steps.append(lambda: bpy.data.actions.remove(self.action))
        steps.append(self._restore_target)   # before the armature it may point at goes
        if self.built is not None:
            steps.append(lambda: remove_armature(self.built))
        steps += [self._restore_frame_range, self._restore_fps, self._restore_markers, self._restore_selection]
        _attempt(steps)
        self.built = self.baked = self.action = None

    def _restore_frame_range(self) -> None:
        self.scene.frame_start, self.scene.frame_end = self.frame_range

    def _restore_fps(self) -> None:
        self.scene.render.fps, self.scene.render.fps_base = self.fps

    def _markers(self) -> list[tuple]:
        return [(m.name, m.frame, m.select, m.camera) for m in self.scene.timeline_markers]

    def _restore_markers(self) -> None:
        if self._markers() == self.markers:
            return
        markers = self.scene.timeline_markers
        markers.clear()
        for name, frame, select, camera in self.markers:
            marker = markers.new(name, frame=frame)
            marker.select, marker.camera = select, camera

    def _restore_target(self) -> None:
        settings = getattr(self.scene, "diffusionphase", None)
        if settings is not None and settings.target != self.target:
            settings.target = self.target
        if settings is not None and self.start is not None and settings.frame_start != self.start:
            settings.frame_start = self.start

    def _restore_selection(self) -> None:
        # scene.objects, not view_layer.objects: the view layer's list is synced lazily and
        # can still hold an object just removed.
        layer = self.view_layer
        for obj in self.scene.objects:
            obj.select_set(obj.name in self.selected, view_layer=layer)
        if self.active is None or self.active.name in self.scene.objects:
            layer.objects.active = self.active


def channelbags(action: bpy.types.Action, slot=None):
    """The channelbags of ``action``, every layer's and strip's (only ``slot``'s when one is given):
    Blender 5.0 keeps an action's F-curves there (there is no ``Action.fcurves``)."""
    for layer in action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                if slot is None or bag.slot == slot:
                    yield bag


def action_fcurves(action: bpy.types.Action, slot=None):
    """Every F-curve of ``action`` (``slot``'s only, when given)."""
    for bag in channelbags(action, slot):
        yield from bag.fcurves


def count_keys(action: bpy.types.Action) -> int:
    """Keyframes in all channelbags of all layers of ``action``."""
    return sum(len(fc.keyframe_points) for fc in action_fcurves(action))
