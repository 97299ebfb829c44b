"""Scripted humanoid skeletons for the retargeting tests and ``benchmarks/retarget.py``.

Names, parents and rest positions (metres, Y up, facing +Z unless said) of the rig families the
retargeter maps by name -- Mixamo, Rigify (meta-rig and generated), the Unreal mannequin, ACCAD,
CMU, VRoid and VRM -- on a human's proportions, in a T-pose or an A-pose (arms ``arm_deg`` below
the horizontal); :func:`skeleton` turns every joint's frame at random as bone rolls do.
"""

import numpy as np

import synth
from core.motion import Motion
from core.retarget import skeleton_from_rest
from core.rotations import axis_angle_to_matrix


def _arm(side, deg):
    """Unit direction of an arm ``deg`` degrees below the horizontal on ``side`` (+1 left, the +X side)."""
    a = np.radians(deg)
    return np.array([side * np.cos(a), -np.sin(a), 0.0])


def human(arm_deg=0.0):
    """Key points of a 1.8 m human facing +Z: name -> position."""
    p = {"pelvis": (0, 1.0, 0), "spine1": (0, 1.1, 0), "spine2": (0, 1.2, 0), "spine3": (0, 1.3, 0),
         "neck": (0, 1.5, 0), "neck2": (0, 1.55, 0.01), "head": (0, 1.6, 0.01), "headtop": (0, 1.8, 0.02)}
    for s, side in (("L", 1), ("R", -1)):
        p[f"hip{s}"] = (side * 0.09, 0.95, 0.0)
        p[f"knee{s}"] = (side * 0.09, 0.52, 0.01)
        p[f"ankle{s}"] = (side * 0.09, 0.09, -0.02)
        p[f"ball{s}"] = (side * 0.09, 0.02, 0.12)
        p[f"toe{s}"] = (side * 0.09, 0.0, 0.2)
        p[f"heel{s}"] = (side * 0.09, 0.0, -0.07)
        p[f"clav{s}"] = (side * 0.03, 1.42, 0.02)
        sh = np.array([side * 0.17, 1.43, 0.0])
        d = _arm(side, arm_deg)
        p[f"shoulder{s}"] = sh
        p[f"elbow{s}"] = sh + 0.28 * d
        p[f"wrist{s}"] = sh + 0.54 * d
        p[f"knuckle{s}"] = sh + 0.63 * d
        p[f"fingertip{s}"] = sh + 0.71 * d
        p[f"thumb{s}"] = sh + 0.56 * d + np.array([0, 0, 0.03])
    return {k: np.asarray(v, np.float64) for k, v in p.items()}


def lerp(a, b, t):
    return a + t * (b - a)


def build(spec):
    """``(names, parents, positions)`` from ``[(name, parent name or None, position)]``."""
    names = [n for n, _, _ in spec]
    parents = [-1 if p is None else names.index(p) for _, p, _ in spec]
    return tuple(names), tuple(parents), np.array([pos for _, _, pos in spec], np.float64)


def skeleton(names, parents, positions, roll_seed=None):
    """A Skeleton of that rest pose, and its rest local rotations.

    With ``roll_seed`` every joint's frame is turned at random (its offsets are then in turned
    parent frames and the rest pose is ``rest_rotations``, not the identity), as bone rolls do.
    """
    J = len(names)
    Q = np.broadcast_to(np.eye(3), (J, 3, 3)).copy()
    if roll_seed is not None:
        Q = axis_angle_to_matrix(np.random.default_rng(roll_seed).normal(scale=1.5, size=(J, 3)))
    skeleton, rest = skeleton_from_rest(names, parents, positions, Q)
    return skeleton, (rest if roll_seed is not None else None)


def _limb_spec(h, s, names, parents, extra=()):
    """Arm and leg rows for one side: ``names`` maps key point -> bone name."""
    rows = []
    for key, bone in names.items():
        rows.append((bone, parents[key], h[f"{key}{s}"]))
    return rows + list(extra)


def mixamo(prefix="mixamorig:", arm_deg=45.0):
    h = human(arm_deg)
    n = lambda x: prefix + x  # noqa: E731
    spec = [(n("Hips"), None, h["pelvis"]), (n("Spine"), n("Hips"), h["spine1"]),
            (n("Spine1"), n("Spine"), h["spine2"]), (n("Spine2"), n("Spine1"), h["spine3"]),
            (n("Neck"), n("Spine2"), h["neck"]), (n("Head"), n("Neck"), h["head"]),
            (n("HeadTop_End"), n("Head"), h["headtop"])]
    for s, word in (("L", "Left"), ("R", "Right")):
        spec += [(n(f"{word}Shoulder"), n("Spine2"), h[f"clav{s}"]),
                 (n(f"{word}Arm"), n(f"{word}Shoulder"), h[f"shoulder{s}"]),
                 (n(f"{word}ForeArm"), n(f"{word}Arm"), h[f"elbow{s}"]),
                 (n(f"{word}Hand"), n(f"{word}ForeArm"), h[f"wrist{s}"]),
                 (n(f"{word}HandMiddle1"), n(f"{word}Hand"), h[f"knuckle{s}"]),
                 (n(f"{word}HandMiddle2"), n(f"{word}HandMiddle1"), h[f"fingertip{s}"]),
                 (n(f"{word}HandThumb1"), n(f"{word}Hand"), h[f"thumb{s}"]),
                 (n(f"{word}UpLeg"), n("Hips"), h[f"hip{s}"]),
                 (n(f"{word}Leg"), n(f"{word}UpLeg"), h[f"knee{s}"]),
                 (n(f"{word}Foot"), n(f"{word}Leg"), h[f"ankle{s}"]),
                 (n(f"{word}ToeBase"), n(f"{word}Foot"), h[f"ball{s}"]),
                 (n(f"{word}Toe_End"), n(f"{word}ToeBase"), h[f"toe{s}"])]
    return build(spec)


MIXAMO_MAP = {"Hips": "Hips", "Spine": "Spine", "Chest": "Spine2", "Neck": "Neck", "Head": "Head",
              **{f"{slot}_{s}": f"{w}{bone}" for s, w in (("L", "Left"), ("R", "Right")) for slot, bone in
                 (("Shoulder", "Shoulder"), ("UpperArm", "Arm"), ("LowerArm", "ForeArm"), ("Hand", "Hand"),
                  ("UpperLeg", "UpLeg"), ("LowerLeg", "Leg"), ("Foot", "Foot"), ("Toes", "ToeBase"))}}


def rigify(generated=False, arm_deg=45.0):
    """The Rigify human meta-rig, or (``generated``) a generated rig: DEF- bones with .001 twist
    splits, among control, ORG- and MCH- bones whose names would map too."""
    h = human(arm_deg)
    d = "DEF-" if generated else ""
    spine = [f"{d}spine"] + [f"{d}spine.00{i}" for i in range(1, 7)]
    pts = ["pelvis", "spine1", "spine2", "spine3", "neck", "neck2", "head"]
    spec = [("root", None, np.zeros(3))] if generated else []
    spec += [(spine[0], "root" if generated else None, h["pelvis"])]
    spec += [(spine[i], spine[i - 1], h[pts[i]]) for i in range(1, 7)]
    spec += [(f"{d}face", spine[6], h["headtop"] - [0, 0.1, -0.05])]
    for s, side in (("L", ".L"), ("R", ".R")):
        b = lambda x: f"{d}{x}{side}"  # noqa: E731
        spec += [(b("pelvis"), spine[0], h["pelvis"] + [0.05 if s == "L" else -0.05, 0, 0.05]),
                 (b("thigh"), spine[0], h[f"hip{s}"])]
        if generated:
            spec += [(b("thigh") + ".001", b("thigh"), lerp(h[f"hip{s}"], h[f"knee{s}"], 0.5)),
                     (b("shin"), b("thigh") + ".001", h[f"knee{s}"]),
                     (b("shin") + ".001", b("shin"), lerp(h[f"knee{s}"], h[f"ankle{s}"], 0.5)),
                     (b("foot"), b("shin") + ".001", h[f"ankle{s}"])]
        else:
            spec += [(b("shin"), b("thigh"), h[f"knee{s}"]), (b("foot"), b("shin"), h[f"ankle{s}"]),
                     (b("heel.02"), b("foot"), h[f"heel{s}"])]
        spec += [(b("toe"), b("foot"), h[f"ball{s}"]),
                 (b("breast"), spine[3], h["spine3"] + [0.1 if s == "L" else -0.1, 0.02, 0.1]),
                 (b("shoulder"), spine[3], h[f"clav{s}"]), (b("upper_arm"), b("shoulder"), h[f"shoulder{s}"])]
        if generated:
            spec += [(b("upper_arm") + ".001", b("upper_arm"), lerp(h[f"shoulder{s}"], h[f"elbow{s}"], 0.5)),
                     (b("forearm"), b("upper_arm") + ".001", h[f"elbow{s}"]),
                     (b("forearm") + ".001", b("forearm"), lerp(h[f"elbow{s}"], h[f"wrist{s}"], 0.5)),
                     (b("hand"), b("forearm") + ".001", h[f"wrist{s}"])]
        else:
            spec += [(b("forearm"), b("upper_arm"), h[f"elbow{s}"]), (b("hand"), b("forearm"), h[f"wrist{s}"])]
        spec += [(f"{d}palm.01{side}", b("hand"), lerp(h[f"wrist{s}"], h[f"knuckle{s}"], 0.3)),
                 (f"{d}f_middle.01{side}", f"{d}palm.01{side}", h[f"knuckle{s}"]),
                 (f"{d}thumb.01{side}", b("hand"), h[f"thumb{s}"])]
    if generated:  # the rig's controls and helpers: named like bones, but not the skeleton
        spec += [("torso", "root", h["pelvis"] + [0, 0, -0.3]), ("hips", "torso", h["pelvis"] + [0, 0, -0.2]),
                 ("chest", "torso", h["spine3"] + [0, 0, -0.2]), ("head", "torso", h["head"] + [0, 0, -0.2]),
                 ("ORG-thigh.L", "hips", h["hipL"] + [0, 0, -0.2]), ("MCH-thigh_ik.L", "hips", h["hipL"]),
                 ("thigh_fk.L", "hips", h["hipL"] + [0, 0, -0.25]), ("foot_ik.L", "root", h["ankleL"] + [0, 0, -0.2])]
    return build(spec)


RIGIFY_MAP = {"Hips": "spine", "Spine": "spine.001", "Chest": "spine.003", "Neck": "spine.004", "Head": "spine.006",
              **{f"{slot}_{s}": f"{bone}.{s}" for s in "LR" for slot, bone in
                 (("Shoulder", "shoulder"), ("UpperArm", "upper_arm"), ("LowerArm", "forearm"), ("Hand", "hand"),
                  ("UpperLeg", "thigh"), ("LowerLeg", "shin"), ("Foot", "foot"), ("Toes", "toe"))}}


def unreal(arm_deg=45.0):
    """The Unreal mannequin (UE5): a root at the floor, five spine bones, two neck bones, twist
    bones beside the limbs, IK bones; turned to face -Z."""
    h = human(arm_deg)
    sp = [lerp(h["pelvis"], h["spine3"], t) for t in np.linspace(0.15, 1.0, 5)]
    spec = [("root", None, np.zeros(3)), ("pelvis", "root", h["pelvis"]), ("spine_01", "pelvis", sp[0])]
    spec += [(f"spine_0{i + 1}", f"spine_0{i}", sp[i]) for i in range(1, 5)]
    spec += [("neck_01", "spine_05", h["neck"]), ("neck_02", "neck_01", h["neck2"]), ("head", "neck_02", h["head"]),
             ("ik_foot_root", "root", np.zeros(3))]
    for s in "LR":
        b = lambda x: f"{x}_{s.lower()}"  # noqa: E731
        spec += [(b("clavicle"), "spine_05", h[f"clav{s}"]), (b("upperarm"), b("clavicle"), h[f"shoulder{s}"]),
                 (b("upperarm_twist_01"), b("upperarm"), lerp(h[f"shoulder{s}"], h[f"elbow{s}"], 0.5)),
                 (b("lowerarm"), b("upperarm"), h[f"elbow{s}"]),
                 (b("lowerarm_twist_01"), b("lowerarm"), lerp(h[f"elbow{s}"], h[f"wrist{s}"], 0.7)),
                 (b("hand"), b("lowerarm"), h[f"wrist{s}"]), (b("middle_01"), b("hand"), h[f"knuckle{s}"]),
                 (b("thigh"), "pelvis", h[f"hip{s}"]),
                 (b("thigh_twist_01"), b("thigh"), lerp(h[f"hip{s}"], h[f"knee{s}"], 0.5)),
                 (b("calf"), b("thigh"), h[f"knee{s}"]), (b("foot"), b("calf"), h[f"ankle{s}"]),
                 (b("ball"), b("foot"), h[f"ball{s}"]), (b("ik_foot"), "ik_foot_root", h[f"ankle{s}"])]
    names, parents, pos = build(spec)
    return names, parents, pos * np.array([-1.0, 1.0, -1.0])  # half a turn about +Y: facing -Z


UNREAL_MAP = {"Hips": "pelvis", "Spine": "spine_01", "Chest": "spine_05", "Neck": "neck_01", "Head": "head",
              **{f"{slot}_{s}": f"{bone}_{s.lower()}" for s in "LR" for slot, bone in
                 (("Shoulder", "clavicle"), ("UpperArm", "upperarm"), ("LowerArm", "lowerarm"), ("Hand", "hand"),
                  ("UpperLeg", "thigh"), ("LowerLeg", "calf"), ("Foot", "foot"), ("Toes", "ball"))}}


def accad():
    """MotionBuilder-style BVH names as ACCAD's files have them: Hips, ToSpine, Spine, Spine1 ..."""
    names, parents, pos = mixamo(prefix="")
    rename = {"Spine": "ToSpine", "Spine1": "Spine", "Spine2": "Spine1"}
    return tuple(rename.get(n, n) for n in names), parents, pos


ACCAD_MAP = {**MIXAMO_MAP, "Spine": "ToSpine", "Chest": "Spine1"}


def cmu():
    names, parents, offsets = zip(*synth.CMU_HIERARCHY)
    return tuple(names), tuple(parents), np.array(offsets)


CMU_MAP = {"Hips": "Hips", "Spine": "LowerBack", "Chest": "Spine1", "Neck": "Neck", "Head": "Head",
           **{f"{slot}_{s}": f"{w}{bone}" for s, w in (("L", "Left"), ("R", "Right")) for slot, bone in
              (("Shoulder", "Shoulder"), ("UpperArm", "Arm"), ("LowerArm", "ForeArm"), ("Hand", "Hand"),
               ("UpperLeg", "UpLeg"), ("LowerLeg", "Leg"), ("Foot", "Foot"), ("Toes", "ToeBase"))}}


def vroid(arm_deg=30.0):
    h = human(arm_deg)
    b = lambda s, x: f"J_Bip_{s}_{x}"  # noqa: E731
    spec = [(b("C", "Hips"), None, h["pelvis"]), (b("C", "Spine"), b("C", "Hips"), h["spine1"]),
            (b("C", "Chest"), b("C", "Spine"), h["spine2"]), (b("C", "UpperChest"), b("C", "Chest"), h["spine3"]),
            (b("C", "Neck"), b("C", "UpperChest"), h["neck"]), (b("C", "Head"), b("C", "Neck"), h["head"]),
            ("J_Adj_L_FaceEye", b("C", "Head"), h["head"] + [0.03, 0.05, 0.08])]
    for s in "LR":
        spec += [(b(s, "Shoulder"), b("C", "UpperChest"), h[f"clav{s}"]), (b(s, "UpperArm"), b(s, "Shoulder"), h[f"shoulder{s}"]),
                 (b(s, "LowerArm"), b(s, "UpperArm"), h[f"elbow{s}"]), (b(s, "Hand"), b(s, "LowerArm"), h[f"wrist{s}"]),
                 (b(s, "Middle1"), b(s, "Hand"), h[f"knuckle{s}"]),
                 (b(s, "UpperLeg"), b("C", "Hips"), h[f"hip{s}"]), (b(s, "LowerLeg"), b(s, "UpperLeg"), h[f"knee{s}"]),
                 (b(s, "Foot"), b(s, "LowerLeg"), h[f"ankle{s}"]), (b(s, "ToeBase"), b(s, "Foot"), h[f"ball{s}"])]
    return build(spec)


VROID_MAP = {"Hips": "J_Bip_C_Hips", "Spine": "J_Bip_C_Spine", "Chest": "J_Bip_C_UpperChest", "Neck": "J_Bip_C_Neck",
             "Head": "J_Bip_C_Head",
             **{f"{slot}_{s}": f"J_Bip_{s}_{bone}" for s in "LR" for slot, bone in
                (("Shoulder", "Shoulder"), ("UpperArm", "UpperArm"), ("LowerArm", "LowerArm"), ("Hand", "Hand"),
                 ("UpperLeg", "UpperLeg"), ("LowerLeg", "LowerLeg"), ("Foot", "Foot"), ("Toes", "ToeBase"))}}


def vrm_humanoid(arm_deg=30.0):
    names, parents, pos = vroid(arm_deg)
    rename = {v: k for k, v in VROID_MAP.items()}
    vrm = {"Hips": "hips", "Spine": "spine", "Chest": "upperChest", "Neck": "neck", "Head": "head"}
    out = []
    for n in names:
        slot = rename.get(n)
        if slot is None:
            out.append({"J_Bip_C_Chest": "chest"}.get(n, n))
        elif slot in vrm:
            out.append(vrm[slot])
        else:
            part, s = slot.split("_")
            out.append(("left" if s == "L" else "right") + {"Toes": "Toes"}.get(part, part))
    return tuple(out), parents, pos


def canonical_rest(arm_deg=0.0):
    """The canonical rig's names and hierarchy (the shipped rig's, from a Bandai-like BVH), arms
    ``arm_deg`` below the horizontal."""
    rig = Motion.from_bvh(synth.bandai_like_bvh(frames=2)).skeleton
    pos = rig.rest_positions()
    idx = {n: i for i, n in enumerate(rig.names)}
    for s, side in (("L", 1), ("R", -1)):
        sh = pos[idx[f"UpperArm_{s}"]]
        for part in ("LowerArm", "Hand"):
            dist = np.linalg.norm(pos[idx[f"{part}_{s}"]] - sh)
            pos[idx[f"{part}_{s}"]] = sh + dist * _arm(side, arm_deg)
    return rig.names, rig.parents, pos


def minimal():
    """One spine bone (the arms hang from it), no neck, no toes, no clavicles."""
    h = human(20.0)
    spec = [("pelvis", None, h["pelvis"]), ("torso", "pelvis", h["spine2"]), ("skull", "torso", h["neck"])]
    for s, w in (("L", "left"), ("R", "right")):
        spec += [(f"{w}_arm", "torso", h[f"shoulder{s}"]), (f"{w}_forearm", f"{w}_arm", h[f"elbow{s}"]),
                 (f"{w}_hand", f"{w}_forearm", h[f"wrist{s}"]), (f"{w}_thigh", "pelvis", h[f"hip{s}"]),
                 (f"{w}_shin", f"{w}_thigh", h[f"knee{s}"]), (f"{w}_foot", f"{w}_shin", h[f"ankle{s}"])]
    return build(spec)


def nameless(names, parents, pos):
    return tuple(f"b{i}" for i in range(len(names))), parents, pos


def direction_angles(target_motion, bone_map, canonical_motion, pairs):
    """Per pair, the angles ``(T,)`` (degrees) between the target's and the canonical's world bone
    directions; pairs with an empty slot, or whose bone has no length in the target (CMU's LowerBack,
    Neck), are left out."""
    Pt = target_motion.positions()
    Pc = canonical_motion.positions()
    ti = {n: i for i, n in enumerate(target_motion.skeleton.names)}
    ci = {n: i for i, n in enumerate(canonical_motion.skeleton.names)}
    out = {}
    for a, b in pairs:
        if bone_map[a] is None or bone_map[b] is None:
            continue
        vt = Pt[:, ti[bone_map[b]]] - Pt[:, ti[bone_map[a]]]
        vc = Pc[:, ci[b]] - Pc[:, ci[a]]
        nt = np.linalg.norm(vt, axis=-1)
        if nt.max() < 1e-9:
            continue
        cos = np.sum(vt * vc, -1) / nt / np.linalg.norm(vc, axis=-1)
        out[(a, b)] = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    return out
