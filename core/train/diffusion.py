"""Training the phase diffusion (``python -m core train diffusion --config NAME``).

The frozen autoencoder turns every train clip's top-W primary segments
(the periodicity-based augmentation of §3.1) into latents ``X^0 = E(J^{t_s:t_e})``
once, before the loop.  Each sample is one such segment with one of its
clip's captions, the pose at ``t_s`` as the start-pose condition and the
segment's length as the cycle condition.  The loss is Eq. 9 on the
standardised latent, plus ``motion_weight`` times the MSE between the
motion the frozen decoder makes of ``X̂^0`` (one period from ``k = 0``) and
the real frames of the segment, plus ``travel_weight`` times the squared
error of the net turn and mean root velocity over the whole decoded period
(so a walk goes straight and at its speed), plus the cycle head's squared
error in log seconds.  Text is dropped with probability ``text_drop`` (classifier-free
guidance) and the pose with ``pose_drop`` (pose-free generation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from core.autoencoder import PhaseAutoencoder
from core.data.captions import mirror_caption
from core.data.dataset import MotionDataset
from core.denoiser import CONFIGS as MODEL_CONFIGS
from core.denoiser import DiffusionConfig, PhaseDenoiser
from core.diffusion import DiffusionProcess, batch_mean, masked_count
from core.errors import CheckpointError, ConfigError, DatasetError
from core.phase import latent_from_phases
from core.phrasings import Phrasings
from core.segments import one_off_contents, played_once, trained_one_off
from core.text import text_encoder
from core.train import distributed
from core.train.common import (TrainConfig, Trainer, card_command, card_training_lines, licence_note, one_off_lines,
                               pick_config, sampling_weights, selection)
from core.train.distributed import ComputeConfig
from core.train.evaluator import probe_label
from core.train.losses import decoded_motion, decoded_travel, masked_mse, real_travel
from core.train.travel import fit_rate_statistics, head_captions, travel_head_loss, travel_rates


@dataclass(frozen=True)
class DiffusionTrainConfig(TrainConfig):
    """:class:`TrainConfig` plus what the diffusion adds.

    Attributes:
        text_drop, pose_drop: probabilities of dropping each condition (classifier-free
            guidance; pose-free generation).
        motion_weight: weight of the decoded-motion term of the loss.
        travel_weight: weight of the travel term: the squared error of the net turn (radians)
            and mean root velocity (m/s) over one whole decoded period.  A walk's yaw
            error adds up period after period, so it must be right to the degree.
        ema_decay: decay of the weights' moving average that is validated and shipped (0: none).
        motion_items: samples per batch that also get the decoded-motion term (it is the costly part).
        motion_frames: most frames of a period the motion term decodes.
        cycle_weight: weight of the cycle head's loss.
        travel_head_weight: weight of the travel head's loss (the squared error of its standardised
            turn and travel rates against each real period's; models with a head only).
        once_weight: weight of the once head's loss (binary cross-entropy on whether each row's content
            is done once; models with the head only).
        one_off: train on each clip of an action done once (:func:`core.segments.one_off_contents`)
            encoded whole, as one period, as the autoencoder with ``one_off`` learnt to encode it, and
            the once head on those contents; off: every clip by its Eq. 1 segments (and a once head
            learns that nothing is done once).
        val_items: val segments scored at each validation.
        init_from: a diffusion checkpoint folder to start from ("": random initialisation): its
            denoiser, cycle head and travel head (where it has one), of the same sizes; the latent
            statistics are this run's (its autoencoder's latents of this dataset).  A model trained
            on the Bandai corpus goes on learning a wider one this way, from where it stands.
        label_weight: weight of the label term (0: none): a linear :class:`LabelHead` reads each
            caption's content and style back from the denoiser's text token (cross-entropy), so
            the token the denoiser is conditioned on is laid out by what a caption means, not by
            its wording, and a phrasing it never met lands among the captions of its meaning.
            The head exists only in training; the checkpoint does not carry it.
        text_noise: the norm of the Gaussian noise added to each training caption's embedding
            (renormalised to the unit sphere; 0: none), so the denoiser, cycle and once heads see a
            neighbourhood of every caption rather than its point (0.5: cosine about 0.89).
    """

    steps: int = 6000
    batch_size: int = 128
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup: int = 500
    val_every: int = 1000
    ema_decay: float = 0.999
    motion_items: int = 32
    motion_frames: int = 48
    cycle_weight: float = 1.0
    travel_head_weight: float = 1.0
    once_weight: float = 1.0
    one_off: bool = False
    val_items: int = 512
    text_drop: float = 0.1
    pose_drop: float = 0.25
    motion_weight: float = 1.0
    travel_weight: float = 1.0
    init_from: str = ""
    label_weight: float = 0.0
    text_noise: float = 0.0


TRAIN_CONFIGS = {
    "tiny": DiffusionTrainConfig(steps=30, batch_size=16, warmup=5, val_every=10, ema_decay=0.9, motion_items=4,
                                 motion_frames=16, val_items=16),
    "default": DiffusionTrainConfig(),
    "paper": DiffusionTrainConfig(steps=200000, batch_size=128, lr=1e-4, warmup=2000, val_every=5000,
                                  ema_decay=0.9999, motion_items=128, motion_frames=64),
}


def named_config(name: str) -> tuple[DiffusionConfig, DiffusionTrainConfig]:
    """Model and training configs called ``name`` (``tiny``, ``default``, ``paper``)."""
    return pick_config("diffusion", name, MODEL_CONFIGS, TRAIN_CONFIGS)


def row_weights(table, balance: float, by_style: bool = False) -> np.ndarray | None:
    """Draw probabilities of a :class:`SegmentTable`'s rows: each clip's share of
    :func:`core.train.common.sampling_weights`, split evenly over its segments (None: uniform)."""
    per_clip = sampling_weights(table.clips, balance, by_style)
    if per_clip is None:
        return None
    clip = np.asarray(table.clip)
    rows_of = np.bincount(clip, minlength=len(table.clips))
    w = per_clip[clip] / rows_of[clip]
    return w / w.sum()


@dataclass
class SegmentTable:
    """Every (clip, primary segment) pair of a split, with what training needs of it.

    Attributes:
        clip: ``(N,)`` index into ``clips``.
        t_s, t_e: ``(N,)`` segment frames.
        latent: ``(N, 3, M)`` ``X^0`` of the frozen encoder, as :func:`latent_from_phases`.
        pose: ``(N, D)`` normalised features at ``t_s``.
        cycle: ``(N,)`` segment length in seconds.
        travel: ``(N, 3)`` net turn and root travel of each real period (:func:`core.train.losses.real_travel`),
            filled in by the training when its loss needs it.
        once: ``(N,)`` 1.0 where the row's clip is of an action done once (its whole length one
            period), else 0.0; filled in by the training.
    """

    clips: list
    clip: np.ndarray
    t_s: np.ndarray
    t_e: np.ndarray
    latent: torch.Tensor
    pose: torch.Tensor
    cycle: torch.Tensor
    travel: torch.Tensor | None = None
    once: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.clip)


@torch.no_grad()
def segment_table(clips, autoencoder: PhaseAutoencoder, fps: float, top: int | None = None,
                  batch: int = 256) -> SegmentTable:
    """Encode the top-``top`` segments (all when None) of ``clips`` with the frozen encoder (on its device;
    the table is on the CPU)."""
    rows = [(i, a, b) for i, c in enumerate(clips) for a, b in (c.segments if top is None else c.segments[:top])]
    if not rows:
        raise DatasetError("no clip has a primary segment to train on")
    latents, poses = [], []
    for start in range(0, len(rows), batch):
        part = rows[start:start + batch]
        crops = [clips[i].features[a:b + 1] for i, a, b in part]
        T = max(len(c) for c in crops)
        x = torch.zeros(len(part), T, crops[0].shape[1])
        for j, c in enumerate(crops):
            x[j, : len(c)] = torch.from_numpy(np.array(c, np.float32))
            x[j, len(c):] = x[j, len(c) - 1]
        t_e = torch.tensor([b - a for _, a, b in part])
        x, t_e = x.to(autoencoder.mean.device), t_e.to(autoencoder.mean.device)
        X = autoencoder.encode(x, torch.zeros_like(t_e), t_e)
        latents.append(latent_from_phases(X).cpu())
        poses.append(autoencoder.normalize(x[:, 0]).cpu())
    idx = np.array([r[0] for r in rows])
    t_s = np.array([r[1] for r in rows])
    t_e = np.array([r[2] for r in rows])
    return SegmentTable(clips, idx, t_s, t_e, torch.cat(latents), torch.cat(poses),
                        torch.from_numpy((t_e - t_s) / fps).float())


def fit_once_head(head: torch.nn.Module, text: torch.Tensor, once: torch.Tensor, weight: torch.Tensor,
                  steps: int = 400, lr: float = 1e-2, weight_decay: float = 1e-2) -> dict:
    """Fit the once head alone on caption embeddings ``text (N, dim)`` and their labels ``once (N,)``
    (weighted cross-entropy, full batch) before the run: it is a text classifier that needs none of
    the denoiser, and inside the run its small gradients would be clipped away beside the
    denoiser's.  Returns its weighted ``loss`` and the share of captions it gets ``right``."""
    opt = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=weight_decay)
    for _ in range(steps):
        opt.zero_grad()
        loss = (F.binary_cross_entropy_with_logits(head(text), once, reduction="none") * weight).mean()
        loss.backward()
        opt.step()
    with torch.no_grad():
        logit = head(text)
        loss = float((F.binary_cross_entropy_with_logits(logit, once, reduction="none") * weight).mean())
        right = float(((logit > 0).float() == once).float().mean())
    return {"loss": round(loss, 4), "right": round(right, 4), "captions": len(once),
            "once_captions": int(once.sum())}


def latent_statistics(latent: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel ``mean, std (3, M)`` of latents ``(N, 3, M)``; a near-constant channel gets a floor.

    The floor (1% of the median std) keeps a phase the encoder left unused from
    being blown up to unit variance and then sampled as noise.
    """
    mean = latent.mean(0)
    std = latent.std(0)
    return mean, std.clamp(min=float(std.median()) * 0.01 + 1e-8)


class LabelHead(nn.Module):
    """Training-only probe of the denoiser's text token: token ``(B, width)`` → content and style
    logits ``(B, len(contents)), (B, len(styles))`` (``DiffusionTrainConfig.label_weight``)."""

    def __init__(self, width: int, contents: tuple[str, ...], styles: tuple[str, ...]):
        super().__init__()
        self.contents, self.styles = tuple(contents), tuple(styles)
        self.content = nn.Linear(width, len(self.contents))
        self.style = nn.Linear(width, len(self.styles))

    def forward(self, token: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.content(token), self.style(token)

    def targets(self, clips, clip_index) -> tuple[torch.Tensor, torch.Tensor]:
        """Class indices ``(N,), (N,)`` of the clips ``clips[clip_index]`` (-1: a class it has not)."""
        out = []
        for name, classes in (("content", self.contents), ("style", self.styles)):
            index = {label: i for i, label in enumerate(classes)}
            out.append(torch.tensor([index.get(probe_label(clips[i], name), -1) for i in clip_index],
                                    dtype=torch.long))
        return out[0], out[1]


def label_loss(head: LabelHead, token: torch.Tensor, content: torch.Tensor, style: torch.Tensor,
               count: float | None = None) -> torch.Tensor:
    """Mean (over ``count`` rows, default the batch) of the content and style cross-entropies of
    text tokens ``(B, width)``; rows whose class is -1 add nothing."""
    lc, ls = head(token)
    ce = (F.cross_entropy(lc, content.clamp(min=0), reduction="none") * (content >= 0)
          + F.cross_entropy(ls, style.clamp(min=0), reduction="none") * (style >= 0))
    return batch_mean(ce, count)


def noisy_text(text: torch.Tensor, noise: torch.Tensor, norm: float) -> torch.Tensor:
    """Embeddings ``text (B, dim)`` moved by ``norm`` times the unit-variance ``noise (B, dim)`` / sqrt(dim),
    back on the unit sphere."""
    moved = text + noise * (norm / math.sqrt(text.shape[1]))
    return moved / moved.norm(dim=1, keepdim=True).clamp(min=1e-8)


class DiffusionTraining(Trainer):
    """One training run; :meth:`run` yields ``(step, steps)``; the best (EMA) model ends in ``self.model``.

    Args:
        autoencoder: the frozen autoencoder (default: the shipped one).
        text_weights: weights file of a text encoder that takes one (``clip``).
    """

    def __init__(self, dataset: MotionDataset, model_config: DiffusionConfig, train_config: DiffusionTrainConfig,
                 resume_path: str | None = None, autoencoder: PhaseAutoencoder | None = None,
                 text_weights: str | None = None, compute: ComputeConfig | None = None):
        super().__init__(dataset, model_config, train_config, resume_path, compute)
        if train_config.label_weight < 0 or train_config.text_noise < 0:
            raise ConfigError("label_weight and text_noise must be 0 or more")
        if autoencoder is None:
            from core.checkpoint import shipped

            autoencoder = PhaseAutoencoder.load(shipped("autoencoder"))
        self.autoencoder = autoencoder.eval().requires_grad_(False).to(self.device)
        if autoencoder.config.phase_model != "fixed":
            raise ConfigError("the diffusion needs an autoencoder with fixed integer frequencies")
        for field, want in (("num_phases", autoencoder.config.num_phases), ("feature_dim", autoencoder.feature_dim)):
            if getattr(model_config, field) != want:
                raise ConfigError(f"the diffusion config has {field}={getattr(model_config, field)} but the "
                                  f"autoencoder it trains on has {want}; set --set model.{field}={want} "
                                  "or train on a matching autoencoder")
        self.mcfg = model_config
        self.text = text_encoder(model_config.text_encoder, text_weights)
        if self.text.dim != model_config.text_dim:
            raise ConfigError(f"text_dim={model_config.text_dim} but the {self.text.name} encoder gives "
                              f"{self.text.dim}-D embeddings")
        train_clips = dataset.clips("train", mirror=train_config.mirror)
        val_clips = dataset.clips("val", mirror=False)
        if not val_clips:
            raise DatasetError(f"{dataset.root} has no val clips")
        self.one_off: tuple[str, ...] = ()
        if train_config.one_off:
            # the autoencoder's list: the diffusion trains on the latents it encoded those clips into
            self.one_off = trained_one_off(autoencoder) or one_off_contents(train_clips, dataset.fps)
            train_clips, val_clips = played_once(train_clips, self.one_off), played_once(val_clips, self.one_off)
        self.train_table = segment_table(train_clips, autoencoder, dataset.fps)
        self.row_weights = row_weights(self.train_table, train_config.balance, train_config.balance_style)
        self.val_table = segment_table(val_clips, autoencoder, dataset.fps, top=1)
        for table in (self.train_table, self.val_table):
            table.once = torch.tensor([float(table.clips[i].content in self.one_off) for i in table.clip])
        self.layout = dataset.layout
        if train_config.travel_weight > 0 or model_config.travel_head:
            for table in (self.train_table, self.val_table):
                table.travel = real_travel(table.clips, list(zip(table.clip, table.t_s, table.t_e)), dataset.layout)
        mean, std = latent_statistics(self.train_table.latent)
        torch.manual_seed(train_config.seed)
        self.model = PhaseDenoiser(model_config, mean, std, ema_decay=train_config.ema_decay)
        self.label_head: LabelHead | None = None
        self.base = start_from(self.model, train_config.init_from) if train_config.init_from else None
        if self.model.travel_head is not None:
            fit_rate_statistics(self.model.travel_head, travel_rates(self.train_table.travel, self.train_table.cycle))
        self.process = DiffusionProcess.from_config(model_config)
        self._captions = {}
        clips = self.train_table.clips + self.val_table.clips
        self._head_captions = {c.name: head_captions(c) for c in clips} if self.model.travel_head is not None else {}
        self._embed_captions(clips)
        if self.model.once_head is not None:
            self.once_fit = fit_once_head(self.model.once_head, *self._once_examples(self.train_table))
        if train_config.label_weight > 0:
            train = self.train_table.clips
            contents, styles = ({probe_label(c, name) for c in train} for name in ("content", "style"))
            # a submodule of the model, so the optimiser trains it; PhaseDenoiser.save leaves it out
            self.model.label_head = self.label_head = LabelHead(model_config.width, tuple(sorted(contents)),
                                                                tuple(sorted(styles)))
            for table in (self.train_table, self.val_table):
                table.label_content, table.label_style = self.label_head.targets(table.clips, table.clip)
        self._val_batch = self._fixed_val_batch()

    # --- data ---------------------------------------------------------------------
    def _once_examples(self, table: SegmentTable) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(text (N, text_dim), once (N,), weight (N,))``: every caption of the table's clips, whether
        its clip is of an action done once, and a weight that gives each content an equal say."""
        seen, texts, labels, contents = set(), [], [], []
        for c in table.clips:
            for cap in c.captions:
                if (cap, c.content) not in seen:
                    seen.add((cap, c.content))
                    texts.append(cap)
                    labels.append(float(c.content in self.one_off))
                    contents.append(c.content)
        count = {k: contents.count(k) for k in set(contents)}
        weight = torch.tensor([1.0 / count[k] for k in contents])
        return (torch.stack([self._captions[t] for t in texts]), torch.tensor(labels),
                weight * len(weight) / weight.sum())

    def _embed_captions(self, clips) -> None:
        captions = {c for clip in clips for c in clip.captions}
        if self.model.travel_head is not None:  # the head's captions and each one's mirror image too
            captions |= {c for pool in self._head_captions.values() for c in pool}
            captions |= {mirror_caption(c) for c in captions}
        captions = sorted(captions)
        emb = self.text.encode(captions)
        self._captions = dict(zip(captions, emb))

    def _draw_captions(self, table: SegmentTable, rows: np.ndarray,
                       rng: np.random.Generator) -> tuple[list[str], list[str] | None]:
        """One caption of each row's clip, and one of the travel head's pool (None: no head)."""
        picked = [table.clips[table.clip[r]].captions[int(rng.integers(len(table.clips[table.clip[r]].captions)))]
                  for r in rows]
        head = None
        if self.model.travel_head is not None:  # the head reads its own draw (sideless turns too)
            pools = [self._head_captions[table.clips[table.clip[r]].name] for r in rows]
            head = [pool[int(rng.integers(len(pool)))] for pool in pools]
        return picked, head

    def _assemble(self, table: SegmentTable, rows: np.ndarray, picked: list[str], head: list[str] | None) -> dict:
        """``latent (B, 3, M)`` (not yet standardised), ``text (B, text_dim)``, ``pose (B, D)``,
        ``cycle (B,)`` and, with a travel head, its ``head_text, mirrored_text`` and target ``rates (B, 4)``."""
        batch = {"rows": rows, "latent": table.latent[rows], "text": torch.stack([self._captions[c] for c in picked]),
                 "pose": table.pose[rows], "cycle": table.cycle[rows]}
        if self.model.once_head is not None:
            batch["once"] = table.once[rows]
        if self.label_head is not None:
            batch["label_content"], batch["label_style"] = table.label_content[rows], table.label_style[rows]
        if head is not None:
            batch["head_text"] = torch.stack([self._captions[c] for c in head])
            batch["mirrored_text"] = torch.stack([self._captions[mirror_caption(c)] for c in head])
            batch["rates"] = travel_rates(table.travel[rows], batch["cycle"])
        return batch

    def _batch(self, table: SegmentTable, rows: np.ndarray, rng: np.random.Generator) -> dict:
        batch = self._assemble(table, rows, *self._draw_captions(table, rows, rng))
        batch["z0"] = self.model.standardize(batch.pop("latent"))
        return batch

    def _fixed_val_batch(self) -> dict:
        rng = np.random.default_rng(12345)
        rows = np.arange(min(len(self.val_table), self.cfg.val_items))
        batch = self._batch(self.val_table, rows, rng)
        g = torch.Generator().manual_seed(12345)
        B = len(rows)
        batch["n"] = torch.randint(0, self.process.steps, (B,), generator=g)
        batch["noise"] = torch.randn(batch["z0"].shape, generator=g)
        batch["text_mask"] = torch.ones(B, dtype=torch.bool)
        batch["pose_mask"] = torch.rand(B, generator=g) > self.cfg.pose_drop
        return batch

    def _motion_frames(self, table: SegmentTable, rows: np.ndarray, frames: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Real frames ``(B, frames, D)`` (unnormalised) from each ``t_s``, and the mask of frames in the segment."""
        D = self.autoencoder.feature_dim
        x = torch.zeros(len(rows), frames, D)
        mask = torch.zeros(len(rows), frames, dtype=torch.bool)
        for j, r in enumerate(rows):
            f = table.clips[table.clip[r]].features
            a, b = int(table.t_s[r]), int(table.t_e[r])
            n = min(frames, b - a + 1)
            x[j, :n] = torch.from_numpy(np.array(f[a:a + n], np.float32))
            mask[j, :n] = True
        return x, mask

    def _decoded_inputs(self, table: SegmentTable, rows: np.ndarray) -> dict:
        """What the decoded terms compare the predictions of ``rows`` with: their period lengths
        ``L (k,)`` (frames), the real frames ``motion_x (k, frames, D)`` (unnormalised) and their
        ``motion_mask (k, frames)``, the real net turn and travel ``travel (k, 3)``."""
        tc = self.cfg
        L = torch.from_numpy((table.t_e[rows] - table.t_s[rows]).astype(np.int64))
        out = {"L": L}
        if not len(rows):
            return out
        if tc.motion_weight > 0:
            frames = int(min(tc.motion_frames, int(L.max()) + 1))
            out["motion_x"], out["motion_mask"] = self._motion_frames(table, rows, frames)
        if tc.travel_weight > 0:
            out["travel"] = table.travel[torch.from_numpy(np.asarray(rows))]
        return out

    def losses(self, net, batch: dict, table: SegmentTable, motion_rows: int,
               totals: dict | None = None) -> dict[str, torch.Tensor]:
        """The loss terms on one batch (``batch`` holds ``n, noise, text_mask, pose_mask``).

        ``totals``: the denominators of the means over the whole batch these rows are part of
        (:meth:`part_loss`); None: this is the whole batch.
        """
        model, tc = self.model, self.cfg
        t = totals or {}
        cond = {k: batch[k] for k in ("text", "text_mask", "pose", "pose_mask", "cycle")}
        out = self.process.training_losses(self.amp(net), batch["z0"], batch["n"], batch["noise"], cond,
                                           lambda pred: self._decoded_terms(pred, batch, table, motion_rows, totals),
                                           count=t.get("latent"))
        out["cycle"] = batch_mean((model.cycle_head(batch["text"]) - torch.log(batch["cycle"])) ** 2, t.get("cycle"))
        out["loss"] = out["loss"] + tc.cycle_weight * out["cycle"]
        if model.travel_head is not None:
            out["travel_head"] = travel_head_loss(model.travel_head, batch["head_text"], batch["mirrored_text"],
                                                  batch["rates"], t.get("travel_head"))
            out["loss"] = out["loss"] + tc.travel_head_weight * out["travel_head"]
        if model.once_head is not None:
            bce = F.binary_cross_entropy_with_logits(model.once_head(batch["text"]), batch["once"], reduction="none")
            out["once"] = batch_mean(bce, t.get("once"))
            out["loss"] = out["loss"] + tc.once_weight * out["once"]
        if self.label_head is not None:
            out["label"] = label_loss(self.label_head, net.text_in(batch["text"]), batch["label_content"],
                                      batch["label_style"], t.get("label"))
            out["loss"] = out["loss"] + tc.label_weight * out["label"]
        return out

    def _decoded_terms(self, pred: torch.Tensor, batch: dict, table: SegmentTable, motion_rows: int,
                       totals: dict | None = None) -> dict[str, tuple[float, torch.Tensor]]:
        """The motion and travel terms of the first ``motion_rows`` predictions ``(B, 3, M)`` (standardised)."""
        tc, terms, t = self.cfg, {}, totals or {}
        k = min(motion_rows, len(pred))
        if k <= 0:
            return terms
        d = batch.get("decoded") or distributed.to_device(self._decoded_inputs(table, batch["rows"][:k]), pred.device)
        z = self.model.unstandardize(pred[:k])
        L = d["L"][:k]
        if tc.motion_weight > 0:
            target, mask = self.autoencoder.normalize(d["motion_x"][:k]), d["motion_mask"][:k]
            terms["motion"] = (tc.motion_weight, masked_mse(decoded_motion(self.autoencoder, z, L, target.shape[1]),
                                                            target, mask, t.get("motion")))
        if tc.travel_weight > 0:
            got = decoded_travel(self.autoencoder, z, L, self.layout, t.get("travel_frames"))
            want = d["travel"][:k]
            seconds = (L.float() / self.dataset.fps)[:, None]
            err = got - want
            terms["travel"] = (tc.travel_weight, batch_mean(err[:, 0] ** 2 + ((err[:, 1:] / seconds) ** 2).sum(-1),
                                                            t.get("travel")))
        return terms

    # --- Trainer hooks ------------------------------------------------------------
    def draw(self, rng: np.random.Generator) -> dict:
        """Rows, captions, diffusion steps, noise and condition drops of one batch."""
        rows = rng.choice(len(self.train_table), self.cfg.batch_size, p=self.row_weights)
        picked, head = self._draw_captions(self.train_table, rows, rng)
        B, tc = len(rows), self.cfg
        plan = {"rows": rows, "picked": picked, "head": head}
        if tc.text_noise > 0:
            plan["text_noise"] = torch.randn(B, self.mcfg.text_dim)
        return {**plan, "n": torch.randint(0, self.process.steps, (B,)),
                "noise": torch.randn((B, *self.train_table.latent.shape[1:])),
                "text_mask": torch.rand(B) >= tc.text_drop, "pose_mask": torch.rand(B) >= tc.pose_drop}

    def build(self, plan: dict) -> dict:
        table, rows = self.train_table, plan["rows"]
        batch = self._assemble(table, rows, plan["picked"], plan["head"])
        batch.update({k: plan[k] for k in ("n", "noise", "text_mask", "pose_mask")})
        if "text_noise" in plan:
            batch["text"] = noisy_text(batch["text"], plan["text_noise"], self.cfg.text_noise)
        batch["decoded"] = self._decoded_inputs(table, rows[: self.cfg.motion_items])
        L = batch["decoded"]["L"]
        batch["travel_frames"] = int(L.max()) if len(L) else 0
        return batch

    def part_loss(self, batch: dict, rows: np.ndarray | None = None) -> torch.Tensor:
        """The loss of ``rows`` of a batch, its means' denominators counted on the whole batch."""
        totals = None
        if rows is not None:
            d = batch["decoded"]
            B, K = len(batch["rows"]), len(d["L"])
            totals = {"latent": batch["latent"].numel(), "cycle": B, "once": B, "label": B, "travel_head": 4 * B,
                      "travel": K, "travel_frames": batch["travel_frames"]}
            if "motion_mask" in d:
                totals["motion"] = masked_count(d["motion_mask"], d["motion_x"].shape[-1])
            mine = rows[rows < K]  # the rows of this part that get the decoded terms: its first ones
            part = distributed.take_rows(batch, rows, keep=("decoded", "travel_frames"))
            part["decoded"] = distributed.take_rows(d, mine)
            batch, motion_rows = part, len(mine)
        else:
            batch, motion_rows = dict(batch), self.cfg.motion_items
        batch["z0"] = self.model.standardize(batch.pop("latent"))
        return self.losses(self.model.denoiser, batch, self.train_table, motion_rows, totals)["loss"]

    def after_step(self, step: int) -> None:
        self.model.update_ema()

    def on_device(self, device: torch.device) -> None:
        self.autoencoder.to(device)
        self._val_batch = distributed.to_device(self._val_batch, device)

    @torch.no_grad()
    def validate(self) -> dict:
        parts = self.losses(self.model.sampling_net, self._val_batch, self.val_table, len(self.val_table))
        out = {f"val_{k}": float(v) for k, v in parts.items()}
        if self.model.ema is not None:  # the raw weights too, to see what the EMA buys
            raw = self.losses(self.model.denoiser, self._val_batch, self.val_table, 0)
            out["val_latent_raw"] = float(raw["latent"])
        return out

    @torch.no_grad()
    def finish(self) -> None:
        """Keep the EMA only if it helps: ship whichever of EMA and raw weights has the lower val loss;
        and give the model the phrasings it trained on (:mod:`core.phrasings`)."""
        texts = trained_captions(self.train_table.clips)
        self.model.phrasings = Phrasings.build(texts, torch.stack([self._captions[t] for t in texts]))
        self.ema_used = None
        if self.model.ema is None:
            return
        ema = float(self.losses(self.model.ema, self._val_batch, self.val_table, len(self.val_table))["loss"])
        raw = float(self.losses(self.model.denoiser, self._val_batch, self.val_table, len(self.val_table))["loss"])
        self.ema_used = ema <= raw
        self.ema_comparison = {"val_loss_ema": ema, "val_loss_raw": raw}
        if not self.ema_used:
            self.model.ema.load_state_dict(self.model.denoiser.state_dict())

    def summary(self) -> dict:
        return {**super().summary(), "init_from": self.base, "train_clips": len(self.train_table.clips),
                "val_clips": len(self.val_table.clips), "train_segments": len(self.train_table),
                "ema_used": getattr(self, "ema_used", None), "ema_comparison": getattr(self, "ema_comparison", None),
                "autoencoder_sha256": getattr(self.autoencoder, "meta", {}).get("weights_sha256"),
                **({"one_off_contents": list(self.one_off)} if self.one_off else {}),
                **({"once_head_fit": self.once_fit} if hasattr(self, "once_fit") else {}),
                **({"phrasings": len(self.model.phrasings.texts)} if self.model.phrasings is not None else {})}


def trained_captions(clips) -> list[str]:
    """The captions the denoiser is conditioned on in training on ``clips`` (sorted, each once)."""
    return sorted({cap for clip in clips for cap in clip.captions})


def phrasings_line(count: int, command: str | None = None) -> str:
    """The card line on a checkpoint's phrasings (and the command that added them, if not its run)."""
    return (f"- Phrasings: the {count} captions it trained on are stored with it; a prompt is read as the "
            "nearest of them with `--nearest-caption` (`core.phrasings`)"
            + (f", added by `{command}`" if command else "") + ".")


def add_phrasings(folder: str, dataset: MotionDataset, text_weights: str | None = None,
                  command: str | None = None) -> Phrasings:
    """Give the diffusion checkpoint in ``folder`` the phrasings it was trained on: the captions of
    ``dataset``'s train clips (with their mirror images where its run mirrored them), embedded by its
    text encoder.  For checkpoints trained before runs stored them; the weights are otherwise untouched
    (the weights file, and so its sha256, changes).  Returns the phrasings."""
    import os

    from core.checkpoint import CARD_FILE, training_record

    model = PhaseDenoiser.load(folder)
    train = training_record(model).get("train_config") or {}
    texts = trained_captions(dataset.clips("train", mirror=bool(train.get("mirror", False))))
    if not texts:
        raise DatasetError(f"{dataset.root} has no train captions")
    model.phrasings = Phrasings.build(texts, text_encoder(model.config.text_encoder, text_weights).encode(texts))
    card_path = os.path.join(folder, CARD_FILE)
    card = None
    if os.path.exists(card_path):
        with open(card_path) as fh:
            kept = [line for line in fh.read().rstrip("\n").split("\n") if not line.startswith("- Phrasings:")]
        # the line goes last in the card's first section (its training record), before the next heading
        at = next((i for i, line in enumerate(kept) if i > 0 and line.startswith("## ") and
                   not line.startswith("## Training")), len(kept))
        while at > 0 and not kept[at - 1].strip():
            at -= 1
        card = "\n".join(kept[:at] + [phrasings_line(len(texts), command)] + kept[at:]) + "\n"
    model.save(folder, card=card, extra=model.meta)
    return model.phrasings


def start_from(model: PhaseDenoiser, folder: str) -> dict:
    """Load the networks of the diffusion checkpoint in ``folder`` into ``model`` (its denoiser,
    EMA copy, cycle head, and travel head where both have one); ``model``'s latent statistics stay.

    Returns what the new checkpoint records of it: folder, weights sha256, the command and minutes
    that trained it, and the run it started from in turn.  Raises :class:`CheckpointError` for a
    folder without a diffusion model or one of other sizes.
    """
    base = PhaseDenoiser.load(folder)
    sizes = ("num_phases", "feature_dim", "text_encoder", "text_dim", "width", "layers", "heads", "ff_mult",
             "phases_per_token")
    other = [f"{f} {getattr(base.config, f)} (this config: {getattr(model.config, f)})" for f in sizes
             if getattr(base.config, f) != getattr(model.config, f)]
    if other:
        raise CheckpointError(f"{folder} has other sizes than this config: {', '.join(other)}")
    model.denoiser.load_state_dict(base.denoiser.state_dict())
    if model.ema is not None:
        model.ema.load_state_dict(base.denoiser.state_dict())
    model.cycle_head.load_state_dict(base.cycle_head.state_dict())
    if model.travel_head is not None and base.travel_head is not None:
        model.travel_head.load_state_dict(base.travel_head.state_dict())
    if model.once_head is not None and base.once_head is not None:
        model.once_head.load_state_dict(base.once_head.state_dict())
    training = base.meta.get("training") or {}
    return {"folder": folder, "weights_sha256": base.meta.get("weights_sha256"), "command": card_command(folder),
            "seconds": training.get("seconds"), "steps": (training.get("train_config") or {}).get("steps"),
            "init_from": training.get("init_from")}


def _base_lines(summary: dict) -> list[str]:
    """Card lines on the checkpoint(s) a run started from, oldest last."""
    lines, base = [], summary.get("init_from")
    while base:
        minutes = f", {base['seconds'] / 60:.1f} min" if base.get("seconds") else ""
        steps = f" ({base['steps']} steps{minutes})" if base.get("steps") else ""
        lines.append(f"- Started from `{base['folder']}` (weights sha256 `{base.get('weights_sha256')}`), trained by "
                     f"`{base.get('command')}`{steps}; the time above is this run's alone.")
        base = base.get("init_from")
    return lines


def _once_fit_lines(summary: dict) -> list[str]:
    fit = summary.get("once_head_fit")
    if not fit:
        return []
    return [f"- Once head (which prompts are actions done once) fitted on {fit['captions']} captions "
            f"({fit['once_captions']} of actions done once): {fit['right']:.1%} of them right, weighted loss "
            f"{fit['loss']:.4f}."]


def _ema_note(comparison: dict | None) -> str:
    if not comparison:
        return ""
    return f" (val loss {comparison['val_loss_ema']:.4f} with the EMA, {comparison['val_loss_raw']:.4f} raw)"


def model_card(summary: dict, dataset: MotionDataset, command: str, config_name: str,
               evaluation: dict | None = None) -> str:
    """The checkpoint's ``README.md``."""
    best = summary.get("best") or {}
    cfg = summary["model_config"]
    lines = [
        "# DiffusionPhase text- and pose-conditioned phase diffusion",
        "",
        f"Denoiser T(j, c, n, X^n) of paper §3.3: a {cfg['layers']}-layer, {cfg['width']}-wide transformer over "
        f"{cfg['num_phases']} phases ({cfg['phases_per_token']} per token), conditioned on the "
        f"`{cfg['text_encoder']}` text embedding, the start pose, the step and the cycle length; x0 objective, "
        f"{cfg['schedule']} schedule with {cfg['diffusion_steps']} steps; guidance {cfg['guidance']} by default. "
        "See `core/denoiser.py` and `core/diffusion.py`. It works with the autoencoder it was trained on "
        f"(weights sha256 `{summary.get('autoencoder_sha256')}`), shipped in `models/autoencoder`.",
        "",
        licence_note(dataset),
        "",
        *card_training_lines(summary, dataset, command, config_name),
        *_base_lines(summary),
        f"- {summary.get('train_segments')} train segments (top-W primary segments of each clip).",
        *one_off_lines(summary),
        *_once_fit_lines(summary),
        *([phrasings_line(summary["phrasings"])] if summary.get("phrasings") else []),
        f"- Weights shipped: {'the EMA' if summary.get('ema_used') else 'the raw (not EMA) weights'}"
        + _ema_note(summary.get("ema_comparison")) + ".",
        f"- {selection(summary)}"
        + (" (EMA weights)" if summary.get("ema_comparison") else "") + ": loss "
        f"{best.get('val_loss', float('nan')):.4f} = latent {best.get('val_latent', float('nan')):.4f}"
        + "".join(f" + {term} {best[f'val_{term}']:.4f}" for term in ("motion", "travel")
                  if isinstance(best.get(f"val_{term}"), (int, float)) and math.isfinite(best[f"val_{term}"]))
        + f" + cycle {best.get('val_cycle', float('nan')):.4f}.",
    ]
    if evaluation is not None:
        lines += ["", "## Evaluation", ""]
        lines += [f"- {k}: {v}" for k, v in evaluation.items()]
    lines += ["", "## Files", "", "`config.json` (sizes, training summary) and `model.safetensors` (the denoiser "
              "that won on val, EMA or raw, the cycle head and the latent statistics). Load with "
              "`core.denoiser.PhaseDenoiser.load(folder)`.", ""]
    return "\n".join(lines)


__all__ = ["DiffusionTrainConfig", "DiffusionTraining", "LabelHead", "label_loss", "noisy_text", "named_config",
           "segment_table", "model_card"]
