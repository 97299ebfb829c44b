"""Skeletons, forward kinematics and the canonical T-pose rig.

A :class:`Skeleton` is joint names, parent indices (``parents[j] < j``, the
root has ``-1``) and rest offsets: the position of each joint in its
parent's frame when every local rotation is the identity.

Forward kinematics (:func:`forward_kinematics`) works batch-major on numpy
arrays or torch tensors alike::

    G_j = G_parent(j) @ L_j                    (global rotation)
    p_j = p_parent(j) + G_parent(j) @ o_j      (global position)

**The canonical rig.**  BVH files from Maya-style pipelines (the Bandai
corpus among them) fold joint orients into their rotations: every offset
points along the parent's local X and the all-zero pose is meaningless.
:func:`tpose_alignment` finds, for every joint, the rotation ``B_j`` that
turns the zero pose into a T-pose facing +Z with Y up (left arm along +X).
Re-expressing motion in that rig (:func:`to_tpose_rig`) gives

    o'_c = B_parent(c) @ o_c        L'_j = B_parent(j) @ L_j @ B_j^T

so the new rest pose is a symmetric T-pose whose joint frames are all
aligned with the world.  That is what makes mirroring a plain reflection
(:func:`mirror_rotations`) and what the Blender armature is built from.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np
import torch

from core.errors import SkeletonError
from core.rotations import nearest_rotations, rotation_between

UP = np.array([0.0, 1.0, 0.0])
LEFT = np.array([1.0, 0.0, 0.0])  # facing +Z with Y up, the body's left is +X
FORWARD = np.array([0.0, 0.0, 1.0])
MIRROR = np.diag([-1.0, 1.0, 1.0])  # reflection of the YZ plane (left <-> right)


@dataclass(frozen=True, eq=False)
class Skeleton:
    """Joint hierarchy with rest offsets.

    Attributes:
        names: ``J`` unique joint names.
        parents: ``J`` parent indices, ``-1`` for the root (index 0), ``parents[j] < j``.
        offsets: ``(J, 3)`` rest offset of each joint in its parent's frame
            (the root's is its rest position).
        end_sites: ``(J, 3)`` offset of the End Site of each leaf joint in its
            own frame (zeros where a joint has none or has children).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    end_sites: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        names, parents = tuple(self.names), tuple(int(p) for p in self.parents)
        offsets = np.asarray(self.offsets, dtype=np.float64)
        J = len(names)
        if J == 0:
            raise SkeletonError("a skeleton needs at least one joint")
        if len(parents) != J or offsets.shape != (J, 3):
            raise SkeletonError(
                f"skeleton has {J} names, {len(parents)} parents and offsets of shape "
                f"{offsets.shape}; they must agree ({J}, {J}, ({J}, 3))"
            )
        if len(set(names)) != J:
            dupes = sorted({n for n in names if names.count(n) > 1})
            raise SkeletonError(f"joint names must be unique; repeated: {dupes}")
        if parents[0] != -1 or any(not (0 <= p < j) for j, p in enumerate(parents) if j > 0):
            raise SkeletonError("parents must have -1 at the root (index 0) and parents[j] < j")
        end_sites = (
            np.zeros((J, 3)) if self.end_sites is None else np.asarray(self.end_sites, np.float64)
        )
        if end_sites.shape != (J, 3):
            raise SkeletonError(f"end_sites must have shape ({J}, 3), got {end_sites.shape}")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "end_sites", end_sites)

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise SkeletonError(f"skeleton has no joint named {name!r}") from None

    def children(self, j: int) -> list[int]:
        return [c for c, p in enumerate(self.parents) if p == j]

    def is_leaf(self, j: int) -> bool:
        return not self.children(j)

    def rest_positions(self) -> np.ndarray:
        """``(J, 3)`` joint positions of the rest pose (identity rotations)."""
        rot = np.broadcast_to(np.eye(3), (self.num_joints, 3, 3))
        return forward_kinematics(self, rot, self.offsets[0])[0]

    def scaled(self, factor: float) -> "Skeleton":
        return Skeleton(self.names, self.parents, self.offsets * factor, self.end_sites * factor)

    def same_topology(self, other: "Skeleton") -> bool:
        return self.names == other.names and self.parents == other.parents

    def mirror_map(self) -> np.ndarray:
        """``(J,)`` index of each joint's left/right partner (itself for centre joints)."""
        index = {n: i for i, n in enumerate(self.names)}
        out = np.arange(self.num_joints)
        for i, name in enumerate(self.names):
            partner = swap_side(name)
            if partner != name:
                if partner not in index:
                    raise SkeletonError(
                        f"joint {name!r} has no mirror partner {partner!r}; cannot mirror"
                    )
                out[i] = index[partner]
        return out

    def to_dict(self) -> dict:
        return {
            "names": list(self.names),
            "parents": list(self.parents),
            "offsets": self.offsets.tolist(),
            "end_sites": self.end_sites.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Skeleton":
        try:
            return cls(tuple(d["names"]), tuple(d["parents"]), np.array(d["offsets"]),
                       np.array(d.get("end_sites")) if d.get("end_sites") is not None else None)
        except KeyError as err:
            raise SkeletonError(f"skeleton description lacks the field {err}") from None

    def __repr__(self) -> str:
        return f"Skeleton({self.num_joints} joints, root={self.names[0]!r})"

    def equals(self, other: "Skeleton", atol: float = 1e-9) -> bool:
        return (self.same_topology(other) and np.allclose(self.offsets, other.offsets, atol=atol)
                and np.allclose(self.end_sites, other.end_sites, atol=atol))


def forward_kinematics(skeleton: Skeleton, rotations, root_positions):
    """Batched forward kinematics, numpy or torch.

    Args:
        skeleton: the joint hierarchy (offsets in the same units as the result).
        rotations: ``(..., J, 3, 3)`` local joint rotations.
        root_positions: ``(..., 3)`` world position of the root joint.
    Returns:
        ``(positions (..., J, 3), global_rotations (..., J, 3, 3))``, same
        array type and dtype as ``rotations``.
    """
    is_torch = isinstance(rotations, torch.Tensor)
    xp = torch if is_torch else np
    if is_torch:
        offsets = torch.as_tensor(skeleton.offsets, dtype=rotations.dtype, device=rotations.device)
        root_positions = torch.as_tensor(root_positions, dtype=rotations.dtype, device=rotations.device)
    else:
        rotations = np.asarray(rotations)
        offsets = skeleton.offsets.astype(rotations.dtype, copy=False)
        root_positions = np.asarray(root_positions, dtype=rotations.dtype)
    J = skeleton.num_joints
    if rotations.shape[-3:] != (J, 3, 3):
        raise SkeletonError(
            f"rotations have shape {tuple(rotations.shape)}, expected (..., {J}, 3, 3) "
            f"for a {J}-joint skeleton"
        )
    glob_rot: list = [rotations[..., 0, :, :]]
    glob_pos: list = [xp.broadcast_to(root_positions, rotations.shape[:-3] + (3,))]
    for j in range(1, J):
        p = skeleton.parents[j]
        glob_pos.append(glob_pos[p] + (glob_rot[p] @ offsets[j][:, None])[..., 0])
        glob_rot.append(glob_rot[p] @ rotations[..., j, :, :])
    return xp.stack(glob_pos, -2), xp.stack(glob_rot, -3)


# --- left / right ---------------------------------------------------------

_SIDE_PATTERNS = [
    (re.compile(r"(?<![A-Za-z])Left|Left(?=[A-Z_]|$)"), "Left", "Right"),
    (re.compile(r"(?<![A-Za-z])left|left(?=[A-Z_]|$)"), "left", "right"),
    (re.compile(r"_L(?=$|_|\d)"), "_L", "_R"),
    (re.compile(r"\.L(?=$)"), ".L", ".R"),
    (re.compile(r"^L_"), "L_", "R_"),
    (re.compile(r"^L(?=[A-Z][a-z])"), "L", "R"),  # LHipJoint
]


def joint_side(name: str) -> int:
    """+1 for a left joint, -1 for a right one, 0 for the centre line."""
    for pattern, left, right in _SIDE_PATTERNS:
        if pattern.search(name):
            return 1
        right_pattern = re.compile(pattern.pattern.replace(left, right))
        if right_pattern.search(name):
            return -1
    return 0


def swap_side(name: str) -> str:
    """The name of the mirror partner: ``Hand_L`` <-> ``Hand_R``, ``LeftArm`` <-> ``RightArm``."""
    for pattern, left, right in _SIDE_PATTERNS:
        if pattern.search(name):
            return pattern.sub(right, name, count=1)
        right_pattern = re.compile(pattern.pattern.replace(left, right))
        if right_pattern.search(name):
            return right_pattern.sub(left, name, count=1)
    return name


# --- the canonical T-pose rig ---------------------------------------------

_LATERAL_WORDS = ("shoulder", "arm", "clavicle", "collar", "elbow", "wrist", "hand",
                  "humerus", "radius", "finger", "thumb")
_DOWN_WORDS = ("upleg", "leg", "thigh", "knee", "shin", "calf", "femur", "tibia")
_FOOT_WORDS = ("foot", "ankle")
_TOE_WORDS = ("toe",)
_UP_WORDS = ("spine", "chest", "neck", "head", "back", "torso", "hips", "pelvis")

FOOT_DIRECTION = np.array([0.0, -0.4, 1.0]) / np.linalg.norm([0.0, -0.4, 1.0])


def tpose_direction(name: str) -> np.ndarray | None:
    """World direction of the bone leaving joint ``name`` in the T-pose, or None if unknown."""
    low = name.lower()
    side = joint_side(name)
    if any(w in low for w in _TOE_WORDS):
        return FORWARD.copy()
    if any(w in low for w in _FOOT_WORDS):
        return FOOT_DIRECTION.copy()
    if side != 0 and any(w in low for w in _LATERAL_WORDS):
        return side * LEFT
    if any(w in low for w in _DOWN_WORDS):
        return -UP
    if side == 0 and any(w in low for w in _UP_WORDS):
        return UP.copy()
    return None


def _frame_from(up: np.ndarray, left: np.ndarray) -> np.ndarray:
    """Rotation taking local axes (left, up, left x up) onto world (+X, +Y, +Z)."""
    u = up / np.linalg.norm(up)
    l = left - np.dot(left, u) * u
    if np.linalg.norm(l) < 1e-9:
        raise SkeletonError("cannot build a T-pose frame: left/right children lie on the spine")
    l /= np.linalg.norm(l)
    f = np.cross(l, u)
    return np.stack([l, u, f], axis=0)  # rows: (B @ l = X, B @ u = Y, B @ f = Z)


def _bone_vector(skeleton: Skeleton, c: int) -> np.ndarray:
    """Offset of joint ``c``, or of its first descendant with a length when ``c``
    sits on its parent (CMU's zero-length ``LHipJoint``, ``LowerBack``)."""
    vec = skeleton.offsets[c]
    while np.linalg.norm(vec) < 1e-9:
        kids = skeleton.children(c)
        if not kids:
            break
        c = kids[0]
        vec = skeleton.offsets[c]
    return vec


def tpose_alignment(skeleton: Skeleton) -> np.ndarray:
    """Rest alignment ``B`` ``(J, 3, 3)``: the global rotations of the T-pose.

    * A joint with a left and a right child (hips, chest): its centre child
      points up (+Y) and the left-minus-right child offset points to +X.
    * A joint with one child whose name says where it goes (arm, leg, foot,
      spine...): the smallest turn from its zero-pose direction to that
      direction, so bone twist is inherited from the parent.
    * Leaves and unknown joints keep their zero-pose orientation relative
      to their parent.
    """
    J = skeleton.num_joints
    B = np.zeros((J, 3, 3))
    for j in range(J):
        parent_B = np.eye(3) if j == 0 else B[skeleton.parents[j]]
        kids = skeleton.children(j)
        sides = {joint_side(skeleton.names[c]): c for c in kids}
        centre = [c for c in kids if joint_side(skeleton.names[c]) == 0]
        if len(kids) >= 2 and 1 in sides and -1 in sides and centre:
            up = _bone_vector(skeleton, centre[0])
            left = _bone_vector(skeleton, sides[1]) - _bone_vector(skeleton, sides[-1])
            if np.linalg.norm(up) > 1e-9:
                try:
                    B[j] = _frame_from(up, left)
                    continue
                except SkeletonError:
                    pass
        target = tpose_direction(skeleton.names[j])
        bone = _bone_vector(skeleton, kids[0]) if len(kids) == 1 else np.zeros(3)
        if target is not None and np.linalg.norm(bone) > 1e-9:
            B[j] = rotation_between(parent_B @ bone, target) @ parent_B
        else:
            B[j] = parent_B
    return B


def to_tpose_rig(skeleton: Skeleton, rotations: np.ndarray | None = None,
                 symmetrize: bool = True):
    """Re-express a skeleton (and optionally its motion) in the canonical T-pose rig.

    Args:
        skeleton: source hierarchy, any joint-orient convention.
        rotations: optional ``(..., J, 3, 3)`` local rotations in the source rig.
        symmetrize: average each left offset with its mirrored right partner
            (and zero the X of centre joints) so that mirroring is exact.
    Returns:
        ``(rig, rotations')``: the T-pose skeleton, whose rest frames are all
        world-aligned, and the same motion's local rotations in it (``None``
        if no rotations were given).  FK of both gives the same positions
        (up to the symmetrisation, which moves joints by well under a mm on
        real rigs).
    """
    B = tpose_alignment(skeleton)
    J = skeleton.num_joints
    new_offsets = np.zeros((J, 3))
    new_offsets[0] = skeleton.offsets[0]
    new_ends = np.zeros((J, 3))
    for j in range(J):
        if j > 0:
            new_offsets[j] = B[skeleton.parents[j]] @ skeleton.offsets[j]
        new_ends[j] = B[j] @ skeleton.end_sites[j]
    rig = Skeleton(skeleton.names, skeleton.parents, new_offsets, new_ends)
    if symmetrize:
        rig = symmetrized(rig)
    out = None
    if rotations is not None:
        rotations = np.asarray(rotations, dtype=np.float64)
        parent_B = np.stack([np.eye(3) if j == 0 else B[skeleton.parents[j]] for j in range(J)])
        # L'_j = B_parent(j) @ L_j @ B_j^T, as (..., J, 3, 3)
        out = parent_B @ rotations @ np.swapaxes(B, -1, -2)
    return rig, out


def symmetrized(skeleton: Skeleton) -> Skeleton:
    """Make a world-aligned rig exactly left/right symmetric about the YZ plane."""
    mirror = skeleton.mirror_map()
    offsets = skeleton.offsets.copy()
    ends = skeleton.end_sites.copy()
    for j in range(1, skeleton.num_joints):
        k = mirror[j]
        if k == j:
            offsets[j, 0] = 0.0
            ends[j, 0] = 0.0
        elif k > j:
            o = 0.5 * (offsets[j] + MIRROR @ offsets[k])
            e = 0.5 * (ends[j] + MIRROR @ ends[k])
            offsets[j], offsets[k] = o, MIRROR @ o
            ends[j], ends[k] = e, MIRROR @ e
    return Skeleton(skeleton.names, skeleton.parents, offsets, ends)


def mirror_rotations(skeleton: Skeleton, rotations):
    """Mirror local rotations ``(..., J, 3, 3)`` of a symmetric, world-aligned rig.

    ``L^m_j = M @ L_partner(j) @ M`` with ``M = diag(-1, 1, 1)``.
    """
    perm = skeleton.mirror_map()
    xp = torch if isinstance(rotations, torch.Tensor) else np
    M = MIRROR if xp is np else torch.as_tensor(MIRROR, dtype=rotations.dtype)
    return M @ rotations[..., perm, :, :] @ M


# --- bone twist -------------------------------------------------------------

def twist_axes(skeleton: Skeleton) -> dict[int, np.ndarray]:
    """Unit bone axis ``(3,)`` of every joint with exactly one child of non-zero length.

    These are the joints whose rest frame can be turned about the bone
    without moving any joint: the child's offset lies on the axis.
    """
    axes = {}
    for j in range(skeleton.num_joints):
        kids = skeleton.children(j)
        if len(kids) == 1 and np.linalg.norm(skeleton.offsets[kids[0]]) > 1e-9:
            axes[j] = skeleton.offsets[kids[0]] / np.linalg.norm(skeleton.offsets[kids[0]])
    return axes


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def twist_angle(rotations: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Twist (radians, in (-π, π]) of ``rotations (..., 3, 3)`` about ``axis``: ``R = swing @ twist``."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(rotations).reshape(-1, 3, 3)).as_quat()  # (N, 4) scipy's x, y, z, w
    ang = 2 * np.arctan2(q[:, :3] @ axis, q[:, 3])
    return ((ang + np.pi) % (2 * np.pi) - np.pi).reshape(np.shape(rotations)[:-2])


def apply_twist(skeleton: Skeleton, rotations: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Local rotations ``(..., J, 3, 3)`` after turning each joint's rest frame by ``theta[j]`` about its bone.

    With ``T_j`` the turn of joint ``j`` (identity where ``theta`` is 0),
    ``L'_j = T_parent(j) @ L_j @ T_j^T``: world positions are unchanged, because
    each ``T_j`` fixes the only child offset of ``j``.
    """
    axes = twist_axes(skeleton)
    J = skeleton.num_joints
    T = np.stack([_axis_rotation(axes[j], float(theta[j])) if j in axes and theta[j] != 0 else np.eye(3)
                  for j in range(J)])  # (J, 3, 3)
    parent_T = np.stack([np.eye(3) if skeleton.parents[j] < 0 else T[skeleton.parents[j]] for j in range(J)])
    return parent_T @ np.asarray(rotations) @ np.swapaxes(T, -1, -2)


def twist_corrections(skeleton: Skeleton, rotations: list[np.ndarray]) -> np.ndarray:
    """Per-joint turns ``(J,)`` (radians) that leave no constant twist in the rig's local rotations.

    Root to leaves, each joint's turn is the median twist of its local
    rotation (after its parent's turn) over all frames of ``rotations``
    (a list of ``(T_i, J, 3, 3)``).  A rest frame that the T-pose alignment
    left turned about its bone (the zero pose of a Maya rig says nothing
    about twist) shows as a constant twist undone by the child; this
    removes it, so mirroring no longer turns one pose into two conventions.
    """
    axes = twist_axes(skeleton)
    R = np.concatenate([np.asarray(r) for r in rotations], axis=0)  # (N, J, 3, 3)
    theta = np.zeros(skeleton.num_joints)
    for j in range(skeleton.num_joints):  # parents come before children
        if j not in axes:
            continue
        p = skeleton.parents[j]
        Tp = _axis_rotation(axes[p], theta[p]) if p in axes and theta[p] != 0 else np.eye(3)
        theta[j] = float(np.median(twist_angle(Tp @ R[:, j], axes[j])))
    return theta


def leaf_joints(skeleton: Skeleton) -> tuple[int, ...]:
    """Joints with no child: no bone below fixes their frame, so no position shows their rotation."""
    return tuple(j for j in range(skeleton.num_joints) if not skeleton.children(j))


def leaf_rest_frames(skeleton: Skeleton, rotations: list[np.ndarray]) -> np.ndarray:
    """Each leaf joint's usual local rotation ``(J, 3, 3)`` in a rig's own clips; identity elsewhere.

    A leaf (hand, toe, head end) has no child bone, so the rig's convention for its frame is
    whatever its authors chose: the Bandai rig's toes sit 172 degrees from rest in every frame.
    A clip retargeted onto the rig has its leaves near rest instead.  The chordal mean of the
    leaf's local rotation over ``rotations`` (a list of ``(T_i, J, 3, 3)``) is that convention;
    :func:`apply_leaf_rest` puts retargeted clips in it, so that the two sources do not read as
    two poses of the same joint.
    """
    R = np.concatenate([np.asarray(r) for r in rotations], axis=0)  # (N, J, 3, 3)
    frames = np.tile(np.eye(3), (skeleton.num_joints, 1, 1))
    for j in leaf_joints(skeleton):
        frames[j] = nearest_rotations(R[:, j].mean(axis=0)[None])[0]
    return frames


def apply_leaf_rest(skeleton: Skeleton, rotations: np.ndarray, frames: np.ndarray,
                    inverse: bool = False) -> np.ndarray:
    """Local rotations ``(..., J, 3, 3)`` with each leaf's rest frame turned to ``frames (J, 3, 3)``.

    ``L'_k = L_k @ F_k`` for every leaf ``k`` (``L_k @ F_k^T`` with ``inverse``); positions are
    unchanged, since no joint hangs below a leaf.
    """
    out = np.array(rotations, dtype=np.float64, copy=True)
    frames = np.asarray(frames, dtype=np.float64)
    for k in leaf_joints(skeleton):
        F = frames[k].T if inverse else frames[k]
        out[..., k, :, :] = out[..., k, :, :] @ F
    return out


def leaf_rest_of(dataset_meta: dict | None, canonical: Skeleton) -> np.ndarray | None:
    """The leaf frames ``(J, 3, 3)`` a model's data holds its leaves in, from its checkpoint's
    ``"dataset"`` record (``rig_leaf_rest``: leaf name -> 3x3), or None where it records none."""
    frames = (dataset_meta or {}).get("rig_leaf_rest")
    if not frames:
        return None
    out = np.tile(np.eye(3), (canonical.num_joints, 1, 1))
    for name, m in frames.items():
        m = np.asarray(m, dtype=np.float64)
        if name not in canonical.names or m.shape != (3, 3) or not np.all(np.isfinite(m)):
            raise SkeletonError(f"the model's leaf frame for {name!r} does not fit its rig "
                                f"({canonical.num_joints} joints); its config.json is damaged")
        out[canonical.names.index(name)] = m
    return out
