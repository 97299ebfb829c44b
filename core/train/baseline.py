"""Training the MDM-style motion-space baseline (``python -m core train baseline --config NAME``).

Each sample is a random window of a train clip (its mirror image too, where
the config mirrors) with one of the clip's captions: the window's length is
drawn uniformly between ``min(min_frames, T)`` and ``min(T, max_frames)``
frames and its start uniformly in the clip, and a batch is padded to its
longest window with a mask (the denoiser's key-padding mask and the loss's).
The loss is MDM's "simple" objective, the MSE of the x0 prediction on the
normalised frames of the windows (padding left out), plus, with
``velocity_weight`` above 0, MDM's velocity term on the same frames.  The
text is dropped with probability ``text_drop`` (classifier-free guidance).
The noise schedule and the loss are :class:`core.diffusion.DiffusionProcess`'s,
as for the phase diffusion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from core.baseline import CONFIGS as MODEL_CONFIGS
from core.baseline import BaselineConfig, MotionDiffusion
from core.data.dataset import MotionDataset
from core.diffusion import DiffusionProcess
from core.errors import ConfigError, DatasetError
from core.text import text_encoder
from core.train import distributed
from core.train.common import (TrainConfig, Trainer, card_training_lines, licence_note, pick_config, sampling_weights,
                               selection)
from core.train.distributed import ComputeConfig
from core.train.losses import masked_velocity_mse


@dataclass(frozen=True)
class BaselineTrainConfig(TrainConfig):
    """:class:`TrainConfig` plus what the baseline adds.

    Attributes:
        ema_decay: decay of the weights' moving average that is validated and saved (0: none).
        text_drop: probability of dropping the text (classifier-free guidance; MDM's 10%).
        min_frames: the shortest window (a shorter clip gives windows of its own length).
        velocity_weight: weight of MDM's velocity term (0: the x0 MSE alone, MDM's HumanML3D setting).
        val_items: val windows scored at each validation.
        length_buckets: a batch goes through the denoiser as this many sub-batches of windows of
            similar length, each padded to its own longest (1: one batch padded to the longest window).
            The loss is the same masked mean either way; the frames of padding cost nothing.

    The default's steps and batch (about the CPU time of our default diffusion, issue 20): ours
    trained in 47.7 min on this machine's 2 cores (``models/diffusion/README.md``: 6000 steps of 128,
    0.477 s a step with its validations).  Timed on the same machine in one process with
    OMP_NUM_THREADS=1 while its two cores ran other trainings, 5 steps at a time, interleaved, 4 times
    each, on the same 300 Bandai train clips (and their mirror images; fixed 384-D stand-in text
    embeddings, the shipped autoencoder for ours): our default step took 0.34 s (0.339 to 0.367 over
    three runs), the default baseline's at batch 32 in 8 length buckets 0.64 s (0.643 to 0.658; 1.32 s
    as one padded batch, 0.70 s in 4 buckets, 1.36 s at batch 64 in 8).  A baseline step of 32 costs
    1.9 of ours, so 3000 steps cost 5700 of ours, 0.477 s each: about 45 min on 2 cores (validation, 247
    val windows through the EMA and raw nets every 500 steps, adds under a minute).  The ratio carries
    the load and the second core's gain over to both alike; halving the 1-thread time alone would give
    16 min for the baseline and 17 min for our 6000 steps, far from the 47.7 min ours really took.
    Then measured directly (2026-12-24, the two cores free, ``python -m core train baseline --config
    default --set steps=120 --set val_every=120`` on the Bandai cache): 120 steps in 81 s with one
    validation, 0.6-0.7 s a step (1.4-1.7 steps/s), so 3000 steps would take about 33 min; the
    default is 4400 steps, about 47 min, as ours.
    """

    steps: int = 4400
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup: int = 300
    val_every: int = 500
    ema_decay: float = 0.999
    text_drop: float = 0.1
    min_frames: int = 40
    velocity_weight: float = 0.0
    val_items: int = 256
    length_buckets: int = 8

    def __post_init__(self):
        if not 0.0 <= self.text_drop < 1.0:
            raise ConfigError(f"text_drop must lie in [0, 1), not {self.text_drop}")
        if self.min_frames < 1:
            raise ConfigError(f"min_frames must be at least 1, not {self.min_frames}")
        if self.velocity_weight < 0:
            raise ConfigError(f"velocity_weight must be 0 or more, not {self.velocity_weight}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"ema_decay must lie in [0, 1), not {self.ema_decay}")
        if self.batch_size < 1 or self.steps < 1 or self.val_items < 1 or self.length_buckets < 1:
            raise ConfigError("steps, batch_size, val_items and length_buckets must be at least 1")


TRAIN_CONFIGS = {
    "tiny": BaselineTrainConfig(steps=30, batch_size=8, warmup=5, val_every=10, ema_decay=0.9, min_frames=16,
                                val_items=16, length_buckets=2),
    "default": BaselineTrainConfig(),
    # MDM's HumanML3D run: 600k steps of 64 at lr 1e-4, no weight decay (on a GPU).
    "paper": BaselineTrainConfig(steps=600000, batch_size=64, lr=1e-4, weight_decay=0.0, warmup=2000,
                                 val_every=5000, ema_decay=0.9999),
}


def named_config(name: str) -> tuple[BaselineConfig, BaselineTrainConfig]:
    """Model and training configs called ``name`` (``tiny``, ``default``, ``paper``)."""
    return pick_config("baseline", name, MODEL_CONFIGS, TRAIN_CONFIGS)


def window_batch(clips, rows, rng: np.random.Generator, min_frames: int,
                 max_frames: int) -> tuple[torch.Tensor, torch.Tensor, list[tuple[int, int]]]:
    """Random windows of ``clips[rows]``, padded to the longest: features ``(B, L, D)`` (unnormalised,
    zero past each window), ``mask (B, L)`` (True on the window's frames) and each ``(start, length)``.

    A clip of ``T`` frames gives a window of ``uniform{min(min_frames, T) .. min(T, max_frames)}``
    frames starting uniformly in ``0 .. T - length``.
    """
    spans = window_spans(clips, rows, rng, min_frames, max_frames)
    x, mask = window_frames(clips, rows, spans)
    return x, mask, spans


def window_spans(clips, rows, rng: np.random.Generator, min_frames: int, max_frames: int) -> list[tuple[int, int]]:
    """The ``(start, length)`` of :func:`window_batch`'s random window of each of ``clips[rows]``."""
    spans = []
    for r in rows:
        T = len(clips[r].features)
        hi = min(T, max_frames)
        length = int(rng.integers(min(min_frames, hi), hi + 1))
        spans.append((int(rng.integers(0, T - length + 1)), length))
    return spans


def window_frames(clips, rows, spans: list[tuple[int, int]]) -> tuple[torch.Tensor, torch.Tensor]:
    """Features ``(B, L, D)`` of the windows ``spans`` of ``clips[rows]`` (zero past each) and their ``mask (B, L)``."""
    L = max(n for _, n in spans)
    D = clips[rows[0]].features.shape[1]
    x = torch.zeros(len(rows), L, D)
    mask = torch.zeros(len(rows), L, dtype=torch.bool)
    for j, (r, (a, n)) in enumerate(zip(rows, spans)):
        x[j, :n] = torch.from_numpy(np.array(clips[r].features[a:a + n], np.float32))
        mask[j, :n] = True
    return x, mask


class BaselineTraining(Trainer):
    """One training run; :meth:`run` yields ``(step, steps)``; the best (EMA) model ends in ``self.model``.

    Args:
        text_weights: weights file of a text encoder that takes one (``clip``).
    """

    def __init__(self, dataset: MotionDataset, model_config: BaselineConfig, train_config: BaselineTrainConfig,
                 resume_path: str | None = None, text_weights: str | None = None,
                 compute: ComputeConfig | None = None):
        super().__init__(dataset, model_config, train_config, resume_path, compute)
        if model_config.feature_dim != dataset.layout.dim:
            raise ConfigError(f"the baseline config has feature_dim={model_config.feature_dim} but the dataset's "
                              f"features are {dataset.layout.dim}-D; set --set model.feature_dim={dataset.layout.dim}")
        self.text = text_encoder(model_config.text_encoder, text_weights)
        if self.text.dim != model_config.text_dim:
            raise ConfigError(f"text_dim={model_config.text_dim} but the {self.text.name} encoder gives "
                              f"{self.text.dim}-D embeddings")
        self.train_clips = dataset.clips("train", mirror=train_config.mirror)
        if not self.train_clips:
            raise DatasetError(f"{dataset.root} has no train clips")
        self.clip_weights = sampling_weights(self.train_clips, train_config.balance, train_config.balance_style)
        self.val_clips = dataset.clips("val", mirror=False)
        if not self.val_clips:
            raise DatasetError(f"{dataset.root} has no val clips")
        torch.manual_seed(train_config.seed)
        self.model = MotionDiffusion(model_config, dataset.normalizer.mean, dataset.normalizer.std,
                                     ema_decay=train_config.ema_decay)
        self.process = DiffusionProcess.from_config(model_config)
        captions = sorted({c for clip in self.train_clips + self.val_clips for c in clip.captions})
        self._captions = dict(zip(captions, self.text.encode(captions)))
        self._val_batch = self._fixed_val_batch()

    # --- data ---------------------------------------------------------------------
    def _batch(self, clips, rows, rng: np.random.Generator) -> dict:
        """Windows, their mask and captions' embeddings of ``clips[rows]`` (normalised, zero past each window)."""
        x, mask, _ = window_batch(clips, rows, rng, self.cfg.min_frames, self.mcfg.max_frames)
        x0 = self.model.normalize(x) * mask[..., None]  # (B, L, D)
        picked = [clips[r].captions[int(rng.integers(len(clips[r].captions)))] for r in rows]
        return {"x0": x0, "mask": mask, "text": torch.stack([self._captions[c] for c in picked])}

    def _fixed_val_batch(self) -> dict:
        rng = np.random.default_rng(12345)
        rows = list(range(len(self.val_clips)))[: self.cfg.val_items]
        batch = self._batch(self.val_clips, rows, rng)
        g = torch.Generator().manual_seed(12345)
        B = len(rows)
        batch["n"] = torch.randint(0, self.process.steps, (B,), generator=g)
        batch["noise"] = torch.randn(batch["x0"].shape, generator=g)
        batch["text_mask"] = torch.ones(B, dtype=torch.bool)
        return batch

    def losses(self, net, batch: dict, buckets: int | None = None, rows: np.ndarray | None = None
               ) -> dict[str, torch.Tensor]:
        """``{"x0", ["velocity",] "loss"}`` of ``net`` on a batch holding ``x0, mask, text, n, noise, text_mask``
        (``x0, noise (B, L, D)``, ``mask (B, L)``, ``text (B, text_dim)``, ``n, text_mask (B,)``).

        The batch goes through ``net`` in ``buckets`` (default: the config's ``length_buckets``)
        sub-batches of similar window lengths, each cut to its longest window; each term is the
        mean over the whole batch's frames (pairs of frames for the velocity), as in one pass.
        ``rows``: only these rows of the batch, as their part of its loss (the means' denominators
        the whole batch's); None: all of them.
        """
        weight = self.cfg.velocity_weight
        lengths = batch["mask"].sum(1)  # (B,)
        if rows is None:
            order = torch.argsort(lengths, stable=True)
        else:
            mine = torch.as_tensor(rows, dtype=torch.long, device=lengths.device)
            order = mine[torch.argsort(lengths[mine], stable=True)]
        groups = [g for g in torch.tensor_split(order, min(buckets or self.cfg.length_buckets, len(order))) if len(g)]
        frames, pairs = lengths.sum().clamp(min=1), (lengths - 1).clamp(min=0).sum().clamp(min=1)
        total: dict[str, torch.Tensor] = {}
        for g in groups:
            L = int(lengths[g].max())
            x0, mask = batch["x0"][g, :L], batch["mask"][g, :L]  # (b, L, D), (b, L)
            cond = {"text": batch["text"][g], "text_mask": batch["text_mask"][g], "frame_mask": mask}

            def terms(pred, x0=x0, mask=mask):
                return {"velocity": (weight, masked_velocity_mse(pred, x0, mask))} if weight > 0 else {}

            out = self.process.training_losses(self.amp(net), x0, batch["n"][g], batch["noise"][g, :L], cond, terms,
                                               mask=mask)
            share = {"latent": mask.sum() / frames, "velocity": (lengths[g] - 1).clamp(min=0).sum() / pairs}
            for key in ("latent", "velocity"):
                if key in out:
                    total[key] = total.get(key, 0.0) + share[key] * out[key]
        result = {"x0": total["latent"]}
        loss = result["x0"]
        if "velocity" in total:
            result["velocity"] = total["velocity"]
            loss = loss + weight * total["velocity"]
        result["loss"] = loss
        return result

    # --- Trainer hooks ------------------------------------------------------------
    def draw(self, rng: np.random.Generator) -> dict:
        """Clips, windows, captions, diffusion steps, noise and text drops of one batch."""
        clips = self.train_clips
        rows = rng.choice(len(clips), self.cfg.batch_size, p=self.clip_weights)
        spans = window_spans(clips, rows, rng, self.cfg.min_frames, self.mcfg.max_frames)
        picked = [clips[r].captions[int(rng.integers(len(clips[r].captions)))] for r in rows]
        B, L, D = len(rows), max(n for _, n in spans), clips[rows[0]].features.shape[1]
        return {"rows": rows, "spans": spans, "picked": picked, "n": torch.randint(0, self.process.steps, (B,)),
                "noise": torch.randn((B, L, D)), "text_mask": torch.rand(B) >= self.cfg.text_drop}

    def build(self, plan: dict) -> dict:
        """``x (B, L, D)`` unnormalised windows, their ``mask (B, L)``, ``text (B, text_dim)`` and the draws."""
        x, mask = window_frames(self.train_clips, plan["rows"], plan["spans"])
        return {"x": x, "mask": mask, "text": torch.stack([self._captions[c] for c in plan["picked"]]),
                **{k: plan[k] for k in ("n", "noise", "text_mask")}}

    def part_loss(self, batch: dict, rows: np.ndarray | None = None) -> torch.Tensor:
        batch = dict(batch)
        batch["x0"] = self.model.normalize(batch.pop("x")) * batch["mask"][..., None]  # (B, L, D)
        return self.losses(self.model.denoiser, batch, rows=rows)["loss"]

    def after_step(self, step: int) -> None:
        self.model.update_ema()

    def on_device(self, device: torch.device) -> None:
        self._val_batch = distributed.to_device(self._val_batch, device)

    @torch.no_grad()
    def validate(self) -> dict:
        out = {f"val_{k}": float(v) for k, v in self.losses(self.model.sampling_net, self._val_batch).items()}
        if self.model.ema is not None:  # the raw weights too, to see what the EMA buys
            out["val_x0_raw"] = float(self.losses(self.model.denoiser, self._val_batch)["x0"])
        return out

    @torch.no_grad()
    def finish(self) -> None:
        """Keep the EMA only if it helps: save whichever of EMA and raw weights has the lower val loss."""
        self.ema_used = None
        if self.model.ema is None:
            return
        ema = float(self.losses(self.model.ema, self._val_batch)["loss"])
        raw = float(self.losses(self.model.denoiser, self._val_batch)["loss"])
        self.ema_used = ema <= raw
        self.ema_comparison = {"val_loss_ema": ema, "val_loss_raw": raw}
        if not self.ema_used:
            self.model.ema.load_state_dict(self.model.denoiser.state_dict())

    def summary(self) -> dict:
        return {**super().summary(), "train_clips": len(self.train_clips), "val_clips": len(self.val_clips),
                "ema_used": getattr(self, "ema_used", None), "ema_comparison": getattr(self, "ema_comparison", None)}


def model_card(summary: dict, dataset: MotionDataset, command: str, config_name: str,
               evaluation: dict | None = None) -> str:
    """The checkpoint's ``README.md``: what the model is, how it was trained, on what data."""
    best = summary.get("best") or {}
    cfg, tc = summary["model_config"], summary["train_config"]
    comparison = summary.get("ema_comparison")
    ema = ""
    if comparison:
        ema = f" (val loss {comparison['val_loss_ema']:.4f} with the EMA, {comparison['val_loss_raw']:.4f} raw)"
    velocity = f" + {tc['velocity_weight']:g} × MDM's velocity term" if tc["velocity_weight"] > 0 else ""
    lines = [
        "# MDM-style motion-space diffusion baseline",
        "",
        "The motion-space baseline of issue 20, in the mould of MDM (Tevet et al., ICLR 2023), trained to be "
        "compared with the phase diffusion: a "
        f"{cfg['layers']}-layer, {cfg['width']}-wide transformer encoder over the frames of the motion (the "
        f"dataset's normalised {cfg['feature_dim']}-D features at {dataset.fps:g} fps, one token a frame with a "
        f"sinusoidal frame encoding), with a text token (the `{cfg['text_encoder']}` embedding; a learned null "
        f"when dropped) and a diffusion-step token; x0 objective, {cfg['schedule']} schedule with "
        f"{cfg['diffusion_steps']} steps, classifier-free guidance {cfg['guidance']} and {cfg['sample_steps']} "
        "DDIM steps by default. The same train split, features, text encoder, noise schedule and guidance as the "
        "phase diffusion; the `default` config's steps are set for about the CPU time of its `default` training "
        "(this run's time is below). See `core/baseline.py` and `core/train/baseline.py`.",
        "",
        "**These weights do not ship** with the Blender extension; they are for the comparison "
        "(`core.eval.evaluate(BaselineGenerator.load(folder), ...)`).",
        "",
        licence_note(dataset),
        "",
        *card_training_lines(summary, dataset, command, config_name),
        f"- Windows: a random window of each drawn train clip, its length uniform between "
        f"min({tc['min_frames']}, T) and min(T, {cfg['max_frames']}) frames, batches padded and masked; "
        f"text dropped with probability {tc['text_drop']:g}.",
        f"- Loss: masked MSE of the x0 prediction on the normalised frames{velocity}; AdamW, lr {tc['lr']:g} "
        f"(cosine, {tc['warmup']} warm-up steps).",
        f"- Weights saved: {'the EMA' if summary.get('ema_used') else 'the raw (not EMA) weights'}{ema}.",
        f"- {selection(summary)}: loss {best.get('val_loss', float('nan')):.4f} "
        f"(x0 {best.get('val_x0', float('nan')):.4f}"
        + (f", velocity {best['val_velocity']:.4f}" if "val_velocity" in best else "") + ").",
    ]
    if evaluation is not None:
        lines += ["", "## Evaluation", ""]
        lines += [f"- {k}: {v}" for k, v in evaluation.items()]
    lines += ["", "## Files", "", "`config.json` (sizes, training summary, data version) and `model.safetensors` "
              "(the denoiser that won on val, EMA or raw, and the feature mean and std). Load with "
              "`core.baseline.MotionDiffusion.load(folder)`; sample with `core.baseline.BaselineGenerator`.", ""]
    return "\n".join(lines)


__all__ = ["BaselineTrainConfig", "BaselineTraining", "TRAIN_CONFIGS", "named_config", "window_batch", "window_spans",
           "window_frames",
           "model_card"]
