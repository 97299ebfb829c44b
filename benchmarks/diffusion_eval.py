"""The shipped phase diffusion on the test split, beside the Real row (paper Table 1).

* the evaluator's R-precision top-1/2/3, FID, MM-Dist, Diversity,
  MultiModality, the content/style probe accuracy, jitter and foot skating of
  generated motion (no start pose, the predicted cycle, DDIM) at the default
  length (the real window's length, at most 196 frames);
* the same on the motion the product gives: the decoded features cleaned up as
  ``python -m core generate`` does by default (planted feet, the floor, no drift in
  place; :func:`core.cleanup.clean_up` on the decoder's contact labels), then
  encoded again for the evaluator (``generated_cleaned``);
* cycle length: per content label, the cycle the model predicts from the
  label's captions vs the median primary-segment length of the real test
  clips, and the root speed (m/s) of generated vs real motion — a walk must
  not play at double speed;
* filmstrip previews of a dozen prompts, training phrasings and unseen ones, cleaned up
  (``benchmarks/results/diffusion_previews/*.png``).

    .venv/bin/python benchmarks/diffusion_eval.py [--replications 5] [--guidance S]

writes ``benchmarks/results/diffusion_default.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from collections import defaultdict

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.checkpoint import shipped  # noqa: E402
from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.eval import EvalConfig, Evaluation, format_by_content, format_table  # noqa: E402
from core.evaluator import Evaluator  # noqa: E402
from core.features import decode  # noqa: E402
from core.generator import PhaseGenerator  # noqa: E402
from core.preview import filmstrip  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reporting import write_results  # noqa: E402

PREVIEW_PROMPTS = [
    "a person walks forward",
    "a person runs forward",
    "a person waves with the right hand",
    "a person jumps in place",
    "a person bows politely",
    "a person kicks with the right leg",
    "a person dances happily",
    "a person punches forward",
    # phrasings no training caption uses
    "someone strolls ahead",
    "an old man walks and turns left",
    "a tired person jogs",
    "a soldier marches proudly",
]


class CleanedGenerator:
    """The generator's motion after the foot clean-up, as the product plays it (a :class:`Motion`
    per prompt; the evaluation encodes it again)."""

    def __init__(self, generator: PhaseGenerator, dataset: MotionDataset):
        self.generator, self.dataset = generator, dataset

    def generate_batch(self, prompts, lengths, seeds) -> list:
        from core.cleanup import clean_up

        layout, rule = self.dataset.layout, self.generator.autoencoder.contact_rule
        out = []
        for f in self.generator.generate_batch(prompts, lengths, seeds):
            m = decode(f, self.dataset.skeleton, self.dataset.fps)
            out.append(clean_up(m, f[:, layout.slices["contacts"]].astype(np.float64), rule=rule))
        return out


def root_speed(features: np.ndarray, dataset: MotionDataset) -> float:
    """Mean horizontal root speed (m/s) of ``features (T, D)``."""
    m = decode(features, dataset.skeleton, dataset.fps)
    if m.num_frames < 2:
        return 0.0
    step = np.diff(m.root_positions[:, [0, 2]], axis=0)
    return float(np.linalg.norm(step, axis=1).mean() * dataset.fps)


def cycle_and_speed(gen: PhaseGenerator, dataset: MotionDataset, split: str, seed: int) -> list[dict]:
    """Per content label: predicted vs real cycle (s), generated vs real root speed (m/s)."""
    by_content = defaultdict(list)
    for c in dataset.clips(split):
        if c.content:
            by_content[c.content].append(c)
    rows = []
    for content, clips in sorted(by_content.items()):
        captions = [c.captions[0] for c in clips]
        predicted = gen.predicted_cycle(captions)
        real_cycle = [(b - a) / dataset.fps for c in clips for a, b in c.segments[:1]]
        frames = [min(len(c.features), 196) for c in clips]
        outs = gen.generate_batch(captions, frames, [seed + i for i in range(len(captions))])
        rows.append({
            "content": content, "clips": len(clips),
            "real_cycle_s": float(np.median(real_cycle)), "predicted_cycle_s": float(np.median(predicted)),
            "real_speed_mps": float(np.mean([root_speed(c.features[:196], dataset) for c in clips])),
            "generated_speed_mps": float(np.mean([root_speed(o, dataset) for o in outs])),
        })
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--diffusion", default=shipped("diffusion"))
    ap.add_argument("--autoencoder", default=shipped("autoencoder"))
    ap.add_argument("--evaluator", default=shipped("evaluator"))
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--split", default="test", choices=["test", "val"])
    ap.add_argument("--replications", type=int, default=5)
    ap.add_argument("--guidance", type=float, default=None, help="default: the checkpoint's")
    ap.add_argument("--steps", type=int, default=None, help="DDIM steps (default: the checkpoint's)")
    ap.add_argument("--no-band-limit", dest="band_limit", action="store_false",
                    help="play the latents with the phases above the decoder's Nyquist rate (the old default)")
    ap.add_argument("--mm-prompts", type=int, default=100, help="MultiModality prompts per round (default 100)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--nearest-caption", action="store_true", help="condition on each caption's nearest "
                    "training caption (core.phrasings), not on the caption as written")
    ap.add_argument("--no-previews", action="store_true")
    ap.add_argument("--out", default="benchmarks/results/diffusion_default.json")
    args = ap.parse_args()

    dataset = MotionDataset(args.dataset or default_dataset_dir())
    evaluator = Evaluator.load(args.evaluator)
    gen = PhaseGenerator.shipped(args.diffusion, args.autoencoder, guidance=args.guidance, steps=args.steps,
                                 band_limit=args.band_limit, nearest=args.nearest_caption)
    config = EvalConfig(split=args.split, replications=args.replications, seed=args.seed, mm_prompts=args.mm_prompts)
    rows = []
    real = Evaluation(evaluator, dataset, dataclasses.replace(config, mm_prompts=0))
    for _ in real.run():
        pass
    rows.append(real.result)
    t0 = time.perf_counter()
    run = Evaluation(evaluator, dataset, config, gen, f"DiffusionPhase (s={gen.guidance:g})")
    for done, total in run.run():
        print(f"\r{done}/{total}", end="", file=sys.stderr)
    print(file=sys.stderr)
    rows.append(run.result)
    seconds = time.perf_counter() - t0
    cleaned = Evaluation(evaluator, dataset, config, CleanedGenerator(gen, dataset),
                         f"DiffusionPhase (s={gen.guidance:g}), cleaned up")
    for done, total in cleaned.run():
        print(f"\r{done}/{total}", end="", file=sys.stderr)
    print(file=sys.stderr)
    rows.append(cleaned.result)
    print(format_table(rows))
    print(format_by_content(rows))

    cycles = cycle_and_speed(gen, dataset, args.split, args.seed)
    print(f"\n{'content':<16}{'cycle real':>11}{'predicted':>11}{'speed real':>12}{'generated':>11}")
    for r in cycles:
        print(f"{r['content']:<16}{r['real_cycle_s']:>10.2f}s{r['predicted_cycle_s']:>10.2f}s"
              f"{r['real_speed_mps']:>10.2f}m/s{r['generated_speed_mps']:>9.2f}m/s")

    previews = []
    if not args.no_previews:
        folder = os.path.join(os.path.dirname(args.out), "diffusion_previews")
        os.makedirs(folder, exist_ok=True)
        for i, prompt in enumerate(PREVIEW_PROMPTS):
            feats = gen(prompt, 120, args.seed + i)
            cycle = float(gen.predicted_cycle([prompt])[0])
            path = os.path.join(folder, f"{i:02d}_{'_'.join(prompt.split()[:6])}.png")
            motion = CleanedGenerator(gen, dataset).generate_batch([prompt], [120], [args.seed + i])[0]
            filmstrip(motion, path, frames=8, title=f"{prompt!r} (cycle {cycle:.2f} s, seed {args.seed + i})",
                      rule=gen.autoencoder.contact_rule)
            previews.append({"prompt": prompt, "file": os.path.relpath(path), "predicted_cycle_s": cycle,
                             "speed_mps": root_speed(feats, dataset)})
        print(f"previews: {folder}")

    report = {"diffusion": os.path.relpath(args.diffusion), "autoencoder": os.path.relpath(args.autoencoder),
              "diffusion_training": gen.denoiser.meta.get("training", {}).get("seconds"),
              "guidance": gen.guidance, "sampler": "ddim", "steps": gen.steps, "band_limit": gen.band_limit,
              "read_as": gen.reads_as,
              "split": args.split, "replications": args.replications, "generation_seconds": round(seconds, 1),
              "real": rows[0], "generated": rows[1], "generated_cleaned": rows[2], "cycle_and_speed": cycles, "previews": previews}
    write_results(report, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
