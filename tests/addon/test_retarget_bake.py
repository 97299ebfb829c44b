"""Baking onto the user's own rig (headless): Rigify's meta-rig and a Mixamo-named A-pose rig with
odd bone rolls are mapped automatically, the motion is retargeted and keyed into a new action,
and what the evaluated pose shows is the canonical motion's bone directions.

The direction check is :mod:`core.retarget`'s promise seen through Blender: for each pair of
consecutive mapped slots down a chain, the world direction between their bones' evaluated heads
equals the source canonical joints' direction within 2 degrees (core's own figure on these rigs
is under 0.001 degree, ``benchmarks/results/retarget.json``; the 2 degrees is the brief's bound).
Foot -> toe pairs are left out: the retargeter keeps each rig's own rest foot pitch.
"""

from __future__ import annotations

import types

import bpy
import numpy as np
import pytest
from mathutils import Vector

import diffusionphase_addon as addon
import diffusionphase_addon.bake as bake_mod
from diffusionphase_addon import generate as gen_mod
from diffusionphase_addon import rig as rig_mod
from diffusionphase_addon import ui
from core.retarget import LIMBS, BoneMap
from synth import mixamo_rig_bvh
from mock_layout import MockLayout
from diffusionphase_addon.bake import action_fcurves

TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
FEET = {("Foot_L", "Toes_L"), ("Foot_R", "Toes_R")}


# --- rigs ----------------------------------------------------------------------------------------

def metarig():
    """Rigify's human meta-rig (159 bones), added headless."""
    bpy.ops.preferences.addon_enable(module="rigify")
    assert bpy.ops.object.armature_human_metarig_add() == {"FINISHED"}
    return bpy.context.active_object


def edit_armature(name, heads, parents, rolls=None):
    """An armature from bone heads (Blender axes), each tail at its first child (leaves: along
    the incoming bone), rolls in radians."""
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    names = list(heads)
    with bpy.context.temp_override(active_object=obj, object=obj):
        bpy.ops.object.mode_set(mode="EDIT")
        made = {}
        for n in names:
            kids = [k for k in names if parents[k] == n]
            h = np.asarray(heads[n])
            if kids:
                t = np.asarray(heads[kids[0]])
            else:
                p = parents[n]
                d = h - np.asarray(heads[p]) if p else np.array([0.0, 0.0, 1.0])
                t = h + 0.5 * d
            eb = data.edit_bones.new(n)
            eb.head, eb.tail = Vector(h), Vector(t)
            if rolls is not None:
                eb.roll = rolls[n]
            made[n] = eb
        for n in names:
            if parents[n]:
                made[n].parent = made[parents[n]]
        bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def mixamo_armature():
    """A Mixamo-named rig (``mixamorig:``), arms 45 degrees down, 1.8 m, every bone rolled at
    random: tests/synth.py's rig, its centimetres as metres."""
    bvh = mixamo_rig_bvh(45.0)
    pos = np.zeros((len(bvh.names), 3))
    for j, p in enumerate(bvh.parents):
        pos[j] = bvh.offsets[j] + (pos[p] if p >= 0 else 0.0)
    pos = (pos * 0.01) @ TO_BLENDER.T
    rng = np.random.default_rng(7)
    heads = {n: pos[j] for j, n in enumerate(bvh.names)}
    parents = {n: (bvh.names[p] if p >= 0 else None) for n, p in zip(bvh.names, bvh.parents)}
    return edit_armature("Mixamo", heads, parents, {n: rng.uniform(-np.pi, np.pi) for n in bvh.names})


def three_bones():
    heads = {"a": (0, 0, 0), "b": (0, 0, 1), "c": (0, 0, 2)}
    return edit_armature("Stick", heads, {"a": None, "b": "a", "c": "b"})


# --- checks --------------------------------------------------------------------------------------

def slot_pairs(bone_map, skip=FEET):
    pairs = []
    for chain in [("Hips", "Spine", "Chest", "Neck", "Head")] + list(LIMBS.values()):
        filled = [s for s in chain if bone_map[s] is not None]
        pairs += [p for p in zip(filled[:-1], filled[1:]) if p not in skip]
    return pairs


def worst_angle(obj, bone_map, source, frame_start=1, frames=None, slots=None):
    """Largest angle (degrees) between evaluated rig bone directions and the source's."""
    scene = bpy.context.scene
    names = source.skeleton.names
    pairs = [p for p in slot_pairs(bone_map) if slots is None or set(p) <= set(slots)]
    worst = 0.0
    for f in frames if frames is not None else range(source.num_frames):
        scene.frame_set(frame_start + f)
        P = source.positions()[f] @ TO_BLENDER.T
        for a, b in pairs:
            vt = np.array(obj.pose.bones[bone_map[b]].head) - np.array(obj.pose.bones[bone_map[a]].head)
            vc = P[names.index(b)] - P[names.index(a)]
            cos = vt @ vc / np.linalg.norm(vt) / np.linalg.norm(vc)
            worst = max(worst, float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))))
    return worst


def keyed_bone_names(action):
    return {fc.data_path.split('"')[1] for fc in action_fcurves(action)}


def all_keys(action):
    """Every F-curve's keys: ``{(data path, index): flat (frame, value, frame, value, ...)}``."""
    out = {}
    for fc in action_fcurves(action):
        co = np.zeros(2 * len(fc.keyframe_points))
        fc.keyframe_points.foreach_get("co", co)
        out[fc.data_path, fc.array_index] = co
    return out


@pytest.fixture
def registered():
    addon.register()
    yield bpy.context.scene
    addon.unregister()


# --- the baker -----------------------------------------------------------------------------------

@pytest.mark.parametrize("make, family", [(metarig, "rigify"), (mixamo_armature, "mixamo")])
def test_a_rig_is_mapped_and_keyed_to_the_canonical_directions(registered, make, family, motion):
    obj = make()
    modes = {pb.name: pb.rotation_mode for pb in obj.pose.bones}
    rig = rig_mod.read_rig(obj)
    bone_map = rig_mod.auto_map(obj, rig)
    assert bone_map.family == family and not bone_map.unfilled
    action = rig_mod.retarget_and_bake(obj, motion, "retargeted", frame_start=5)
    assert obj.animation_data.action == action and (bpy.context.scene.frame_start,
                                                    bpy.context.scene.frame_end) == (5, 5 + motion.num_frames - 1)
    assert worst_angle(obj, bone_map, motion, frame_start=5) < 2.0
    # Only the mapped bones and the chains between them are keyed: no finger, face or end bone.
    keyed = keyed_bone_names(action)
    allowed = {rig.names[j] for j in rig_mod.keyed_bones(rig, bone_map)}
    assert set(bone_map.filled.values()) <= keyed <= allowed
    untouched = [b.name for b in obj.data.bones if b.name not in allowed]
    assert untouched and not keyed & set(untouched)
    # Each keyed bone is keyed in its own rotation mode (Euler stays Euler), and keeps it.
    curves = {k[0] for k in all_keys(action)}
    for n in keyed:
        euler = modes[n] in bake_mod.EULER_MODES
        assert obj.pose.bones[n].rotation_mode == (modes[n] if euler else "QUATERNION")
        assert (f'pose.bones["{n}"].rotation_euler' in curves) == euler
        assert (f'pose.bones["{n}"].rotation_quaternion' in curves) != euler


@pytest.mark.parametrize("make", [metarig, mixamo_armature])
def test_the_keyed_pose_is_cores_retargeted_motion(registered, make, motion):
    """Every bone's evaluated head (root travel included, unkeyed bones following their parents)
    is the FK of ``core.retarget.retarget``'s motion on the skeleton read from the rig."""
    from core.retarget import retarget

    obj = make()
    rig = rig_mod.read_rig(obj)
    out = retarget(motion, rig.skeleton, rig_mod.auto_map(obj, rig), rest_rotations=rig.rest_rotations)
    rig_mod.bake_retargeted(obj, out, rig, rig_mod.auto_map(obj, rig), "retargeted")
    P = out.positions() @ TO_BLENDER.T                                    # (T, J, 3), Blender axes
    for f in (0, motion.num_frames // 2, motion.num_frames - 1):
        bpy.context.scene.frame_set(1 + f)
        heads = np.array([np.array(obj.pose.bones[n].head) for n in rig.names])
        np.testing.assert_allclose(heads, P[f], atol=1e-4)


def test_the_rolls_and_the_rest_pose_are_read_as_cores_recipe(registered):
    """Rest FK of the read skeleton (our axes) lands on Blender's bone heads, and each bone's
    world rest frame from ``rest_rotations`` is its ``matrix_local``."""
    from core.skeleton import forward_kinematics

    obj = mixamo_armature()
    rig = rig_mod.read_rig(obj)
    P, G = forward_kinematics(rig.skeleton, rig.rest_rotations[None], rig.skeleton.offsets[0][None])
    for j, n in enumerate(rig.names):
        bone = obj.data.bones[n]
        np.testing.assert_allclose(TO_BLENDER @ P[0, j], np.array(bone.head_local), atol=1e-5)
        np.testing.assert_allclose(TO_BLENDER @ G[0, j], np.array(bone.matrix_local.to_3x3()), atol=1e-5)


def test_a_failing_bake_puts_the_rig_back(registered, motion, helpers, monkeypatch):
    obj = mixamo_armature()
    before = helpers.snapshot()
    modes = [pb.rotation_mode for pb in obj.pose.bones]

    def broken(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(bake_mod, "_add_fcurve", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        rig_mod.retarget_and_bake(obj, motion, "retargeted")
    assert helpers.snapshot() == before and [pb.rotation_mode for pb in obj.pose.bones] == modes
    assert not bpy.data.actions


# --- Generate & Bake -----------------------------------------------------------------------------

@pytest.fixture
def ready(registered, tiny_generator):
    gen_mod.set_generator(tiny_generator)
    scene = registered
    scene.render.fps, scene.render.fps_base = 30, 1.0
    seg = scene.diffusionphase.segments.add()
    seg.prompt, seg.seconds = "walk forward", 1.0
    yield scene
    gen_mod.set_generator(None)


def _other_action(obj, bone):
    """An action of the user's on ``obj``, keyed on ``bone``, kept by a fake user."""
    obj.animation_data_create()
    pb = obj.pose.bones[bone]
    pb.rotation_mode = "QUATERNION"
    for f, w in ((1, 1.0), (10, 0.7)):
        pb.rotation_quaternion = (w, 0.3, 0.0, 0.0)
        pb.keyframe_insert("rotation_quaternion", frame=f)
    action = obj.animation_data.action
    action.name, action.use_fake_user = "users walk", True
    return action


@pytest.mark.parametrize("make", [metarig, mixamo_armature])
def test_generate_and_bake_onto_a_users_rig(ready, make, tiny_generator):
    from core.synthesis import SynthesisOptions, generate

    scene = ready
    obj = make()
    mine = _other_action(obj, obj.data.bones[0].name)
    mine_keys = all_keys(mine)
    scene.diffusionphase.target = obj
    scene.diffusionphase.cleanup = False
    n_objects = len(bpy.data.objects)
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    action = obj.animation_data.action
    assert action != mine and action.name == "walk forward"
    assert len(bpy.data.objects) == n_objects  # no DiffusionPhase armature built
    assert scene.diffusionphase.target == obj
    # The user's action is as it was.
    assert mine.name in bpy.data.actions and all_keys(mine).keys() == mine_keys.keys()
    assert all(np.array_equal(all_keys(mine)[k], v) for k, v in mine_keys.items())
    ref = generate([("walk forward", 1.0)], SynthesisOptions(fps=30.0, seed=0, cleanup=False), tiny_generator).motion
    bone_map = rig_mod.auto_map(obj)
    assert worst_angle(obj, bone_map, ref, frames=(0, 10, ref.num_frames - 1)) < 2.0
    # The map it went by is now the rig's: the panel shows it, the next bake goes by it.
    assert rig_mod.stored_map(obj).filled == bone_map.filled


def test_generate_and_bake_with_the_feet_cleaned_up(ready, tiny_generator):
    """Clean Up Feet on: the legs are the clean-up's (IK), the rest still follows the motion."""
    from core.synthesis import SynthesisOptions, generate

    obj = mixamo_armature()
    ready.diffusionphase.target = obj
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    ref = generate([("walk forward", 1.0)], SynthesisOptions(fps=30.0, seed=0), tiny_generator).motion
    upper = ("Hips", "Spine", "Chest", "Neck", "Head") + LIMBS["Arm_L"] + LIMBS["Arm_R"]
    assert worst_angle(obj, rig_mod.auto_map(obj), ref, frames=(0, 15), slots=upper) < 2.0


def test_a_stored_map_is_what_generate_and_bake_goes_by(ready):
    obj = mixamo_armature()
    ready.diffusionphase.target = obj
    assert bpy.ops.diffphase.auto_map() == {"FINISHED"}
    for item in obj.diffusionphase_rig.slots:  # the left toes are not the map's any more
        if item.slot == "Toes_L":
            item.bone = ""
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    keyed = keyed_bone_names(obj.animation_data.action)
    assert "mixamorig:LeftToeBase" not in keyed and "mixamorig:RightToeBase" in keyed


def test_an_unmappable_rig_is_refused_in_one_short_line(ready, helpers):
    obj = three_bones()
    ready.diffusionphase.target = obj
    before = helpers.snapshot(ready)
    with pytest.raises(RuntimeError) as err:
        bpy.ops.diffphase.generate_bake()
    message = str(err.value).strip().removeprefix("Error: ").strip()
    assert len(message) < 200 and "'Stick'" in message and "UpperLeg_L" in message
    assert "\n" not in message
    assert helpers.snapshot(ready) == before and obj.animation_data is None
    assert bpy.ops.diffphase.auto_map.poll() and len(obj.diffusionphase_rig.slots) == 0


# --- the map in the panel ------------------------------------------------------------------------

def test_auto_map_and_presets_round_trip(registered, tmp_path):
    obj = metarig()
    registered.diffusionphase.target = obj
    assert bpy.ops.diffphase.auto_map() == {"FINISHED"}
    auto = rig_mod.stored_map(obj)
    assert auto.family == "rigify" and auto.bones == rig_mod.auto_map(obj).bones
    for item in obj.diffusionphase_rig.slots:  # an edit: no bone for the neck
        if item.slot == "Neck":
            item.bone = ""
    edited = rig_mod.stored_map(obj)
    assert edited.family == "custom" and edited.unfilled == ("Neck",)
    path = str(tmp_path / "metarig.json")
    assert bpy.ops.diffphase.save_map_preset(filepath=path) == {"FINISHED"}
    assert BoneMap.load(path).bones == edited.bones
    assert bpy.ops.diffphase.auto_map() == {"FINISHED"}
    assert rig_mod.stored_map(obj).bones == auto.bones
    assert bpy.ops.diffphase.load_map_preset(filepath=path) == {"FINISHED"}
    loaded = rig_mod.stored_map(obj)
    assert loaded.bones == edited.bones and loaded.family == edited.family


def test_a_preset_for_another_rig_is_refused(registered, tmp_path):
    obj = mixamo_armature()
    registered.diffusionphase.target = obj
    path = str(tmp_path / "rigify.json")
    BoneMap({"Hips": "spine", "UpperLeg_L": "thigh.L"}).save(path)
    with pytest.raises(RuntimeError, match="lacks: 'spine', 'thigh.L'"):
        bpy.ops.diffphase.load_map_preset(filepath=path)
    assert len(obj.diffusionphase_rig.slots) == 0




def test_the_panel_lists_the_slots_with_bone_search_and_warns_of_empty_ones(registered, monkeypatch, helpers):
    monkeypatch.setattr(addon, "core_status", lambda: (True, ""))
    obj = mixamo_armature()
    settings = registered.diffusionphase
    settings.target = obj
    log = []
    ui.DIFFPHASE_PT_main.draw(types.SimpleNamespace(layout=MockLayout(log)), bpy.context)
    assert ("operator", ("diffphase.auto_map",), {"icon": "AUTO"}) in log
    # Before anything is stored the panel shows the automatic map the bake would go by.
    labels = [kw.get("text", "") for name, _, kw in log if name == "label"]
    assert "Automatic map: 21 of 21 slots (mixamo)" in labels and not len(obj.diffusionphase_rig.slots)
    bpy.ops.diffphase.auto_map()
    obj.diffusionphase_rig.show_map = True
    for item in obj.diffusionphase_rig.slots:
        if item.slot == "Toes_R":
            item.bone = ""
    log.clear()
    ui.DIFFPHASE_PT_main.draw(types.SimpleNamespace(layout=MockLayout(log)), bpy.context)
    searches = [(kw.get("text"), args[1]) for name, args, kw in log if name == "prop_search"]
    assert len(searches) == 21 and searches[0] == ("Hips", "bone")
    labels = [kw.get("text", "") for name, _, kw in log if name == "label"]
    assert "No bone for Toes_R" in labels and "20 of 21 slots (custom)" in labels
    # Our own rig shows no map: it is baked directly.
    from diffusionphase_addon.armature import build_armature

    settings.target = build_armature(bpy.context, helpers.bandai_like_skeleton())
    log.clear()
    ui.DIFFPHASE_PT_main.draw(types.SimpleNamespace(layout=MockLayout(log)), bpy.context)
    assert not [1 for name, *_ in log if name == "prop_search"]


def test_a_failure_after_the_bake_onto_a_users_rig_changes_nothing(ready, helpers, monkeypatch):
    obj = metarig()
    mine = _other_action(obj, "spine")
    ready.diffusionphase.target = obj
    before = helpers.snapshot(ready)

    def broken(scene):
        raise RuntimeError("markers failed")

    monkeypatch.setattr(gen_mod, "sync_markers", broken)
    with pytest.raises(RuntimeError, match="markers failed"):
        bpy.ops.diffphase.generate_bake()
    assert helpers.snapshot(ready) == before and obj.animation_data.action == mine
    assert rig_mod.stored_map(obj) is None


def test_the_feet_are_planted_once_on_the_users_rig_by_the_models_contact_rule(ready, tiny_generator, monkeypatch):
    """Clean Up Feet on a user's rig: the synthesis leaves the feet alone, the retargeter plants
    them on the rig's own legs, with contacts found by the model's calibrated rule."""
    import core.cleanup as cleanup_mod
    from core.contacts import ContactRule

    calls, rules = [], []
    real_clean, real_detect = cleanup_mod.clean_up, cleanup_mod.detect_contacts

    def clean(motion, *a, **k):
        calls.append(motion.skeleton.num_joints)
        return real_clean(motion, *a, **k)

    def detect(*a, rule=None, **k):
        rules.append(rule)
        return real_detect(*a, rule=rule, **k)

    monkeypatch.setattr(cleanup_mod, "clean_up", clean)
    monkeypatch.setattr(cleanup_mod, "detect_contacts", detect)
    monkeypatch.setattr("core.retarget.clean_up", clean)
    rule = ContactRule(rest=(0.1, 0.05, 0.1, 0.05))
    monkeypatch.setattr(tiny_generator.autoencoder, "contact_rule", rule)
    ready.diffusionphase.target = mixamo_armature()
    ready.diffusionphase.cleanup = True
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    assert len(calls) == 1 and rules == [rule]


def test_a_path_is_followed_on_a_users_rig(ready, monkeypatch, tiny_generator):
    """The segment's Path on a retargeted rig: the curve is read in the rig's axes, the retarget's
    root scale undone, so the rig's hips go along the curve."""
    import core.paths as core_paths
    from core.paths import distance_to_polyline

    monkeypatch.setattr(core_paths, "decoded_speed", lambda gen, prompt, cycle, seed, guidance=None: 1.3 / cycle)
    scene = ready
    obj = mixamo_armature()
    data = bpy.data.curves.new("Route", "CURVE")
    spline = data.splines.new("POLY")
    spline.points.add(2)
    pts = [(0.0, 0.0), (0.0, -4.0), (3.0, -4.0)]
    for p, (x, y) in zip(spline.points, pts):
        p.co = (x, y, 0.0, 1.0)
    curve = bpy.data.objects.new("Route", data)
    scene.collection.objects.link(curve)
    seg = scene.diffusionphase.segments[0]
    seg.path = curve
    scene.diffusionphase.target = obj
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    hips = obj.pose.bones[rig_mod.auto_map(obj)["Hips"]]
    n = int(round(seg.seconds * scene.render.fps))
    track = []
    for f in range(scene.diffusionphase.frame_start, scene.diffusionphase.frame_start + n):
        scene.frame_set(f)
        track.append(np.array(obj.matrix_world @ hips.head)[:2])
    d = distance_to_polyline(np.array(track), np.array(pts))
    assert d.mean() < 0.2 and d.max() < 0.6, (d.mean(), d.max())
    np.testing.assert_allclose(track[-1], pts[-1], atol=0.15)
