"""The add-on's figures: bake throughput, button-to-keys time, extension zip size.

* bake throughput: keys per second for 60 s of generated motion at 60 fps
  (``bake_motion``: ``keyframe_points.add`` + ``foreach_set``);
* button to keys: ``diffphase.generate_bake`` for one 10 s segment at 30 fps,
  models already loaded (the first press also loads them: reported apart);
* the size of the extension zip Blender's CLI builds;
* loops that cycle: a 4 s loop at 30 fps (a walk, a walk in a circle, a wave) baked in each Loop
  Root mode (and as bakes were before: no closing key, the root snapping back), then played past
  its end: the step at the wrap (last frame -> the frame after it, which Cycles makes) against the
  median step inside the clip, as the largest bone turn (degrees, Blender's evaluated pose; its rank
  among the clip's own steps: 1 = larger than all) and the root's move (m).

    .venv/bin/python benchmarks/addon_bake.py

writes ``benchmarks/results/addon_bake.json``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def main() -> int:
    import bpy

    import diffusionphase_addon as addon
    from diffusionphase_addon import generate as gen_mod
    from diffusionphase_addon.armature import build_armature
    from diffusionphase_addon.bake import bake_motion, count_keys

    from core.synthesis import SynthesisOptions, generate

    out = {}
    bpy.ops.wm.read_homefile(use_empty=True)
    addon.register()
    t0 = time.perf_counter()
    gen = gen_mod.shared_generator()
    gen.embed(["a person walks forward"])
    out["model_load_s"] = round(time.perf_counter() - t0, 2)

    motion = generate([("a person walks forward", 60.0)], SynthesisOptions(fps=60), gen).motion
    scene = bpy.context.scene
    obj = build_armature(scene, motion.skeleton)
    t0 = time.perf_counter()
    action = bake_motion(obj, motion, "throughput", scene=scene)
    seconds = time.perf_counter() - t0
    keys = count_keys(action)
    out["bake_60s_60fps"] = {"frames": motion.num_frames, "keys": keys, "seconds": round(seconds, 3),
                             "keys_per_second": round(keys / seconds)}

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    seg = scene.diffusionphase.segments.add()
    seg.prompt, seg.seconds = "a person walks forward", 10.0
    t0 = time.perf_counter()
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    out["button_to_keys_10s_30fps_s"] = round(time.perf_counter() - t0, 3)

    ext = os.path.join(bpy.utils.system_resource("SCRIPTS"), "addons_core", "bl_pkg", "cli", "blender_ext.py")
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, ext, "build", "--source-dir", ROOT, "--output-dir", tmp],
                       check=True, capture_output=True)
        (name,) = os.listdir(tmp)
        out["extension_zip"] = {"name": name, "mb": round(os.path.getsize(os.path.join(tmp, name)) / 2**20, 1)}
    out["loops"] = loop_wraps(gen)
    addon.unregister()
    print(json.dumps(out, indent=1))
    path = os.path.join(ROOT, "benchmarks", "results", "addon_bake.json")
    if os.path.exists(path):  # keep what other scripts measured into it (addon_first_press.py: first_press)
        with open(path) as fh:
            out = {**{k: v for k, v in json.load(fh).items() if k not in out}, **out}
    with open(path, "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"results: {os.path.relpath(path, ROOT)}")
    return 0


def _pose(obj, scene, frame):
    scene.frame_set(frame)
    R = [pb.matrix.to_quaternion() for pb in obj.pose.bones]
    return R, obj.pose.bones[0].head.copy()


def _steps(obj, scene, first, last):
    """``(turn degrees, root metres)`` of each step first -> first + 1, ..., last -> last + 1."""
    import math

    poses = [_pose(obj, scene, f) for f in range(first, last + 2)]
    turns, moves = [], []
    for (ra, ha), (rb, hb) in zip(poses[:-1], poses[1:]):
        angle = (math.degrees(a.rotation_difference(b).angle) for a, b in zip(ra, rb))
        turns.append(max(min(x, 360.0 - x) for x in angle))  # q and -q: the same turn
        moves.append((hb - ha).length)
    return turns, moves


def loop_wraps(gen) -> dict:
    """Wrap step / median step of baked loops (module docstring)."""
    import statistics

    import bpy

    from diffusionphase_addon import generate as gen_mod
    from diffusionphase_addon.armature import build_armature
    from diffusionphase_addon.bake import bake_motion

    from core.synthesis import Segment, SynthesisOptions, generate

    report = {}
    for prompt in ("a person walks forward", "a person walks in a circle", "a person waves with the right hand"):
        rows = {}
        for mode in ("BEFORE", "IN_PLACE", "OFFSET"):
            bpy.ops.wm.read_homefile(use_empty=True)
            scene = bpy.context.scene
            scene.render.fps, scene.render.fps_base = 30, 1.0
            settings = scene.diffusionphase
            if mode == "BEFORE":  # the bake as it was: the loop's frames keyed as they are, Cycles on all
                motion = generate([Segment(prompt, 4.0, "repeat", True)], SynthesisOptions(fps=30), gen).motion
                obj = build_armature(scene, motion.skeleton)
                gen_mod.add_cycles(bake_motion(obj, motion, "before", scene=scene))
                first, last = 1, motion.num_frames
            else:
                seg = settings.segments.add()
                seg.prompt, seg.seconds, seg.mode, seg.loop = prompt, 4.0, "repeat", True
                settings.loop_root, settings.frame_range = mode, "EXACT"
                assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
                obj, first, last = settings.target, scene.frame_start, scene.frame_end
            turns, moves = _steps(obj, scene, first, last)
            rows[mode.lower()] = {"frames": last - first + 1,
                                  "wrap_turn_deg": round(turns[-1], 3), "median_turn_deg": round(statistics.median(turns[:-1]), 3),
                                  "max_turn_deg": round(max(turns[:-1]), 3),
                                  "wrap_turn_rank": round(sum(t < turns[-1] for t in turns[:-1]) / len(turns[:-1]), 3),
                                  "wrap_root_m": round(moves[-1], 4), "median_root_m": round(statistics.median(moves[:-1]), 4)}
            r = rows[mode.lower()]
            print(f"{prompt[:30]:<30} {mode:<9} wrap {r['wrap_turn_deg']:6.2f}° / median {r['median_turn_deg']:5.2f}°"
                  f" (max {r['max_turn_deg']:5.2f}°, rank {r['wrap_turn_rank']:.2f})   root wrap {r['wrap_root_m']:.4f} m / median {r['median_root_m']:.4f} m")
        report[prompt] = rows
    return report


if __name__ == "__main__":
    sys.exit(main())
