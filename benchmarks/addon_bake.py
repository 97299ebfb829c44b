"""The add-on's figures: bake throughput, button-to-keys time, extension zip size.

* bake throughput: keys per second for 60 s of generated motion at 60 fps
  (``bake_motion``: ``keyframe_points.add`` + ``foreach_set``);
* button to keys: ``diffphase.generate_bake`` for one 10 s segment at 30 fps,
  models already loaded (the first press also loads them: reported apart);
* the size of the extension zip Blender's CLI builds.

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
    addon.unregister()
    print(json.dumps(out, indent=1))
    path = os.path.join(ROOT, "benchmarks", "results", "addon_bake.json")
    with open(path, "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"results: {os.path.relpath(path, ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
