"""Generate mode at length: how strongly should each next period hold the last one's pose?

In generate mode every period is a new diffusion sample conditioned on the pose the
period before ends in (§3.4).  Held fully (pose weight 1), the samples drift over many
periods from the prompt's *style* towards what the pose implies (issue 20: the style
probe falls from 0.65 to 0.60 at 3x per clip while the content holds).  This benchmark
plays test captions in generate mode at ``--multiple`` times the 196-frame window, for
each pose weight w of the pieces that go on with their prompt
(``SynthesisOptions.continue_pose_weight``), and reports on the last 196 frames

* **the prompt holds**: the evaluator's content and style probe accuracy against the
  caption's clip, and the MM-Dist to the caption; the same for repeat mode (one sample
  played on: what a single period of the prompt gives) and for the real clips;
* **the joins stay smooth**: at every join between periods, the largest frame-to-frame
  pose change within a quarter second of it (the cross-fade's half) against the motion's
  median change (root-relative joint positions, mm per frame), as
  ``benchmarks/chained_prompts.py`` does with a second; a join whose ratio is above the
  90th percentile of the same ratio over every half second of real test motion counts as
  *rough*.  Beside it the window's mean joint acceleration (mm per frame squared: shake).

The rule for ``core.synthesis.CONTINUE_POSE_WEIGHT`` (set by hand from the printed pick):
among the weights whose rough-join fraction is at most w = 1's plus 0.05 (joins as smooth
as the paper's full pose), the one with the highest mean of the content and style probe;
ties go to the larger weight.

    .venv/bin/python benchmarks/continue_pose.py [--captions 60] [--multiple 3] [--weights 1 0.75 0.5 0.25 0]

writes ``benchmarks/results/continue_pose.json``.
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
from core.data.captions import canonical_style  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.evaluator import Evaluator  # noqa: E402
from core.generator import PhaseGenerator  # noqa: E402
from core.synthesis import Segment, Synthesis, SynthesisOptions  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from chained_prompts import pose_steps, real_peak_ratios  # noqa: E402
from reporting import write_results  # noqa: E402

WINDOW = 196  # frames scored at the end, as benchmarks/length.py


def pick_clips(dataset: MotionDataset, n: int, seed: int) -> list:
    """``n`` test clips, drawn round-robin over (content, style) so that every pair gets its turn."""
    rng = np.random.default_rng(seed)
    groups: dict[tuple, list] = {}
    for c in dataset.clips("test"):
        if c.captions and c.content and c.style:
            groups.setdefault((c.content, canonical_style(c.style)), []).append(c)
    keys = sorted(groups)
    order = [keys[int(i)] for i in rng.permutation(len(keys))]
    for k in order:
        rng.shuffle(groups[k])
    out, r = [], 0
    while len(out) < n and any(len(groups[k]) > r for k in order):
        out += [groups[k][r] for k in order if len(groups[k]) > r]
        r += 1
    return out[:n]


def join_ratios(features: np.ndarray, joins: list[int], dataset: MotionDataset, half: int) -> list[tuple]:
    """``(peak, ordinary)`` pose step (metres a frame) within ``half`` frames of each join, and the
    motion's median step (a period can be as short as the window around a join: the median is over all)."""
    d = pose_steps(features, dataset)
    ordinary = float(np.median(d))
    return [(float(d[j - half: j + half].max()), ordinary) for j in joins if half <= j < len(d) - half]


def acceleration(features: np.ndarray, dataset: MotionDataset) -> float:
    """Mean joint acceleration (metres a frame squared) of root-relative positions."""
    p = np.asarray(features)[:, dataset.layout.slices["positions"]].reshape(len(features), -1, 3)
    return float(np.linalg.norm(np.diff(p, 2, axis=0), axis=-1).mean())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--captions", type=int, default=60, help="test captions (one clip each)")
    ap.add_argument("--multiple", type=int, default=3, help="length in 196-frame windows (the last is scored)")
    ap.add_argument("--weights", type=float, nargs="+", default=[1.0, 0.75, 0.5, 0.25, 0.0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--diffusion", default=None)
    ap.add_argument("--autoencoder", default=None)
    ap.add_argument("--evaluator", default=shipped("evaluator"))
    ap.add_argument("--out", default="benchmarks/results/continue_pose.json")
    args = ap.parse_args()

    dataset = MotionDataset(args.dataset or default_dataset_dir())
    gen = PhaseGenerator.shipped(args.diffusion, args.autoencoder)
    evaluator = Evaluator.load(args.evaluator)
    clips = pick_clips(dataset, args.captions, args.seed)
    prompts = [c.captions[0] for c in clips]
    frames = WINDOW * args.multiple
    half = int(round(gen.fps / 4))  # the quarter second each side of a join (the cross-fade's half)
    text = evaluator.embed_prompts(prompts)
    real_p90 = float(np.percentile(real_peak_ratios(dataset.clips("test"), dataset, half), 90))

    def score(windows: list[np.ndarray], joins: list[tuple] | None = None) -> dict:
        emb = evaluator.embed_features(windows)
        content, style = evaluator.classify(emb)
        row = {"content_probe": float(np.mean([p == c.content for p, c in zip(content, clips)])),
               "style_probe": float(np.mean([p == canonical_style(c.style) for p, c in zip(style, clips)])),
               "mm_dist": float(np.linalg.norm(emb - text, axis=-1).mean()),
               "accel_mm": float(np.mean([acceleration(w, dataset) for w in windows]) * 1000)}
        per_style: dict[str, list[bool]] = {}
        for p, c in zip(style, clips):
            per_style.setdefault(canonical_style(c.style), []).append(p == canonical_style(c.style))
        row["style_probe_per_style"] = {k: round(float(np.mean(v)), 3) for k, v in sorted(per_style.items())}
        if joins:
            ratios = np.array([a / b for a, b in joins])
            row.update({"joins": len(joins), "join_max_step_mm": float(np.mean([a for a, _ in joins]) * 1000),
                        "ordinary_step_mm": float(np.mean([b for _, b in joins]) * 1000),
                        "join_ratio_median": float(np.median(ratios)), "rough_joins": float(np.mean(ratios > real_p90))})
        return row

    def play(prompt: str, mode: str, seed: int, weight: float = 1.0):
        run = Synthesis(gen, [Segment(prompt, frames / gen.fps, mode)],
                        SynthesisOptions(fps=gen.fps, seed=seed, cleanup=False, continue_pose_weight=weight))
        for _ in run.run():
            pass
        return run.result

    report = {"captions": len(clips), "multiple": args.multiple, "frames": frames, "window": WINDOW,
              "fps": gen.fps, "contents": sorted({c.content for c in clips}),
              "styles": sorted({canonical_style(c.style) for c in clips}),
              "models": {"diffusion": args.diffusion or shipped("diffusion"),
                         "autoencoder": args.autoencoder or shipped("autoencoder"), "evaluator": args.evaluator},
              "real_peak_ratio_p90": real_p90, "rows": {}}
    t0 = time.perf_counter()
    print(f"{len(clips)} test captions, {frames} frames each in generate mode, the last {WINDOW} scored; "
          f"real peak-to-median step ratio p90 {real_p90:.2f}")
    print(f"{'row':<16}{'content':>9}{'style':>8}{'MM-Dist':>9}{'accel':>7}{'joins':>7}{'join step':>11}{'ordinary':>10}"
          f"{'ratio':>7}{'rough':>7}")

    def show(name: str, row: dict) -> None:
        tail = "" if "joins" not in row else (f"{row['joins']:>7}{row['join_max_step_mm']:>9.1f}mm"
                                              f"{row['ordinary_step_mm']:>8.1f}mm{row['join_ratio_median']:>7.2f}"
                                              f"{row['rough_joins']:>7.2f}")
        print(f"{name:<16}{row['content_probe']:>9.3f}{row['style_probe']:>8.3f}{row['mm_dist']:>9.3f}{row['accel_mm']:>7.2f}{tail}",
              flush=True)

    report["rows"]["real"] = score([c.features for c in clips])
    show("real clips", report["rows"]["real"])
    repeat = [play(p, "repeat", args.seed + i).features for i, p in enumerate(prompts)]
    report["rows"]["repeat"] = score([f[-WINDOW:] for f in repeat])
    show("repeat mode", report["rows"]["repeat"])
    for w in args.weights:
        windows, joins = [], []
        for i, p in enumerate(prompts):
            res = play(p, "generate", args.seed + i, w)
            windows.append(res.features[-WINDOW:])
            starts = [int(round(piece.start)) for piece in res.pieces[1:]]
            joins += join_ratios(res.features, starts, dataset, half)
        row = score(windows, joins)
        report["rows"][f"{w:g}"] = row
        show(f"generate w={w:g}", row)
    if args.weights:
        full = report["rows"][f"{max(args.weights):g}"]["rough_joins"]
        smooth = [w for w in args.weights if report["rows"][f"{w:g}"]["rough_joins"] <= full + 0.05]
        best = max(smooth, key=lambda w: (report["rows"][f"{w:g}"]["content_probe"]
                                          + report["rows"][f"{w:g}"]["style_probe"], w))
        report["chosen_weight"] = best
        report["rule"] = ("among the weights whose rough-join fraction is at most the largest weight's plus 0.05, "
                          "the highest mean of the content and style probe (ties: the larger weight)")
        print(f"chosen pose weight for pieces that go on with their prompt: {best:g}")
    report["seconds_taken"] = round(time.perf_counter() - t0, 1)
    report["date"] = time.strftime("%Y-%m-%d %H:%M")
    write_results(report, args.out)
    return 0


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    sys.exit(main())
