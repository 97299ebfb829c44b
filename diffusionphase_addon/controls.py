"""Control rigs: bake onto the controls an animator poses, not onto bones that constraints drive.

A generated Rigify rig's deform (``DEF-``) and original (``ORG-``) bones follow its controls
through constraints, so keys on them do nothing.  Its ``ORG-`` bones are the meta-rig's skeleton,
one for one, so they are what :func:`.rig.read_rig` reads and :mod:`core.retarget` maps and
retargets onto; the result goes onto the FK controls (``torso``, ``spine_fk*``, ``neck``,
``head``, ``shoulder.L``, ``upper_arm_fk.L``, ``thigh_fk.L``, ...) with the limbs switched to FK.

How (:func:`bake_controls`): every control ``c`` carries one skeleton bone ``o`` rigidly (they
move together at rest), so with ``F_o`` the retargeted bone's armature-space matrix and ``M``
the rest matrices (``Bone.matrix_local``), the control must end at::

    F_c = F_o M_o^-1 M_c

What local key gives ``F_c`` depends on the rig's mechanism bones between the controls (parents
that follow other controls by constraints, with partial influences), so Blender solves it, as
its own *visual keying* does: each control gets a temporary Copy Transforms constraint from an
empty placed at ``F_c``; per frame the depsgraph evaluates the rig and ``Object.convert_space``
turns each control's evaluated matrix into its local (basis) transform given its evaluated
parent.  The constraints and empties are removed afterwards, whatever happens.
"""

from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix


@dataclass(frozen=True)
class ControlSet:
    """How a control rig is posed.

    Attributes:
        family: the rig family (``"rigify"``).
        follow: ``(control, skeleton bone)`` pairs: each control carries that bone rigidly.
        located: controls whose location is always keyed (the body's master control); any other
            the solve moves (a neck tweak bending the neck, the head over it) is keyed too.
        at_rest: controls keyed at rest (their pose would bend the body twice).
        switches: ``(bone, custom property, value)`` set and keyed for the action (IK -> FK).
        prefix: the name prefix of the skeleton bones :func:`.rig.read_rig` reads.
    """

    family: str
    follow: tuple[tuple[str, str], ...]
    located: tuple[str, ...]
    at_rest: tuple[str, ...]
    switches: tuple[tuple[str, str, float], ...]
    prefix: str

    @property
    def keyed(self) -> list[str]:
        """Every control the action keys: the followers, then the ones at rest."""
        return [c for c, _ in self.follow] + list(self.at_rest)


def _rigify_follow() -> tuple[tuple[str, str], ...]:
    spine = [("torso", "ORG-spine.001"), ("spine_fk.001", "ORG-spine.001"), ("spine_fk", "ORG-spine"),
             ("spine_fk.002", "ORG-spine.002"), ("spine_fk.003", "ORG-spine.003"),
             # Rigify blends the middle of the spine between the FK controls: its tweaks take the
             # twist the blend misses.
             ("tweak_spine.001", "ORG-spine.001"), ("tweak_spine.002", "ORG-spine.002"),
             ("neck", "ORG-spine.004"), ("tweak_spine.005", "ORG-spine.005"), ("head", "ORG-spine.006")]
    limbs = [(f"{c}.{s}", f"ORG-{o}.{s}") for s in "LR" for c, o in (
        ("shoulder", "shoulder"), ("upper_arm_fk", "upper_arm"), ("forearm_fk", "forearm"),
        ("hand_fk", "hand"), ("thigh_fk", "thigh"), ("shin_fk", "shin"), ("foot_fk", "foot"),
        ("toe_fk", "toe"))]
    return tuple(spine + limbs)


#: A generated Rigify human (Blender 4.x / 5.x Rigify: ``spines.basic_spine``, ``limbs.*``).
RIGIFY = ControlSet(
    family="rigify-generated",
    follow=_rigify_follow(),
    located=("torso",),
    at_rest=("hips", "chest"),
    switches=tuple((f"{b}.{s}", "IK_FK", 1.0) for s in "LR" for b in ("upper_arm_parent", "thigh_parent")),
    prefix="ORG-",
)

#: Controls a rig must have to be baked as a generated Rigify rig (the rest are used if present).
_RIGIFY_REQUIRED = ("torso", "ORG-spine", "thigh_fk.L", "thigh_fk.R", "upper_arm_fk.L", "upper_arm_fk.R")


def control_set(obj: bpy.types.Object) -> ControlSet | None:
    """The :class:`ControlSet` to bake onto ``obj`` by, or None for a plain armature.

    A generated Rigify rig (its armature carries Rigify's ``rig_id``) gets :data:`RIGIFY`, cut to
    the controls, bones and switches it has (a meta-rig without toes or neck generates none).
    """
    if obj is None or obj.type != "ARMATURE" or "rig_id" not in obj.data:
        return None
    bones = obj.pose.bones
    if any(n not in bones for n in _RIGIFY_REQUIRED):
        return None
    return ControlSet(
        family=RIGIFY.family,
        follow=tuple((c, o) for c, o in RIGIFY.follow if c in bones and o in bones),
        located=tuple(c for c in RIGIFY.located if c in bones),
        at_rest=tuple(c for c in RIGIFY.at_rest if c in bones),
        switches=tuple((b, k, v) for b, k, v in RIGIFY.switches if b in bones and k in bones[b]),
        prefix=RIGIFY.prefix,
    )


def skeleton_parent(bones, bone):
    """The parent of a generated Rigify rig's ``ORG-`` ``bone`` in its skeleton, or None at the root.

    The nearest ``ORG-`` bone up its deform twin's chain (``DEF-spine.004`` -> ``DEF-spine.003`` ->
    ``ORG-spine.003``; the deform hierarchy is the body's), else up its own chain (a bone without a
    twin: ``ORG-face``).  Its own chain alone breaks the body apart: Rigify hangs the neck and the
    upper spine off mechanism bones.
    """
    twin = bones.get("DEF-" + bone.name[4:])
    for start in (twin, bone):
        p = start.parent if start is not None else None
        while p is not None:
            org = p if p.name.startswith("ORG-") else bones.get("ORG-" + p.name[4:]) if p.name.startswith("DEF-") else None
            if org is not None and org.name != bone.name:  # DEF-shoulder.L hangs off ORG-shoulder.L
                return org
            p = p.parent
    return None


def armature_matrices(motion, axes: np.ndarray) -> np.ndarray:
    """``(T, J, 4, 4)`` armature-space matrices of a motion's bone frames.

    ``motion`` is on a rig read by :func:`.rig.read_rig`, whose joint frames are the bones' own:
    the world rotation ``G`` of a joint is its bone frame in our axes, so ``P = C G`` and the head
    ``C p`` (``C`` = ``axes``, the rig's :attr:`.rig.Rig.axes`).
    """
    C = axes
    G = motion.global_rotations()                                   # (T, J, 3, 3)
    p = motion.positions()                                          # (T, J, 3)
    T, J = p.shape[:2]
    F = np.zeros((T, J, 4, 4))
    F[..., :3, :3] = C @ G
    F[..., :3, 3] = p @ C.T
    F[..., 3, 3] = 1.0
    return F


def control_targets(obj: bpy.types.Object, motion, rig) -> np.ndarray:
    """``(T, K, 4, 4)``: where each followed control must be, ``F_c = F_o M_o^-1 M_c`` (armature
    space), for the ``K`` controls of ``rig.controls.follow`` (``rig``: :class:`.rig.Rig`)."""
    controls = rig.controls
    F = armature_matrices(motion, rig.axes)
    index = {n: i for i, n in enumerate(rig.names)}
    bones = obj.data.bones
    out = np.empty((F.shape[0], len(controls.follow), 4, 4))
    for k, (c, o) in enumerate(controls.follow):
        rel = np.linalg.inv(np.array(bones[o].matrix_local)) @ np.array(bones[c].matrix_local)
        out[:, k] = F[:, index[o]] @ rel
    return out


def solve_controls(obj: bpy.types.Object, scene: bpy.types.Scene, targets: np.ndarray,
                   controls: ControlSet, progress=None) -> tuple[np.ndarray, np.ndarray]:
    """Local keys putting the followed controls at ``targets (T, K, 4, 4)`` (module docstring).

    The rig's action is unassigned, the switches set and the rest controls at rest while it runs;
    everything (action, pose, switches, constraints, empties) is put back afterwards.

    Returns:
        ``quaternions (T, K, 4)`` (w, x, y, z) and ``locations (T, K, 3)`` of the local transforms.
    """
    pbs = obj.pose.bones
    view_layer = scene.view_layers[0]
    anim = obj.animation_data
    saved_action = (anim.action, anim.action_slot) if anim is not None else None
    saved_props = {(b, k): pbs[b][k] for b, k, _ in controls.switches}
    saved_rest = {c: (pbs[c].rotation_mode, pbs[c].rotation_quaternion.copy(), pbs[c].rotation_euler.copy(),
                      pbs[c].location.copy(), pbs[c].scale.copy()) for c in controls.at_rest}
    empties, constraints = [], []
    T, K = targets.shape[:2]
    quats, locs = np.empty((T, K, 4)), np.empty((T, K, 3))
    try:
        if anim is not None:
            anim.action = None
        for b, k, v in controls.switches:
            pbs[b][k] = v
        for c in controls.at_rest:
            pbs[c].rotation_mode = "QUATERNION"
            pbs[c].rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
            pbs[c].location, pbs[c].scale = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
        for c, _ in controls.follow:
            empty = bpy.data.objects.new(f"DiffusionPhase target {c}", None)
            scene.collection.objects.link(empty)
            empty.parent = obj
            empty.matrix_parent_inverse = Matrix.Identity(4)
            empties.append(empty)
            con = pbs[c].constraints.new("COPY_TRANSFORMS")
            con.name = "DiffusionPhase bake"
            con.target = empty
            constraints.append((pbs[c], con))
        for t in range(T):
            for k, empty in enumerate(empties):
                empty.matrix_basis = Matrix(targets[t, k].tolist())
            view_layer.update()
            for k, (c, _) in enumerate(controls.follow):
                pb = pbs[c]
                basis = obj.convert_space(pose_bone=pb, matrix=pb.matrix, from_space="POSE", to_space="LOCAL")
                quats[t, k] = basis.to_quaternion()
                locs[t, k] = basis.translation
            if progress is not None:
                progress(t + 1, T)
    finally:
        for pb, con in constraints:
            pb.constraints.remove(con)
        for empty in empties:
            bpy.data.objects.remove(empty)
        for (b, k), v in saved_props.items():
            pbs[b][k] = v
        for c, (mode, q, e, loc, scale) in saved_rest.items():
            pb = pbs[c]
            pb.rotation_mode = mode
            pb.rotation_quaternion, pb.rotation_euler, pb.location, pb.scale = q, e, loc, scale
        if saved_action is not None:
            anim.action = saved_action[0]
            if saved_action[0] is not None and saved_action[1] is not None:
                anim.action_slot = saved_action[1]
        view_layer.update()
    return quats, locs


def bake_controls(obj: bpy.types.Object, motion, rig, action_name: str,
                  frame_start: int, scene: bpy.types.Scene) -> bpy.types.Action:
    """Key a motion retargeted onto a control rig's skeleton into a new action of its controls.

    Args:
        motion: ``core.motion.Motion`` on the rig's skeleton.
        rig: the :class:`.rig.Rig` read from ``obj``, with its :class:`ControlSet`.
    Returns:
        The new action, now active: rotations on every control, location on the located ones,
        the switches as constant keys; every other bone and action untouched.
    """
    from .bake import continuous_quaternions, write_action

    controls = rig.controls
    targets = control_targets(obj, motion, rig)
    quats, locs = solve_controls(obj, scene, targets, controls)
    followers = [c for c, _ in controls.follow]
    rest = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (quats.shape[0], len(controls.at_rest), 1))
    all_quats = continuous_quaternions(np.concatenate([quats, rest], axis=1))
    size = float(np.ptp(targets[0, :, :3, 3], axis=0).max()) or 1.0
    moved = np.abs(locs).max(axis=(0, 2)) > 1e-6 * size
    located = {c: locs[:, k] for k, c in enumerate(followers) if c in controls.located or moved[k]}
    return write_action(obj, scene, action_name, controls.keyed, None, controls.keyed, all_quats, None,
                        frame_start, locations=located, properties=list(controls.switches), keep_euler=True)
