"""Training the evaluator (``python -m core train evaluator --config NAME``).

Contrastive objective: in each batch of clips (one random caption each), a
symmetric InfoNCE over cosine similarities with a learned temperature (CLIP's
loss) where every pair with the same content and style label counts as a
positive.  Our captions are phrasings of the labels, so two clips of "an
elderly person walks" are both right for either caption; treating them as
negatives would teach the evaluator to separate motions that no caption can
tell apart.  Guo et al. use a margin loss with shifted negatives instead;
InfoNCE needs no margin to tune and uses all 2(B-1) negatives of a batch.

Broken motion: a quarter of each batch is added again, corrupted (jitter,
chunks played out of order, a frozen pose; :func:`corrupt`), as extra
negatives for every caption.  Trained on real motion alone, the encoder
learned to ignore jitter (the FID of jittered test motion equalled the
real one's), so a metric built on it could not see a broken generator.

Crops: half the time the whole clip (up to ``max_frames``, the default length
of 196 frames), otherwise a random window of ``min_frames`` frames or more,
so the encoder sees both whole actions and parts of them.  Mirrored clips
(with mirrored captions and labels) double the data.

The model is validated on the val split every ``val_every`` steps by
R-precision top-1..3; the best is kept.  After training, a linear probe for
content and for style is fitted on frozen train embeddings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from core import metrics
from core.data.captions import canonical_style
from core.data.dataset import Clip, MotionDataset
from core.errors import ConfigError, DatasetError
from core.evaluator import CONFIGS as MODEL_CONFIGS
from core.evaluator import Evaluator, EvaluatorConfig, pad_batch
from core.train import distributed
from core.train.common import (TrainConfig, Trainer, card_training_lines, licence_note, pick_config, sampling_weights,
                               selection)
from core.train.distributed import ComputeConfig


@dataclass(frozen=True)
class EvaluatorTrainConfig(TrainConfig):
    """:class:`TrainConfig` plus the crops and the probe.

    Attributes:
        min_frames, max_frames: crop lengths (``max_frames`` = the default length).
        full_clip_prob: chance a crop is the whole clip (up to ``max_frames``).
        probe_steps: LBFGS iterations of the content/style probe.
        corrupt_fraction: corrupted copies (:func:`corrupt`) per batch, as a
            fraction of the batch; they are negatives for every caption, so
            broken motion lands away from all text (and FID sees it).
    """

    steps: int = 1200
    batch_size: int = 128
    min_frames: int = 16
    max_frames: int = 196
    full_clip_prob: float = 0.5
    probe_steps: int = 200
    corrupt_fraction: float = 0.25


TRAIN_CONFIGS = {
    "tiny": EvaluatorTrainConfig(steps=30, batch_size=16, warmup=5, val_every=10, probe_steps=20, max_frames=64),
    "default": EvaluatorTrainConfig(),
    "paper": EvaluatorTrainConfig(steps=20000, batch_size=256, lr=2e-4, warmup=1000, val_every=1000),
}


def named_config(name: str) -> tuple[EvaluatorConfig, EvaluatorTrainConfig]:
    """Model and training configs called ``name`` (``tiny``, ``default``, ``paper``)."""
    return pick_config("evaluator", name, MODEL_CONFIGS, TRAIN_CONFIGS)


def label_of(clip: Clip) -> str:
    """The equivalence class of captions: ``content|style`` (a style's two corpus names are one)."""
    return f"{clip.content}|{canonical_style(clip.style)}"


def probe_label(clip: Clip, name: str) -> str:
    """The probe's class of ``clip`` for ``name`` ("content" or "style", a style by its one name)."""
    return canonical_style(clip.style) if name == "style" else clip.content


def crop(features: np.ndarray, rng: np.random.Generator, cfg: EvaluatorTrainConfig) -> np.ndarray:
    """A training window of ``features (T, D)``."""
    start, length = crop_span(len(features), rng, cfg)
    return features[start:start + length]


def crop_span(T: int, rng: np.random.Generator, cfg: EvaluatorTrainConfig) -> tuple[int, int]:
    """``(start, length)`` of :func:`crop`'s window of a clip of ``T`` frames."""
    longest = min(T, cfg.max_frames)
    if rng.random() < cfg.full_clip_prob:
        length = longest
    else:
        length = int(rng.integers(min(longest, cfg.min_frames), longest + 1))
    return int(rng.integers(0, T - length + 1)), length


def contrastive_loss(zm: torch.Tensor, zt: torch.Tensor, labels: torch.Tensor, logit_scale: torch.Tensor,
                     negatives: torch.Tensor | None = None) -> torch.Tensor:
    """Symmetric multi-positive InfoNCE.

    Args:
        zm, zt: ``(B, E)`` unit motion and text embeddings, row ``i`` paired.
        labels: ``(B,)`` class ids; equal ids are positives of each other.
        negatives: ``(N, E)`` motion embeddings that match no text (corrupted
            motion); they join the motions each text is ranked against.
    """
    scale = logit_scale.clamp(max=math.log(100.0)).exp()
    logits = scale * zm @ zt.T  # (B, B): motion i vs text j
    pos = (labels[:, None] == labels[None, :]).float()  # (B, B)
    target = pos / pos.sum(1, keepdim=True)
    loss_m = -(target * F.log_softmax(logits, dim=1)).sum(1).mean()
    logits_t = logits.T  # (B, B): text i vs motion j
    if negatives is not None and len(negatives):
        logits_t = torch.cat([logits_t, scale * zt @ negatives.T], dim=1)  # (B, B + N)
        target = torch.cat([target, target.new_zeros(len(target), len(negatives))], dim=1)
    loss_t = -(target * F.log_softmax(logits_t, dim=1)).sum(1).mean()
    return 0.5 * (loss_m + loss_t)


def corrupt(window: np.ndarray, std: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A visibly broken copy of a motion window ``(T, D)``, to be ranked below every caption.

    One of: per-frame jitter of 0.1-0.6 feature-std; "pops" (the window cut
    into 3-10-frame chunks played in shuffled order); a pose frozen for 30-70%
    of the window.
    """
    return apply_corruption(window, std, corruption(window.shape, rng))


def corruption(shape: tuple[int, int], rng: np.random.Generator) -> tuple:
    """The random numbers of :func:`corrupt` for a window of ``shape (T, D)``: ``(0, scale, noise (T, D))``
    for jitter, ``(1, chunk frames, chunk order)`` for pops, ``(2, start, length)`` for a frozen pose."""
    T = shape[0]
    kind = int(rng.integers(3)) if T >= 8 else 0
    if kind == 0:
        return 0, rng.uniform(0.1, 0.6), rng.standard_normal(shape)
    if kind == 1:
        size = int(rng.integers(3, 11))
        return 1, size, rng.permutation(len(range(0, T, size)))
    length = int(T * rng.uniform(0.3, 0.7))
    return 2, int(rng.integers(0, T - length + 1)), length


def apply_corruption(window: np.ndarray, std: np.ndarray, spec: tuple) -> np.ndarray:
    """:func:`corrupt`'s broken copy of ``window (T, D)`` made with the draws ``spec`` of :func:`corruption`."""
    out = np.array(window, np.float32)
    kind, a, b = spec
    if kind == 0:
        out += (a * std * b).astype(np.float32)
    elif kind == 1:
        chunks = [out[i:i + a] for i in range(0, len(out), a)]
        out = np.concatenate([chunks[i] for i in b])
    else:
        out[a:a + b] = out[a]
    return out



def fit_probe(layer: torch.nn.Linear, x: torch.Tensor, y: torch.Tensor, steps: int, l2: float = 1e-3,
              balance: float = 0.0) -> None:
    """Multinomial logistic regression into ``layer`` (LBFGS, L2-regularised); with ``balance`` each
    class's examples weigh ``n_class ** -balance`` (1: every class alike, so a class of 20 clips
    beside one of 2,000 is still predicted)."""
    layer.reset_parameters()
    opt = torch.optim.LBFGS(layer.parameters(), lr=1.0, max_iter=steps, line_search_fn="strong_wolfe")
    weight = None
    if balance:
        counts = torch.bincount(y, minlength=layer.out_features).clamp(min=1).double()
        weight = (counts ** -float(balance)).float()
        weight = weight * (len(y) / weight[y].sum())  # the mean example weight stays 1

    def closure():
        opt.zero_grad()
        loss = F.cross_entropy(layer(x), y, weight=weight) + l2 * layer.weight.pow(2).sum()
        loss.backward()
        return loss

    opt.step(closure)


class EvaluatorTraining(Trainer):
    """One training run; :meth:`run` yields ``(step, steps)`` and leaves the model in ``self.model``.

    Args:
        dataset: the dataset cache.
        model_config, train_config: sizes and optimisation.
        resume_path: a resume file to continue from (if it exists) and to
            write every validation; None trains from scratch without one.
        text_encoder: the frozen sentence encoder (default: by the config's name).
    """

    unused_parameters = True  # the probes: fitted after the contrastive loop, not by it

    def __init__(self, dataset: MotionDataset, model_config: EvaluatorConfig, train_config: EvaluatorTrainConfig,
                 resume_path: str | None = None, text_encoder=None, compute: ComputeConfig | None = None):
        super().__init__(dataset, model_config, train_config, resume_path, compute)
        self.train_clips = dataset.clips("train", mirror=train_config.mirror)
        self.weights = sampling_weights(self.train_clips, train_config.balance, train_config.balance_style)
        self.val_clips = dataset.clips("val", mirror=train_config.mirror)
        if not self.train_clips:
            raise DatasetError(f"{dataset.root} has no train clips")
        labels = sorted({label_of(c) for c in self.train_clips})
        self.label_ids = {lab: i for i, lab in enumerate(labels)}
        contents = sorted({c.content for c in self.train_clips})
        styles = sorted({canonical_style(c.style) for c in self.train_clips})
        if text_encoder is None:
            from core.text import text_encoder as by_name
            text_encoder = by_name(model_config.text_encoder)
        if text_encoder.dim != model_config.text_dim:
            raise ConfigError(f"text encoder {text_encoder.name} gives {text_encoder.dim}-D embeddings, "
                              f"the config expects text_dim={model_config.text_dim}")
        captions = sorted({cap for c in self.train_clips + self.val_clips for cap in c.captions})
        self.caption_index = {cap: i for i, cap in enumerate(captions)}
        self.sentences = text_encoder.encode(captions)  # (U, text_dim), frozen
        torch.manual_seed(train_config.seed)  # the initial weights
        self.model = Evaluator(model_config, dataset.normalizer.mean, dataset.normalizer.std,
                               len(dataset.layout.contact_joints), contents, styles)

    # --- batches -------------------------------------------------------------
    def draw(self, rng: np.random.Generator) -> dict:
        """Clips, crops, captions and corruptions of one batch."""
        clips, B = self.train_clips, self.cfg.batch_size
        n = len(clips)
        idx = rng.choice(n, B, replace=n < B or self.weights is not None, p=self.weights)
        spans = [crop_span(len(clips[i].features), rng, self.cfg) for i in idx]
        caps = [clips[i].captions[int(rng.integers(len(clips[i].captions)))] for i in idx]
        corrupted = int(round(self.cfg.corrupt_fraction * B))
        D = clips[idx[0]].features.shape[1]
        broken = [(int(j), corruption((spans[int(j)][1], D), rng))
                  for j in rng.choice(B, corrupted, replace=False)] if corrupted else []
        return {"idx": idx, "spans": spans, "caps": caps, "broken": broken}

    def build(self, plan: dict) -> dict:
        """``x (B + corrupted, T, D)`` padded windows (the corrupted copies last), their ``lengths``,
        the captions' sentence embeddings ``s (B, text_dim)`` and the positives' ``labels (B,)``."""
        clips, idx = self.train_clips, plan["idx"]
        windows = [clips[i].features[a:a + n] for i, (a, n) in zip(idx, plan["spans"])]
        std = self.dataset.normalizer.std
        broken = [apply_corruption(windows[j], std, spec) for j, spec in plan["broken"]]
        x, lengths = pad_batch(windows + broken)
        s = self.sentences[[self.caption_index[c] for c in plan["caps"]]]
        labels = torch.tensor([self.label_ids.get(label_of(clips[i]), -1 - int(i)) for i in idx])
        return {"x": x, "lengths": lengths, "s": s, "labels": labels}

    def batch_rows(self, batch: dict) -> int:
        return len(batch["x"])  # the motions, corrupted copies included

    def shards(self, rows: int) -> list[list[np.ndarray]]:
        return distributed.shards(rows, self.group.world)  # one piece a process (see check_layout)

    def check_layout(self, processes: int, micro: int) -> None:
        if micro:
            raise ConfigError("the evaluator's contrastive loss ranks every caption against the whole batch, so "
                              "a process's share of it cannot go through in micro-batches; set micro_batch_size 0 "
                              "(more processes are fine: they gather each other's embeddings)")

    def part_loss(self, batch: dict, rows: np.ndarray | None = None) -> torch.Tensor:
        """The contrastive loss of a batch; for ``rows`` (a process's share of the motions), the same
        loss of all processes' embeddings gathered (:func:`distributed.gather_rows`) over their number."""
        x, lengths, labels = batch["x"], batch["lengths"], batch["labels"]
        embed = self.amp(self.model.embed_motion)
        W = self.group.world
        if rows is None:
            z = embed(x, lengths)  # (B + corrupted, E)
        elif W == 1:
            idx = torch.as_tensor(rows, dtype=torch.long, device=x.device)
            z = torch.zeros(len(x), self.mcfg.embed_dim, device=x.device).index_copy(0, idx, embed(x[idx],
                                                                                                  lengths[idx]))
        else:
            idx = torch.as_tensor(rows, dtype=torch.long, device=x.device)
            everyone = [parts[0] for parts in self.shards(len(x))]
            z = distributed.gather_rows(embed(x[idx], lengths[idx]), everyone, self.group.rank, len(x))
        zt = self.amp(self.model.embed_sentences)(batch["s"])
        B = len(labels)
        loss = contrastive_loss(z[:B], zt, labels, self.model.logit_scale, negatives=z[B:])
        return loss if rows is None else loss / W

    def validate(self, seed: int = 1234) -> dict:
        """On the val split (fixed crops and captions): the contrastive loss, R-precision top-1..3, MM-Dist."""
        clips = self.val_clips
        if len(clips) < 32:
            return {}
        rng = np.random.default_rng(seed)
        windows = [c.features[: self.cfg.max_frames] for c in clips]
        caps = [c.captions[int(rng.integers(len(c.captions)))] for c in clips]
        labels = torch.tensor([self.label_ids.get(label_of(c), -1 - i) for i, c in enumerate(clips)])
        with torch.no_grad():
            zm = self.model.embed_features(windows)
            s = self.sentences[[self.caption_index[c] for c in caps]].to(self.model.mean.device)
            zt = self.model.embed_sentences(s).cpu()
            scale = self.model.logit_scale.cpu()
            loss = 0.0
            for i in range(0, len(clips) - self.cfg.batch_size + 1, self.cfg.batch_size):
                sl = slice(i, i + self.cfg.batch_size)
                loss += float(contrastive_loss(torch.from_numpy(zm[sl]), zt[sl], labels[sl], scale))
            batches = max(1, len(clips) // self.cfg.batch_size)
        prec, mm = metrics.r_precision(zt.numpy(), zm, rng)
        return {"val_loss": loss / batches, "r_precision": prec.tolist(), "mm_dist": mm}

    # --- loop ----------------------------------------------------------------
    def score(self, record: dict) -> float:
        """Best = lowest val contrastive loss (the training loss when there is no val split).

        Not R-precision: on our captions it reaches the label ceiling within a few hundred
        steps, after which it only measures the noise of the batch draw.
        """
        return record.get("val_loss", record["loss"])

    def finish(self) -> None:
        self.fit_probes()

    def fit_probes(self) -> dict:
        """Fit the content and style probes on frozen train embeddings; return their train accuracy."""
        clips = self.train_clips
        device = self.model.mean.device
        emb = torch.as_tensor(self.model.embed_features([c.features[: self.cfg.max_frames] for c in clips]),
                              device=device)
        out = {}
        for name, layer, names in (("content", self.model.probe_content, self.model.contents),
                                   ("style", self.model.probe_style, self.model.styles)):
            ids = {n: i for i, n in enumerate(names)}
            y = torch.tensor([ids[probe_label(c, name)] for c in clips], device=device)
            fit_probe(layer, emb, y, self.cfg.probe_steps, balance=self.cfg.balance)
            with torch.no_grad():
                out[name] = float((layer(emb).argmax(-1) == y).float().mean())
        self.probe_train_accuracy = out
        return out

    def summary(self) -> dict:
        return {**super().summary(), "train_clips": len(self.train_clips), "val_clips": len(self.val_clips),
                "probe_train_accuracy": getattr(self, "probe_train_accuracy", None)}


def model_card(summary: dict, dataset: MotionDataset, command: str, config_name: str,
               evaluation: dict | None = None) -> str:
    """The checkpoint's ``README.md``: what it is, how it was trained, what it reached."""
    best = summary.get("best") or {}
    rp = best.get("r_precision") or []
    kept_last = (summary.get("train_config") or {}).get("keep") == "last"
    loss_note = "contrastive loss" if kept_last else "lowest contrastive loss"
    lines = [
        "# DiffusionPhase evaluator",
        "",
        "Text and motion encoders in one embedding space, used only to *score* motion "
        "(R-precision, FID, MM-Dist, Diversity, MultiModality; paper suppl. C). Design of Guo et al. 2022 "
        "(movement convolutions + bidirectional GRU for motion; here a frozen all-MiniLM-L6-v2 sentence "
        "encoder with a trained head for text), contrastive (multi-positive InfoNCE) training. "
        "See `core/evaluator.py` and `core/train/evaluator.py`.",
        "",
        licence_note(dataset) + "\n\nThe text encoder's own weights (all-MiniLM-L6-v2, Apache-2.0) are not in this file.",
        "",
        *card_training_lines(summary, dataset, command, config_name),
        f"- {selection(summary)} ({loss_note} {best.get('val_loss', float('nan')):.3f}): "
        f"R-precision top-1/2/3 "
        + " / ".join(f"{v:.3f}" for v in rp) + (f", MM-Dist {best['mm_dist']:.3f}" if "mm_dist" in best else ""),
    ]
    probe = summary.get("probe_train_accuracy")
    if probe:
        lines.append(f"- Probe accuracy on train embeddings: content {probe['content']:.3f}, style {probe['style']:.3f}")
    if evaluation is not None:
        m = evaluation["metrics"]

        def f(key):
            return f"{m[key]['mean']:.3f} ± {m[key]['ci95']:.3f}"

        lines += [
            "",
            f"## Evaluation (the Real row, {evaluation['split']} split, {evaluation['samples']} samples, "
            f"{evaluation['config']['replications']} rounds, 95% CI)",
            "",
            "| R@1 | R@2 | R@3 | FID (test vs train) | MM-Dist | Diversity | probe content | probe style |",
            "|---|---|---|---|---|---|---|---|",
            "| " + " | ".join(f(k) for k in ("r_precision_top1", "r_precision_top2", "r_precision_top3", "fid",
                                            "mm_dist", "diversity", "probe_content_accuracy",
                                            "probe_style_accuracy")) + " |",
            "",
            "Chance R-precision: " + " / ".join(f"{c:.3f}" for c in evaluation["chance_r_precision"])
            + "; label ceiling (an oracle that knows only content and style): "
            + " / ".join(f"{m[f'label_ceiling_top{k}']['mean']:.3f}" for k in (1, 2, 3))
            + ". Full figures: `python -m core eval real` → `benchmarks/results/eval_real.json`.",
        ]
    lines += ["", "## Files", "", "`config.json` (sizes, feature statistics, probe labels, training summary) and "
              "`model.safetensors`. Load with `core.evaluator.Evaluator.load(folder)`.", ""]
    return "\n".join(lines)
