"""Chained prompts: does the second prompt happen, and is the join still smooth?

Pairs of test captions of different content are chained (prompt A for
``--seconds``, then prompt B for as long).  Prompt B's diffusion is
conditioned on the pose A ends in with a *pose weight* w (see
``DiffusionProcess.guided``: w = 1 is the paper's §3.4, w = 0 no pose at all);
for each w the benchmark reports

* **B follows its prompt**: the evaluator's content probe on B's part
  (from the end of the cross-fade on), its MM-Dist to B's caption, and the
  same for B generated alone (the ceiling);
* **A is untouched**: the probe on A's part (before the cross-fade);
* **the join stays smooth**: the largest frame-to-frame pose change in the
  second around the join, against the median change elsewhere in the clip
  (root-relative joint positions in the heading frame, mm per frame).  Real
  motion has such peaks too: the same ratio over every second of the test
  clips gives its 90th percentile, and a join above it counts as *rough*.

Rows are also split into *stop*: locomotion (walk, run, turns) followed by an
in-place action (waves, raises), the case a strong pose condition gets wrong.
With ``--apply`` the rule below picks ``core.synthesis.SWITCH_POSE_WEIGHT``
(the script prints it; the constant is set by hand): the new prompt must
happen about as often as it does alone (B probe within 5 points of "B
alone"), and among the weights that manage it the largest, which keeps the
most of the pose.  (Roughness is reported, not used: a change of content is
a change of motion, and the within-clip reference has no such changes.)

    .venv/bin/python benchmarks/chained_prompts.py [--pairs 40] [--weights 1 0.5 0.25 0]

writes ``benchmarks/results/chained_prompts.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.checkpoint import shipped  # noqa: E402
from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.evaluator import Evaluator  # noqa: E402
from core.generator import PhaseGenerator  # noqa: E402
from core.synthesis import Segment, Synthesis, SynthesisOptions  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reporting import write_results  # noqa: E402

LOCOMOTION = ("walk", "run", "walk-turn-left", "walk-turn-right", "walk-back", "walk-left", "walk-right")
IN_PLACE = ("wave-both-hands", "wave-left-hand", "wave-right-hand", "raise-up-both-hands", "raise-up-left-hand",
            "raise-up-right-hand")


def pose_steps(features: np.ndarray, dataset: MotionDataset) -> np.ndarray:
    """``(T - 1,)`` mean joint displacement (metres) between consecutive frames, pose only."""
    p = np.asarray(features)[:, dataset.layout.slices["positions"]].reshape(len(features), -1, 3)
    return np.linalg.norm(np.diff(p, axis=0), axis=-1).mean(-1)


def real_peak_ratios(clips, dataset: MotionDataset, half: int) -> list[float]:
    """The peak-to-median pose step ratio in every second (``2 * half`` frames, every ``half``) of real clips."""
    ratios = []
    for c in clips:
        d = pose_steps(c.features, dataset)
        if len(d) > 4 * half:
            med = float(np.median(d))
            ratios += [float(d[i:i + 2 * half].max()) / med for i in range(0, len(d) - 2 * half, half)]
    return ratios


def synthesize(gen: PhaseGenerator, segments: list[Segment], seed: int, weight: float) -> tuple[np.ndarray, list]:
    run = Synthesis(gen, segments, SynthesisOptions(fps=gen.fps, seed=seed, switch_pose_weight=weight))
    for _ in run.run():
        pass
    return run.result.features, run.result.segments


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--weights", type=float, nargs="+", default=[1.0, 0.75, 0.5, 0.25, 0.0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--evaluator", default=shipped("evaluator"))
    ap.add_argument("--out", default="benchmarks/results/chained_prompts.json")
    args = ap.parse_args()

    dataset = MotionDataset(args.dataset or default_dataset_dir())
    gen = PhaseGenerator.shipped()
    evaluator = Evaluator.load(args.evaluator)
    clips = [c for c in dataset.clips("test") if c.content in LOCOMOTION + IN_PLACE]
    rng = np.random.default_rng(args.seed)
    pairs = []  # half of them locomotion -> in place, the rest any two contents
    while len(pairs) < args.pairs:
        a, b = (clips[int(i)] for i in rng.choice(len(clips), 2, replace=False))
        stop = a.content in LOCOMOTION and b.content in IN_PLACE
        if a.content != b.content and (stop or len(pairs) >= args.pairs // 2):
            pairs.append((a, b, stop))
    blend = 0.5 * gen.fps  # the synthesizer's default cross-fade, in frames
    half = int(round(gen.fps / 2))
    text_b = evaluator.embed_prompts([b.captions[0] for _, b, _ in pairs])

    def score(parts_b: list[np.ndarray], parts_a: list[np.ndarray] | None, joins: list[np.ndarray]) -> dict:
        emb = evaluator.embed_features(parts_b)
        content, _ = evaluator.classify(emb)
        hit = np.array([c == b.content for c, (_, b, _) in zip(content, pairs)])
        mm = np.linalg.norm(emb - text_b, axis=-1)
        stop = np.array([s for _, _, s in pairs])
        row = {"b_probe": float(hit.mean()), "b_probe_stop": float(hit[stop].mean()),
               "b_probe_other": float(hit[~stop].mean()), "b_mm_dist": float(mm.mean())}
        if parts_a is not None:
            ca, _ = evaluator.classify(evaluator.embed_features(parts_a))
            row["a_probe"] = float(np.mean([c == a.content for c, (a, _, _) in zip(ca, pairs)]))
        if joins:
            row["join_max_step_mm"] = float(np.mean([j[0] for j in joins]) * 1000)
            row["ordinary_step_mm"] = float(np.mean([j[1] for j in joins]) * 1000)
            ratios = np.array([j[0] / j[1] for j in joins])
            row["join_ratio_median"] = float(np.median(ratios))
            row["rough_joins"] = float(np.mean(ratios > real_p90))
        return row

    real_ratios = real_peak_ratios(clips, dataset, half)
    real_p90 = float(np.percentile(real_ratios, 90))

    report = {"pairs": len(pairs), "stop_pairs": int(sum(s for _, _, s in pairs)), "seconds": args.seconds,
              "fps": gen.fps, "real_peak_ratio_median": float(np.median(real_ratios)),
              "real_peak_ratio_p90": real_p90, "rows": {}}
    t0 = time.perf_counter()
    alone = [synthesize(gen, [Segment(b.captions[0], args.seconds)], args.seed + i, 1.0)[0]
             for i, (_, b, _) in enumerate(pairs)]
    report["rows"]["B alone"] = score([f[int(blend):] for f in alone], None, [])
    print(f"{'pose weight':<12}{'B probe':>9}{'(stop)':>8}{'(other)':>9}{'B MM-Dist':>11}{'A probe':>9}"
          f"{'join max step':>15}{'ordinary':>10}{'peak ratio':>12}{'rough':>7}")
    r = report["rows"]["B alone"]
    print(f"real motion: peak-to-median step ratio in a second, median {np.median(real_ratios):.2f}, "
          f"90th percentile {real_p90:.2f}")
    print(f"{'B alone':<12}{r['b_probe']:>9.3f}{r['b_probe_stop']:>8.3f}{r['b_probe_other']:>9.3f}"
          f"{r['b_mm_dist']:>11.3f}")
    for w in args.weights:
        parts_a, parts_b, joins = [], [], []
        for i, (a, b, _) in enumerate(pairs):
            f, segs = synthesize(gen, [Segment(a.captions[0], args.seconds), Segment(b.captions[0], args.seconds)],
                                 args.seed + i, w)
            join = segs[1]["start_frame"]
            parts_a.append(f[: join - int(blend)])
            parts_b.append(f[join + int(blend):])
            d = pose_steps(f, dataset)
            near = d[join - half: join + half]
            joins.append((float(near.max()), float(np.median(np.delete(d, np.arange(join - half, join + half))))))
        row = score(parts_b, parts_a, joins)
        report["rows"][f"{w:g}"] = row
        print(f"{w:<12g}{row['b_probe']:>9.3f}{row['b_probe_stop']:>8.3f}{row['b_probe_other']:>9.3f}"
              f"{row['b_mm_dist']:>11.3f}{row['a_probe']:>9.3f}{row['join_max_step_mm']:>13.1f}mm"
              f"{row['ordinary_step_mm']:>8.1f}mm{row['join_ratio_median']:>12.2f}{row['rough_joins']:>7.2f}")
    if args.weights:
        alone = report["rows"]["B alone"]["b_probe"]
        ok = [w for w in args.weights if report["rows"][f"{w:g}"]["b_probe"] >= alone - 0.05] or [min(args.weights)]
        pick = max(ok)
        report["chosen_weight"] = pick
        report["rule"] = ("the largest weight whose B probe accuracy is within 0.05 of B generated alone "
                          "(the smallest weight when none is)")
        print(f"chosen pose weight at prompt changes: {pick:g}")
    report["seconds_taken"] = round(time.perf_counter() - t0, 1)
    write_results(report, args.out)
    return 0


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    sys.exit(main())
