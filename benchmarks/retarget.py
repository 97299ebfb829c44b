"""How faithfully does :func:`core.retarget.retarget` move generated motion onto other rigs, and how fast?

Generated motion (the shipped models, :func:`core.synthesis.generate`, 30 fps, seed 0: a walk, a run
and a wave) is retargeted onto

* **mixamo**: a Mixamo-named rig (``mixamorig:``), arms 45 degrees down (A-pose), every bone rolled at
  random (its rest pose is ``rest_rotations``, not the identity);
* **unreal**: an Unreal mannequin (root at the floor, five spine bones, twist and IK bones, facing
  -Z), A-pose, rolled at random;
* **rigify**: Blender's own Rigify human meta-rig (``armature_human_metarig_add`` in headless
  ``bpy``), read by the add-on's own reader (``diffusionphase_addon.rig.read_rig``) (skipped, with the reason in the JSON, where ``bpy`` or
  Rigify is missing);
* **rigify-generated**: the rig Rigify generates from that meta-rig (``pose.rigify_generate``,
  headless), read as its ``ORG-`` skeleton and baked onto its FK controls
  (``diffusionphase_addon.controls``);
* **canonical**: the canonical rig itself, a control (nothing should change);
* **accad**: the skeleton of one ACCAD BVH from ``shared/data/extra-motion.tar.xz`` (read into memory,
  never unpacked; centimetres, its zero pose as rest).

Per rig and motion: the angle (degrees) between each mapped bone's world direction (joint to next
mapped joint down the chain, by slot) in the source canonical motion and in the retargeted one --
mean over bones and frames and the worst; the feet (ankle to ball) separately, since the retargeter
keeps each rig's own rest foot pitch (an offset constant over the clip: its spread over frames is
reported too); and the foot slide the transfer adds: the horizontal speed (m/s, target units divided
by :func:`core.retarget.root_scale`, i.e. at the canonical size) of the target's foot and toe joints
on the frames where the source's joint is planted (:func:`core.contacts.contact_mask` with the
shipped autoencoder's ``contact_rule``), against the source's own, with ``retarget``'s clean-up off
and on.  Timing: retargeting a 60 s walk at 30 fps (best of three), and, where ``bpy`` works,
baking it as keyframes onto the Rigify meta-rig and the generated rig with the add-on's own bake
(``diffusionphase_addon.rig.bake_retargeted``: the meta-rig's mapped bones and their ancestors, the
generated rig's FK controls), the meta-rig's keyed pose checked against the retargeted joint
positions; and the baked walk's bone directions as Blender evaluates them (the generated rig's
``DEF-`` bones, which only its constraints move) against the source's.

    .venv/bin/python benchmarks/retarget.py [--accad Male1_B03_Walk1.bvh] [--out ...]

writes ``benchmarks/results/retarget.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tarfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.bvh import parse_bvh  # noqa: E402
from core.cleanup import CleanupConfig  # noqa: E402
from core.contacts import contact_mask  # noqa: E402
from core.features import contact_joints  # noqa: E402
from core.motion import Motion  # noqa: E402
from core.retarget import LIMBS, map_skeleton, retarget, root_scale  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))
import rigs  # noqa: E402 -- the scripted Mixamo and Unreal rigs of tests/rigs.py
from reporting import write_results  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ARCHIVE = os.path.join(os.path.dirname(ROOT), "shared", "data", "extra-motion.tar.xz")
MOTIONS = [("walk", "a person walks forward", 8.0), ("run", "a person runs forward", 6.0),
           ("wave", "a person waves with the right hand", 6.0)]
LONG = ("walk 60 s", "a person walks forward", 60.0)
FEET = (("Foot_L", "Toes_L"), ("Foot_R", "Toes_R"))
CONTACT_SLOTS = ("Foot_L", "Toes_L", "Foot_R", "Toes_R")  # core.features.contact_joints order
#: ours -> Blender axes (as diffusionphase_addon.armature.AXIS_CHANGE; copied so no bpy is needed here)
AXIS_CHANGE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


# --- scripted rigs (tests/rigs.py, the retargeting tests' own) -----------------------------------

def scripted(make, seed):
    """A scripted rig with every bone rolled at random: its target dict."""
    names, parents, rest = make()
    sk, rest_rotations = rigs.skeleton(names, parents, rest, roll_seed=seed)
    return {"skeleton": sk, "rest_rotations": rest_rotations, "bone_map": map_skeleton(names, parents, rest)}


# --- Rigify (bpy) ------------------------------------------------------------------------------

def rigify_metarig():
    """The Rigify human meta-rig as ``(target dict, armature object)``; raises where bpy or Rigify fails."""
    import bpy  # only here: the module imports without Blender

    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    bpy.ops.preferences.addon_enable(module="rigify")
    if bpy.ops.object.armature_human_metarig_add() != {"FINISHED"}:
        raise RuntimeError("armature_human_metarig_add did not finish")
    obj = bpy.context.active_object
    if obj is None or obj.type != "ARMATURE":
        raise RuntimeError(f"armature_human_metarig_add left {obj!r} active, not an armature")
    from diffusionphase_addon.rig import read_rig  # the add-on's own reader

    rig = read_rig(obj)
    heads = rig.skeleton.rest_positions()
    target = {"skeleton": rig.skeleton, "rest_rotations": rig.rest_rotations, "rig": rig,
              "bone_map": map_skeleton(rig.names, rig.skeleton.parents, heads)}
    return target, obj


def bake_on_rigify(obj, motion: Motion, target: dict) -> dict:
    """Time the add-on's bake (``diffusionphase_addon.rig.bake_retargeted``) of a motion retargeted
    onto the meta-rig, and check the keyed pose's bone heads against the retargeted joints."""
    import bpy

    from diffusionphase_addon.rig import bake_retargeted

    sk = motion.skeleton
    t0 = time.perf_counter()
    action = bake_retargeted(obj, motion, target["rig"], target["bone_map"], "retarget_bench")
    seconds = time.perf_counter() - t0
    P = motion.positions()
    scene = bpy.context.scene
    C = AXIS_CHANGE
    keyed = {fc.data_path.split('"')[1] for fc in action.layers[0].strips[0].channelbags[0].fcurves}
    worst = 0.0
    for f in np.linspace(0, motion.num_frames - 1, 5).astype(int):
        scene.frame_set(int(scene.frame_start + f))
        bones = [pb for pb in obj.pose.bones if pb.name in keyed]
        heads = np.array([C.T @ np.array(pb.head) for pb in bones])
        order = [sk.names.index(pb.name) for pb in bones]
        worst = max(worst, float(np.abs(heads - P[f, order]).max()))
    return {"seconds": seconds, "fcurves": len(action.layers[0].strips[0].channelbags[0].fcurves),
            "frames": motion.num_frames, "bones": sk.num_joints, "keyed_bones": len(keyed),
            "worst_head_error_m": worst}


def rigify_generated(metarig_obj):
    """The rig Rigify generates from the meta-rig (``pose.rigify_generate``, headless), read by the
    add-on as its ``ORG-`` skeleton with its FK controls: ``(target dict, armature object)``."""
    import bpy

    bpy.context.view_layer.objects.active = metarig_obj
    if bpy.ops.pose.rigify_generate() != {"FINISHED"}:
        raise RuntimeError("pose.rigify_generate did not finish")
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o is not metarig_obj and "rig_id" in o.data)
    from diffusionphase_addon.rig import read_rig

    rig = read_rig(obj)
    if rig.controls is None:
        raise RuntimeError("the generated rig was not recognised as a control rig")
    target = {"skeleton": rig.skeleton, "rest_rotations": rig.rest_rotations, "rig": rig,
              "bone_map": map_skeleton(rig.names, rig.skeleton.parents, rig.skeleton.rest_positions())}
    return target, obj


def baked_angles(obj, source: Motion, out: Motion, target: dict, deform_prefix: str | None = None,
                 step: int = 2) -> dict:
    """Bake ``out`` (``source`` retargeted onto the rig) with the add-on's own bake, then compare
    the *evaluated* bones' world directions in Blender (constraints and all) with the source's, on
    every ``step``-th frame.  ``deform_prefix``: compare these bones instead of the mapped ones
    (a generated Rigify rig: the ``DEF-`` twins of its ``ORG-`` bones, what the mesh follows)."""
    import bpy

    from diffusionphase_addon.rig import bake_retargeted

    bm = target["bone_map"]
    t0 = time.perf_counter()
    action = bake_retargeted(obj, out, target["rig"], bm, "retarget_bench_angles")
    bake_s = time.perf_counter() - t0
    bone = {s: (deform_prefix + b[4:] if deform_prefix else b) for s, b in bm.filled.items()}
    scene = bpy.context.scene
    C = target["rig"].axes
    Pc, ci = source.positions(), {n: i for i, n in enumerate(source.skeleton.names)}
    per = {f"{a}-{b}": [] for a, b in bone_pairs(bm)}
    for f in range(0, out.num_frames, step):
        scene.frame_set(scene.frame_start + f)
        for a, b in bone_pairs(bm):
            vt = C.T @ (np.array(obj.pose.bones[bone[b]].head) - np.array(obj.pose.bones[bone[a]].head))
            vc = Pc[f, ci[b]] - Pc[f, ci[a]]
            cos = vt @ vc / np.linalg.norm(vt) / np.linalg.norm(vc)
            per[f"{a}-{b}"].append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    keyed = {fc.data_path.split('"')[1] for fc in action.layers[0].strips[0].channelbags[0].fcurves}
    bpy.data.actions.remove(action)
    allb = np.concatenate([np.asarray(v) for v in per.values()])
    return {"frames_checked": len(range(0, out.num_frames, step)), "compared": "DEF- bones" if deform_prefix else "mapped bones",
            "mean_deg": float(allb.mean()), "worst_deg": float(allb.max()),
            "worst_bone": max(per, key=lambda k: max(per[k])), "keyed_bones": sorted(keyed), "bake_seconds": bake_s}


def bake_60s(obj, motion: Motion, target: dict) -> dict:
    """Time the add-on's bake of a 60 s motion retargeted onto the rig."""
    from diffusionphase_addon.rig import bake_retargeted

    t0 = time.perf_counter()
    action = bake_retargeted(obj, motion, target["rig"], target["bone_map"], "retarget_bench_60s")
    seconds = time.perf_counter() - t0
    return {"seconds": seconds, "frames": motion.num_frames,
            "fcurves": len(action.layers[0].strips[0].channelbags[0].fcurves)}


# --- ACCAD -------------------------------------------------------------------------------------

def accad_skeleton(member: str | None):
    """The skeleton of one ACCAD BVH (read from the archive into memory)."""
    from core.retarget import bvh_motion

    with tarfile.open(ARCHIVE, "r:xz") as tar:
        names = sorted(m.name for m in tar.getmembers() if "/accad/" in m.name and m.name.endswith(".bvh"))
        if not names:
            raise RuntimeError(f"no ACCAD BVH in {ARCHIVE}")
        want = [n for n in names if member and n.endswith(member)] or [n for n in names if "Walk" in n] or names
        name = want[0]
        text = tar.extractfile(name).read().decode("utf-8", "replace")
    bvh = parse_bvh(text, name)
    sk = bvh_motion(bvh).skeleton
    bone_map = map_skeleton(sk.names, sk.parents, sk.rest_positions())
    return {"skeleton": sk, "rest_rotations": None, "bone_map": bone_map}, os.path.basename(name)


# --- measures ----------------------------------------------------------------------------------

def bone_pairs(bone_map):
    """``(slot a, slot b)``: consecutive filled slots down each chain (no feet) -- the mapped bones."""
    pairs = []
    for chain in [("Hips", "Spine", "Chest", "Neck", "Head")] + list(LIMBS.values()):
        filled = [s for s in chain if bone_map[s] is not None]
        pairs += [p for p in zip(filled[:-1], filled[1:]) if p not in FEET]
    return pairs


def angles(target_motion, bone_map, source, pairs):
    """``{"a-b": (T,) degrees}`` between target and source world bone directions (tests/rigs.py)."""
    return {f"{a}-{b}": v for (a, b), v in rigs.direction_angles(target_motion, bone_map, source, pairs).items()}


def planted_speed(P, fps, joints, mask, scale=1.0):
    """Mean horizontal speed (m/s at canonical size) of ``joints`` of ``P (T, J, 3)`` on frames where
    ``mask (T, C)`` is set."""
    v = np.gradient(P[:, list(joints)][..., [0, 2]], axis=0) * fps / scale
    speed = np.linalg.norm(v, axis=-1)
    return float(speed[mask].mean()) if mask.any() else float("nan")


def measure(target, source, mask, config):
    sk, rest, bone_map = target["skeleton"], target["rest_rotations"], target["bone_map"]
    scale = root_scale(source.skeleton, sk, bone_map, rest)
    tj = [sk.names.index(bone_map[s]) for s in CONTACT_SLOTS]
    src = planted_speed(source.positions(), source.fps, contact_joints(source.skeleton), mask)
    row = {"source_slide_m_s": src}
    for label, cleanup in (("off", None), ("on", config)):
        out = retarget(source, sk, bone_map, rest_rotations=rest, cleanup=cleanup,
                       contacts=None if cleanup is None else mask.astype(np.float64))
        slide = planted_speed(out.positions(), out.fps, tj, mask, scale)
        row[f"slide_cleanup_{label}_m_s"] = slide
        row[f"slide_added_cleanup_{label}_m_s"] = slide - src
        bones = angles(out, bone_map, source, bone_pairs(bone_map))
        feet = angles(out, bone_map, source, FEET)
        allb = np.concatenate(list(bones.values()))
        row[f"angle_cleanup_{label}"] = {
            "mean_deg": float(allb.mean()), "worst_deg": float(allb.max()),
            "worst_bone": max(bones, key=lambda k: bones[k].max()),
            "feet_mean_deg": float(np.mean([a.mean() for a in feet.values()])) if feet else None,
            "feet_worst_deg": float(max(a.max() for a in feet.values())) if feet else None,
            "feet_spread_deg": float(max(np.ptp(a) for a in feet.values())) if feet else None,
            "per_bone_worst_deg": {k: float(v.max()) for k, v in bones.items()}}
    row["root_scale"] = scale
    return row


def time_retarget(target, motion, repeats=3):
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = retarget(motion, target["skeleton"], target["bone_map"], rest_rotations=target["rest_rotations"])
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--accad", default=None, help="ACCAD file name in the archive (default: the first walk)")
    ap.add_argument("--out", default="benchmarks/results/retarget.json")
    args = ap.parse_args()
    t_start = time.perf_counter()

    from core.generator import PhaseGenerator
    from core.synthesis import Segment, SynthesisOptions, generate

    gen = PhaseGenerator.shipped()
    rule = gen.autoencoder.contact_rule
    if rule is None:
        raise SystemExit("the shipped autoencoder carries no contact rule")
    opts = SynthesisOptions(fps=30.0, seed=0)
    motions = {}
    for key, prompt, seconds in MOTIONS + [LONG]:
        t0 = time.perf_counter()
        motions[key] = generate([Segment(prompt, seconds)], opts, gen).motion
        print(f"generated {key!r}: {motions[key].num_frames} frames in {time.perf_counter() - t0:.1f} s")
    canon = motions["walk"].skeleton
    cj = contact_joints(canon)
    masks = {k: contact_mask(m.positions(), m.fps, cj, rule) for k, m in motions.items()}
    config = CleanupConfig()

    targets, skipped, rigify_obj = {}, {}, None
    # Control: the canonical rig itself (the transfer should add nothing there).
    targets["canonical"] = {"skeleton": canon, "rest_rotations": None,
                            "bone_map": map_skeleton(canon.names, canon.parents, canon.rest_positions())}
    targets["mixamo"] = scripted(rigs.mixamo, 1)
    targets["unreal"] = scripted(rigs.unreal, 2)
    generated_obj = None
    try:
        targets["rigify"], rigify_obj = rigify_metarig()
    except Exception as err:  # noqa: BLE001 -- recorded, the row is skipped
        skipped["rigify"] = f"{type(err).__name__}: {err}"
    if rigify_obj is not None:
        try:
            targets["rigify-generated"], generated_obj = rigify_generated(rigify_obj)
        except Exception as err:  # noqa: BLE001
            skipped["rigify-generated"] = f"{type(err).__name__}: {err}"
    accad_file = None
    try:
        targets["accad"], accad_file = accad_skeleton(args.accad)
    except Exception as err:  # noqa: BLE001
        skipped["accad"] = f"{type(err).__name__}: {err}"

    report = {"motions": {k: {"prompt": p, "seconds": s, "frames": motions[k].num_frames}
                          for k, p, s in MOTIONS + [LONG]},
              "fps": 30.0, "seed": 0, "contact_rule": {"rest": list(rule.rest), "height": rule.height, "speed": rule.speed},
              "source_planted_fraction": {k: float(masks[k].mean()) for k in motions},
              "accad_file": accad_file, "skipped": skipped, "rigs": {}}
    for name, target in targets.items():
        bm = target["bone_map"]
        entry = {"bones": target["skeleton"].num_joints, "slots_mapped": len(bm.filled),
                 "unfilled": list(bm.unfilled), "bone_map": bm.filled, "motions": {}}
        for key, _, _ in MOTIONS:
            entry["motions"][key] = measure(target, motions[key], masks[key], config)
        seconds, long_out = time_retarget(target, motions[LONG[0]])
        entry["retarget_60s_seconds"] = seconds
        blender_obj = {"rigify": rigify_obj, "rigify-generated": generated_obj}.get(name)
        if blender_obj is not None:
            try:
                entry["bake_60s"] = (bake_on_rigify(blender_obj, long_out, target) if name == "rigify"
                                     else bake_60s(blender_obj, long_out, target))
                walk = retarget(motions["walk"], target["skeleton"], target["bone_map"],
                                rest_rotations=target["rest_rotations"])
                entry["baked_walk_angles"] = baked_angles(blender_obj, motions["walk"], walk, target,
                                                          "DEF-" if name == "rigify-generated" else None)
            except Exception as err:  # noqa: BLE001
                entry["bake_60s"] = {"error": f"{type(err).__name__}: {err}"}
        report["rigs"][name] = entry

    print()
    head = (f"{'rig':<17}{'bones':>6}{'slots':>6}  {'motion':<6}{'mean°':>7}{'worst°':>8}{'feet°':>7}{'spread°':>8}"
            f"{'worst°on':>9}{'src slide':>10}{'+off':>8}{'+on':>8}{'time 60s':>10}")
    print(head + "\n" + "-" * len(head))
    for name, e in report["rigs"].items():
        for i, (key, row) in enumerate(e["motions"].items()):
            a = row["angle_cleanup_off"]
            feet = f"{a['feet_mean_deg']:7.2f}{a['feet_spread_deg']:8.3f}" if a["feet_mean_deg"] is not None else f"{'-':>7}{'-':>8}"
            lead = f"{name:<17}{e['bones']:>6}{e['slots_mapped']:>6}" if i == 0 else " " * 29
            tail = f"{e['retarget_60s_seconds']:9.2f}s" if i == 0 else ""
            print(f"{lead}  {key:<6}{a['mean_deg']:7.3f}{a['worst_deg']:8.3f}{feet}"
                  f"{row['angle_cleanup_on']['worst_deg']:9.2f}"
                  f"{row['source_slide_m_s']:10.3f}{row['slide_added_cleanup_off_m_s']:+8.3f}"
                  f"{row['slide_added_cleanup_on_m_s']:+8.3f}{tail}")
    for name, why in skipped.items():
        print(f"{name:<8} skipped: {why}")
    for name, what in (("rigify", "the Rigify meta-rig"), ("rigify-generated", "the generated Rigify rig (FK controls)")):
        e = report["rigs"].get(name, {})
        bake = e.get("bake_60s")
        if not bake:
            continue
        if "error" in bake:
            print(f"bake onto {what} failed: {bake['error']}")
            continue
        extra = (f"; keyed pose vs retargeted joints, worst {1000 * bake['worst_head_error_m']:.3f} mm"
                 if "worst_head_error_m" in bake else "")
        print(f"bake 60 s onto {what} ({bake['fcurves']} F-curves): {bake['seconds']:.2f} s{extra}")
        a = e["baked_walk_angles"]
        print(f"  baked walk, evaluated in Blender ({a['compared']}, {a['frames_checked']} frames): "
              f"mean {a['mean_deg']:.4f}°, worst {a['worst_deg']:.4f}° ({a['worst_bone']})")
    print("angles: cleanup off (worst°on: with the clean-up); 'canonical' is the control row; slide: m/s at canonical size on the source's planted frames, "
          "source and added by the transfer with retarget's clean-up off / on")
    report["seconds"] = time.perf_counter() - t_start
    write_results(report, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
