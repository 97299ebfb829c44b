"""Retargeting: bone maps by name and by structure, and transfer that keeps world-space motion.

The skeletons are scripted (``tests/rigs.py``) from names, parents and rest positions (metres, Y up, facing +Z
unless said): a human's proportions, in a T-pose or an A-pose (arms 45 degrees down), some with
every bone's local axes turned at random (as a rig's bone rolls and joint orients do).  The motion
is the synthetic walk of ``tests/synth.py`` on the canonical rig.
"""

import json

import numpy as np
import pytest

import synth
from rigs import (
    direction_angles, human, build, skeleton, mixamo, MIXAMO_MAP, rigify, RIGIFY_MAP, unreal, UNREAL_MAP, accad,
    ACCAD_MAP, cmu, CMU_MAP, vroid, VROID_MAP, vrm_humanoid, canonical_rest, minimal, nameless)
from core.errors import RetargetError
from core.motion import Motion
from core.retarget import (CANONICAL_SLOTS, LIMBS, BoneMap, map_skeleton, parse_bone_name, retarget,
                           root_scale, to_canonical)
from core.rotations import axis_angle_to_matrix
from core.skeleton import Skeleton, forward_kinematics


_WALK = {}


def _rot(axis, angle):
    return axis_angle_to_matrix(np.asarray(axis, np.float64) * np.asarray(angle)[..., None])


def walk(frames=60):
    """The synthetic walk (tests/synth.py) on the canonical rig, 30 fps, turning 20 degrees, with the
    torso, head, hands and toes moving too (the walk keeps them still), so every slot turns."""
    if frames not in _WALK:
        m = Motion.from_bvh(synth.bandai_like_bvh(frames=frames))
        w = 2 * np.pi * np.arange(frames) / m.fps
        rot = m.rotations.copy()
        i = {n: k for k, n in enumerate(m.skeleton.names)}
        X, Y, Z = np.eye(3)
        extra = {"Spine": _rot(X, 0.15 * np.sin(w)) @ _rot(Z, 0.1 * np.cos(w)),
                 "Chest": _rot(Z, 0.2 * np.sin(w)) @ _rot(Y, 0.3 * np.sin(w)),
                 "Neck": _rot(X, 0.2 * np.sin(2 * w)), "Head": _rot(Y, 0.4 * np.sin(w)) @ _rot(X, 0.2),
                 "Shoulder_L": _rot(Z, 0.1 * np.sin(w)), "Shoulder_R": _rot(Z, -0.1 * np.cos(w)),
                 "Hand_L": _rot(X, 0.4 * np.sin(w)), "Hand_R": _rot(Z, 0.4 * np.cos(w)),
                 "Toes_L": _rot(X, 0.3 * np.sin(w)), "Toes_R": _rot(X, -0.3 * np.sin(w))}
        for name, R in extra.items():
            rot[:, i[name]] = rot[:, i[name]] @ R
        _WALK[frames] = Motion(m.skeleton, rot, m.root_positions, m.fps)
    return _WALK[frames]


# --- measuring -------------------------------------------------------------------------------

def bone_pairs(bone_map):
    """``(slot a, slot b)`` for each mapped bone: consecutive filled slots down each chain, and the
    hips' and the chest's left-right lines."""
    pairs = []
    for chain in [("Hips", "Spine", "Chest", "Neck", "Head")] + [c for c in LIMBS.values()]:
        filled = [s for s in chain if bone_map[s] is not None]
        pairs += list(zip(filled[:-1], filled[1:]))
    arm = "Shoulder" if bone_map["Shoulder_L"] is not None else "UpperArm"
    pairs += [("UpperLeg_R", "UpperLeg_L"), (f"{arm}_R", f"{arm}_L")]
    return pairs


def direction_errors(target_motion, bone_map, canonical_motion, pairs):
    """Per pair, the largest angle (degrees) over frames between the target's and the canonical's
    world bone directions."""
    return {k: float(v.max()) for k, v in direction_angles(target_motion, bone_map, canonical_motion, pairs).items()}


def rotation_drift(target_motion, bone_map, canonical_motion, rest_rotations):
    """Per mapped slot, how far (degrees) the turn between the canonical bone's and the target
    bone's world rotations (relative to their rests) wanders over the clip: 0 when the target bone
    turns exactly with the canonical one, twist about the bone included."""
    sk = target_motion.skeleton
    rest = rest_rotations if rest_rotations is not None else np.broadcast_to(np.eye(3), (sk.num_joints, 3, 3))
    W = forward_kinematics(sk, rest, sk.offsets[0])[1]
    Gt = target_motion.global_rotations()
    Gc = canonical_motion.global_rotations()
    ci = {n: i for i, n in enumerate(canonical_motion.skeleton.names)}
    out = {}
    for slot, bone in bone_map.filled.items():
        j = sk.names.index(bone)
        off = np.swapaxes(Gc[:, ci[slot]], -1, -2) @ Gt[:, j] @ W[j].T  # (T, 3, 3): constant if rigid
        rel = np.swapaxes(off[:1], -1, -2) @ off
        out[slot] = float(np.degrees(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1))).max())
    return out


# family -> (maker of (names, parents, rest), map_skeleton keywords, the expected map; None: below)
NAMED = {
    "rigify meta-rig": (rigify, {}, RIGIFY_MAP),
    "rigify generated": (lambda: rigify(generated=True), {}, {k: "DEF-" + v for k, v in RIGIFY_MAP.items()}),
    "mixamo": (mixamo, {}, {k: "mixamorig:" + v for k, v in MIXAMO_MAP.items()}),
    "mixamo unprefixed": (lambda: mixamo(prefix=""), {}, MIXAMO_MAP),
    "mixamo other prefix": (lambda: mixamo(prefix="Character1:"), {}, {k: "Character1:" + v for k, v in MIXAMO_MAP.items()}),
    "unreal": (unreal, {}, UNREAL_MAP),
    "cmu bvh": (cmu, {"rest_is": "offsets"}, CMU_MAP),
    "accad bvh": (accad, {}, ACCAD_MAP),
    "vroid": (vroid, {}, VROID_MAP),
    "vrm humanoid": (vrm_humanoid, {}, None),
    "bandai / canonical": (canonical_rest, {}, {s: s for s in CANONICAL_SLOTS}),
}


# --- 1. bone maps ------------------------------------------------------------------------------

@pytest.mark.parametrize("family", sorted(NAMED))
def test_rig_families_map_by_name(family):
    make, kw, expected = NAMED[family]
    names, parents, rest = make()
    bone_map = map_skeleton(names, parents, rest, **kw)
    if expected is None:  # VRM humanoid bone names: hips, spine, upperChest, leftUpperLeg ...
        expected = {"Hips": "hips", "Spine": "spine", "Chest": "upperChest", "Neck": "neck", "Head": "head",
                    **{f"{p}_{s}": ("left" if s == "L" else "right") + p
                       for p in ("Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "Toes")
                       for s in "LR"}}
    assert bone_map.bones == expected
    assert bone_map.unfilled == ()
    assert bone_map.family != "structure"


def test_bone_names_are_parsed_into_side_key_and_number():
    assert parse_bone_name("mixamorig:LeftUpLeg") == (1, "upleg", None)
    assert parse_bone_name("DEF-upper_arm.L.001") == (1, "upperarm", 1)
    assert parse_bone_name("J_Bip_R_LowerArm") == (-1, "lowerarm", None)
    assert parse_bone_name("upperarm_twist_01_r") == (-1, "upperarmtwist", 1)
    assert parse_bone_name("spine_03") == (0, "spine", 3)
    assert parse_bone_name("LHipJoint") == (1, "hipjoint", None)
    assert parse_bone_name("Bip01 L Thigh") == (1, "thigh", None)
    assert parse_bone_name("MCH-thigh_ik.L") is None


def test_a_nameless_skeleton_maps_by_structure():
    """Bones b0..bN: the same map as the names give, for a Mixamo-like A-pose rig with fingers and a
    head-top end, an Unreal-like rig facing -Z with twist bones beside the limbs, and the canonical rig."""
    for make in (mixamo, unreal, lambda: canonical_rest(45.0)):
        names, parents, rest = make()
        by_name = map_skeleton(names, parents, rest)
        blind = map_skeleton(*nameless(names, parents, rest))
        assert blind.family == "structure"
        index = {n: i for i, n in enumerate(names)}
        assert blind.bones == {s: (None if n is None else f"b{index[n]}") for s, n in by_name.bones.items()}


def test_left_and_right_come_from_the_rest_pose_facing():
    """The same nameless rig turned to face -Z: its +X side is now its right."""
    names, parents, rest = nameless(*mixamo())
    front = map_skeleton(names, parents, rest)
    back = map_skeleton(names, parents, rest * np.array([-1.0, 1.0, -1.0]))
    assert back.bones == front.bones  # the same bones, though the left arm now lies on -X
    assert rest[names.index(front["Hand_L"]), 0] > 0


def test_fewer_spine_bones_no_neck_no_toes_still_maps():
    bone_map = map_skeleton(*minimal())
    assert bone_map["Chest"] == "torso" and bone_map["Head"] == "skull" and bone_map["Hips"] == "pelvis"
    assert set(bone_map.unfilled) == {"Spine", "Neck", "Shoulder_L", "Shoulder_R", "Toes_L", "Toes_R"}
    # Nameless, by structure, too.
    blind = map_skeleton(*nameless(*minimal()))
    assert set(blind.unfilled) == set(bone_map.unfilled)


def test_a_skeleton_that_is_not_humanoid_raises_a_short_error():
    chain = (("a", "b", "c"), (-1, 0, 1), np.array([[0, 1.0, 0], [0, 0.5, 0], [0, 0, 0]]))
    with pytest.raises(RetargetError, match="UpperLeg_L, UpperLeg_R") as err:
        map_skeleton(*chain)
    assert len(str(err.value)) < 300 and "'a'" not in str(err.value)
    assert err.value.slots == ("UpperLeg_L", "UpperLeg_R")  # what a caller shows, not parsed from the text
    # A quadruped: four legs down from a level spine, a neck and head forward, a tail.
    spec = [("q0", None, (0, 1.0, -0.5)), ("q1", "q0", (0, 1.0, 0.0)), ("q2", "q1", (0, 1.0, 0.5)),
            ("q3", "q2", (0, 1.3, 0.8)), ("q4", "q3", (0, 1.4, 1.0)), ("tail", "q0", (0, 0.9, -0.9))]
    for z, parent, tag in ((-0.5, "q0", "h"), (0.5, "q2", "f")):
        for x, side in ((0.15, "l"), (-0.15, "r")):
            spec += [(f"{tag}{side}1", parent, (x, 0.9, z)), (f"{tag}{side}2", f"{tag}{side}1", (x, 0.5, z + 0.05)),
                     (f"{tag}{side}3", f"{tag}{side}2", (x, 0.1, z)), (f"{tag}{side}4", f"{tag}{side}3", (x, 0.0, z + 0.1))]
    with pytest.raises(RetargetError, match="UpperArm_L, UpperArm_R") as err:
        map_skeleton(*build(spec))
    assert len(str(err.value)) < 300


def test_a_bone_map_saves_and_loads_as_a_plain_dict(tmp_path):
    bone_map = map_skeleton(*minimal())
    d = bone_map.to_dict()
    assert json.loads(json.dumps(d)) == d and d["unfilled"] == list(bone_map.unfilled)
    bone_map.save(tmp_path / "map.json")
    again = BoneMap.load(tmp_path / "map.json")
    assert again.bones == bone_map.bones and again.family == bone_map.family
    edited = again.with_bone("Head", None)
    assert edited["Head"] is None and "Head" in edited.unfilled and edited.family == "custom"
    with pytest.raises(RetargetError, match="no slot Tail"):
        BoneMap.from_dict({"bones": {"Tail": "tail"}})
    with pytest.raises(RetargetError, match="two slots"):
        BoneMap({"Hips": "pelvis", "Spine": "pelvis"})
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(RetargetError, match="bad.json: the bone map is not JSON"):
        BoneMap.load(tmp_path / "bad.json")


# --- 2. transfer -------------------------------------------------------------------------------

# (maker, rest as offsets, roll seed): A-pose and T-pose rigs, some with every bone's axes turned
TARGETS = {
    "rigify generated, A-pose, rolled": (lambda: rigify(generated=True), {}, 1),
    "mixamo, A-pose, rolled": (mixamo, {}, 2),
    "unreal, facing -Z, root bone": (unreal, {}, None),
    "cmu, T-pose, its own unit": (cmu, {"rest_is": "offsets"}, None),
    "vroid, 30 degrees, rolled": (vroid, {}, 3),
    "nameless, A-pose, rolled": (lambda: nameless(*mixamo()), {}, 4),
}


def target(key):
    make, kw, seed = TARGETS[key]
    names, parents, rest = make()
    if kw.get("rest_is") == "offsets":
        rest = Skeleton(names, parents, rest).rest_positions()
    sk, rest_rotations = skeleton(names, parents, rest, seed)
    return sk, rest_rotations, map_skeleton(names, parents, rest)


def _no_feet(pairs):
    return [p for p in pairs if not p[0].startswith("Foot")]


@pytest.mark.parametrize("key", sorted(TARGETS))
def test_retargeted_bones_point_where_the_canonical_bones_point(key):
    """Every mapped bone's world direction within 2 degrees of the canonical one's on every frame
    (it is exact up to rounding: the bound only leaves room for it), the feet's headings too, and
    every mapped bone turning rigidly with its canonical bone, twist included."""
    sk, rest, bone_map = target(key)
    m = walk()
    out = retarget(m, sk, bone_map, rest_rotations=rest)
    assert out.skeleton is sk and out.rotations.shape == (m.num_frames, sk.num_joints, 3, 3)
    errors = direction_errors(out, bone_map, m, _no_feet(bone_pairs(bone_map)))
    assert max(errors.values()) < 2.0, errors
    # The feet keep their rest pitch against the floor (module docstring): the angle to the
    # canonical foot is the rigs' rest difference (2 to 11 degrees here), the same on every frame.
    feet = direction_angles(out, bone_map, m, [("Foot_L", "Toes_L"), ("Foot_R", "Toes_R")])
    assert all(np.ptp(a) < 0.01 and a.max() < 12.0 for a in feet.values()), feet
    assert max(rotation_drift(out, bone_map, m, rest).values()) < 0.01
    # The measure can fail: against the walk played backwards the same bones are far off.
    backwards = Motion(m.skeleton, m.rotations[::-1], m.root_positions[::-1], m.fps)
    assert max(direction_errors(out, bone_map, backwards, _no_feet(bone_pairs(bone_map))).values()) > 30.0


def test_our_names_in_another_rest_pose_are_not_baked_45_degrees_off():
    """The 45-degree bug: a rig with the canonical names and hierarchy but its arms 45 degrees
    down at rest.  Copying the local rotations (Motion.retargeted) bakes the arms 45 degrees off;
    retarget() matches them."""
    names, parents, rest = canonical_rest(arm_deg=45.0)
    sk, _ = skeleton(names, parents, rest)
    m = walk()
    bone_map = map_skeleton(names, parents, rest)
    arms = [("UpperArm_L", "LowerArm_L"), ("LowerArm_L", "Hand_L"), ("UpperArm_R", "LowerArm_R"), ("LowerArm_R", "Hand_R")]
    copied = direction_errors(m.retargeted(sk), bone_map, m, arms)
    assert min(copied.values()) > 44.0
    out = retarget(m, sk, bone_map)
    errors = direction_errors(out, bone_map, m, _no_feet(bone_pairs(bone_map)))
    assert max(errors.values()) < 2.0, errors
    # The same rig's proportions as ours: nothing to scale, and the map is found alone.
    assert root_scale(m.skeleton, sk) == pytest.approx(1.0)
    np.testing.assert_allclose(retarget(m, sk).rotations, out.rotations, atol=1e-12)


@pytest.mark.parametrize("key", ["mixamo, A-pose, rolled", "unreal, facing -Z, root bone", "rigify generated, A-pose, rolled"])
def test_canonical_to_rig_to_canonical_gives_the_motion_back(key):
    """With every slot filled the round trip is exact: the same local rotations and trajectory."""
    sk, rest, bone_map = target(key)
    m = walk()
    back = to_canonical(retarget(m, sk, bone_map, rest_rotations=rest), bone_map, m.skeleton, rest_rotations=rest)
    np.testing.assert_allclose(back.rotations, m.rotations, atol=1e-9)
    np.testing.assert_allclose(back.root_positions, m.root_positions, atol=1e-9)
    errors = direction_errors(back, {s: s for s in CANONICAL_SLOTS}, m, bone_pairs({s: s for s in CANONICAL_SLOTS}))
    assert max(errors.values()) < 1e-4


def test_the_model_s_leaf_frames_are_turned_back_for_another_rig_and_in_again_on_the_way_back():
    """The Bandai rig holds its right toe rolled 172 degrees and its hands 72-99 degrees about the
    forearm in every frame: with the model's ``leaf_rest`` the target's toes and hands come out as
    from a motion whose leaves are at rest, not rolled; the way back puts the roll back."""
    from core.skeleton import apply_leaf_rest, leaf_joints

    sk, rest, bone_map = target("mixamo, A-pose, rolled")
    m = walk()
    frames = np.tile(np.eye(3), (m.skeleton.num_joints, 1, 1))
    for name, axis, deg in (("Toes_R", (0, -0.37, 0.93), 172.0), ("Hand_L", (1, 0, 0), 72.0),
                            ("Hand_R", (-1, 0, 0), 99.0)):
        frames[m.skeleton.names.index(name)] = _rot(np.asarray(axis) / np.linalg.norm(axis), np.deg2rad(deg))
    rolled = Motion(m.skeleton, apply_leaf_rest(m.skeleton, m.rotations, frames), m.root_positions, m.fps)
    np.testing.assert_allclose(rolled.positions(), m.positions(), atol=1e-9)  # no position shows a leaf's frame
    plain = retarget(m, sk, bone_map, rest_rotations=rest)
    out = retarget(rolled, sk, bone_map, rest_rotations=rest, leaf_rest=frames)
    np.testing.assert_allclose(out.rotations, plain.rotations, atol=1e-9)
    # Without it the target's hand is rolled with the convention (the measure can fail).
    wrong = retarget(rolled, sk, bone_map, rest_rotations=rest)
    hand = sk.names.index(bone_map["Hand_L"])
    c = (np.trace(np.swapaxes(wrong.rotations[:, hand], -1, -2) @ plain.rotations[:, hand],
                  axis1=-2, axis2=-1) - 1) / 2
    assert np.degrees(np.arccos(np.clip(c, -1, 1))).min() > 60.0
    back = to_canonical(out, bone_map, m.skeleton, rest_rotations=rest, leaf_rest=frames)
    leaves = list(leaf_joints(m.skeleton))
    np.testing.assert_allclose(back.rotations[:, leaves], rolled.rotations[:, leaves], atol=1e-9)


def test_bones_outside_the_map_keep_their_rest_local_rotation():
    sk, rest, bone_map = target("rigify generated, A-pose, rolled")
    out = retarget(walk(), sk, bone_map, rest_rotations=rest)
    spine_between = {"DEF-spine.002", "DEF-spine.005"}  # in-between spine joints share the spine's turn
    outside = [j for j, n in enumerate(sk.names) if n not in bone_map.filled.values() and n not in spine_between]
    names = {sk.names[j] for j in outside}
    assert {"DEF-thigh.L.001", "DEF-upper_arm.R.001", "DEF-f_middle.01.L", "DEF-face", "DEF-breast.L", "torso",
            "hips", "root"} <= names
    np.testing.assert_allclose(out.rotations[:, outside], np.broadcast_to(rest[outside], out.rotations[:, outside].shape),
                               atol=1e-12)
    # The twist splits follow their limb: the thigh's second half points where the thigh does.
    P = out.positions()
    i = {n: k for k, n in enumerate(sk.names)}
    a = P[:, i["DEF-thigh.L.001"]] - P[:, i["DEF-thigh.L"]]
    b = P[:, i["DEF-shin.L"]] - P[:, i["DEF-thigh.L.001"]]
    np.testing.assert_allclose(np.cross(a, b), 0.0, atol=1e-9)


def test_one_spine_bone_no_neck_no_toes_still_transfers():
    """Canonical Spine + Chest turn the one spine bone (it turns exactly as the canonical chest),
    Neck + Head the head.  Limbs match within 2 degrees; the spine's two bones can only follow the
    canonical spine's three and neck's two within 5 (3.1 and 4.0 degrees on this walk, whose spine
    and neck bend by 10-20 degrees)."""
    names, parents, rest = minimal()
    sk, rest_rotations = skeleton(names, parents, rest, 7)
    m = walk()
    bone_map = map_skeleton(names, parents, rest)
    out = retarget(m, sk, bone_map, rest_rotations=rest_rotations)
    errors = direction_errors(out, bone_map, m, bone_pairs(bone_map))
    limbs = {k: v for k, v in errors.items() if k[0] not in ("Hips", "Chest", "UpperArm_R")}
    assert max(limbs.values()) < 2.0, errors
    assert errors[("Hips", "Chest")] < 5.0 and errors[("Chest", "Head")] < 5.0
    drift = rotation_drift(out, bone_map, m, rest_rotations)
    assert drift["Chest"] < 0.01 and drift["Head"] < 0.01
    # And back: the limbs below the shoulders come back; the spine gets its share.
    back = to_canonical(out, bone_map, m.skeleton, rest_rotations=rest_rotations)
    canon = {s: s for s in CANONICAL_SLOTS}
    limb_pairs = [p for p in bone_pairs(canon) if p[0].startswith(("UpperArm", "LowerArm", "UpperLeg", "LowerLeg"))]
    assert max(direction_errors(back, canon, m, limb_pairs).values()) < 1e-4
    spine = direction_errors(back, canon, m, [("Hips", "Chest"), ("Chest", "Head")])
    assert max(spine.values()) < 5.0


def _hip_mid(motion, names):
    P = motion.positions()
    i = {n: k for k, n in enumerate(motion.skeleton.names)}
    return 0.5 * (P[:, i[names[0]]] + P[:, i[names[1]]])


def test_root_motion_is_scaled_by_leg_length_so_strides_land():
    """A Mixamo-like rig 1.25 times our size, in centimetres: its hip joints travel 125 x 1.07 times
    as far (its legs are 1.07 times ours at the same height), and so do its feet."""
    names, parents, rest = mixamo()
    sk, rest_rotations = skeleton(names, parents, rest * 125.0, 8)
    m = walk()
    bone_map = map_skeleton(names, parents, rest)
    out = retarget(m, sk, bone_map, rest_rotations=rest_rotations)
    Pr = rest * 125.0
    i = {n: k for k, n in enumerate(names)}
    leg_t = np.mean([np.linalg.norm(Pr[i[bone_map[f"LowerLeg_{s}"]]] - Pr[i[bone_map[f"UpperLeg_{s}"]]])
                     + np.linalg.norm(Pr[i[bone_map[f"Foot_{s}"]]] - Pr[i[bone_map[f"LowerLeg_{s}"]]]) for s in "LR"])
    Pc = m.skeleton.rest_positions()
    ci = {n: k for k, n in enumerate(m.skeleton.names)}
    leg_c = np.mean([np.linalg.norm(Pc[ci[f"LowerLeg_{s}"]] - Pc[ci[f"UpperLeg_{s}"]])
                     + np.linalg.norm(Pc[ci[f"Foot_{s}"]] - Pc[ci[f"LowerLeg_{s}"]]) for s in "LR"])
    ratio = leg_t / leg_c
    assert 130 < ratio < 138 and root_scale(m.skeleton, sk, bone_map, rest_rotations) == pytest.approx(ratio)
    mid_t = _hip_mid(out, (bone_map["UpperLeg_L"], bone_map["UpperLeg_R"]))
    mid_c = _hip_mid(m, ("UpperLeg_L", "UpperLeg_R"))
    np.testing.assert_allclose(mid_t, ratio * mid_c, atol=1e-9)
    travel = lambda P: np.linalg.norm(P[-1, [0, 2]] - P[0, [0, 2]])  # noqa: E731
    assert travel(mid_c) > 1.5  # metres: the walk does travel
    foot_t = out.positions()[:, i[bone_map["Foot_L"]]]
    foot_c = m.positions()[:, ci["Foot_L"]]
    assert travel(foot_t) == pytest.approx(ratio * travel(foot_c), rel=0.02)
    # A scale given overrides the legs' ratio.
    half = retarget(m, sk, bone_map, rest_rotations=rest_rotations, scale=0.5 * ratio)
    np.testing.assert_allclose(_hip_mid(half, (bone_map["UpperLeg_L"], bone_map["UpperLeg_R"])), 0.5 * ratio * mid_c,
                               atol=1e-9)


@pytest.mark.parametrize("root_motion", ["translation", "heading"])
def test_a_root_bone_above_the_hips_carries_the_travel(root_motion):
    """The Unreal rig's root bone (at the floor, the hips' parent): it moves so the hips land where
    they belong; it keeps its rest orientation, or with "heading" turns with the body."""
    sk, rest, bone_map = target("unreal, facing -Z, root bone")
    m = walk()
    out = retarget(m, sk, bone_map, rest_rotations=rest, root_motion=root_motion)
    ratio = root_scale(m.skeleton, sk, bone_map, rest)
    mid_t = _hip_mid(out, (bone_map["UpperLeg_L"], bone_map["UpperLeg_R"]))
    np.testing.assert_allclose(mid_t, ratio * _hip_mid(m, ("UpperLeg_L", "UpperLeg_R")), atol=1e-9)
    root = out.rotations[:, 0]
    if root_motion == "translation":
        np.testing.assert_allclose(root, np.broadcast_to(np.eye(3), root.shape), atol=1e-12)
    else:  # the rig faces -Z at rest: its root turns half a turn plus the walk's heading
        heading = np.unwrap(m.heading())
        yaw = np.unwrap(np.arctan2((root @ [0, 0, 1.0])[:, 0], (root @ [0, 0, 1.0])[:, 2]))
        np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - heading - np.pi))), 0.0, atol=1e-9)
        assert np.ptp(heading) > np.radians(15)
    errors = direction_errors(out, bone_map, m, _no_feet(bone_pairs(bone_map)))
    assert max(errors.values()) < 2.0


def squat(frames=60):
    """Canonical knee bends with the feet planted: the ankles never move (IK of the canonical legs),
    the hips drop by up to 0.3 m and rise again, the toes rest 0.057 m above the floor."""
    m = walk()
    sk = m.skeleton
    i = {n: k for k, n in enumerate(sk.names)}
    l1, l2 = np.linalg.norm(sk.offsets[i["LowerLeg_L"]]), np.linalg.norm(sk.offsets[i["Foot_L"]])
    drop = 0.15 * (1 - np.cos(np.pi * np.arange(frames) / 30.0))
    # Thigh a and shin b from the vertical with the ankle below the hip: l1 sin a = l2 sin b.
    a = np.linspace(0, 1.4, 20001)
    b = np.arcsin(np.clip(l1 * np.sin(a) / l2, -1, 1))
    height = l1 * np.cos(a) + l2 * np.cos(b)
    a = np.interp(-(l1 + l2 - drop), -height, a)
    b = np.arcsin(l1 * np.sin(a) / l2)
    X = np.eye(3)[0]
    rot = np.broadcast_to(np.eye(3), (frames, sk.num_joints, 3, 3)).copy()
    for s, side in (("L", 1), ("R", -1)):
        rot[:, i[f"UpperLeg_{s}"]] = _rot(X, -a)
        rot[:, i[f"LowerLeg_{s}"]] = _rot(X, a + b)
        rot[:, i[f"Foot_{s}"]] = _rot(X, -b)
        rot[:, i[f"UpperArm_{s}"]] = _rot(np.eye(3)[2], np.full(frames, -1.2 * side))
    root = np.zeros((frames, 3))
    root[:, 1] = 0.057 - Motion(sk, rot, root, 30.0).positions()[:, i["Toes_L"], 1]
    return Motion(sk, rot, root, 30.0)


def test_planted_feet_stay_planted_on_a_rig_with_other_leg_lengths():
    """Knees 12 cm higher than ours in proportion (short thighs, long shins): matching the bones'
    directions alone slides the planted feet 17 cm through the squat; with the clean-up they hold
    still to well under a millimetre, at the rig's own resting heights (ankle 9 cm, ball 2 cm)."""
    from core.cleanup import CleanupConfig

    m = squat()
    P = m.positions()
    feet = [m.skeleton.names.index(n) for n in ("Foot_L", "Toes_L", "Foot_R", "Toes_R")]
    assert np.ptp(P[:, feet], axis=0).max() < 1e-6  # planted in the canonical motion
    names, parents, rest = mixamo()
    rest = rest.copy()
    rest[[k for k, n in enumerate(names) if n.endswith(("LeftLeg", "RightLeg"))], 1] += 0.12
    sk, rest_rotations = skeleton(names, parents, rest, 5)
    bone_map = map_skeleton(names, parents, rest)
    tj = [names.index(bone_map[s]) for s in ("Foot_L", "Toes_L", "Foot_R", "Toes_R")]
    raw = retarget(m, sk, bone_map, rest_rotations=rest_rotations).positions()[:, tj]
    assert np.ptp(raw, axis=0).max() > 0.1
    planted = retarget(m, sk, bone_map, rest_rotations=rest_rotations, cleanup=CleanupConfig(),
                       contacts=np.ones((m.num_frames, 4))).positions()[:, tj]
    assert np.ptp(planted, axis=0).max() < 5e-4
    np.testing.assert_allclose(planted[:, :, 1].mean(0), rest[tj, 1], atol=1e-3)


def test_a_bvh_of_another_skeleton_becomes_canonical_motion():
    """The CMU-shaped BVH (tests/synth.py; random poses, its own unit, a T-pose zero pose) on the
    canonical rig: its limbs point where the CMU limbs point."""
    bvh = synth.cmu_like_bvh(frames=12)
    sk, rotations, root = bvh.to_arrays()
    other = Motion(sk, rotations, root, bvh.fps)
    m = to_canonical(other, None, walk().skeleton)
    bone_map = map_skeleton(sk.names, sk.parents, sk.rest_positions())
    limbs = [p for chain in LIMBS.values() for p in zip(chain[:-1], chain[1:]) if not p[0].startswith("Foot")]
    err = direction_errors(other, bone_map, m, limbs)
    assert len(err) == 10 and max(err.values()) < 2.0, err
    assert m.skeleton is walk().skeleton
    # Its hip joints' midpoint travels as the CMU's does, divided by the ratio of leg lengths.
    ratio = root_scale(m.skeleton, sk, bone_map)
    mid = _hip_mid(other, (bone_map["UpperLeg_L"], bone_map["UpperLeg_R"]))
    np.testing.assert_allclose(_hip_mid(m, ("UpperLeg_L", "UpperLeg_R")), mid / ratio, atol=1e-9)


def test_bad_inputs_raise_retarget_errors():
    sk, rest, bone_map = target("mixamo, A-pose, rolled")
    m = walk()
    with pytest.raises(RetargetError, match="lacks: 'nope'"):
        retarget(m, sk, bone_map.with_bone("Head", "nope"), rest_rotations=rest)
    with pytest.raises(RetargetError, match="leaves Hand_L empty"):
        retarget(m, sk, bone_map.with_bone("Hand_L", None), rest_rotations=rest)
    with pytest.raises(RetargetError, match="not below"):
        retarget(m, sk, bone_map.with_bone("Shoulder_L", None).with_bone("Hand_L", "mixamorig:LeftShoulder"),
                 rest_rotations=rest)
    with pytest.raises(RetargetError, match="root_motion"):
        retarget(m, sk, bone_map, rest_rotations=rest, root_motion="hips")
    with pytest.raises(RetargetError, match="not on the canonical rig"):
        retarget(retarget(m, sk, bone_map, rest_rotations=rest), sk, bone_map)
    with pytest.raises(RetargetError, match="rest_rotations"):
        retarget(m, sk, bone_map, rest_rotations=np.eye(3))
