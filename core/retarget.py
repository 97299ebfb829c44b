"""Retargeting between the canonical rig and any humanoid skeleton, by world-space motion.

Two steps, numpy and scipy only (no ``bpy``, no torch models):

**1. A bone map** (:func:`map_skeleton` -> :class:`BoneMap`): for each of the canonical rig's 21
slots (:data:`CANONICAL_SLOTS`) the name of the bone of the other skeleton that fills it, or None.
Found by name for the common rig families (Rigify meta-rig and generated ``DEF-`` bones, Mixamo with
any ``prefix:``, the Unreal mannequin, VRM and VRoid, CMU / ACCAD / MotionBuilder BVH, 3ds Max Biped,
our Bandai names; CMU ASF, DeepMimic and SMPL / HumanML3D by their :data:`PRESETS`), else by structure: two legs (chains going down from the hips, the knee where
thigh and shin are about as long), two arms (chains going sideways from the upper spine), the spine
and the head (the chain going up).  The middle of the body is always read from the hierarchy:

* ``Chest`` is the bone the two arms hang from (their lowest common ancestor);
* ``Spine`` is the hips' child on the way to it, ``Neck`` the chest's child on the way to the head.

So a skeleton with one spine bone maps it to ``Chest`` (``Spine`` stays empty, and the canonical
``Spine`` and ``Chest`` rotations are composed onto it); with more spine bones than ours the extra
ones are filled in between (below).  Bones outside the map (fingers, twist, face) are left alone.
A map is a plain, editable dict (:meth:`BoneMap.to_dict`, :meth:`BoneMap.save`).

**2. Transfer that keeps world-space motion** (:func:`retarget`, and back: :func:`to_canonical`).
Local rotation numbers are not copied.  With ``W_j`` the rest world frame of target bone ``j``
(its local axes, any roll), ``G^c`` the canonical world rotations of a frame and ``R_j`` the turn
that takes the target's rest bone onto the canonical rest bone (below), every mapped bone gets::

    G_j = G^c_slot(j) @ R_j @ W_j          (world rotation of target bone j)

so the bone's world direction is the canonical bone's (``G_j W_j^T d^t_j = G^c R_j d^t_j =
G^c d^c``) and its twist about the bone is the canonical one's, whatever the rest pose (T-pose,
A-pose) and the local axes.  ``R_j`` is found root first like :func:`core.skeleton.tpose_alignment`:
the hips and the chest by their whole frame (up the spine, left between the legs / arms), every
other mapped bone by the smallest turn of its parent's ``R`` onto the canonical direction (so a
bone's roll is inherited, not invented); bones with no direction of their own (hands, head, toes)
take their parent's ``R``.  The feet are the one exception: both rigs' rest feet stand flat, so a
foot is turned only about +Y (its heading onto the canonical foot's); its pitch at rest is anatomy
(where the rig puts the ball joint), and a flat canonical foot stays a flat foot.

Spine joints the map leaves out between two mapped ones share the rotation between them: with
``s`` the joint's place on the canonical chain Hips(0) Spine(1) Chest(2) Neck(3) Head(4) (by rest
length between the mapped joints around it), ``D = G^c_a @ (G^c_a^T G^c_b)^frac`` with
``a = floor(s)``, ``b = a + 1`` (slerp: the twist is shared out), then the smallest turn that lays
the bone along the posed canonical spine (so the mapped spine joints still land where the
canonical bones point).  Unmapped bones keep their rest local rotation.

**Proportions and the root.**  Root motion is scaled by the ratio of leg lengths (thigh plus
shin, target over canonical) so strides land.  The transfer goes through a *proportioned rig*: the
canonical hierarchy with the target's bone lengths (each target bone turned by its ``R``), whose
joints coincide with the target's mapped joints in every frame.  Its hips are placed so that the
midpoint of its two hip joints follows the canonical one's, scaled; the target's hips are then put
where the proportioned rig's are.  Only the root joint of a :class:`Motion` translates, so where
the target's hips hang below a root bone (Unreal's ``root``, a BVH's static root) that root bone
carries the travel (``root_motion="translation"``: it keeps its rest orientation; ``"heading"``:
it also turns with the body's heading) and the hips land exactly where they belong.

**Planted feet.**  With ``cleanup`` set, :func:`core.cleanup.clean_up` plants the feet on the
proportioned rig (canonical names, so the clean-up finds its legs), scaled to the canonical leg
length (the clean-up's heights and speeds are metres on a human): feet planted there are planted
on the target, whose leg joints are the same points.  Contacts come from the canonical motion.
Where the target's rest pose stands on y = 0 (a Blender armature's does), its feet are planted at
their own rest heights.

**Rest pose and bone axes.**  A target is a :class:`Skeleton` (offsets in the parent's frame) and,
where its bones have axes of their own, ``rest_rotations``: its rest pose as local rotations.  For
a Blender armature with rest matrices ``A_j`` (``Bone.matrix_local``) and heads ``h_j`` that is
``offsets_j = A_p^T (h_j - h_p)`` and ``rest_rotations_j = A_p^T A_j``; the pose bone's rotation is
then ``rest_rotations_j^T @ rotations_j`` (in our axes; the add-on changes axes as it bakes).
Without ``rest_rotations`` the offsets are the rest pose and every bone's frame is the world's.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from core.bvh import BVH
from core.cleanup import CleanupConfig, clean_up, detect_contacts
from core.errors import RetargetError, SkeletonError
from core.motion import Motion, snap_fps
from core.rotations import rotation_between, rotation_y
from core.skeleton import FORWARD, Skeleton, apply_leaf_rest, forward_kinematics

#: The canonical rig's joints, the slots of a bone map.
CANONICAL_SLOTS = (
    "Hips", "Spine", "Chest", "Neck", "Head",
    "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
    "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R",
    "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L",
    "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R",
)
CENTRE = ("Hips", "Spine", "Chest", "Neck", "Head")
LIMBS = {
    "Arm_L": ("Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L"),
    "Arm_R": ("Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R"),
    "Leg_L": ("UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L"),
    "Leg_R": ("UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"),
}
#: Slots every humanoid must fill: the hips, and three bones of each limb.
REQUIRED_SLOTS = ("Hips",) + tuple(s for chain in LIMBS.values() for s in chain
                                   if not s.startswith(("Shoulder", "Toes")))
ROOT_MOTIONS = ("translation", "heading")

_FORMAT = "diffusionphase.bone_map"
_VERSION = 1


# --- the bone map ----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class BoneMap:
    """Which bone of another skeleton fills each canonical slot.

    Attributes:
        bones: slot -> bone name or None, for every name in :data:`CANONICAL_SLOTS`.
        family: how it was found: a rig family (``rigify``, ``mixamo``, ``unreal``, ``vrm``,
            ``biped``, ``mocap``, ``canonical``, ``names``, a :data:`PRESETS` key: ``cmu-asf``,
            ``deepmimic``, ``smpl``), ``structure``, or ``custom``.
    """

    bones: dict = field(default_factory=dict)
    family: str = "custom"

    def __post_init__(self) -> None:
        bones = dict(self.bones)
        unknown = sorted(set(bones) - set(CANONICAL_SLOTS))
        if unknown:
            raise RetargetError(f"a bone map has no slot {', '.join(unknown)}; "
                                f"the slots are {', '.join(CANONICAL_SLOTS)}")
        out = {}
        for slot in CANONICAL_SLOTS:
            name = bones.get(slot)
            if name is not None and (not isinstance(name, str) or not name):
                raise RetargetError(f"bone map slot {slot} must name a bone or be empty, got {name!r}")
            out[slot] = name
        used = [n for n in out.values() if n is not None]
        twice = sorted({n for n in used if used.count(n) > 1})
        if twice:
            raise RetargetError(f"a bone map gives the bone {twice[0]!r} to two slots")
        object.__setattr__(self, "bones", out)

    def __getitem__(self, slot: str) -> str | None:
        if slot not in self.bones:
            raise RetargetError(f"a bone map has no slot {slot!r}")
        return self.bones[slot]

    @property
    def filled(self) -> dict[str, str]:
        """Slot -> bone for the slots that have one."""
        return {s: n for s, n in self.bones.items() if n is not None}

    @property
    def unfilled(self) -> tuple[str, ...]:
        """The slots no bone fills (their rotation is shared out along the chain)."""
        return tuple(s for s, n in self.bones.items() if n is None)

    def describe(self) -> str:
        """One line for the user: ``21 of 21 slots (mixamo)``, ``19 of 21 slots (mocap); no bone for Neck, Toes_R``."""
        text = f"{len(CANONICAL_SLOTS) - len(self.unfilled)} of {len(CANONICAL_SLOTS)} slots ({self.family})"
        return text + (f"; no bone for {', '.join(self.unfilled)}" if self.unfilled else "")

    def with_bone(self, slot: str, name: str | None) -> "BoneMap":
        """A copy with ``slot`` given to ``name`` (None empties it): an edit from the UI."""
        self[slot]
        return BoneMap({**self.bones, slot: name}, "custom")

    def to_dict(self) -> dict:
        return {"format": _FORMAT, "version": _VERSION, "family": self.family,
                "bones": dict(self.bones), "unfilled": list(self.unfilled)}

    @classmethod
    def from_dict(cls, d: dict) -> "BoneMap":
        if not isinstance(d, dict) or not isinstance(d.get("bones"), dict):
            raise RetargetError("not a bone map: expected a dict with a 'bones' dict of slot -> bone name")
        if d.get("format", _FORMAT) != _FORMAT:
            raise RetargetError(f"not a bone map: its format is {d.get('format')!r}")
        if int(d.get("version", _VERSION)) > _VERSION:
            raise RetargetError(f"bone map version {d.get('version')} is newer than this version reads ({_VERSION})")
        return cls(d["bones"], str(d.get("family", "custom")))

    def save(self, path: str | os.PathLike) -> None:
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(self.to_dict(), fh, indent=2)
            fh.write("\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> "BoneMap":
        try:
            with open(path, encoding="utf-8") as fh:
                d = json.load(fh)
        except OSError as err:
            raise RetargetError(f"{path}: cannot read the bone map: {err.strerror}") from None
        except json.JSONDecodeError as err:
            raise RetargetError(f"{path}: the bone map is not JSON ({err.msg}, line {err.lineno})") from None
        try:
            return cls.from_dict(d)
        except RetargetError as err:
            raise RetargetError(f"{path}: {err}") from None

    def __repr__(self) -> str:
        return f"BoneMap({self.family}, {21 - len(self.unfilled)}/21 slots)"


# --- the hierarchy -----------------------------------------------------------------------------

class _Tree:
    """Parents, children, depths and paths of a joint hierarchy (any order, any number of roots)."""

    def __init__(self, parents) -> None:
        J = len(parents)
        par = []
        for j, p in enumerate(parents):
            p = -1 if p is None or int(p) < 0 else int(p)
            if p >= J or p == j:
                raise RetargetError(f"bone {j} has the parent {p}, which is not another bone of the skeleton")
            par.append(p)
        self.parents = par
        self.children: list[list[int]] = [[] for _ in range(J)]
        for j, p in enumerate(par):
            if p >= 0:
                self.children[p].append(j)
        depth = [-1] * J
        for j in range(J):
            chain, seen, k = [], set(), j
            while k >= 0 and depth[k] < 0:
                if k in seen:
                    raise RetargetError("the bones' parents form a loop; a skeleton is a tree")
                seen.add(k)
                chain.append(k)
                k = par[k]
            d = -1 if k < 0 else depth[k]
            for k in reversed(chain):
                d += 1
                depth[k] = d
        self.depth = depth

    def up(self, j: int) -> list[int]:
        """``j`` and its ancestors, ``j`` first."""
        out = []
        while j >= 0:
            out.append(j)
            j = self.parents[j]
        return out

    def is_below(self, b: int, a: int) -> bool:
        """``b`` is a strict descendant of ``a``."""
        return b != a and a in self.up(b)

    def lca(self, a: int, b: int) -> int | None:
        ups = set(self.up(a))
        for k in self.up(b):
            if k in ups:
                return k
        return None

    def path(self, a: int, b: int) -> list[int] | None:
        """``a`` .. ``b`` inclusive when ``b`` is ``a`` or below it, else None."""
        chain = []
        for k in self.up(b):
            chain.append(k)
            if k == a:
                return chain[::-1]
        return None

    def subtree(self, j: int) -> list[int]:
        out, stack = [], [j]
        while stack:
            k = stack.pop()
            out.append(k)
            stack.extend(self.children[k])
        return out

    def leaves(self, j: int) -> list[int]:
        return [k for k in self.subtree(j) if not self.children[k]]


def _rest_positions(tree: _Tree, rest, rest_is: str) -> np.ndarray:
    rest = np.asarray(rest, np.float64)
    if rest.shape != (len(tree.parents), 3) or not np.isfinite(rest).all():
        raise RetargetError(f"rest {rest_is} must be finite, of shape ({len(tree.parents)}, 3); got {rest.shape}")
    if rest_is == "positions":
        return rest
    if rest_is != "offsets":
        raise RetargetError(f"rest_is must be 'positions' or 'offsets', not {rest_is!r}")
    out = np.zeros_like(rest)
    for j in sorted(range(len(rest)), key=lambda k: tree.depth[k]):
        p = tree.parents[j]
        out[j] = rest[j] + (out[p] if p >= 0 else 0.0)
    return out


# --- by name -----------------------------------------------------------------------------------

_NAMESPACE = re.compile(r"^.*[:|]")  # mixamorig:Hips, Armature|Hips
_FAMILY_PREFIX = re.compile(r"^(?:J_(?:Bip|Adj|Sec)_|Bip0*\d+[ _]|Bip0*\d+$)", re.I)  # VRoid, 3ds Max Biped
_HELPER = re.compile(r"^(?:ORG|MCH|WGT|VIS|CTRL|TGT|IK|FK|TWK)[-_.]", re.I)  # rig helpers, not skeleton
_NUMBER = re.compile(r"^(?P<base>.*?\D)[._ ]?(?P<num>\d+)$")
_SIDES = (
    re.compile(r"^(?P<side>left|right)[._\- ]?(?P<base>.+)$", re.I),  # LeftUpLeg, leftUpperLeg
    re.compile(r"^(?P<base>.+?)[._\- ]?(?P<side>left|right)$", re.I),  # Arm_Left
    re.compile(r"^(?P<base>.+?)[._\- ](?P<side>[lr])$", re.I),  # thigh.L, thigh_l, Hand_L
    re.compile(r"^(?P<side>[lrc])[._\- ](?P<base>.+)$", re.I),  # L_UpperLeg (VRoid), L Thigh (Biped)
    re.compile(r"^(?P<side>[LRlr])(?P<base>[A-Z].*)$"),  # LHipJoint (CMU), lShldr (DAZ)
)

_LIMB_WORDS = {
    "Shoulder": ("shoulder", "clavicle", "clav", "collar", "collarbone"),
    "UpperArm": ("upperarm", "arm", "uparm", "shldr", "humerus"),
    "LowerArm": ("lowerarm", "forearm", "lowarm", "elbow", "radius"),
    "Hand": ("hand", "wrist"),
    "UpperLeg": ("upperleg", "upleg", "thigh", "hip", "femur"),
    "LowerLeg": ("lowerleg", "leg", "lowleg", "shin", "calf", "knee", "tibia"),
    "Foot": ("foot", "ankle"),
    "Toes": ("toes", "toe", "toebase", "ball"),
}
_LIMB_KEYS = {w: part for part, words in _LIMB_WORDS.items() for w in words}
_HIPS_WORDS = ("hips", "hip", "pelvis")


def parse_bone_name(name: str) -> tuple[int, str, int | None] | None:
    """``(side, key, number)`` of a bone name, or None for a rig helper (``MCH-``, ``ik_``...).

    ``side`` is +1 left, -1 right, 0 centre; ``key`` the rest, lower case, letters and digits only;
    ``number`` a trailing index (``spine.003`` -> 3, ``thigh.L.001`` -> 1, ``Spine1`` -> 1)::

        mixamorig:LeftUpLeg -> (1, "upleg", None)     DEF-upper_arm.L.001 -> (1, "upperarm", 1)
        J_Bip_R_LowerArm   -> (-1, "lowerarm", None)  spine_03            -> (0, "spine", 3)
    """
    n = _NAMESPACE.sub("", name.strip())
    if n.startswith(("DEF-", "ORG-")):  # Rigify's deform bones; its originals (the meta-rig's)
        n = n[4:]
    if _HELPER.match(n):
        return None
    n = _FAMILY_PREFIX.sub("", n) or n
    num = None
    m = _NUMBER.match(n)
    if m:
        n, num = m["base"].rstrip("._ -"), int(m["num"])
    side = 0
    for pattern in _SIDES:
        m = pattern.match(n)
        if m:
            s = m["side"].lower()
            side = {"l": 1, "left": 1, "r": -1, "right": -1}.get(s, 0)
            n = m["base"]
            break
    if num is None:
        m = _NUMBER.match(n)
        if m:
            n, num = m["base"].rstrip("._ -"), int(m["num"])
    key = re.sub(r"[^a-z0-9]", "", n.lower())
    return side, key, num


#: Rig families whose bone names the generic rules misread, as plain bone -> slot tables: a skeleton
#: that has every bone of a table is mapped by it.  CMU's ASF names (lowercase ``l``/``r`` with
#: anatomical words: ``lfemur``, ``rradius``; the root is ``root``), DeepMimic's humanoid
#: (``right_shoulder`` is its upper arm, ``right_wrist`` a fixed hand, no toes, head or spine) and
#: SMPL's 22 joints as HumanML3D orders them (:mod:`core.humanml3d`: ``left_shoulder`` is its upper
#: arm, ``left_collar`` the shoulder, ``left_foot`` the ball of the foot; ``spine2`` is left to the
#: spine in-between rule).
PRESETS = {
    "cmu-asf": {
        "root": "Hips", "lowerback": "Spine", "thorax": "Chest", "lowerneck": "Neck", "head": "Head",
        **{f"{s.lower()}{bone}": f"{slot}_{s}" for s in "LR" for bone, slot in (
            ("clavicle", "Shoulder"), ("humerus", "UpperArm"), ("radius", "LowerArm"), ("hand", "Hand"),
            ("femur", "UpperLeg"), ("tibia", "LowerLeg"), ("foot", "Foot"), ("toes", "Toes"))},
    },
    "deepmimic": {
        "root": "Hips", "chest": "Chest", "neck": "Neck",
        **{f"{side}_{bone}": f"{slot}_{s}" for s, side in (("L", "left"), ("R", "right")) for bone, slot in (
            ("shoulder", "UpperArm"), ("elbow", "LowerArm"), ("wrist", "Hand"),
            ("hip", "UpperLeg"), ("knee", "LowerLeg"), ("ankle", "Foot"))},
    },
    "smpl": {
        "pelvis": "Hips", "spine1": "Spine", "spine3": "Chest", "neck": "Neck", "head": "Head",
        **{f"{side}_{bone}": f"{slot}_{s}" for s, side in (("L", "left"), ("R", "right")) for bone, slot in (
            ("collar", "Shoulder"), ("shoulder", "UpperArm"), ("elbow", "LowerArm"), ("wrist", "Hand"),
            ("hip", "UpperLeg"), ("knee", "LowerLeg"), ("ankle", "Foot"), ("foot", "Toes"))},
    },
}


def _preset(names: tuple[str, ...]) -> str | None:
    """The :data:`PRESETS` family whose every bone ``names`` has, or None."""
    have = set(names)
    return next((family for family, table in PRESETS.items() if set(table) <= have), None)


def _family(names: tuple[str, ...]) -> str:
    preset = _preset(names)
    if preset is not None:
        return preset
    joined = " ".join(names)
    if "DEF-" in joined or re.search(r"\bspine\.00\d\b", joined) or re.search(r"\bthigh\.[LR]\b", joined):
        return "rigify"
    if "mixamorig" in joined.lower():
        return "mixamo"
    if re.search(r"\b(pelvis|thigh_l|clavicle_l)\b", joined) and "spine_0" in joined:
        return "unreal"
    if "J_Bip_" in joined or re.search(r"\bleftUpperLeg\b", joined):
        return "vrm"
    if re.search(r"\bBip0*\d+ ", joined):
        return "biped"
    if set(CANONICAL_SLOTS) <= set(names):
        return "canonical"
    if re.search(r"\bLeftUpLeg\b", joined):
        return "mocap"
    return "names"


def _by_names(names: tuple[str, ...], tree: _Tree) -> tuple[dict[str, int], list[str]]:
    """Slots found by name: ``(slot -> bone index, required slots not found)``."""
    preset = _preset(names)
    if preset is not None:
        return _consistent({slot: names.index(bone) for bone, slot in PRESETS[preset].items()}, tree)
    deform = any(n.startswith("DEF-") for n in names)
    found: dict[str, list[int]] = {}
    spines: dict[int | None, int] = {}
    for j, name in enumerate(names):
        if deform and not name.startswith("DEF-"):
            continue  # a generated Rigify rig: only its deform bones are the skeleton
        parsed = parse_bone_name(name)
        if parsed is None:
            continue
        side, key, num = parsed
        if side == 0:
            if key in _HIPS_WORDS and num is None:
                found.setdefault("Hips", []).append(j)
            elif key == "head" and num is None:
                found.setdefault("Head", []).append(j)
            elif key == "spine":
                spines.setdefault(num, j)
        elif key in _LIMB_KEYS and num in (None, 0):  # .001, _02: twist splits beyond the first segment
            found.setdefault(f"{_LIMB_KEYS[key]}_{'L' if side > 0 else 'R'}", []).append(j)
    if "Hips" not in found and None in spines and 1 in spines:  # Rigify: 'spine' is the hips bone
        found["Hips"] = [spines[None]]
        if "Head" not in found and 6 in spines:
            found["Head"] = [spines[6]]
    slots = {s: min(js, key=lambda k: (tree.depth[k], k)) for s, js in found.items()}
    return _consistent(slots, tree)


def _consistent(slots: dict[str, int], tree: _Tree) -> tuple[dict[str, int], list[str]]:
    """Drop slots that do not hang in order (hips > thigh > shin > foot > toes ...)."""
    hips = slots.get("Hips")
    for chain in LIMBS.values():
        above = hips
        for slot in chain:
            j = slots.get(slot)
            if j is None:
                continue
            if above is not None and not tree.is_below(j, above):
                del slots[slot]
                continue
            above = j
    if "Head" in slots and (hips is None or not tree.is_below(slots["Head"], hips)):
        del slots["Head"]
    return slots, [s for s in REQUIRED_SLOTS if s not in slots]


# --- by structure ------------------------------------------------------------------------------

_UP = np.array([0.0, 1.0, 0.0])


def _distinct(path: list[int], P: np.ndarray, eps: float) -> list[int]:
    """The path without joints that sit on the one before them (zero-length bones)."""
    out = [path[0]]
    for k in path[1:]:
        if np.linalg.norm(P[k] - P[out[-1]]) > eps:
            out.append(k)
    return out


def _angle_cos(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    return float(a @ b / (na * nb)) if na > 0 and nb > 0 else 0.0


def _three_joints(tree: "_Tree", joints: list[int], P: np.ndarray, last: int | None, length: float | None):
    """``(S, E, W)`` of a limb among ``joints``: upper and lower bone about as long, nearly in line
    (rest poses have straight limbs) and, given ``length``, together about that long."""
    best, best_cost = None, math.inf
    n = len(joints)
    ws = [joints.index(last)] if last is not None else range(2, n)
    for w in ws:
        for e in range(1, w):
            for s in range(0, e):
                a = P[joints[e]] - P[joints[s]]
                b = P[joints[w]] - P[joints[e]]
                cost = abs(math.log(np.linalg.norm(a) / np.linalg.norm(b))) + (1.0 - _angle_cos(a, b))
                if length is not None:  # an arm: about 0.6 leg lengths, the fingers branching at the wrist
                    cost += abs(math.log((np.linalg.norm(a) + np.linalg.norm(b)) / length))
                    cost -= 0.3 * (len(tree.children[joints[w]]) >= 2)
                if cost < best_cost:
                    best, best_cost = (joints[s], joints[e], joints[w]), cost
    return best


def _leg(tree: _Tree, P: np.ndarray, hips: int, leaf: int, H: float):
    """``(top, hip, knee, ankle, toe or None)`` of the leg from ``hips`` towards ``leaf``, or None."""
    path = tree.path(hips, leaf)
    top = path[1]
    sub = [k for k in tree.leaves(top) if P[k, 1] <= P[hips, 1] - 0.5 * (P[hips, 1] - P[leaf, 1])]
    far = max(sub, key=lambda k: np.linalg.norm((P[k] - P[hips])[[0, 2]]))  # toe tip, not heel
    joints = _distinct(tree.path(top, far), P, 1e-6 * H)
    drop = P[top, 1] - P[far, 1]
    ankle = None
    for a, b in zip(joints[:-1], joints[1:]):
        seg = P[b] - P[a]
        if np.linalg.norm(seg) >= 0.15 * drop and _angle_cos(seg, -_UP) > math.cos(math.radians(45)):
            ankle = b  # the end of the last long bone going down
    if ankle is None or joints.index(ankle) < 2:
        return None
    three = _three_joints(tree, joints[:joints.index(ankle) + 1], P, ankle, None)
    if three is None:
        return None
    hip, knee, ankle = three
    if _angle_cos(P[ankle] - P[hip], -_UP) < math.cos(math.radians(35)) or P[hip, 1] - P[ankle, 1] < 0.25 * H:
        return None
    toe = None
    tips = [k for k in tree.leaves(ankle) if k != ankle]
    if tips:
        tip = max(tips, key=lambda k: np.linalg.norm(P[k] - P[ankle]))
        after = [k for k in tree.path(ankle, tip)[1:] if np.linalg.norm(P[k] - P[ankle]) > 1e-6 * H]
        if after and np.linalg.norm(P[tip] - P[ankle]) > 0.02 * H:
            toe = after[0]
    return top, hip, knee, ankle, toe


def _head(tree: _Tree, P: np.ndarray, chest: int, skip: set[int]) -> int | None:
    """The head: the top of the highest chain above ``chest`` (its parent where the top is a head end)."""
    tops = [k for k in tree.leaves(chest) if k not in skip and k != chest and P[k, 1] > P[chest, 1]]
    if not tops:
        return None
    leaf = max(tops, key=lambda k: P[k, 1])
    path = tree.path(chest, leaf)
    if len(path) >= 3:
        q = path[-2]
        if np.linalg.norm(P[leaf] - P[q]) > 0.5 * np.linalg.norm(P[q] - P[chest]):
            return q  # HeadTop_End, head_end: the end of the head bone, not a joint of it
    return leaf


def _by_structure(tree: _Tree, P: np.ndarray) -> tuple[dict[str, int], list[str]]:
    """Slots found from the hierarchy and rest positions (Y up): ``(slots, required slots not found)``."""
    J = len(P)
    H = float(np.ptp(P[:, 1])) if J > 1 else 0.0
    legs_failed = ["UpperLeg_L", "UpperLeg_R"]
    if H <= 0:
        return {}, legs_failed + ["UpperArm_L", "UpperArm_R"]
    leaves = [j for j in range(J) if not tree.children[j]]
    low = sorted(leaves, key=lambda k: P[k, 1])[:12]
    legs = None
    for i, a in enumerate(low):
        for b in low[i + 1:]:
            c = tree.lca(a, b)
            if c is None or c in (a, b) or P[c, 1] - max(P[a, 1], P[b, 1]) < 0.25 * H:
                continue  # heel and toe of one foot
            pair = [_leg(tree, P, c, a, H), _leg(tree, P, c, b, H)]
            if None in pair or pair[0][0] == pair[1][0]:
                continue
            toes = [(P[l[4]] - P[l[3]]) * np.array([1.0, 0.0, 1.0]) for l in pair if l[4] is not None]
            fwd = np.mean(toes, 0) if toes else np.zeros(3)
            fwd = fwd / np.linalg.norm(fwd) if np.linalg.norm(fwd) > 1e-3 * H else np.array([0.0, 0.0, 1.0])
            left = np.cross(_UP, fwd)  # facing +Z with Y up, the left is +X
            sep = P[pair[0][3]] - P[pair[1][3]]
            if abs(sep @ left) <= abs(sep @ fwd):
                continue  # one foot in front of the other: not a pair of legs
            if sep @ left < 0:
                pair = pair[::-1]
            legs = (c, pair, left)
            break
        if legs:
            break
    if legs is None:
        return {}, legs_failed
    c, pair, left = legs
    slots: dict[str, int] = {}
    for side, leg in zip("LR", pair):
        slots.update({f"UpperLeg_{side}": leg[1], f"LowerLeg_{side}": leg[2], f"Foot_{side}": leg[3]})
        if leg[4] is not None:
            slots[f"Toes_{side}"] = leg[4]
    L = float(np.mean([np.linalg.norm(P[l[2]] - P[l[1]]) + np.linalg.norm(P[l[3]] - P[l[2]]) for l in pair]))
    in_legs = set(tree.subtree(pair[0][0])) | set(tree.subtree(pair[1][0]))
    root = tree.up(c)[-1]
    rest = [k for k in tree.leaves(root) if k not in in_legs]
    arms_failed = ["UpperArm_L", "UpperArm_R"]
    if len(rest) < 2:
        return slots, arms_failed
    lat = {k: float((P[k] - P[c]) @ left) for k in rest}
    la, ra = max(rest, key=lat.get), min(rest, key=lat.get)
    chest = tree.lca(la, ra)
    hips = tree.lca(c, chest) if chest is not None else None
    if hips is None or lat[la] < 0.15 * L or lat[ra] > -0.15 * L:
        return slots, arms_failed
    arms = {}
    for side, leaf, sign in (("L", la, 1.0), ("R", ra, -1.0)):
        joints = _distinct(tree.path(chest, leaf)[1:], P, 1e-6 * H)
        three = _three_joints(tree, joints, P, None, 0.6 * L) if len(joints) >= 3 else None
        if three is None:
            continue
        s, e, w = three
        arm = P[w] - P[s]
        if sign * (arm @ left) < 0.5 * np.linalg.norm(arm) or P[s, 1] - P[hips, 1] < 0.25 * L:
            continue  # not going sideways from high on the body (a quadruped's front legs)
        top = tree.path(chest, leaf)[1]
        arms[side] = (top, s, e, w)
    failed = [f"UpperArm_{s}" for s in "LR" if s not in arms]
    if failed:
        return slots, failed
    slots["Hips"] = hips
    for side, (top, s, e, w) in arms.items():
        slots.update({f"UpperArm_{side}": s, f"LowerArm_{side}": e, f"Hand_{side}": w})
        if top != s:
            slots[f"Shoulder_{side}"] = top
    return slots, []


def _centre(slots: dict[str, int], tree: _Tree, P: np.ndarray | None) -> dict[str, int]:
    """Chest (where the arms hang), Spine (the hips' child towards it), Neck (the chest's child
    towards the head) and, where no name gave it, the head."""
    hips = slots["Hips"]
    tops = [slots.get(f"Shoulder_{s}", slots[f"UpperArm_{s}"]) for s in "LR"]
    chest = tree.lca(*tops)
    if chest is None or not (chest == hips or tree.is_below(chest, hips)):
        chest = hips
    head = slots.get("Head")
    if head is not None and not tree.is_below(head, chest):
        chest = tree.lca(chest, head)
    if head is None and P is not None and "Neck" not in slots:  # a named neck with no head: it carries the head
        skip = set()
        for t in tops:
            skip |= set(tree.subtree(t))
        for s in ("L", "R"):
            skip |= set(tree.subtree(tree.path(hips, slots[f"UpperLeg_{s}"])[1]))
        head = _head(tree, P, chest, skip)
        if head is not None:
            slots["Head"] = head
    if chest != hips:
        slots["Chest"] = chest
        spine = tree.path(hips, chest)[1]
        if spine != chest:
            slots["Spine"] = spine
        if head is not None:
            neck = tree.path(chest, head)[1]
            if neck != head:
                slots["Neck"] = neck
    return slots


def _short(failed: list[str]) -> list[str]:
    """One slot per limb: the first the search missed."""
    out = []
    for s in failed:
        limb = next((k for k, chain in LIMBS.items() if s in chain), s)
        if not any(next((k for k, c in LIMBS.items() if o in c), o) == limb for o in out):
            out.append(s)
    return out


def map_skeleton(names, parents, rest, rest_is: str = "positions") -> BoneMap:
    """The bone map of a humanoid skeleton, by name where the names say it, else by structure.

    Args:
        names: ``J`` bone names.
        parents: ``J`` parent indices (-1 or None for a root), in any order.
        rest: ``(J, 3)`` rest pose, Y up: world positions of the joints (bone heads), or each
            joint's offset from its parent (``rest_is="offsets"``, world axes).
        rest_is: ``"positions"`` or ``"offsets"``.
    Returns:
        the map; slots the skeleton has no bone for are None (:attr:`BoneMap.unfilled`).
    Raises:
        RetargetError: the skeleton is not a humanoid (no two legs and two arms found), naming the
            slots that were not found.
    """
    names = tuple(str(n) for n in names)
    if len(set(names)) != len(names):
        twice = sorted({n for n in names if names.count(n) > 1})
        raise RetargetError(f"bone names must be unique; {twice[0]!r} repeats")
    tree = _Tree(list(parents))
    if len(tree.parents) != len(names):
        raise RetargetError(f"{len(names)} bone names but {len(tree.parents)} parents")
    P = _rest_positions(tree, rest, rest_is)
    slots, failed = _by_names(names, tree)
    family = _family(names)
    if failed:
        s_slots, s_failed = _by_structure(tree, P)
        if not s_failed:
            slots, failed, family = s_slots, [], "structure"
        elif len(s_failed) < len(_short(failed)):
            failed = s_failed
    if failed:
        raise RetargetError(
            f"this skeleton ({len(names)} bones) is not a humanoid the rig can map: found no "
            f"{', '.join(_short(failed))} (it needs two legs going down from the hips and two arms going "
            "sideways from the spine, or bones named like a Rigify, Mixamo, Unreal, VRM or CMU rig)",
            slots=tuple(_short(failed)))
    slots = _centre(slots, tree, P)
    return BoneMap({s: names[j] for s, j in slots.items()}, family)


# --- transfer ----------------------------------------------------------------------------------

def _frame(up: np.ndarray, left: np.ndarray) -> np.ndarray | None:
    """``(3, 3)`` columns (left, up, forward) from an up and a rough left direction, or None."""
    nu = np.linalg.norm(up)
    if nu < 1e-12:
        return None
    u = up / nu
    l = left - (left @ u) * u
    if np.linalg.norm(l) < 1e-6 * max(np.linalg.norm(left), 1e-12):
        return None
    l = l / np.linalg.norm(l)
    return np.stack([l, u, np.cross(l, u)], axis=1)


def _log(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def _exp(v: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix().reshape(v.shape[:-1] + (3, 3))


def _slerp(A: np.ndarray, B: np.ndarray, f: float) -> np.ndarray:
    """``A (A^T B)^f`` for rotations ``(T, 3, 3)``."""
    if f == 0.0:
        return A
    return A @ _exp(f * _log(np.swapaxes(A, -1, -2) @ B))


def _yaw(R: np.ndarray) -> np.ndarray:
    fwd = R @ np.array([0.0, 0.0, 1.0])
    return np.arctan2(fwd[..., 0], fwd[..., 2])


@dataclass(eq=False)
class _Plan:
    """Everything about a (canonical rig, target skeleton, bone map) that does not change per frame."""

    canon: Skeleton
    target: Skeleton
    rest_local: np.ndarray  # (J, 3, 3) the target's rest local rotations
    W: np.ndarray  # (J, 3, 3) the target's rest world frames
    P: np.ndarray  # (J, 3) the target's rest joint positions
    slot_of: dict  # canonical slot -> target joint, filled slots
    ck: dict  # canonical slot -> canonical joint index
    drive: dict  # target joint -> (canonical joint a, canonical joint b, fraction)
    R: dict  # target joint -> (3, 3) turn of its rest bone onto the canonical one
    chords: dict  # in-between spine joint -> (its s, its tip's s, (3,) canonical rest direction)
    centre: list  # [(s, target joint)] on the centre chain, hips first
    hips: int  # target hips
    leg: float  # target leg length (thigh + shin, mean of both), its unit
    ratio: float  # root motion scale: target leg length / canonical leg length
    proxy: Skeleton  # canonical hierarchy, target proportions (target units)
    rest_yaw: float  # the target's rest facing, radians about +Y (0 = +Z)

    def align(self, j: int) -> np.ndarray:
        return self.R[j] @ self.W[j]


def _canonical_index(canon: Skeleton) -> dict[str, int]:
    missing = [s for s in CANONICAL_SLOTS if s not in canon.names]
    if missing:
        raise RetargetError(f"the motion is not on the canonical rig: its skeleton has no {', '.join(missing[:4])}")
    ck = {s: canon.names.index(s) for s in CANONICAL_SLOTS}
    chains = [CENTRE] + [(("Chest",) + c) if c[0].startswith("Shoulder") else (("Hips",) + c) for c in LIMBS.values()]
    for chain in chains:
        for a, b in zip(chain[:-1], chain[1:]):
            if canon.parents[ck[b]] != ck[a]:
                raise RetargetError(f"the canonical rig's {b} must be a child of its {a}")
    if ck["Hips"] != 0:
        raise RetargetError("the canonical rig's root must be its Hips")
    return ck


def _check_map(bone_map: BoneMap, target: Skeleton, tree: _Tree) -> dict[str, int]:
    if not isinstance(bone_map, BoneMap):
        raise RetargetError(f"bone_map must be a BoneMap, not {type(bone_map).__name__}")
    index = {n: i for i, n in enumerate(target.names)}
    absent = [n for n in bone_map.filled.values() if n not in index]
    if absent:
        raise RetargetError(f"the bone map names bones this skeleton lacks: {', '.join(map(repr, absent[:3]))}")
    empty = [s for s in REQUIRED_SLOTS if bone_map[s] is None]
    if empty:
        raise RetargetError(f"the bone map leaves {', '.join(_short(empty))} empty; a humanoid needs them")
    slot_of = {s: index[n] for s, n in bone_map.filled.items()}
    for chain in [CENTRE] + [("Hips",) + c for c in LIMBS.values()]:
        above = None
        for s in chain:
            if s not in slot_of:
                continue
            if above is not None and not tree.is_below(slot_of[s], slot_of[above]):
                raise RetargetError(f"in the bone map, {s} ({bone_map[s]!r}) is not below "
                                    f"{above} ({bone_map[above]!r})")
            above = s
    return slot_of


def _centre_chain(slot_of: dict, tree: _Tree, P: np.ndarray) -> list[tuple[float, int]]:
    """``[(s, joint)]`` of the target's centre chain from the hips to its top mapped centre joint."""
    top = next(s for s in reversed(CENTRE) if s in slot_of)
    path = tree.path(slot_of["Hips"], slot_of[top])
    anchors = {slot_of[s]: float(i) for i, s in enumerate(CENTRE) if s in slot_of}
    out: list[tuple[float, int]] = []
    i0 = 0
    for i1 in range(1, len(path)):
        if path[i1] not in anchors:
            continue
        seg = path[i0:i1 + 1]
        lengths = np.array([np.linalg.norm(P[b] - P[a]) for a, b in zip(seg[:-1], seg[1:])])
        total = lengths.sum()
        cum = np.cumsum(lengths) / total if total > 0 else np.arange(1, len(seg)) / (len(seg) - 1)
        s0, s1 = anchors[path[i0]], anchors[path[i1]]
        out.append((s0, path[i0]))
        out.extend((s0 + (s1 - s0) * float(c), k) for c, k in zip(cum[:-1], seg[1:-1]))
        i0 = i1
    out.append((anchors[path[i0]], path[i0]))
    return out


def _plan(canon: Skeleton, target: Skeleton, bone_map: BoneMap | None, rest_rotations, scale,
          hips_to_chest: bool = False) -> _Plan:
    if not isinstance(target, Skeleton):
        raise RetargetError(f"the target must be a Skeleton, not {type(target).__name__}")
    ck = _canonical_index(canon)
    J = target.num_joints
    if rest_rotations is None:
        rest_local = np.broadcast_to(np.eye(3), (J, 3, 3)).copy()
    else:
        rest_local = np.asarray(rest_rotations, np.float64)
        if rest_local.shape != (J, 3, 3) or not np.isfinite(rest_local).all():
            raise RetargetError(f"rest_rotations must be finite, of shape ({J}, 3, 3); got {rest_local.shape}")
    P, W = forward_kinematics(target, rest_local, target.offsets[0])
    tree = _Tree(target.parents)
    if bone_map is None:
        bone_map = map_skeleton(target.names, target.parents, P)
    slot_of = _check_map(bone_map, target, tree)
    Pc = canon.rest_positions()
    centre = _centre_chain(slot_of, tree, P)
    centre_pos = np.stack([Pc[ck[s]] for s in CENTRE])  # (5, 3)

    def canon_at(s: float) -> np.ndarray:  # canonical rest position at place s of the centre chain
        a = min(int(math.floor(s)), 3)
        return centre_pos[a] + (s - a) * (centre_pos[a + 1] - centre_pos[a])

    drive: dict[int, tuple[int, int, float]] = {}
    s_of: dict[int, float] = {}
    for s, j in centre:
        a = min(int(math.floor(s + 1e-9)), 4)
        f = s - a if a < 4 else 0.0
        drive[j] = (ck[CENTRE[a]], ck[CENTRE[min(a + 1, 4)]], f if f > 1e-9 else 0.0)
        s_of[j] = s
    limb_tip: dict[int, tuple[int, str, str]] = {}  # target joint -> (tip joint, own slot, tip slot)
    limb_slot: dict[int, str] = {}
    for chain in LIMBS.values():
        filled = [s for s in chain if s in slot_of]
        for s in filled:
            drive[slot_of[s]] = (ck[s], ck[s], 0.0)
            limb_slot[slot_of[s]] = s
        for a, b in zip(filled[:-1], filled[1:]):
            limb_tip[slot_of[a]] = (slot_of[b], a, b)
    scale_eps = 1e-9 * max(float(np.ptp(P, axis=0).max()), 1e-12)

    def left_of(prefixes: tuple[str, ...], pos: np.ndarray, index) -> np.ndarray | None:
        for p in prefixes:
            if f"{p}_L" in slot_of and f"{p}_R" in slot_of:
                return pos[index(f"{p}_L")] - pos[index(f"{p}_R")]
        return None

    R: dict[int, np.ndarray] = {}
    chords: dict[int, tuple[float, float, np.ndarray]] = {}
    centre_order = [j for _, j in centre]
    for j in range(J):
        if j not in drive:
            continue
        inherit = next((R[k] for k in tree.up(j)[1:] if k in R), np.eye(3))
        d_t = d_c = None
        if j in s_of:
            i = centre_order.index(j)
            tip = next((k for k in centre_order[i + 1:] if np.linalg.norm(P[k] - P[j]) > scale_eps), None)
            if tip is not None:
                d_t, d_c = P[tip] - P[j], canon_at(s_of[tip]) - canon_at(s_of[j])
                if abs(s_of[j] - round(s_of[j])) > 1e-9:
                    chords[j] = (s_of[j], s_of[tip], d_c)
            slot = next((s for s in ("Hips", "Chest") if slot_of.get(s) == j), None)
            if slot is not None:  # the whole frame: up the spine, left between the legs or arms
                parts = ("UpperLeg",) if slot == "Hips" else ("Shoulder", "UpperArm")
                l_t = left_of(parts, P, lambda s: slot_of[s])
                l_c = left_of(parts, Pc, lambda s: ck[s])
                if slot == "Hips" and "Chest" in slot_of and hips_to_chest:
                    # a first frame as the rest pose may turn the short bone above the hips anywhere
                    # (motion_to_canonical); the hips' up is then their line to the chest
                    d_t, d_c = P[slot_of["Chest"]] - P[j], Pc[ck["Chest"]] - Pc[ck["Hips"]]
                if d_t is None and slot == "Chest":
                    d_t, d_c = P[j] - P[slot_of["Hips"]], Pc[ck["Chest"]] - Pc[ck["Hips"]]
                if d_t is None:
                    d_t, d_c = _UP, _UP
                F_t, F_c = _frame(d_t, l_t), _frame(d_c, l_c)
                if F_t is not None and F_c is not None:
                    R[j] = F_c @ F_t.T
                    continue
        elif j in limb_tip:
            tip, a, b = limb_tip[j]
            d_t, d_c = P[tip] - P[j], Pc[ck[b]] - Pc[ck[a]]
        elif limb_slot.get(j, "").startswith("Foot"):  # no toes mapped: the foot's own end, if it has one
            side = limb_slot[j][-1]
            kids = [k for k in tree.children[j] if np.linalg.norm(P[k] - P[j]) > scale_eps]
            end = target.end_sites[j] if not kids else None
            if len(kids) == 1:
                d_t = P[kids[0]] - P[j]
            elif end is not None and np.linalg.norm(end) > scale_eps:
                d_t = W[j] @ end
            if d_t is not None:
                d_c = Pc[ck[f"Toes_{side}"]] - Pc[ck[f"Foot_{side}"]]
        if limb_slot.get(j, "").startswith("Foot"):  # flat on the floor at rest in both rigs: turned only about +Y
            flat = np.array([1.0, 0.0, 1.0])
            h_t, h_c = (None, None) if d_t is None else (d_t * flat, d_c * flat)
            if h_t is None or np.linalg.norm(h_t) < 0.2 * np.linalg.norm(d_t) \
                    or np.linalg.norm(h_c) < 0.2 * np.linalg.norm(d_c):
                h_t, h_c = R[slot_of["Hips"]].T @ FORWARD * flat, FORWARD  # no heading of its own: the body's
            R[j] = rotation_between(h_t, h_c)
        elif d_t is not None and np.linalg.norm(d_t) > scale_eps:
            R[j] = rotation_between(inherit @ d_t, d_c) @ inherit
        else:
            R[j] = inherit  # hands, head, toes: their rest against the parent's is kept

    def leg_length(pos, index) -> float:
        return float(np.mean([np.linalg.norm(pos[index(f"LowerLeg_{s}")] - pos[index(f"UpperLeg_{s}")])
                              + np.linalg.norm(pos[index(f"Foot_{s}")] - pos[index(f"LowerLeg_{s}")])
                              for s in "LR"]))

    leg = leg_length(P, lambda s: slot_of[s])
    if scale is None:
        lc = leg_length(Pc, lambda s: ck[s])
        ratio = leg / lc if lc > 0 else 1.0
    else:
        ratio = float(scale)
    if not (np.isfinite(ratio) and ratio > 0):
        raise RetargetError(f"the scale of root motion must be a positive number, got {ratio}")
    proxy = _proportioned(canon, ck, slot_of, R, P, ratio)
    fwd = R[slot_of["Hips"]].T @ np.array([0.0, 0.0, 1.0])
    return _Plan(canon, target, rest_local, W, P, slot_of, ck, drive, R, chords, centre, slot_of["Hips"], leg, ratio,
                 proxy, float(np.arctan2(fwd[0], fwd[2])))


def _proportioned(canon: Skeleton, ck: dict, slot_of: dict, R: dict, P: np.ndarray, ratio: float) -> Skeleton:
    """The canonical hierarchy with the target's bone lengths, in canonical rest directions.

    Between two mapped joints the target's rest vector, turned by the upper one's ``R``, is split
    over the canonical bones between them (one spine bone for Spine + Chest); canonical bones below
    the last mapped joint of a chain (toes a target lacks) keep their length times ``ratio``.
    """
    offsets = canon.offsets * ratio
    joint_of = {ck[s]: j for s, j in slot_of.items()}
    for k in range(1, canon.num_joints):
        if k not in joint_of:
            continue
        chain = [k]
        a = canon.parents[k]
        while a not in joint_of:
            chain.append(a)
            a = canon.parents[a]
        total = R[joint_of[a]] @ (P[joint_of[k]] - P[joint_of[a]])
        lengths = np.array([np.linalg.norm(canon.offsets[c]) for c in chain])
        w = lengths / lengths.sum() if lengths.sum() > 0 else np.full(len(chain), 1.0 / len(chain))
        for c, wc in zip(chain, w):
            offsets[c] = total * wc
    return Skeleton(canon.names, canon.parents, offsets, canon.end_sites * ratio)


def _hip_mid(skeleton: Skeleton, ck: dict) -> np.ndarray:
    """``(3,)`` the midpoint of the hip joints in the hips' frame."""
    return 0.5 * (skeleton.offsets[ck["UpperLeg_L"]] + skeleton.offsets[ck["UpperLeg_R"]])


def _to_target(plan: _Plan, rotations: np.ndarray, hips_positions: np.ndarray,
               root_motion: str) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations ``(T, J, 3, 3)`` and root positions ``(T, 3)`` of the target from the
    proportioned rig's local rotations ``(T, 21, 3, 3)`` and hips positions ``(T, 3)``."""
    _, Gp = forward_kinematics(plan.proxy, rotations, hips_positions)  # (T, 21, 3, 3)
    T, J = rotations.shape[0], plan.target.num_joints
    if plan.chords:  # the canonical spine's posed joints, (T, 5, 3)
        X = forward_kinematics(plan.canon, rotations, np.zeros(3))[0][:, [plan.ck[s] for s in CENTRE]]

        def at(s: float) -> np.ndarray:  # (T, 3) the posed canonical spine at place s
            a = min(int(math.floor(s)), 3)
            return X[:, a] + (s - a) * (X[:, a + 1] - X[:, a])
    G = np.zeros((T, J, 3, 3))
    parents = plan.target.parents
    for j in range(J):
        if j in plan.drive:
            a, b, f = plan.drive[j]
            D = _slerp(Gp[:, a], Gp[:, b], f)
            if j in plan.chords:  # twist shared out by the slerp; the bone laid along the canonical spine
                s0, s1, d_c = plan.chords[j]
                D = rotation_between(D @ d_c, at(s1) - at(s0)) @ D
            G[:, j] = D @ plan.align(j)
        elif j == 0:
            G[:, 0] = plan.W[0]
            if root_motion == "heading":
                G[:, 0] = rotation_y(_yaw(Gp[:, plan.ck["Hips"]]) - plan.rest_yaw) @ plan.W[0]
        else:
            G[:, j] = G[:, parents[j]] @ plan.rest_local[j]
    local = G.copy()
    parent_G = G[:, [max(p, 0) for p in parents]]  # (T, J, 3, 3)
    local[:, 1:] = np.swapaxes(parent_G[:, 1:], -1, -2) @ G[:, 1:]
    root = hips_positions.copy()
    if plan.hips != 0:  # the root bone carries the travel; the hips hang rigidly below it
        rel = plan.W[0].T @ (plan.P[plan.hips] - plan.P[0])
        root = hips_positions - (G[:, 0] @ rel[:, None])[..., 0]
    return local, root


def root_scale(canonical: Skeleton, target: Skeleton, bone_map: BoneMap | None = None,
               rest_rotations: np.ndarray | None = None) -> float:
    """The scale :func:`retarget` gives root motion: the target's leg length (thigh plus shin, in
    its unit) over the canonical rig's; ``rest_rotations`` as for :func:`retarget`."""
    return _plan(canonical, target, bone_map, rest_rotations, None).ratio


def _rest_heights(plan: _Plan, config: CleanupConfig) -> CleanupConfig:
    """The clean-up settings with the target's own resting ankle and toe heights, where its rest
    pose stands on the floor y = 0 (a Blender armature's does): its lowest foot joint is at most
    0.15 leg lengths above it.  In canonical size (divided by the ratio), as the clean-up runs."""
    import dataclasses

    y = {s: plan.P[j, 1] for s, j in plan.slot_of.items()}
    ankle = 0.5 * (y["Foot_L"] + y["Foot_R"])
    toes = [y[f"Toes_{s}"] for s in "LR" if f"Toes_{s}" in y]
    lowest = min([ankle] + toes)
    if not 0.0 <= lowest <= 0.15 * plan.leg:
        return config
    toe = float(np.mean(toes)) if toes else ankle + plan.proxy.offsets[plan.ck["Toes_L"], 1]
    return dataclasses.replace(config, ankle_height=float(ankle) / plan.ratio,
                               toe_height=max(float(toe), 0.0) / plan.ratio)


def retarget(motion: Motion, target: Skeleton, bone_map: BoneMap | None = None, *,
             rest_rotations: np.ndarray | None = None, scale: float | None = None,
             root_motion: str = "translation", cleanup: CleanupConfig | None = None,
             contacts: np.ndarray | None = None,
             loop: bool = False, leaf_rest: np.ndarray | None = None) -> Motion:
    """The canonical ``motion`` on another skeleton, keeping every mapped bone's world rotation.

    Args:
        motion: ``T`` frames on the canonical rig (:data:`CANONICAL_SLOTS`, world-aligned rest).
        target: the other skeleton: offsets in its parent's frame, in its own length unit.
        bone_map: slot -> bone (:func:`map_skeleton`); None: found from the target.
        rest_rotations: ``(J, 3, 3)`` the target's rest pose as local rotations (its bones' own
            axes and rolls, e.g. ``A_parent^T A_j`` for Blender rest matrices ``A``); None: the
            identity, the skeleton's offsets are its rest pose.
        scale: root motion scale; None: target leg length / canonical leg length.
        root_motion: where the target's root bone is not its hips, ``"translation"`` (the root bone
            moves, keeping its rest orientation) or ``"heading"`` (it also turns with the body).
        cleanup: a :class:`core.cleanup.CleanupConfig` to plant the feet on the target's legs
            (module docstring); None: no clean-up.  Its lengths are metres at the canonical leg
            length; where the target's rest pose stands on y = 0, its feet are planted at their
            rest heights instead of the config's ``ankle_height`` and ``toe_height``.
        contacts: ``(T, 4)`` contact weights for the clean-up (foot_L, toe_L, foot_R, toe_R);
            None: detected on the canonical motion.
        loop: the motion is one period of a loop (for the clean-up).
        leaf_rest: ``(21, 3, 3)`` the leaf frames the model's clips hold its hands, toes and head
            in (:func:`core.skeleton.leaf_rest_of`); they are turned back to the canonical rest first, so that a
            rig's convention (the Bandai rig rolls the right toe 172 degrees) does not roll the
            target's bones.  None: the motion's leaves are taken as they are.
    Returns:
        a :class:`Motion` on ``target``: local rotations ``(T, J, 3, 3)`` in the target's joint
        frames (unmapped bones keep their rest local rotation) and root positions ``(T, 3)`` in the
        target's unit.
    """
    if not isinstance(motion, Motion):
        raise RetargetError(f"retarget takes a Motion, not {type(motion).__name__}")
    if root_motion not in ROOT_MOTIONS:
        raise RetargetError(f"root_motion must be one of {', '.join(ROOT_MOTIONS)}, not {root_motion!r}")
    plan = _plan(motion.skeleton, target, bone_map, rest_rotations, scale)
    ck, canon = plan.ck, motion.skeleton
    Pc, Gc = forward_kinematics(canon, motion.rotations, motion.root_positions)
    mid_c = 0.5 * (Pc[:, ck["UpperLeg_L"]] + Pc[:, ck["UpperLeg_R"]])  # (T, 3)
    hips = plan.ratio * mid_c - (Gc[:, ck["Hips"]] @ _hip_mid(plan.proxy, ck)[:, None])[..., 0]
    rotations = motion.rotations
    if cleanup is not None:
        if not isinstance(cleanup, CleanupConfig):
            raise RetargetError(f"cleanup must be a CleanupConfig or None, not {type(cleanup).__name__}")
        if contacts is None:
            contacts = detect_contacts(motion, cleanup, loop=loop)
        small = Motion(plan.proxy.scaled(1.0 / plan.ratio), rotations, hips / plan.ratio, motion.fps)
        cleaned = clean_up(small, contacts, _rest_heights(plan, cleanup), loop=loop)
        rotations, hips = cleaned.rotations, cleaned.root_positions * plan.ratio
    if leaf_rest is not None:
        rotations = apply_leaf_rest(canon, rotations, leaf_rest, inverse=True)
    local, root = _to_target(plan, rotations, hips, root_motion)
    return Motion(target, local, root, motion.fps)


def to_canonical(motion: Motion, bone_map: BoneMap | None, canonical: Skeleton, *,
                 rest_rotations: np.ndarray | None = None, scale: float | None = None,
                 hips_to_chest: bool = False, leaf_rest: np.ndarray | None = None) -> Motion:
    """A motion of another skeleton on the canonical rig: the inverse of :func:`retarget`.

    Args:
        motion: ``T`` frames on the other skeleton (local rotations in its joint frames).
        bone_map: slot -> bone of ``motion.skeleton``; None: found from it.
        canonical: the canonical rig to put the motion on.
        rest_rotations: ``(J, 3, 3)`` the other skeleton's rest local rotations (None: identity).
        scale: the other skeleton's size over the canonical one's; None: the ratio of leg lengths.
        hips_to_chest: the hips' rest up is their line to the chest, not to the next spine joint
            (a rest pose read from a first frame, :func:`motion_to_canonical`).
        leaf_rest: ``(21, 3, 3)`` the model's leaf frames (:func:`core.skeleton.leaf_rest_frames`,
            :func:`core.skeleton.leaf_rest_of`): hands, toes and head are turned into them, as the model's own
            clips hold them; None: leaves at the canonical rest.
    Returns:
        a :class:`Motion` on ``canonical`` whose mapped bones point where the other's do; slots
        the map leaves empty get a share of the rotation around them (spine) or follow their
        parent (shoulders, toes).  Root positions in metres (divided by the scale).
    """
    if not isinstance(motion, Motion):
        raise RetargetError(f"to_canonical takes a Motion, not {type(motion).__name__}")
    plan = _plan(canonical, motion.skeleton, bone_map, rest_rotations, scale, hips_to_chest)
    ck = plan.ck
    Pt, Gt = forward_kinematics(motion.skeleton, motion.rotations, motion.root_positions)
    T = motion.num_frames
    Gp = np.zeros((T, canonical.num_joints, 3, 3))
    joint_of = {ck[s]: j for s, j in plan.slot_of.items()}
    centre = [(s, Gt[:, j] @ plan.align(j).T) for s, j in plan.centre]  # world rotations in canonical terms
    for k in range(canonical.num_joints):
        if k in joint_of:
            Gp[:, k] = Gt[:, joint_of[k]] @ plan.align(joint_of[k]).T
        elif canonical.names[k] in CENTRE:
            n = float(CENTRE.index(canonical.names[k]))
            below = [c for c in centre if c[0] < n]
            above = [c for c in centre if c[0] > n]
            (s0, G0) = below[-1]
            if above:
                s1, G1 = above[0]
                Gp[:, k] = _slerp(G0, G1, (n - s0) / (s1 - s0))
            else:
                Gp[:, k] = G0
        else:
            Gp[:, k] = Gp[:, canonical.parents[k]]
    local = Gp.copy()
    par = [max(p, 0) for p in canonical.parents]
    local[:, 1:] = np.swapaxes(Gp[:, par][:, 1:], -1, -2) @ Gp[:, 1:]
    mid = 0.5 * (Pt[:, plan.slot_of["UpperLeg_L"]] + Pt[:, plan.slot_of["UpperLeg_R"]])  # (T, 3) its hip joints
    root = mid / plan.ratio - (Gp[:, ck["Hips"]] @ _hip_mid(canonical, ck)[:, None])[..., 0]
    if leaf_rest is not None:
        local = apply_leaf_rest(canonical, local, leaf_rest)
    return Motion(canonical, local, root, motion.fps)


def skeleton_from_rest(names, parents, heads: np.ndarray, frames: np.ndarray) -> tuple[Skeleton, np.ndarray]:
    """A rig given by its rest pose in world space: ``(Skeleton, rest_rotations (J, 3, 3))``.

    ``heads (J, 3)`` are the joints' rest positions and ``frames (J, 3, 3)`` their rest frames
    (columns: the bone's local axes in the world, e.g. a Blender bone's ``matrix_local``); the
    offsets are each head in its parent's frame, and ``rest_rotations`` each frame in its parent's
    (the root's: in the world), as :func:`retarget` takes them.
    """
    heads, frames = np.asarray(heads, np.float64), np.asarray(frames, np.float64)
    offsets, rest = heads.copy(), frames.copy()
    for j, p in enumerate(parents):
        if p >= 0:
            offsets[j], rest[j] = frames[p].T @ (heads[j] - heads[p]), frames[p].T @ frames[j]
    return Skeleton(tuple(names), tuple(parents), offsets), rest


# --- BVH files ---------------------------------------------------------------------------------

def is_canonical(names, parents) -> bool:
    """Whether a hierarchy is the canonical rig's: exactly the slots of :data:`CANONICAL_SLOTS`, the
    hips at the root and every slot below the one above it (the rest pose is not looked at)."""
    names = tuple(names)
    if len(names) != len(CANONICAL_SLOTS) or set(names) != set(CANONICAL_SLOTS):
        return False
    try:
        _canonical_index(Skeleton(names, parents, np.zeros((len(names), 3))))
    except (RetargetError, SkeletonError):
        return False
    return True


def bvh_motion(bvh: BVH) -> Motion:
    """A BVH's motion on its own skeleton, in its own unit (:meth:`core.bvh.BVH.to_arrays`, the dummy
    root folded).  A BVH's rest pose is its zero pose and its bones' frames are the world's, so the
    motion goes to :func:`to_canonical` without ``rest_rotations``."""
    skeleton, rotations, root = bvh.to_arrays()
    return Motion(skeleton, rotations, root, snap_fps(bvh.fps))


def bvh_to_canonical(bvh: BVH, canonical: Skeleton, bone_map: BoneMap | None = None,
                     leaf_rest: np.ndarray | None = None) -> tuple[Motion, BoneMap]:
    """The motion of a BVH of any humanoid skeleton on the canonical rig, and the bone map it went by.

    Args:
        bvh: the parsed file; its zero pose is its rest pose (any unit: root motion is scaled by
            the ratio of leg lengths, :func:`to_canonical`).
        canonical: the canonical rig (the model's).
        bone_map: slot -> bone of the BVH's skeleton (after the dummy root is folded); None: found
            from its rest pose (:func:`map_skeleton`).
        leaf_rest: the model's leaf frames (:func:`to_canonical`).
    Returns:
        ``(motion on canonical, bone map)``.  Its rotations are in the convention :func:`retarget`
        reads, so a motion retargeted onto a BVH skeleton and read back is the same motion.
    Raises:
        RetargetError: the skeleton is not a humanoid (naming the slots not found) or the map does
            not fit it (the caller names the file).
    """
    return motion_to_canonical(bvh_motion(bvh), canonical, bone_map, leaf_rest=leaf_rest)


def _stands(positions: np.ndarray, slot_of: dict[str, int]) -> bool:
    """Whether a pose ``(J, 3)`` (Y up) stands a figure: the head (else the neck, the chest) within 30
    degrees of straight above the hips, and both feet below the hips."""
    hips = positions[slot_of["Hips"]]
    top = slot_of.get("Head", slot_of.get("Neck", slot_of.get("Chest")))
    if top is not None:
        v = positions[top] - hips
        n = float(np.linalg.norm(v))
        if n < 1e-9 or v[1] < math.cos(math.radians(30.0)) * n:
            return False
    return all(positions[slot_of[f"Foot_{s}"], 1] < hips[1] for s in "LR" if f"Foot_{s}" in slot_of)


def _kinked(positions: np.ndarray, slot_of: dict[str, int], parents) -> bool:
    """Whether the bone above the hips points more than 45 degrees off the hips' line to the chest in
    a pose ``(J, 3)`` (a mocap solver's hips frame, which its children undo every frame)."""
    hips, chest = slot_of["Hips"], slot_of.get("Chest")
    if chest is None:
        return False
    first = chest
    while parents[first] not in (hips, -1):
        first = parents[first]
    if parents[first] != hips:
        return False
    a, b = positions[first] - positions[hips], positions[chest] - positions[hips]
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    return na > 1e-9 and nb > 1e-9 and float(a @ b) < math.cos(math.radians(45.0)) * na * nb


def motion_to_canonical(motion: Motion, canonical: Skeleton, bone_map: BoneMap | None = None,
                        leaf_rest: np.ndarray | None = None) -> tuple[Motion, BoneMap]:
    """A motion on another skeleton whose joint frames are the world's at rest (a BVH's, an ASF's, a
    DeepMimic character's) on the canonical rig, and the bone map it went by.

    The rest pose is the zero pose where that stands a figure (:func:`_stands`).  Some mocap BVH
    have a zero pose bent 90 degrees at the waist (ACCAD's Male1), or a hips frame that every frame
    turns 90 degrees and the bone above undoes (ACCAD's Female1, :func:`_kinked`), so the hips' rest
    frame says nothing of the pelvis: there the first frame, where it stands, is the rest pose (``rest_rotations`` = its local rotations; world-space transfer is exact for any
    rest, only the bones' rest roll is read from it).
    """
    sk = motion.skeleton
    rest = None
    if bone_map is None:
        try:
            bone_map = map_skeleton(sk.names, sk.parents, sk.rest_positions())
        except RetargetError:
            bone_map = None
    first = forward_kinematics(sk, motion.rotations[:1], motion.root_positions[:1])[0][0]  # (J, 3)
    if bone_map is None:
        bone_map = map_skeleton(sk.names, sk.parents, first)
    slot_of = {s: sk.names.index(b) for s, b in bone_map.filled.items() if b in sk.names}
    if "Hips" in slot_of and _stands(first, slot_of) and (
            not _stands(sk.rest_positions(), slot_of) or _kinked(first, slot_of, sk.parents)):
        rest = motion.rotations[0]
    return to_canonical(motion, bone_map, canonical, rest_rotations=rest, hips_to_chest=rest is not None,
                        leaf_rest=leaf_rest), bone_map

