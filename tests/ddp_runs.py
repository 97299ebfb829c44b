"""Tiny training runs for the data-parallel tests: imported by them, and run by ``torchrun``.

    python -m torch.distributed.run --standalone --nproc-per-node 2 tests/ddp_runs.py \\
        --cache CACHE --out DIR --kinds autoencoder,diffusion [--steps 4] [--stop-at N]
        [--micro-batch-size N] [--workers N]

Every rank trains each kind (a tiny config, dropout 0: dropout masks are drawn per process, so
with dropout the runs would be alike only in distribution) and prints ``DIGEST <kind> <rank>
<sha256>`` of its final weights; rank 0 alone saves ``DIR/<kind>.pt`` (``{"state", "history"}``),
and the run's resume file is ``DIR/<kind>-resume.pt``.  ``--stop-at N`` leaves each run after
step ``N`` (a validation step: the resume file holds it), as a run stopped there would.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
for p in (os.path.dirname(HERE), HERE):
    if p not in sys.path:
        sys.path.insert(0, p)

import torch  # noqa: E402

import stub_text  # noqa: E402,F401  (registers "test-bow")
from core.data.dataset import MotionDataset  # noqa: E402
from core.train import distributed  # noqa: E402
from core.train.distributed import ComputeConfig  # noqa: E402

KINDS = ("autoencoder", "diffusion", "evaluator", "baseline")  # and "travel", the head fitted afterwards


def make(kind: str, dataset: MotionDataset, steps: int = 4, val_every: int = 2, compute: ComputeConfig | None = None,
         resume_path: str | None = None):
    """The trainer of a tiny ``kind`` run (dropout 0) on ``dataset``."""
    from core.autoencoder import CONFIGS as AE_CONFIGS
    from core.autoencoder import PhaseAutoencoder

    if kind == "autoencoder":
        from core.train.autoencoder import TRAIN_CONFIGS, AutoencoderTraining

        cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=steps, val_every=val_every, trajectory_weight=1.0,
                                  foot_slide_weight=1.0, foot_height_weight=1.0)  # every term's denominator
        return AutoencoderTraining(dataset, AE_CONFIGS["tiny"], cfg, resume_path, compute)
    if kind == "diffusion":
        from core.denoiser import CONFIGS
        from core.train.diffusion import TRAIN_CONFIGS, DiffusionTraining

        torch.manual_seed(0)
        ae = PhaseAutoencoder(AE_CONFIGS["tiny"], dataset.normalizer.mean, dataset.normalizer.std,
                              dataset.skeleton).eval()
        model = dataclasses.replace(CONFIGS["tiny"], text_encoder="test-bow", text_dim=16, dropout=0.0)
        # 5 of 16 rows get the decoded terms: two processes hold 3 and 2 of them
        cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=steps, val_every=val_every, motion_items=5)
        return DiffusionTraining(dataset, model, cfg, resume_path, autoencoder=ae, compute=compute)
    if kind == "evaluator":
        from core.evaluator import CONFIGS
        from core.train.evaluator import TRAIN_CONFIGS, EvaluatorTraining

        model = dataclasses.replace(CONFIGS["tiny"], text_encoder="test-bow", text_dim=16, dropout=0.0)
        cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=steps, val_every=val_every, probe_steps=5)
        return EvaluatorTraining(dataset, model, cfg, resume_path, compute=compute)
    if kind == "baseline":
        from core.baseline import CONFIGS
        from core.train.baseline import TRAIN_CONFIGS, BaselineTraining

        model = dataclasses.replace(CONFIGS["tiny"], text_encoder="test-bow", text_dim=16,
                                    feature_dim=dataset.layout.dim, dropout=0.0)
        cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=steps, val_every=val_every, velocity_weight=1.0)
        return BaselineTraining(dataset, model, cfg, resume_path, compute=compute)
    if kind == "travel":  # the head fitted onto a (random, tiny) diffusion model
        from core.denoiser import CONFIGS, PhaseDenoiser
        from core.train.travel import TRAIN_CONFIGS, TravelHeadTraining

        torch.manual_seed(0)
        diffusion = PhaseDenoiser(dataclasses.replace(CONFIGS["tiny"], text_encoder="test-bow", text_dim=16))
        cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=steps, val_every=val_every)
        return TravelHeadTraining(dataset, diffusion, stub_text.BagOfWordsEncoder(), cfg, resume_path, compute)
    raise ValueError(kind)


def train(training, stop_at: int | None = None):
    """Run ``training`` to its end (or to step ``stop_at``); return it."""
    for step, _ in training.run():
        if stop_at is not None and step == stop_at:
            break
    return training


def digest(state: dict) -> str:
    h = hashlib.sha256()
    for k, v in sorted(state.items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cache", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--kinds", default=",".join(KINDS))
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--stop-at", type=int, default=None)
    parser.add_argument("--micro-batch-size", type=int, default=0)
    parser.add_argument("--workers", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rank = int(os.environ.get("RANK", "0"))
    dataset = MotionDataset(args.cache)
    # One process group for all the runs (a run leaves a group it did not make; gloo cannot be
    # joined twice by the same torchrun processes).
    group = distributed.join(torch.device("cpu"))
    for kind in args.kinds.split(","):
        compute = ComputeConfig(micro_batch_size=args.micro_batch_size if kind != "evaluator" else 0,
                                workers=args.workers)
        training = train(make(kind, dataset, args.steps, compute=compute,
                              resume_path=os.path.join(args.out, f"{kind}-resume.pt")), args.stop_at)
        state = training.model.state_dict()
        # One write, on a line of its own: the two ranks share the launcher's stdout, and rank 0's
        # progress may have left a line open.
        sys.stdout.write(f"\nDIGEST {kind} {rank} {digest(state)}\n")
        sys.stdout.flush()
        if rank == 0:
            torch.save({"state": state, "history": training.history}, os.path.join(args.out, f"{kind}.pt"))
    distributed.leave(group)
    return 0


if __name__ == "__main__":
    sys.exit(main())
