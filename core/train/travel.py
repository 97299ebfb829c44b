"""The travel head: which turn and travel a prompt means (:class:`core.denoiser.TravelHead`).

The diffusion training fits the head beside the denoiser.  A diffusion checkpoint made before the
head existed gets one with ``python -m core train travel --diffusion FOLDER``: only the head is
trained (the denoiser, the cycle head and the latent statistics are copied as they are), on the
real periods of the cache's training clips and their mirror images, and the checkpoint is written
again with the head in it.  It takes a minute or two on two CPU cores.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass

import numpy as np
import torch

from core.data.captions import mirror_caption, sideless_turn_captions
from core.data.dataset import MotionDataset
from core.denoiser import PhaseDenoiser, TravelHead
from core.diffusion import batch_mean
from core.errors import ConfigError, DatasetError
from core.train import distributed
from core.train.common import TrainConfig, Trainer, card_training_lines, licence_note, pick_config, selection
from core.train.distributed import ComputeConfig
from core.train.losses import real_travel


def travel_rates(travel: torch.Tensor, cycle: torch.Tensor) -> torch.Tensor:
    """The head's targets ``(N, 4)`` (:meth:`TravelHead.rates`) of real periods' net turn and travel
    ``(N, 3)`` (yaw, x, z: :func:`core.train.losses.real_travel`) over their ``cycle (N,)`` seconds."""
    rate = travel / cycle.clamp(min=1e-3)[:, None]
    return torch.cat([rate, rate[:, :1].abs()], 1)


#: Captions of a turning clip's turn that name no side, per clip, beside its own (:func:`head_captions`).
SIDELESS_PER_CLIP = 4


def head_captions(clip) -> tuple[str, ...]:
    """The captions the head learns a clip's rates from: the clip's own and, for a content that
    turns one way, :data:`SIDELESS_PER_CLIP` that name no side ("walks in a circle").  The head's
    signed outputs are 0 on those by construction (odd under mirroring); its turn size learns how
    fast a turn of no given side turns.  A clip and its mirror image get the same ones."""
    base = clip.name.split("#")[0]
    extra = sideless_turn_captions(clip.content, clip.style, n=SIDELESS_PER_CLIP, seed=zlib.crc32(base.encode()))
    return tuple(clip.captions) + tuple(extra)


def head_caption_pool(clips) -> list[str]:
    """Every caption :func:`head_captions` gives ``clips``, and their mirror images, sorted."""
    captions = {c for clip in clips for c in head_captions(clip)}
    return sorted(captions | {mirror_caption(c) for c in captions})


def fit_rate_statistics(head: TravelHead, rates: torch.Tensor) -> None:
    """Set the head's target statistics from training rates ``(N, 4)``: the odd outputs about 0."""
    mean, std = rates.mean(0), rates.std(0)
    for k in TravelHead.ODD:
        mean[k], std[k] = 0.0, rates[:, k].pow(2).mean().sqrt()
    head.mean.copy_(mean)
    head.std.copy_(std.clamp(min=1e-3))


def travel_head_loss(head: TravelHead, text: torch.Tensor, mirrored: torch.Tensor, rates: torch.Tensor,
                     count: int | None = None) -> torch.Tensor:
    """Mean squared error of the head's standardised rates against real ``rates (B, 4)`` (``count``:
    the entries of the whole batch, ``4 B``, for rows that are part of one)."""
    return batch_mean((head(text, mirrored) - (rates - head.mean) / head.std) ** 2, count)


@dataclass
class TravelTable:
    """Every (clip, primary segment) of a split with its real turn and travel rates.

    Attributes:
        clips: the clips.
        clip: ``(N,)`` index into ``clips``.
        rates: ``(N, 4)`` turn and travel rates of each segment's period (:func:`travel_rates`).
        captions: each clip's :func:`head_captions`.
    """

    clips: list
    clip: np.ndarray
    rates: torch.Tensor
    captions: list[tuple[str, ...]] = dataclasses.field(default_factory=list)


def travel_table(clips, layout, fps: float, top: int | None = None) -> TravelTable:
    """The real periods (top-``top`` primary segments, all when None) of ``clips`` and their rates."""
    rows = [(i, a, b) for i, c in enumerate(clips) for a, b in (c.segments if top is None else c.segments[:top])
            if b > a]
    if not rows:
        raise DatasetError("no clip has a primary segment to learn travel from")
    travel = real_travel(clips, rows, layout)
    cycle = torch.tensor([(b - a) / fps for _, a, b in rows], dtype=torch.float32)
    return TravelTable(clips, np.array([r[0] for r in rows]), travel_rates(travel, cycle),
                       [head_captions(c) for c in clips])


@dataclass(frozen=True)
class TravelTrainConfig(TrainConfig):
    """:class:`TrainConfig` for the head alone."""

    steps: int = 3000
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup: int = 100
    val_every: int = 500


TRAIN_CONFIGS = {
    "tiny": TravelTrainConfig(steps=40, batch_size=16, warmup=5, val_every=20),
    "default": TravelTrainConfig(),
    "paper": TravelTrainConfig(),
}


def named_config(name: str) -> TravelTrainConfig:
    """The head's training config called ``name`` (``tiny``, ``default``, ``paper``)."""
    return pick_config("travel head", name, TRAIN_CONFIGS, TRAIN_CONFIGS)[1]


def rate_errors(predicted: torch.Tensor, real: torch.Tensor) -> dict:
    """Mean absolute errors of the signed turn (degrees per second) and the speed (m/s) of
    ``(N, 4)`` rate rows (the mean, not the median: most periods barely turn, the turning ones count)."""
    turn = torch.rad2deg((predicted[:, 0] - real[:, 0]).abs())
    speed = (predicted[:, 1:3].norm(dim=1) - real[:, 1:3].norm(dim=1)).abs()
    return {"turn_deg_s": float(turn.mean()), "speed_m_s": float(speed.mean())}


class TravelHeadTraining(Trainer):
    """Fit a travel head onto a trained diffusion model; :meth:`run` yields ``(step, steps)``.

    Args:
        dataset: the cache (its train clips and their mirror images; its val clips to choose by).
        diffusion: the trained model; a copy of it with a fresh head ends in ``self.model``.
        text: its text encoder (``diffusion.config.text_encoder``).
    """

    def __init__(self, dataset: MotionDataset, diffusion: PhaseDenoiser, text, train_config: TravelTrainConfig,
                 resume_path: str | None = None, compute: ComputeConfig | None = None):
        if text.name != diffusion.config.text_encoder or text.dim != diffusion.config.text_dim:
            raise ConfigError(f"the diffusion model reads {diffusion.config.text_encoder} embeddings "
                              f"({diffusion.config.text_dim}-D), not {text.name} ({text.dim}-D)")
        config = dataclasses.replace(diffusion.config, travel_head=True)
        super().__init__(dataset, config, train_config, resume_path, compute)
        self.model = PhaseDenoiser(config, diffusion.latent_mean, diffusion.latent_std)
        self.model.denoiser.load_state_dict(diffusion.sampling_net.state_dict())
        self.model.cycle_head.load_state_dict(diffusion.cycle_head.state_dict())
        self.model.denoiser.requires_grad_(False)
        self.model.cycle_head.requires_grad_(False)
        self.base_meta = getattr(diffusion, "meta", None) or {}
        self.train_table = travel_table(dataset.clips("train", mirror=train_config.mirror), dataset.layout, dataset.fps)
        val_clips = dataset.clips("val", mirror=False)
        if not val_clips:
            raise DatasetError(f"{dataset.root} has no val clips")
        self.val_table = travel_table(val_clips, dataset.layout, dataset.fps, top=1)
        captions = head_caption_pool(self.train_table.clips + self.val_table.clips)
        self._captions = dict(zip(captions, text.encode(captions)))
        fit_rate_statistics(self.model.travel_head, self.train_table.rates)
        torch.manual_seed(train_config.seed)
        # chosen by the clips' own captions (as before the sideless ones); the sideless ones apart
        own = dataclasses.replace(self.val_table, captions=[tuple(c.captions) for c in self.val_table.clips])
        self._val_text = self._text(own, np.arange(len(own.clip)), np.random.default_rng(1))
        sideless = [r for r in range(len(own.clip)) if len(self.val_table.captions[own.clip[r]]) > len(own.captions[own.clip[r]])]
        self._val_sideless = None
        if sideless:
            n_own = [len(own.captions[own.clip[r]]) for r in sideless]
            picked = [self.val_table.captions[own.clip[r]][n] for r, n in zip(sideless, n_own)]
            emb = torch.stack([self._captions[c] for c in picked])
            self._val_sideless = (emb, torch.tensor(sideless))

    def _text(self, table: TravelTable, rows: np.ndarray, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Embeddings ``(B, text_dim)`` of one head caption of each row's clip, and of its mirror image."""
        return self._embed(self._pick(table, rows, rng))

    @staticmethod
    def _pick(table: TravelTable, rows: np.ndarray, rng: np.random.Generator) -> list[str]:
        pools = [table.captions[table.clip[r]] for r in rows]
        return [pool[int(rng.integers(len(pool)))] for pool in pools]

    def _embed(self, picked: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        return (torch.stack([self._captions[c] for c in picked]),
                torch.stack([self._captions[mirror_caption(c)] for c in picked]))

    def draw(self, rng: np.random.Generator) -> dict:
        rows = rng.integers(len(self.train_table.clip), size=self.cfg.batch_size)
        return {"rows": rows, "picked": self._pick(self.train_table, rows, rng)}

    def build(self, plan: dict) -> dict:
        text, mirrored = self._embed(plan["picked"])
        return {"text": text, "mirrored": mirrored, "rates": self.train_table.rates[plan["rows"]]}

    def part_loss(self, batch: dict, rows: np.ndarray | None = None) -> torch.Tensor:
        count = None
        if rows is not None:
            count = 4 * len(batch["rates"])  # the entries of the whole batch's mean
            batch = distributed.take_rows(batch, rows)
        return travel_head_loss(self.model.travel_head, batch["text"], batch["mirrored"], batch["rates"], count)

    def on_device(self, device: torch.device) -> None:
        self._val_text = distributed.to_device(self._val_text, device)
        self._val_sideless = distributed.to_device(self._val_sideless, device)
        self._val_rates = self.val_table.rates.to(device)

    def validate(self) -> dict:
        head = self.model.travel_head
        pred = head.rates(*self._val_text)
        real = getattr(self, "_val_rates", self.val_table.rates)
        errors = rate_errors(pred, real)
        mean = rate_errors(head.mean.expand_as(real), real)  # what the data's mean rate alone gives
        out = {"val_loss": float(travel_head_loss(head, *self._val_text, real)),
               "val_turn_deg_s": errors["turn_deg_s"], "val_speed_m_s": errors["speed_m_s"],
               "val_turn_deg_s_mean_only": mean["turn_deg_s"], "val_speed_m_s_mean_only": mean["speed_m_s"]}
        if self._val_sideless is not None:  # turning clips captioned with no side: the size of their turn
            emb, rows = self._val_sideless
            size = torch.rad2deg(head.rates(emb, emb)[:, 3])
            want = torch.rad2deg(real[rows, 3])
            out["val_sideless_size_deg_s"] = float(size.mean())
            out["val_sideless_real_deg_s"] = float(want.mean())
        return out

    def summary(self) -> dict:
        return {**super().summary(), "train_clips": len(self.train_table.clips), "val_clips": len(self.val_table.clips),
                "train_segments": len(self.train_table.clip)}


def card_section(summary: dict, dataset: MotionDataset, command: str, config_name: str) -> str:
    """The model card's section on a head fitted afterwards (:class:`TravelHeadTraining`)."""
    best = summary["best"] or {}
    lines = ["## Travel head (fitted afterwards)", "",
             "The turn and travel a prompt means (`core.denoiser.TravelHead`), fitted onto the model above with "
             "its denoiser, cycle head and latent statistics unchanged:", ""]
    lines += card_training_lines(summary, dataset, command, config_name)[2:]
    if best:
        lines += [f"- {selection(summary)}: mean error of the signed turn rate "
                  f"{best['val_turn_deg_s']:.2f} deg/s (the data's mean rate alone: {best['val_turn_deg_s_mean_only']:.2f}), "
                  f"of the speed {best['val_speed_m_s']:.3f} m/s (mean alone: {best['val_speed_m_s_mean_only']:.3f})."]
        if "val_sideless_size_deg_s" in best:
            lines += [f"- Turning val clips captioned with no side (\"walks in a circle\"): predicted turn size "
                      f"{best['val_sideless_size_deg_s']:.1f} deg/s, real {best['val_sideless_real_deg_s']:.1f}."]
    lines += ["", licence_note(dataset)]
    return "\n".join(lines) + "\n"
