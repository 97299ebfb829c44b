"""The paper's Table 2 on our test split: which phase encoding reconstructs motion best?

Variants (all else equal, the same training schedule):

* ``ours``: max frequency 30, sin and cos, 128 phases (the shipped default's design)
* ``max f 8``: frequencies up to 8
* ``sin only``: no cos channels
* ``256 phases``
* ``DeepPhase``: one learned frequency, amplitude, offset and phase per channel, sin only

Each is trained with ``core.train.autoencoder`` (resumable, under
``$DIFFPHASE_CACHE/runs/ablation/``) and scored on every test clip,
reconstructed whole through its best primary segment: MPJPE (mm; global, after
integrating the root, and root-relative), mean joint-rotation error (degrees),
and the evaluator's R-precision and FID on the reconstructions (FID against
the train split, as the Real row).

    .venv/bin/python benchmarks/autoencoder_ablation.py [--steps 2000] [--only NAME ...]

writes ``benchmarks/results/autoencoder_ablation.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core import metrics  # noqa: E402
from core.autoencoder import CONFIGS, PhaseAutoencoder, reconstruct  # noqa: E402
from core.checkpoint import shipped  # noqa: E402
from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.eval import EvalConfig, Evaluation  # noqa: E402
from core.evaluator import Evaluator  # noqa: E402
from core.features import decode  # noqa: E402
from core.train.autoencoder import TRAIN_CONFIGS, AutoencoderTraining  # noqa: E402
from core.train.common import default_work_dir  # noqa: E402

VARIANTS = {
    "ours": {},
    "max f 8": {"max_frequency": 8},
    "sin only": {"use_cos": False},
    "256 phases": {"num_phases": 256},
    "DeepPhase": {"phase_model": "deepphase"},
}


def train_variant(name: str, overrides: dict, dataset: MotionDataset, steps: int) -> tuple[PhaseAutoencoder, float]:
    folder = os.path.join(default_work_dir("ablation"), name.replace(" ", "-"))
    model_path = os.path.join(folder, "model")
    if os.path.exists(os.path.join(model_path, "model.safetensors")):
        model = PhaseAutoencoder.load(model_path)
        return model, float(model.meta.get("training", {}).get("seconds", float("nan")))
    mcfg = dataclasses.replace(CONFIGS["default"], **overrides)
    tcfg = dataclasses.replace(TRAIN_CONFIGS["default"], steps=steps, val_every=max(1, steps // 4))
    training = AutoencoderTraining(dataset, mcfg, tcfg, resume_path=os.path.join(folder, "resume.pt"))
    t0 = time.perf_counter()
    for step, total in training.run():
        if step % 100 == 0:
            print(f"  {name}: step {step}/{total} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    training.model.save(model_path, extra={"training": {"seconds": training.seconds, "best": training.best}})
    return training.model, training.seconds


def sixd(features: np.ndarray, dataset: MotionDataset) -> np.ndarray:
    """``(T, J, 3, 3)`` the features' local rotations (root relative to the heading)."""
    from core.rotations import sixd_to_matrix

    J = dataset.layout.num_joints
    return sixd_to_matrix(np.asarray(features, np.float64)[:, dataset.layout.slices["rotations"]].reshape(-1, J, 6))


def score(model: PhaseAutoencoder, dataset: MotionDataset, evaluator: Evaluator, rounds: int) -> dict:
    clips = dataset.clips("test", mirror=False)
    glob, rel, rot = [], [], []
    cache: dict[str, np.ndarray] = {}
    for c in clips:
        rec = reconstruct(model, c.features, *c.segments[0])
        cache[c.name] = rec
        m_true, m_rec = decode(c.features, dataset.skeleton, dataset.fps), decode(rec, dataset.skeleton, dataset.fps)
        p_true, p_rec = m_true.positions(), m_rec.positions()
        glob.append(np.linalg.norm(p_rec - p_true, axis=-1).mean())
        rel.append(np.linalg.norm((p_rec - p_rec[:, :1]) - (p_true - p_true[:, :1]), axis=-1).mean())
        # Local joint rotations, the root's relative to the heading (the trajectory is in the MPJPE).
        rot.append(metrics.rotation_error_deg(sixd(rec, dataset), sixd(c.features, dataset)))

    def rebuild(clip, start, length):
        base = cache.get(clip.name)
        if base is None:  # a mirrored copy: reconstruct it too
            base = cache[clip.name] = reconstruct(model, clip.features, *clip.segments[0])
        return base[start:start + length]

    run = Evaluation(evaluator, dataset, EvalConfig(replications=rounds), reconstruct=rebuild)
    for _ in run.run():
        pass
    m = run.result["metrics"]
    return {"mpjpe_mm": float(np.mean(glob) * 1000), "mpjpe_root_relative_mm": float(np.mean(rel) * 1000),
            "rotation_error_deg": float(np.mean(rot)),
            "accel_mm": m["accel_mm"], "foot_skate_mm": m["foot_skate_mm"],
            **{k: m[k] for k in ("r_precision_top1", "r_precision_top2", "r_precision_top3", "fid", "fid_test")}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000, help="training steps per variant (default 2000)")
    ap.add_argument("--rounds", type=int, default=5, help="evaluation rounds for the CI (default 5)")
    ap.add_argument("--only", nargs="*", default=None, help="variants to run (default: all)")
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--evaluator", default=shipped("evaluator"))
    ap.add_argument("--out", default="benchmarks/results/autoencoder_ablation.json")
    args = ap.parse_args()
    dataset = MotionDataset(args.dataset or default_dataset_dir())
    evaluator = Evaluator.load(args.evaluator)
    rows = {}
    if os.path.exists(args.out):
        with open(args.out) as fh:
            rows = json.load(fh).get("rows", {})
    for name in args.only or list(VARIANTS):
        model, seconds = train_variant(name, VARIANTS[name], dataset, args.steps)
        rows[name] = {"overrides": VARIANTS[name], "train_seconds": seconds, "steps": args.steps,
                      **score(model, dataset, evaluator, args.rounds)}
        print(json.dumps({name: rows[name]}), flush=True)
    header = f"{'variant':12s} {'MPJPE':>8s} {'rel':>8s} {'rot°':>6s} {'R@1':>12s} {'R@3':>12s} {'FID':>14s}"
    print(header)
    for name, r in rows.items():
        print(f"{name:12s} {r['mpjpe_mm']:8.1f} {r['mpjpe_root_relative_mm']:8.1f} {r['rotation_error_deg']:6.2f} "
              f"{r['r_precision_top1']['mean']:.3f}±{r['r_precision_top1']['ci95']:.3f} "
              f"{r['r_precision_top3']['mean']:.3f}±{r['r_precision_top3']['ci95']:.3f} "
              f"{r['fid']['mean']:.4f}±{r['fid']['ci95']:.4f}")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump({"split": "test", "rows": rows}, fh, indent=1)
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
