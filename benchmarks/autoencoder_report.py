"""Figures of the shipped autoencoder on the test split: reconstruction, loops, periodicity.

* reconstruction of every test clip through its best primary segment: MPJPE
  (mm; global and root-relative), rotation error (degrees), and the
  evaluator's R-precision and FID on the reconstructions;
* period exactness: the largest feature difference between decoding k in
  [1, 2] and k in [0, 1] (away from the decoder's end padding);
* loop seam: one period decoded as a loop (circular padding), its step and
  acceleration across the wrap vs inside the period, beside the real
  segment's own wrap (frame t_e back to t_s) and the data's frame-to-frame change;
* reconstruction per corpus and split (``per_corpus``): the normalised feature MSE of each
  source's clips (up to 60 a split, seeded), whole and per feature block: a small corpus the
  sampling meets seldom (Dataset-1's 174 clips beside Dataset-2's 2,249) shows here first;
* a filmstrip of a reconstructed and a looped clip (``autoencoder_*.png``).

    .venv/bin/python benchmarks/autoencoder_report.py [--autoencoder DIR]

writes ``benchmarks/results/autoencoder_default.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core import metrics  # noqa: E402
from core.autoencoder import PhaseAutoencoder, decode_periods, reconstruct  # noqa: E402
from core.checkpoint import shipped  # noqa: E402
from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.evaluator import Evaluator  # noqa: E402
from core.features import decode  # noqa: E402
from core.phase import frame_times, latent_from_phases  # noqa: E402
from core.preview import filmstrip  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from autoencoder_ablation import score  # noqa: E402


def rel_positions(features: np.ndarray, dataset: MotionDataset) -> np.ndarray:
    """``(T, J, 3)`` the pose alone: FK of the features' rotations, root at the origin, in the
    heading frame (so a turn or the integrated trajectory does not count as a jump)."""
    from core.rotations import sixd_to_matrix
    from core.skeleton import forward_kinematics

    J = dataset.layout.num_joints
    rot = sixd_to_matrix(np.asarray(features, np.float64)[:, dataset.layout.slices["rotations"]].reshape(-1, J, 6))
    pos, _ = forward_kinematics(dataset.skeleton, rot, np.zeros((len(rot), 3)))
    return pos


def per_corpus(model: PhaseAutoencoder, ds: MotionDataset, per_split: int = 60, seed: int = 0) -> dict:
    """``{corpus: {split: {"clips", "feature_mse", "blocks": {block: mse}}}}``: the normalised squared
    error of each clip's reconstruction around its primary segment (the training path), averaged over
    up to ``per_split`` clips of each corpus and split."""
    rng = np.random.default_rng(seed)
    corpus = {r["name"]: r.get("corpus") or "" for r in ds.records}
    out: dict = {}
    for split in ("train", "val", "test"):
        by: dict[str, list] = {}
        for c in ds.clips(split):
            if c.segments:
                by.setdefault(corpus.get(c.name, ""), []).append(c)
        for name, clips in sorted(by.items()):
            if len(clips) > per_split:
                clips = [clips[i] for i in sorted(rng.choice(len(clips), per_split, replace=False))]
            whole, blocks = [], {k: [] for k in ds.layout.slices}
            std = model.std.numpy()
            for c in clips:
                d = ((reconstruct(model, c.features, *c.segments[0]) - np.asarray(c.features)) / std) ** 2
                whole.append(float(d.mean()))
                for k, sl in ds.layout.slices.items():
                    blocks[k].append(float(d[:, sl].mean()))
            out.setdefault(name, {})[split] = {"clips": len(clips), "feature_mse": round(float(np.mean(whole)), 4),
                                               "blocks": {k: round(float(np.mean(v)), 4) for k, v in blocks.items()}}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--autoencoder", default=shipped("autoencoder"))
    ap.add_argument("--evaluator", default=shipped("evaluator"))
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", default="benchmarks/results/autoencoder_default.json")
    args = ap.parse_args()
    ds = MotionDataset(args.dataset or default_dataset_dir())
    model = PhaseAutoencoder.load(args.autoencoder)
    evaluator = Evaluator.load(args.evaluator)
    out = {"reconstruction": score(model, ds, evaluator, args.rounds), "per_corpus": per_corpus(model, ds)}
    for name, splits in out["per_corpus"].items():
        print(f"{name:<12}" + "  ".join(f"{k} {v['feature_mse']:.3f} ({v['clips']})" for k, v in splits.items()))

    clips = [c for c in ds.clips("test") if c.segments[0][1] - c.segments[0][0] >= 12]
    period_err, seams, real_seams = [], [], []
    for c in clips:
        t_s, t_e = c.segments[0]
        x = torch.from_numpy(np.array(c.features, np.float32))[None]
        with torch.no_grad():
            X = model.encode(x, torch.tensor([t_s]), torch.tensor([t_e]))
            L = t_e - t_s
            source = model.periodic_source(latent_from_phases(X), float(L))
            feats = model.play(source, frame_times(2 * L), "continue")[0].numpy()  # two periods, mid-stream
        period_err.append(float(np.abs(feats[L:] - feats[:L]).max()))
        loop = decode_periods(model, X, L, 1, loop=True)[0].numpy()
        seams.append(metrics.seam_discontinuity(rel_positions(loop, ds)))
        real_seams.append(metrics.seam_discontinuity(rel_positions(c.features[t_s:t_e], ds)))
    keys = seams[0].keys()
    out["period_exactness_max_abs"] = float(np.max(period_err))
    out["loop_seam"] = {k: float(np.median([s[k] for s in seams])) for k in keys}
    out["real_segment_seam"] = {k: float(np.median([s[k] for s in real_seams])) for k in keys}
    out["clips"] = len(clips)
    # Look at it.
    c = max(clips, key=lambda c: c.content == "walk" and c.segments[0][1] - c.segments[0][0])
    t_s, t_e = c.segments[0]
    x = torch.from_numpy(np.array(c.features, np.float32))[None]
    with torch.no_grad():
        X = model.encode(x, torch.tensor([t_s]), torch.tensor([t_e]))
        rec = model(x, torch.tensor([t_s]), torch.tensor([t_e]), torch.tensor([x.shape[1]]))[0].numpy()
    looped = decode_periods(model, X, t_e - t_s, 3, loop=False)[0].numpy()
    os.makedirs("benchmarks/results", exist_ok=True)
    filmstrip(ds.motion(c), "benchmarks/results/autoencoder_real.png", title=f"real: {c.name}")
    filmstrip(decode(rec, ds.skeleton, ds.fps), "benchmarks/results/autoencoder_reconstruction.png",
              title=f"reconstruction: {c.name}")
    filmstrip(decode(looped, ds.skeleton, ds.fps), "benchmarks/results/autoencoder_repeat3.png",
              title=f"primary segment repeated 3x: {c.name}")
    print(json.dumps(out, indent=1))
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
