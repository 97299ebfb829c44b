"""Step time, samples per second and peak GPU memory of the `paper` autoencoder and diffusion
trainings on one GPU (issue 21): a device check, not a training.

    .venv/bin/python benchmarks/gpu_train.py [--steps 60] [--warmup 10] [--budget 420]
                                             [--dataset DIR] [--clip-weights FILE] [--out FILE]

Where there is no CUDA GPU it says so and exits 0 without writing anything.  Otherwise it trains
each config through the trainers' own loop (``--device cuda``, bf16 autocast where the GPU has
it) for ``--steps`` steps and writes ``benchmarks/results/gpu_train.json``: the median time of a
step after ``--warmup`` steps, samples per second, ``torch.cuda.max_memory_allocated`` and the
device's name.  ``--budget`` seconds cap the whole run (each config stops early, and says so,
when its share is spent), so it ends well inside 8 minutes.

The data: ``--dataset`` (default: the cache ``python -m core data build`` writes) when it exists,
else a synthetic cache of the same shape made in a temporary folder (random features of the
shipped rig's layout, 60-240 frames a clip; the output says which).  The text: the paper's CLIP
ViT-B/32 with ``--clip-weights`` (and open_clip installed); without them, random 512-D caption
embeddings (the width CLIP gives, so the denoiser has the paper's sizes), recorded as such.
Validation never falls inside the measured steps (the paper configs validate every 5000).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import statistics
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from reporting import write_results  # noqa: E402

OUT = os.path.join(ROOT, "benchmarks", "results", "gpu_train.json")


def synthetic_cache(folder: str, clips: int = 512, seed: int = 0) -> str:
    """A dataset cache of random features in the shipped rig's layout: ``clips`` clips of 60-240
    frames at 20 fps (80% train, 10% val, 10% test), five primary segments of 16-48 frames each."""
    import numpy as np

    from core.data.build import FORMAT_VERSION
    from core.features import layout_for
    from core.skeleton import Skeleton

    with open(os.path.join(ROOT, "models", "autoencoder", "config.json")) as fh:
        skeleton = Skeleton.from_dict(json.load(fh)["skeleton"])
    layout = layout_for(skeleton)
    rng = np.random.default_rng(seed)
    contents = ("walk", "run", "wave-left-hand", "jump")
    records, frames, start = [], [], 0
    for i in range(clips):
        T = int(rng.integers(60, 241))
        f = (0.3 * rng.standard_normal((T, layout.dim))).astype(np.float32)
        f[:, layout.slices["contacts"]] = rng.random((T, len(layout.contact_joints))) > 0.5
        segments = []
        for _ in range(5):
            n = int(rng.integers(16, 49))
            a = int(rng.integers(0, T - n))
            segments.append([a, a + n, 0.0])
        content = contents[i % len(contents)]
        split = "train" if i % 10 < 8 else ("val" if i % 10 == 8 else "test")
        records.append({"name": f"synthetic_{content}_{i:04d}", "split": split, "content": content,
                        "style": "normal", "captions": [f"a person does {content} number {i % 7}",
                                                        f"someone does {content}"],
                        "start": start, "length": T, "segments": segments})
        frames.append(f)
        start += T
    features = np.concatenate(frames)
    train = np.concatenate([f for f, r in zip(frames, records) if r["split"] == "train"])
    os.makedirs(folder, exist_ok=True)
    np.save(os.path.join(folder, "features.npy"), features)
    np.savez(os.path.join(folder, "stats.npz"), mean=train.mean(0), std=np.maximum(train.std(0), 1e-3))
    with open(os.path.join(folder, "clips.json"), "w") as fh:
        json.dump(records, fh)
    with open(os.path.join(folder, "meta.json"), "w") as fh:
        json.dump({"format_version": FORMAT_VERSION, "source": "synthetic", "sources": [], "fps": 20.0,
                   "skeleton": skeleton.to_dict(), "layout": layout.to_dict(), "licences": [], "credits": []}, fh)
    return folder


def _random_text_encoder():
    """A stand-in for CLIP ViT-B/32: a fixed random unit vector of 512 dimensions per caption."""
    import torch

    from core.text import TextEncoder, register_text_encoder

    class RandomText(TextEncoder):
        name = "random-512"
        dim = 512
        max_tokens = 77

        def num_tokens(self, text):
            return len(text.split())

        def _encode(self, texts):
            out = []
            for t in texts:
                seed = int.from_bytes(hashlib.sha256(t.encode()).digest()[:8], "little")
                out.append(torch.randn(self.dim, generator=torch.Generator().manual_seed(seed)))
            return torch.nn.functional.normalize(torch.stack(out), dim=-1)

    register_text_encoder("random-512", RandomText)
    return "random-512"


def _text(clip_weights: str | None) -> tuple[str, str]:
    """``(encoder name, what the report says of it)``: CLIP where its weights load, else the stand-in."""
    if clip_weights:
        try:
            from core.text import text_encoder

            text_encoder("clip", clip_weights).encode(["a person walks"])
            return "clip", f"CLIP ViT-B/32 ({os.path.basename(clip_weights)})"
        except Exception as err:  # noqa: BLE001 - any failure to load falls back, and is reported
            reason = f"CLIP weights {clip_weights} did not load ({type(err).__name__}: {err})"
    else:
        reason = "no CLIP weights given (--clip-weights)"
    return _random_text_encoder(), f"random 512-D caption embeddings in place of CLIP ViT-B/32: {reason}"


def measure(training, steps: int, warmup: int, deadline: float) -> dict:
    """Train ``training`` for up to ``warmup + steps`` steps (until ``deadline``) and time each step."""
    import torch

    torch.cuda.reset_peak_memory_stats()
    times, run = [], training.run()
    next(run)  # to the first step: the model on the GPU, the optimiser made
    torch.cuda.synchronize()
    last, stopped = time.perf_counter(), None
    for _ in range(warmup + steps):
        if time.perf_counter() > deadline:
            stopped = "the time budget ran out"
            break
        next(run)
        torch.cuda.synchronize()
        now = time.perf_counter()
        times.append(now - last)
        last = now
    run.close()  # leaves the loop without validating: only the steps were wanted
    timed = times[warmup:]
    batch = training.cfg.batch_size
    out = {"batch_size": batch, "steps_timed": len(timed), "warmup_steps": min(warmup, len(times)),
           "parameters": sum(p.numel() for p in training.model.parameters() if p.requires_grad),
           "peak_memory_gib": round(torch.cuda.max_memory_allocated() / 2**30, 3),
           "precision": "bf16" if training.bf16 else "fp32"}
    if timed:
        step = statistics.median(timed)
        out.update({"step_s_median": round(step, 4), "step_s_min": round(min(timed), 4),
                    "step_s_max": round(max(timed), 4), "samples_per_s": round(batch / step, 1),
                    "hours_for_the_configs_steps": round(step * training.cfg.steps / 3600, 2),
                    "configs_steps": training.cfg.steps})
    if stopped:
        out["stopped_early"] = stopped
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=60, help="timed steps a config (default 60)")
    parser.add_argument("--warmup", type=int, default=10, help="steps before the timing starts (default 10)")
    parser.add_argument("--budget", type=float, default=420.0, help="seconds for the whole run (default 420)")
    parser.add_argument("--dataset", help="dataset cache (default: the built one, else a synthetic one)")
    parser.add_argument("--clip-weights", help="ViT-B/32 weights file for the paper's text encoder")
    parser.add_argument("--out", default=OUT, help=f"result file (default {os.path.relpath(OUT, ROOT)})")
    args = parser.parse_args(argv)
    import torch

    if not torch.cuda.is_available():
        print(f"no CUDA GPU here (torch {torch.__version__}): benchmarks/gpu_train.py measures GPU training and "
              "has nothing to do; nothing was written")
        return 0
    t0 = time.perf_counter()
    deadline = t0 + args.budget
    from core.autoencoder import CONFIGS as AE_CONFIGS
    from core.data.build import default_dataset_dir
    from core.data.dataset import MotionDataset
    from core.denoiser import CONFIGS as DIFFUSION_CONFIGS
    from core.train.autoencoder import TRAIN_CONFIGS as AE_TRAIN
    from core.train.autoencoder import AutoencoderTraining
    from core.train.diffusion import TRAIN_CONFIGS as DIFFUSION_TRAIN
    from core.train.diffusion import DiffusionTraining
    from core.train.distributed import ComputeConfig

    torch.backends.cuda.matmul.allow_tf32 = True  # what a GPU training would use for its float32 parts
    torch.backends.cudnn.allow_tf32 = True
    compute = ComputeConfig(device="cuda", precision="auto")
    with tempfile.TemporaryDirectory() as tmp:
        path = args.dataset or default_dataset_dir()
        if os.path.exists(os.path.join(path, "meta.json")):
            data = f"the dataset cache {path}"
        else:
            path, data = synthetic_cache(os.path.join(tmp, "cache")), "a synthetic cache (random features, 512 clips)"
        dataset = MotionDataset(path)
        print(f"{torch.cuda.get_device_name(0)}; data: {data}")
        report = {"device": torch.cuda.get_device_name(0), "torch": torch.__version__, "cuda": torch.version.cuda,
                  "data": data, "clips": len(dataset.records), "steps_asked": args.steps, "warmup": args.warmup}
        ae = AutoencoderTraining(dataset, AE_CONFIGS["paper"], AE_TRAIN["paper"], compute=compute)
        report["autoencoder"] = {"config": "paper", **measure(ae, args.steps, args.warmup, t0 + args.budget / 2)}
        print("autoencoder:", json.dumps(report["autoencoder"]))
        name, text = _text(args.clip_weights)
        config = dataclasses.replace(DIFFUSION_CONFIGS["paper"], text_encoder=name, text_dim=512,
                                     feature_dim=ae.model.feature_dim)
        diffusion = DiffusionTraining(dataset, config, DIFFUSION_TRAIN["paper"], autoencoder=ae.model,
                                      text_weights=args.clip_weights if name == "clip" else None, compute=compute)
        report["diffusion"] = {"config": "paper", "text_encoder": text,
                               **measure(diffusion, args.steps, args.warmup, deadline)}
        print("diffusion:", json.dumps(report["diffusion"]))
    report["seconds"] = round(time.perf_counter() - t0, 1)
    write_results(report, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
