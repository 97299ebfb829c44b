"""Phase amplitude of generated against encoded motion, per content: does a diffusion sample smaller swings?

For each content of a split (at most ``--clips`` clips each), the autoencoder encodes every clip's
first primary segment and the diffusion samples a latent from the clip's first caption (seed = the
clip's index, the model's guidance). The table gives the mean over clips of the summed amplitude
``sum_m a_m`` of the 128 phases, encoded and generated, and their ratio: below 1, the diffusion
plays that content with less movement than the autoencoder encodes for it (damped limbs, skating
feet at the right speed), whatever the decoder does.

    .venv/bin/python benchmarks/phase_amplitude.py [--diffusion D --autoencoder AE] [--tag NAME]
        [--dataset CACHE (default: the built Bandai cache)] [--out benchmarks/results/phase_amplitude.json]

Each run is kept under its ``--tag`` in the results file.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from reporting import write_tagged  # noqa: E402


def amplitude_table(gen, clips, per_content: int) -> dict:
    """Per content of ``clips``: encoded and generated summed phase amplitude (mean over clips) and ratio."""
    from core.phase import phases_from_latent
    from core.train.diffusion import segment_table

    rows = {}
    for content in sorted({c.content for c in clips}):
        mine = [c for c in clips if c.content == content][:per_content]
        # the first primary segment of each clip, encoded as the diffusion's training latents are
        encoded = phases_from_latent(segment_table(mine, gen.autoencoder, gen.fps, top=1).latent)["a"].sum(1).numpy()
        z, _ = gen.latents([c.captions[0] for c in mine], list(range(len(mine))))
        generated = phases_from_latent(z)["a"].sum(1).numpy()
        e, g = float(np.mean(encoded)), float(np.mean(generated))
        rows[content] = {"clips": len(mine), "encoded_sum_a": round(e, 2), "generated_sum_a": round(g, 2),
                         "ratio": round(g / e, 3)}
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--diffusion", default=None, help="default: the shipped one")
    ap.add_argument("--autoencoder", default=None, help="default: the shipped one")
    ap.add_argument("--dataset", default=None, help="default: the built Bandai cache")
    ap.add_argument("--split", default="test", choices=("test", "val"))
    ap.add_argument("--clips", type=int, default=24, help="most clips per content")
    ap.add_argument("--tag", default="shipped")
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "phase_amplitude.json"))
    args = ap.parse_args()

    from core.data.build import default_dataset_dir
    from core.data.dataset import MotionDataset
    from core.generator import PhaseGenerator

    t_start = time.perf_counter()
    ds = MotionDataset(args.dataset or default_dataset_dir())
    gen = PhaseGenerator.shipped(diffusion=args.diffusion, autoencoder=args.autoencoder)
    rows = amplitude_table(gen, ds.clips(args.split, mirror=False), args.clips)
    print(f"{'content':<24}{'clips':>6}{'encoded':>10}{'generated':>11}{'ratio':>7}")
    for content, r in rows.items():
        print(f"{content:<24}{r['clips']:>6}{r['encoded_sum_a']:>10.1f}{r['generated_sum_a']:>11.1f}{r['ratio']:>7.2f}")
    write_tagged({"diffusion": args.diffusion or "shipped", "autoencoder": args.autoencoder or "shipped",
                  "split": args.split, "guidance": gen.resolve_guidance(None), "contents": rows,
                  "run_seconds": round(time.perf_counter() - t_start, 1)}, args.out, args.tag)
    return 0


if __name__ == "__main__":
    sys.exit(main())
