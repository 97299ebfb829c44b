"""Latency and peak memory of the synthesizer vs length on this machine's CPUs.

For 10 s, 60 s and 600 s of motion at 30 fps, in Repetition mode (one
diffusion sample, repeated) and Generative mode (a new sample per period):
seconds spent in the diffusion, in decoding (signal, decoder, features to
motion) and in exporting a BVH, and the process's peak resident memory.
Each case runs in a fresh process, so the peaks do not mix; the text encoder
and models are loaded (and timed) before the clock starts.  The paper's
claim is that cost barely grows with length: one diffusion call serves any
length, and decoding is linear in the frames.

    .venv/bin/python benchmarks/synthesis_latency.py [--lengths 10 60 600] [--fps 30]

writes ``benchmarks/results/synthesis_latency.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def one(seconds: float, fps: float, mode: str, prompt: str) -> dict:
    import torch

    from core.generator import PhaseGenerator
    from core.synthesis import Segment, Synthesis, SynthesisOptions

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "2")))
    t0 = time.perf_counter()
    gen = PhaseGenerator.shipped()
    gen.embed([prompt])
    load = time.perf_counter() - t0
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    run = Synthesis(gen, [Segment(prompt, seconds, mode)], SynthesisOptions(fps=fps, seed=0))
    t0 = time.perf_counter()
    for _ in run.run():
        pass
    total = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run.result.motion.write_bvh(os.path.join(tmp, "m.bvh"))  # as the CLI writes it (metres)
        export = time.perf_counter() - t0
    return {"seconds_of_motion": seconds, "fps": fps, "mode": mode, "frames": run.result.motion.num_frames,
            "diffusion_calls": len(run.result.pieces), "diffusion_s": round(run.timings["diffusion_s"], 3),
            "decode_s": round(run.timings["decode_s"], 3), "export_s": round(export, 3),
            "total_s": round(total + export, 3), "load_s": round(load, 2),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
            "rss_after_load_mb": round(base_rss, 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lengths", type=float, nargs="+", default=[10, 60, 600])
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--modes", nargs="+", default=["repeat", "generate"])
    ap.add_argument("--prompt", default="a person walks forward")
    ap.add_argument("--out", default="benchmarks/results/synthesis_latency.json")
    ap.add_argument("--child", nargs=3, metavar=("SECONDS", "MODE", "FPS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(one(float(args.child[0]), float(args.child[2]), args.child[1], args.prompt)))
        return 0
    rows = []
    print(f"{'mode':<9}{'length':>8}{'frames':>8}{'calls':>7}{'diffusion':>11}{'decode':>9}{'export':>9}"
          f"{'total':>9}{'peak RSS':>10}")
    for mode in args.modes:
        for seconds in args.lengths:
            out = subprocess.run([sys.executable, __file__, "--child", str(seconds), mode, str(args.fps),
                                  "--prompt", args.prompt], capture_output=True, text=True, cwd=ROOT)
            if out.returncode != 0:
                print(out.stderr, file=sys.stderr)
                return out.returncode
            r = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(r)
            print(f"{mode:<9}{seconds:>7g}s{r['frames']:>8}{r['diffusion_calls']:>7}{r['diffusion_s']:>10.2f}s"
                  f"{r['decode_s']:>8.2f}s{r['export_s']:>8.2f}s{r['total_s']:>8.2f}s{r['peak_rss_mb']:>8.0f}MB")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump({"machine": "2 CPU cores (this workplace)", "prompt": args.prompt, "rows": rows}, fh, indent=1)
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
