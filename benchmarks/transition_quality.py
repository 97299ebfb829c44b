"""Transition quality as the paper's Fig. 5: how natural are the frames around a join?

Pairs of test captions of different content are chained (prompt A for 3 s,
then prompt B for 3 s) with the next segment conditioned on

* ``last``: the pose the previous segment ends in (§3.4, what the product does),
* ``random``: a random real pose from the test split,
* ``none``: no pose;
* ``last, w=…``: the last pose at a pose weight below 1 (``--pose-weights``;
  the synthesizer's ``switch_pose_weight`` at a prompt change).

The 2 s around each join are passed through the autoencoder (E on the whole
window, then D) and the per-frame reconstruction error (mm, root-relative
joint positions in the heading frame) is read against the offset from the
join: motion the autoencoder has seen the like of reconstructs well, a jerk
does not.  The pose jump across the join (mm) is reported beside the
window's ordinary frame-to-frame change.

    .venv/bin/python benchmarks/transition_quality.py [--pairs 40]

writes ``benchmarks/results/transition_quality.json``.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.autoencoder import reconstruct  # noqa: E402
from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.generator import PhaseGenerator  # noqa: E402
from core.synthesis import Segment, Synthesis, SynthesisOptions  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reporting import write_results  # noqa: E402

HALF = 20  # frames each side of the join (at 20 fps: 1 s)


def positions(features: np.ndarray, dataset: MotionDataset) -> np.ndarray:
    """``(T, J-1, 3)`` root-relative joint positions in the heading frame (metres)."""
    return np.asarray(features)[:, dataset.layout.slices["positions"]].reshape(len(features), -1, 3)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--pose-weights", type=float, nargs="*", default=[],
                    help="also condition on the last pose at these weights below 1")
    ap.add_argument("--out", default="benchmarks/results/transition_quality.json")
    args = ap.parse_args()

    dataset = MotionDataset(args.dataset or default_dataset_dir())
    gen = PhaseGenerator.shipped()
    clips = [c for c in dataset.clips("test") if c.content]
    rng = np.random.default_rng(args.seed)
    pairs = []
    while len(pairs) < args.pairs:
        a, b = rng.choice(len(clips), 2, replace=False)
        if clips[a].content != clips[b].content:
            pairs.append((clips[a].captions[0], clips[b].captions[0]))
    real_poses = np.concatenate([c.features[:: 10] for c in clips])
    conditions = {"last": ("last", 1.0), "random": (real_poses, 1.0), "none": ("none", 1.0)}
    conditions.update({f"last, w={w:g}": ("last", w) for w in args.pose_weights if w != 1.0})
    report = {"pairs": args.pairs, "seconds": args.seconds, "window_frames": 2 * HALF, "fps": gen.fps}
    print(f"{'condition':<12}{'recon at join':>15}{'recon elsewhere':>17}{'jump at join':>14}{'ordinary step':>15}")
    for name, (cond, weight) in conditions.items():
        errors, jumps, steps = [], [], []
        for i, (pa, pb) in enumerate(pairs):
            options = SynthesisOptions(fps=gen.fps, seed=args.seed + i, join_pose=cond, switch_pose_weight=weight)
            run = Synthesis(gen, [Segment(pa, args.seconds), Segment(pb, args.seconds)], options)
            for _ in run.run():
                pass
            f = run.result.features
            join = run.result.segments[1]["start_frame"]
            win = f[join - HALF: join + HALF]
            rec = reconstruct(gen.autoencoder, win, 0, len(win) - 1)
            errors.append(np.linalg.norm(positions(rec, dataset) - positions(win, dataset), axis=-1).mean(-1))
            p = positions(win, dataset)
            d = np.linalg.norm(np.diff(p, axis=0), axis=-1).mean(-1)  # (2H-1,) mm per frame step
            jumps.append(d[HALF - 1])
            steps.append(np.median(np.delete(d, HALF - 1)))
        curve = np.mean(errors, axis=0) * 1000  # (2H,) mm
        near = float(curve[HALF - 3: HALF + 3].mean())
        far = float(np.concatenate([curve[:5], curve[-5:]]).mean())
        row = {"reconstruction_mm_by_offset": [round(float(x), 2) for x in curve],
               "offsets": list(range(-HALF, HALF)), "reconstruction_near_join_mm": near,
               "reconstruction_far_from_join_mm": far, "jump_at_join_mm": float(np.mean(jumps) * 1000),
               "ordinary_step_mm": float(np.mean(steps) * 1000)}
        report[name] = row
        print(f"{name:<12}{near:>13.1f}mm{far:>15.1f}mm{row['jump_at_join_mm']:>12.1f}mm"
              f"{row['ordinary_step_mm']:>13.1f}mm")
    write_results(report, args.out)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.2))
        for name in conditions:
            ax.plot(report[name]["offsets"], report[name]["reconstruction_mm_by_offset"], label=name)
        ax.axvline(0, color="0.7", lw=1)
        ax.set_xlabel(f"frames from the join ({gen.fps:g} fps)")
        ax.set_ylabel("reconstruction error (mm)")
        ax.legend(title="next segment conditioned on")
        fig.tight_layout()
        fig.savefig(os.path.splitext(args.out)[0] + ".png", dpi=80)
    except ImportError:
        pass
    return 0


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    sys.exit(main())
