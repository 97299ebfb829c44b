"""Start from the character: the target rig's own pose as the diffusion's start pose.

*Start from current pose* reads the armature at the panel's start frame; *Continue action* reads
it at the last key of its action, starts the new motion on the next frame and bakes it into a
copy of that action, after its keys (the user's action itself is left as it was).

Reading a pose is the bake's derivation run backwards, on the evaluated pose matrices
``P_j`` (``PoseBone.matrix``, armature space; rotation part only), with ``C`` the axis change
ours -> Blender and ``M_j`` the rest frame (``Bone.matrix_local``):

* our own rig (:mod:`.bake`): ``P_j = C G_j C^T M_j``, so ``G_j = C^T P_j M_j^T C``;
* another rig (:mod:`.rig`): ``P_j = C G_j`` with ``G_j`` the bone frame's world rotation in our
  axes, so ``G_j = C^T P_j``; the motion is then in the rig's joint frames and goes to the
  canonical rig through ``core.retarget.to_canonical``.

In both, local rotations are ``L_j = G_p^T G_j`` (root: ``G_0``) and the root trajectory is the
root head in our axes, ``t = C^T head_0`` (the bake puts the head at ``C t``).
"""

from __future__ import annotations

import bpy
import numpy as np

from .armature import AXIS_CHANGE, _view_layer_for
from .bake import action_fcurves, channelbags


def current_action(obj: bpy.types.Object):
    """``(action, slot)`` the object plays, or ``(None, None)``."""
    anim = obj.animation_data
    if anim is None or anim.action is None:
        return None, None
    return anim.action, anim.action_slot


def last_key(action: bpy.types.Action, slot=None) -> int | None:
    """The frame of the last key on any F-curve of ``action`` (``slot``'s), rounded; None when none."""
    frames = [fc.keyframe_points[-1].co[0] for fc in action_fcurves(action, slot) if len(fc.keyframe_points)]
    return int(round(max(frames))) if frames else None


def _pose_matrices(obj, scene, frames) -> list[tuple[np.ndarray, np.ndarray]]:
    """Rotations ``(B, 3, 3)`` and heads ``(B, 3)`` of every pose bone (``obj.pose.bones`` order,
    armature space) at each of ``frames``.

    A frame other than the current one is evaluated with ``scene.frame_set`` only when the
    object is animated (a static pose is the same on every frame); the current frame is put
    back afterwards.
    """
    animated = obj.animation_data is not None and obj.animation_data.action is not None
    current, sub = scene.frame_current, scene.frame_subframe
    out = []
    try:
        for f in frames:
            if animated and f != scene.frame_current:
                scene.frame_set(f)
            else:
                _view_layer_for(scene).update()
            bones = obj.pose.bones
            out.append((np.array([np.array(pb.matrix.to_quaternion().to_matrix()) for pb in bones]),
                        np.array([np.array(pb.head) for pb in bones])))
    finally:
        if scene.frame_current != current:
            scene.frame_set(current, subframe=sub)
    return out


def read_pose(obj, scene, frames, fps: float, canonical, rig=None, bone_map=None, leaf_rest=None):
    """The pose of ``obj`` at ``frames`` as a :class:`core.motion.Motion` on the canonical rig.

    Args:
        obj: the armature.
        frames: the scene frames to read (``T`` of them, in order; repeats are fine).
        fps: the motion's frame rate (the scene's).
        canonical: the model's ``core.skeleton.Skeleton``.
        rig, bone_map: for a rig that is not ours, its :class:`.rig.Rig` and bone map
            (None: ``obj`` is a DiffusionPhase armature).
        leaf_rest: the model's leaf frames ``(J, 3, 3)`` its hands and toes are put in (another
            rig only; ``core.retarget.to_canonical``).
    Returns:
        ``T`` frames on ``canonical`` (module docstring).
    """
    from core.motion import Motion
    from core.retarget import to_canonical

    C = AXIS_CHANGE if rig is None else rig.axes
    index = {pb.name: i for i, pb in enumerate(obj.pose.bones)}
    skeleton = canonical if rig is None else rig.skeleton
    sel = [index[n] for n in skeleton.names]
    poses = _pose_matrices(obj, scene, frames)
    P = np.array([p[0][sel] for p in poses])                                  # (T, J, 3, 3)
    heads = np.array([p[1][sel[0]] for p in poses])                           # (T, 3)
    G = C.T @ P                                                               # (T, J, 3, 3)
    if rig is None:
        M = np.array([np.array(obj.data.bones[n].matrix_local.to_3x3()) for n in skeleton.names])
        G = G @ np.swapaxes(M, -1, -2)[None] @ C                               # C^T P M^T C
    L = G.copy()
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            L[:, j] = np.swapaxes(G[:, p], -1, -2) @ G[:, j]
    motion = Motion(skeleton, L, heads @ C, fps)                               # rows: C^T h
    if rig is None:
        return motion
    return to_canonical(motion, bone_map, canonical, rest_rotations=rig.rest_rotations, leaf_rest=leaf_rest)


def start_frames(frame: int) -> tuple[int, int]:
    """The two frames a start pose is read at: the one before ``frame`` and ``frame`` (the step into
    it gives the velocities), or ``frame`` twice at frame 1 or before."""
    return (frame - 1, frame) if frame > 1 else (frame, frame)


def extend_action(old: bpy.types.Action, old_slot, new: bpy.types.Action, name: str):
    """A copy of ``old`` with the keys of ``new`` appended, curve by curve: ``(action, slot)``.

    ``new`` (one slot, as :func:`.bake.new_action` makes) keys frames after every key of
    ``old``, so appended keys keep each F-curve in order.  ``old`` is not changed; the copy's
    slot is the one matching ``old_slot``.
    """
    merged = old.copy()
    try:
        merged.name = name
        slot = merged.slots.get(old_slot.identifier) if old_slot is not None else None
        if slot is None:
            slot = merged.slots[0] if len(merged.slots) else merged.slots.new(id_type="OBJECT", name="Object")
        target = next(channelbags(merged, slot), None)
        if target is None:
            if not len(merged.layers):
                merged.layers.new("Layer")
            layer = merged.layers[0]
            strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type="KEYFRAME")
            target = strip.channelbag(slot, ensure=True)
        for fc in action_fcurves(new):
            _append_keys(target, fc)
    except BaseException:
        bpy.data.actions.remove(merged)
        raise
    return merged, slot


def _append_keys(channelbag, source) -> None:
    """Append ``source``'s keys (frames, values, interpolation) to the same channel in ``channelbag``."""
    n = len(source.keyframe_points)
    co = np.zeros(2 * n, dtype=np.float32)
    interp = np.zeros(n, dtype=np.int32)
    source.keyframe_points.foreach_get("co", co)
    source.keyframe_points.foreach_get("interpolation", interp)
    fc = channelbag.fcurves.find(source.data_path, index=source.array_index)
    if fc is None:
        group = source.group.name if source.group is not None else ""
        fc = channelbag.fcurves.new(source.data_path, index=source.array_index, group_name=group)
    points = fc.keyframe_points
    m = len(points)
    old_co = np.zeros(2 * m, dtype=np.float32)
    old_interp = np.zeros(m, dtype=np.int32)
    points.foreach_get("co", old_co)
    points.foreach_get("interpolation", old_interp)
    points.add(n)
    points.foreach_set("co", np.concatenate([old_co, co]))
    points.foreach_set("interpolation", np.concatenate([old_interp, interp]))
    fc.update()
