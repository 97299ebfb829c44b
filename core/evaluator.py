"""The evaluator: text and motion encoders in one embedding space (suppl. C).

It replaces the T2M evaluator of Guo et al. 2022 (pretrained on HumanML3D,
not available here and tied to another skeleton) with the same design,
trained on our corpus:

* **Motion encoder** (Guo et al.'s ``MovementConvEncoder`` +
  ``MotionEncoderBiGRUCo``): the normalised features without the foot
  contacts, two 1-D convolutions of kernel 4 and stride 2 (one "movement"
  token per 4 frames), a bidirectional GRU over the tokens, and an MLP on
  the two final hidden states.  Any length from one frame up is accepted;
  padding is masked so a motion embeds the same alone or in a batch.
* **Text encoder**: the project's frozen pretrained sentence encoder
  (:mod:`core.text`, MiniLM by default) with a trained MLP head.

Both embeddings are L2-normalised, so the metrics' Euclidean distances lie in
``[0, 2]``.  A linear content/style **probe** on the motion embedding is part
of the checkpoint (trained after the encoders, on frozen train embeddings).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from core.checkpoint import config_from_dict, load_checkpoint, load_weights, save_checkpoint
from core.data.captions import canonical_style
from core.errors import CheckpointError, ConfigError, MotionError

KIND = "evaluator"


@dataclass(frozen=True)
class EvaluatorConfig:
    """Sizes of the evaluator networks.

    Attributes:
        text_encoder: name of the frozen sentence encoder (:func:`core.text.text_encoder`).
        text_dim: its embedding width.
        conv_width: channels of the movement convolutions.
        gru_width: hidden size of each GRU direction.
        text_width: hidden width of the text head.
        embed_dim: width of the shared embedding.
        dropout: in the movement convolutions and the text head.
    """

    text_encoder: str = "minilm"
    text_dim: int = 384
    conv_width: int = 256
    gru_width: int = 256
    text_width: int = 512
    embed_dim: int = 256
    dropout: float = 0.2


#: Named model sizes; ``paper`` is Guo et al.'s (512 / 1024 / 512).
CONFIGS = {
    "tiny": EvaluatorConfig(conv_width=16, gru_width=16, text_width=32, embed_dim=8),
    "default": EvaluatorConfig(),
    "paper": EvaluatorConfig(conv_width=512, gru_width=1024, text_width=1024, embed_dim=512),
}


def movement_lengths(lengths: torch.Tensor) -> torch.Tensor:
    """Tokens after the two stride-2 convolutions for ``lengths`` frames: ``max(1, L // 4)``."""
    return torch.clamp(lengths // 4, min=1)


class MotionEncoder(nn.Module):
    """``(B, T, C)`` normalised features + lengths ``(B,)`` → ``(B, E)`` unit vectors."""

    def __init__(self, in_dim: int, config: EvaluatorConfig):
        super().__init__()
        w, h = config.conv_width, config.gru_width
        self.conv1 = nn.Conv1d(in_dim, w, 4, 2, 1)
        self.conv2 = nn.Conv1d(w, w, 4, 2, 1)
        self.drop = nn.Dropout(config.dropout)
        self.movement_out = nn.Linear(w, w)
        self.gru_in = nn.Linear(w, h)
        self.gru = nn.GRU(h, h, batch_first=True, bidirectional=True)
        self.out = nn.Sequential(nn.Linear(2 * h, h), nn.LayerNorm(h), nn.LeakyReLU(0.2),
                                 nn.Linear(h, config.embed_dim))

    @staticmethod
    def _mask(x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        # x (B, C, T): zero every step at or past its sequence's length
        keep = torch.arange(x.shape[-1], device=x.device)[None, :] < lengths[:, None]  # (B, T)
        return x * keep[:, None, :].to(x.dtype)

    def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        B, T, _ = x.shape
        if T < 4:  # the convolutions need 4 frames; repeat the last (a still tail)
            x = torch.cat([x, x[:, -1:].expand(B, 4 - T, -1)], dim=1)
            lengths = torch.clamp(lengths, min=4)
        lengths = torch.clamp(lengths, min=4)
        h = self._mask(x.transpose(1, 2), lengths)  # (B, C, T)
        h = self.drop(F.leaky_relu(self.conv1(h), 0.2))  # (B, w, T/2)
        h = self._mask(h, lengths // 2)
        h = self.drop(F.leaky_relu(self.conv2(h), 0.2))  # (B, w, T/4)
        n = movement_lengths(lengths)
        h = self.movement_out(h.transpose(1, 2))  # (B, T/4, w)
        h = self.gru_in(h).to(self.gru.weight_ih_l0.dtype)  # (B, T/4, hidden); the GRU's dtype under autocast
        packed = nn.utils.rnn.pack_padded_sequence(h, n.cpu(), batch_first=True, enforce_sorted=False)
        _, hn = self.gru(packed)  # hn (2, B, hidden)
        z = self.out(torch.cat([hn[0], hn[1]], dim=-1))  # (B, E)
        return F.normalize(z, dim=-1)


class TextHead(nn.Module):
    """``(B, text_dim)`` sentence embeddings → ``(B, E)`` unit vectors."""

    def __init__(self, config: EvaluatorConfig):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(config.text_dim, config.text_width), nn.LayerNorm(config.text_width),
                                 nn.LeakyReLU(0.2), nn.Dropout(config.dropout),
                                 nn.Linear(config.text_width, config.embed_dim))

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.net(s), dim=-1)


class Evaluator(nn.Module):
    """Motion and text encoders, the features' normalisation and the probe.

    Args:
        config: network sizes.
        mean, std: ``(D,)`` feature statistics of the training split.
        contact_dims: trailing feature dimensions (foot contacts) left out.
        contents, styles: the probe's class names.
    """

    def __init__(self, config: EvaluatorConfig, mean: np.ndarray, std: np.ndarray, contact_dims: int,
                 contents: Sequence[str] = (), styles: Sequence[str] = ()):
        super().__init__()
        self.config = config
        self.feature_dim = int(len(mean))
        self.contact_dims = int(contact_dims)
        self.contents = tuple(contents)
        self.styles = tuple(styles)
        self.register_buffer("mean", torch.tensor(np.asarray(mean, np.float32)))  # a copy, never the caller's
        self.register_buffer("std", torch.tensor(np.asarray(std, np.float32)))  # a copy, never the caller's
        self.motion = MotionEncoder(self.feature_dim - self.contact_dims, config)
        self.text = TextHead(config)
        self.logit_scale = nn.Parameter(torch.tensor(math.log(1 / 0.07)))
        self.probe_content = nn.Linear(config.embed_dim, max(1, len(self.contents)))
        self.probe_style = nn.Linear(config.embed_dim, max(1, len(self.styles)))

    # --- embedding ---------------------------------------------------------
    def embed_motion(self, features: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """``(B, T, D)`` unnormalised features, zero-padded past ``lengths (B,)`` → ``(B, E)``."""
        if features.shape[-1] != self.feature_dim:
            raise MotionError(f"the evaluator was trained on {self.feature_dim}-D features, "
                              f"got {features.shape[-1]}-D (another skeleton?)")
        x = (features - self.mean) / self.std
        x = x[..., : self.feature_dim - self.contact_dims]  # (B, T, C)
        return self.motion(x, lengths)

    def embed_sentences(self, sentences: torch.Tensor) -> torch.Tensor:
        """``(B, text_dim)`` frozen-encoder embeddings → ``(B, E)``."""
        return self.text(sentences)

    @torch.no_grad()
    def embed_prompts(self, prompts: Sequence[str]) -> np.ndarray:
        """``(N, E)`` embeddings of prompts (through the frozen text encoder)."""
        from core.text import text_encoder

        was = self.training
        self.eval()
        s = text_encoder(self.config.text_encoder).encode(list(prompts))
        out = self.embed_sentences(s).numpy()
        self.train(was)
        return out

    @torch.no_grad()
    def embed_features(self, clips: Sequence[np.ndarray], batch_size: int = 256) -> np.ndarray:
        """``(N, E)`` embeddings of a list of ``(T_i, D)`` feature arrays."""
        was = self.training
        self.eval()
        out = []
        order = np.argsort([len(c) for c in clips])  # similar lengths together
        for i in range(0, len(clips), batch_size):
            idx = order[i:i + batch_size]
            x, lengths = pad_batch([clips[j] for j in idx])
            out.append((idx, self.embed_motion(x.to(self.mean.device), lengths.to(self.mean.device)).cpu().numpy()))
        self.train(was)
        emb = np.zeros((len(clips), self.config.embed_dim), np.float32)
        for idx, e in out:
            emb[idx] = e
        return emb

    # --- probe -------------------------------------------------------------
    @torch.no_grad()
    def classify(self, embeddings: np.ndarray) -> tuple[list[str], list[str]]:
        """Content and style names the probe predicts for ``(N, E)`` embeddings.

        A style two corpora name differently comes back by its one name
        (:func:`core.data.captions.canonical_style`: ``"old"`` as ``"elderly"``), also from an
        evaluator whose probe was trained with both names as classes.
        """
        if not self.contents or not self.styles:
            raise CheckpointError("this evaluator has no content/style probe")
        e = torch.as_tensor(np.asarray(embeddings, np.float32))
        c = self.probe_content(e).argmax(-1).tolist()
        s = self.probe_style(e).argmax(-1).tolist()
        return [self.contents[i] for i in c], [canonical_style(self.styles[i]) for i in s]

    @property
    def known_styles(self) -> frozenset[str]:
        """The styles :meth:`classify` can answer, each by its one name."""
        return frozenset(canonical_style(s) for s in self.styles)

    # --- checkpoint --------------------------------------------------------
    def save(self, folder: str, card: str | None = None, extra: dict | None = None) -> None:
        """Write the checkpoint folder (``config.json`` + ``model.safetensors``)."""
        cfg = {"config": dataclasses.asdict(self.config), "feature_dim": self.feature_dim,
               "contact_dims": self.contact_dims, "contents": list(self.contents),
               "styles": list(self.styles), **(extra or {})}
        save_checkpoint(folder, KIND, cfg, self.state_dict(), card)

    @classmethod
    def load(cls, folder: str) -> "Evaluator":
        """The evaluator saved in ``folder``, in eval mode."""
        meta, tensors = load_checkpoint(folder, KIND)
        try:
            config = config_from_dict(EvaluatorConfig, meta["config"])
            model = cls(config, np.zeros(meta["feature_dim"]), np.ones(meta["feature_dim"]),
                        meta["contact_dims"], meta["contents"], meta["styles"])
        except KeyError as err:
            raise CheckpointError(f"{folder} does not hold a usable evaluator: its config.json has no {err}") \
                from None
        except (TypeError, ValueError, ConfigError) as err:
            raise CheckpointError(f"{folder} does not hold a usable evaluator ({err})") from None
        load_weights(model, tensors, folder, "evaluator")
        model.meta = meta
        return model.eval()


def pad_batch(clips: Sequence[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    """Zero-pad ``(T_i, D)`` arrays into ``(B, max T, D)``, with lengths ``(B,)``."""
    if not clips:
        raise MotionError("no motions to embed")
    lengths = torch.tensor([len(c) for c in clips])
    if int(lengths.min()) < 1:
        raise MotionError("cannot embed a motion of zero frames")
    D = clips[0].shape[-1]
    x = torch.zeros(len(clips), int(lengths.max()), D)
    for i, c in enumerate(clips):
        x[i, : len(c)] = torch.from_numpy(np.array(c, np.float32))
    return x, lengths
