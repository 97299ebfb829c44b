"""Learned features for Eq. 1 (suppl. A): which descriptor d_i gives cleaner primary segments?

Two descriptors of each frame:

* ``pose``: root-relative joint positions, joint velocities and root height
  (``core.segments.pose_descriptors``, what the dataset build uses);
* ``learned``: the phase autoencoder's per-frame features, the output of its
  encoder's input convolution over the whole clip (normalised features →
  ``input_channels`` numbers per frame).

For every test clip, Eq. 1 picks the best segment with each; a segment is
cleaner when its loop closes (small pose jump from ``t_e`` back to ``t_s``,
in mm of root-relative joint positions, the same yardstick for both) and
when the autoencoder reconstructs the clip better through it.  The
distance matrices of the three clips of ``segments.png`` are drawn side by
side in ``segment_features.png``.

    .venv/bin/python benchmarks/segment_features.py [--autoencoder DIR]

writes ``benchmarks/results/segment_features.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.autoencoder import PhaseAutoencoder, reconstruct  # noqa: E402
from core.checkpoint import shipped  # noqa: E402
from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.features import decode  # noqa: E402
from core.segments import SegmentConfig, distance_matrix, pose_descriptors, primary_segments  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from data_report import FIGURE_CLIPS  # noqa: E402


@torch.no_grad()
def learned_descriptors(model: PhaseAutoencoder, features: np.ndarray) -> np.ndarray:
    """``(T, input_channels)``: the encoder's input convolution on the whole clip."""
    x = model.normalize(torch.from_numpy(np.array(features, np.float32)))[None]  # (1, T, D)
    return F.elu(model.encoder.input_conv(x.transpose(1, 2)))[0].T.double().numpy()


def rel_positions(features: np.ndarray, ds: MotionDataset) -> np.ndarray:
    p = decode(features, ds.skeleton, ds.fps).positions()
    return p - p[:, :1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--autoencoder", default=shipped("autoencoder"))
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--out", default="benchmarks/results/segment_features.json")
    args = ap.parse_args()
    ds = MotionDataset(args.dataset or default_dataset_dir())
    model = PhaseAutoencoder.load(args.autoencoder)
    cfg = SegmentConfig(**ds.meta["config"]["segments"])
    kinds = {"pose": lambda f: pose_descriptors(f, ds.layout, ds.fps, cfg),
             "learned": lambda f: learned_descriptors(model, f)}
    rows = {k: {"seam_mm": [], "seconds": [], "mpjpe_mm": []} for k in kinds}
    for clip in ds.clips("test"):
        pos = rel_positions(clip.features, ds)
        for kind, fn in kinds.items():
            t_s, t_e, _ = primary_segments(fn(clip.features), ds.fps, cfg)[0]
            rows[kind]["seam_mm"].append(float(np.linalg.norm(pos[t_e] - pos[t_s], axis=-1).mean() * 1000))
            rows[kind]["seconds"].append((t_e - t_s) / ds.fps)
            rec = rel_positions(reconstruct(model, clip.features, t_s, t_e), ds)
            rows[kind]["mpjpe_mm"].append(float(np.linalg.norm(rec - pos, axis=-1).mean() * 1000))
    summary = {k: {m: float(np.mean(v)) for m, v in r.items()} for k, r in rows.items()}
    for k, r in rows.items():
        summary[k]["median_seam_mm"] = float(np.median(r["seam_mm"]))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_name = {c.name: c for c in ds.clips()}
    fig, axes = plt.subplots(2, len(FIGURE_CLIPS), figsize=(5 * len(FIGURE_CLIPS), 10))
    for col, name in enumerate(FIGURE_CLIPS):
        clip = by_name[name]
        T = len(clip.features)
        for row, (kind, fn) in enumerate(kinds.items()):
            d = fn(clip.features)
            ax = axes[row, col]
            ax.imshow(distance_matrix(d), cmap="viridis", extent=(0, T / ds.fps, T / ds.fps, 0))
            a, b, _ = primary_segments(d, ds.fps, cfg)[0]
            ax.plot([a / ds.fps, b / ds.fps], [b / ds.fps, a / ds.fps], "o", ms=9, mfc="none", mew=2, color="red")
            ax.set_title(f"{name} ({kind})\nt_s={a / ds.fps:.2f}s t_e={b / ds.fps:.2f}s", fontsize=9)
    fig.suptitle("|d_i - d_j|: pose features (top) vs the autoencoder's learned per-frame features (bottom)")
    fig.tight_layout()
    fig.savefig("benchmarks/results/segment_features.png", dpi=70)
    plt.close(fig)
    print(json.dumps(summary, indent=1))
    with open(args.out, "w") as fh:
        json.dump({"test_clips": len(rows["pose"]["seam_mm"]), "summary": summary}, fh, indent=1)
    print(f"results: {args.out}, benchmarks/results/segment_features.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
