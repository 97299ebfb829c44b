"""Frame-rate upsampling by phase interpolation (suppl. B) vs per-joint slerp, on real test clips.

The corpus is captured at 30 fps; the models run at 20 fps.  Each test clip
is read from the archive at 30 fps (on the dataset's rig, with its twist
corrections), fed to both methods at 20 fps, and brought back to 30 fps:

* ``slerp``: per-joint slerp (root linearly) of the 20 fps frames;
* ``phase``: the clip encoded by E through its primary segment, the signal
  sampled 3 times as densely (60 fps: three base-rate signal sets decoded and
  interleaved), every other frame kept;

both against the real 30 fps frames: mean joint-position error (mm,
root-relative in the heading frame), over all frames and over the frames that
fall between 20 fps samples.  ``phase at 20 fps`` is the autoencoder's own
reconstruction error at the base rate, the floor phase interpolation starts
from.

    .venv/bin/python benchmarks/interpolation_accuracy.py [--clips 60]

writes ``benchmarks/results/interpolation_accuracy.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.autoencoder import PhaseAutoencoder  # noqa: E402
from core.checkpoint import shipped  # noqa: E402
from core.data.build import BuildConfig, _rig_motion, default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.data.sources import RawClip, default_archive, iter_archive_bvh  # noqa: E402
from core.features import encode  # noqa: E402
from core.phase import frame_times  # noqa: E402


def positions(features: np.ndarray, dataset: MotionDataset) -> np.ndarray:
    return np.asarray(features)[:, dataset.layout.slices["positions"]].reshape(len(features), -1, 3)


@torch.no_grad()
def phase_dense(ae: PhaseAutoencoder, feats: np.ndarray, t_s: int, t_e: int, density: int) -> np.ndarray:
    """Features ``(T * density, D)`` of a clip decoded ``density`` times as densely (interleaved sets)."""
    x = torch.from_numpy(np.array(feats, np.float32))[None]
    T = x.shape[1]
    X = ae.encode(x, torch.tensor([t_s]), torch.tensor([t_e]))
    source = ae.clip_source(X, torch.tensor([t_s]), torch.tensor([t_e]), torch.tensor([T]))
    sets = [ae.play(source, frame_times(T, offset=q / density), "replicate")[0] for q in range(density)]
    return torch.stack(sets, 1).reshape(T * density, -1).numpy()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", type=int, default=60)
    ap.add_argument("--autoencoder", default=shipped("autoencoder"))
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--archive", default=default_archive())
    ap.add_argument("--out", default="benchmarks/results/interpolation_accuracy.json")
    args = ap.parse_args()

    dataset = MotionDataset(args.dataset or default_dataset_dir())
    ae = PhaseAutoencoder.load(args.autoencoder)
    test = {c.name: c for c in dataset.clips("test")}
    names = sorted(test)[: args.clips]
    twist = np.radians(np.asarray(dataset.meta.get("rig_twist_deg") or np.zeros(dataset.skeleton.num_joints)))
    config = BuildConfig()
    errs = {"slerp": [], "slerp_between": [], "phase": [], "phase_between": [], "phase_20fps": []}
    used = 0
    for stem, member, text in iter_archive_bvh(args.archive, set(names)):
        motion = _rig_motion(RawClip(stem, member, text), config, dataset.skeleton, twist).canonicalized()
        if abs(motion.fps - 30) > 1e-6:
            continue
        real30 = encode(motion)
        low = motion.resampled(20.0)
        feats20 = encode(low)
        t_s, t_e = test[stem].segments[0]
        t_e = min(t_e, len(feats20) - 1)
        if t_e - t_s < 2:
            continue
        n = min(len(real30), (len(feats20) - 1) * 3 // 2 + 1)  # 30 fps frames inside the 20 fps clip
        between = np.arange(n) % 3 != 0  # 30 fps frames that are not on the 20 fps grid
        truth = positions(real30[:n], dataset)
        slerp = positions(encode(low.resampled(30.0))[:n], dataset)
        dense = phase_dense(ae, feats20, t_s, t_e, 3)  # 60 fps
        phase = positions(dense[::2][:n], dataset)
        e_s = np.linalg.norm(slerp - truth, axis=-1).mean(-1)
        e_p = np.linalg.norm(phase - truth, axis=-1).mean(-1)
        errs["slerp"].append(e_s.mean())
        errs["slerp_between"].append(e_s[between].mean())
        errs["phase"].append(e_p.mean())
        errs["phase_between"].append(e_p[between].mean())
        base = positions(dense[::3], dataset)
        errs["phase_20fps"].append(np.linalg.norm(base - positions(feats20, dataset), axis=-1).mean())
        used += 1
    table = {k: float(np.mean(v) * 1000) for k, v in errs.items()}
    print(f"{used} test clips, 20 fps -> 30 fps, mean joint error (mm, root-relative)")
    print(f"{'method':<8}{'all frames':>12}{'between':>10}")
    print(f"{'slerp':<8}{table['slerp']:>11.1f}{table['slerp_between']:>10.1f}")
    print(f"{'phase':<8}{table['phase']:>11.1f}{table['phase_between']:>10.1f}")
    print(f"phase reconstruction at 20 fps (its floor): {table['phase_20fps']:.1f} mm")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump({"clips": used, "from_fps": 20, "to_fps": 30, "errors_mm": table}, fh, indent=1)
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
