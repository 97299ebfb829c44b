"""The first press and every press: Generate & Bake from the button to keys, cold and warm.

One 10 s segment ("a person walks forward") at 30 fps, ``bpy.ops.diffphase.generate_bake()``
until it returns FINISHED:

* **cold**: a fresh process whose models are not loaded, ``core`` (torch) already imported (in
  Blender the panel's first draw imports it before the button can be pressed); the press loads
  the models itself.  Every cold run is its own subprocess.
* **warm**: the presses after it in the same process, the models loaded.
* **preloaded**: the panel's background load (:func:`diffusionphase_addon.loading.preload`;
  started by hand here, headless refuses it), its time until ready, then the first press.

Each is run with torch's default threads (the add-on's setting switched off) and with the
add-on's automatic choice (:mod:`diffusionphase_addon.threads`), on the machine as it is and with
one busy process beside it (another program, or Blender drawing, on one core).

    .venv/bin/python benchmarks/addon_first_press.py [--cold 5] [--warm 5]

writes ``benchmarks/results/addon_first_press.json`` and the same figures under the key
``first_press`` of ``benchmarks/results/addon_bake.json`` (its other keys kept).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from reporting import write_results  # noqa: E402

PROMPT, SECONDS, FPS = "a person walks forward", 10.0, 30
SETTINGS = {"torch_default": "torch's default threads", "addon_automatic": "the add-on's automatic threads"}


def child(setting: str, warm: int, preload: bool) -> dict:
    """One fresh process: import, the cold (or preloaded) press, then ``warm`` presses."""
    t0 = time.perf_counter()
    import bpy
    import torch

    import diffusionphase_addon as addon
    from diffusionphase_addon import loading, threads

    if setting == "torch_default":  # the add-on's thread setting off: torch keeps its own
        threads.apply_preference = lambda context=None: torch.get_num_threads()
    bpy.ops.wm.read_homefile(use_empty=True)
    addon.register()
    t1 = time.perf_counter()
    addon.import_core()  # what the panel's first draw does (core_status)
    out = {"import_bpy_s": t1 - t0, "import_core_s": time.perf_counter() - t1,
           "torch_threads": torch.get_num_threads(), "torch_interop_threads": torch.get_num_interop_threads()}
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    seg = scene.diffusionphase.segments.add()
    seg.prompt, seg.seconds = PROMPT, SECONDS
    if preload:
        t = time.perf_counter()
        loading.MODELS.start()
        assert loading.MODELS.wait(600).state == loading.READY
        out["background_load_s"] = time.perf_counter() - t
    presses = []
    for _ in range(1 + warm):
        t = time.perf_counter()
        assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
        presses.append(time.perf_counter() - t)
    out["first_press_s"], out["warm_press_s"] = presses[0], presses[1:]
    addon.unregister()
    return out


def spread(values: list[float]) -> dict:
    return {"median": round(statistics.median(values), 3), "min": round(min(values), 3),
            "max": round(max(values), 3), "n": len(values)}


def run_child(setting: str, warm: int, preload: bool) -> dict:
    cmd = [sys.executable, __file__, "--child", setting, str(warm)] + (["--preload"] if preload else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cold", type=int, default=5, help="cold runs (fresh processes) per cell")
    ap.add_argument("--warm", type=int, default=5, help="warm presses after each cold one")
    ap.add_argument("--child", nargs=2, metavar=("SETTING", "WARM"), help=argparse.SUPPRESS)
    ap.add_argument("--preload", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child[0], int(args.child[1]), args.preload)))
        return 0

    report = {"what": f"Generate & Bake, one {SECONDS:g} s segment ({PROMPT!r}) at {FPS} fps, from "
                      "bpy.ops.diffphase.generate_bake() to FINISHED (headless bpy 5.0.1); cold: a fresh "
                      "process, core imported, models not loaded; warm: the presses after it",
              "machine": {"cores": os.cpu_count(), "note": "shared with other people's work; figures are noisy",
                          "loadavg_at_start": [round(x, 2) for x in os.getloadavg()]},
              "cells": {}}
    print(f"{'threads':<16}{'load':<18}{'torch thr':>10}{'cold median':>13}{'cold range':>16}"
          f"{'warm median':>13}{'warm range':>16}")
    for load in ("as found", "one busy process"):
        busy = None
        if load == "one busy process":  # another program (or Blender drawing) on one core
            busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            for setting in SETTINGS:
                runs = [run_child(setting, args.warm, preload=False) for _ in range(args.cold)]
                cold = [r["first_press_s"] for r in runs]
                warm = [w for r in runs for w in r["warm_press_s"]]
                cell = {"threads": SETTINGS[setting], "torch_threads": runs[0]["torch_threads"],
                        "torch_interop_threads": runs[0]["torch_interop_threads"],
                        "cold_press_s": spread(cold), "warm_press_s": spread(warm),
                        "import_core_s": spread([r["import_core_s"] for r in runs])}
                report["cells"][f"{setting} / {load}"] = cell
                print(f"{setting:<16}{load:<18}{cell['torch_threads']:>10}{cell['cold_press_s']['median']:>12.2f}s"
                      f"{f'{min(cold):.2f}-{max(cold):.2f} s':>16}{cell['warm_press_s']['median']:>12.2f}s"
                      f"{f'{min(warm):.2f}-{max(warm):.2f} s':>16}")
        finally:
            if busy is not None:
                busy.kill()
                busy.wait()
    pre = [run_child("addon_automatic", 0, preload=True) for _ in range(max(1, args.cold // 2 + 1))]
    report["preloaded / as found"] = {
        "background_load_s": spread([r["background_load_s"] for r in pre]),
        "first_press_after_it_s": spread([r["first_press_s"] for r in pre])}
    print(f"preloaded: background load {report['preloaded / as found']['background_load_s']['median']:.2f} s, "
          f"then the first press {report['preloaded / as found']['first_press_after_it_s']['median']:.2f} s")
    report["machine"]["loadavg_at_end"] = [round(x, 2) for x in os.getloadavg()]
    write_results(report, os.path.join(ROOT, "benchmarks", "results", "addon_first_press.json"))
    bake_path = os.path.join(ROOT, "benchmarks", "results", "addon_bake.json")
    with open(bake_path) as fh:
        bake = json.load(fh)
    bake["first_press"] = report
    write_results(bake, bake_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
