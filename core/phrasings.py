"""The phrasings a diffusion model was trained on, and the nearest of them to a prompt.

The denoiser learns its text condition from the embeddings of its training captions only.  A
prompt in other words ("a weary traveller trudges on") embeds off those points, where the denoiser
was never taught what to do, and its motion loses the style (measured: on the held-out phrasings of
``benchmarks/free_phrasing.py``, motions from the prompts whose nearest caption has the right style
got it right for 39% of samples; from that nearest caption itself, 53%).  So a generator made with
``nearest`` reads a prompt as its nearest training caption (cosine similarity of the frozen text
encoder's embeddings) and shows the user that caption as what was understood.  It is not the
default: the nearest caption often drops a direction or an order ("a woman is running backward" is
nearest to "a woman is running forward"), and on the dataset's own test captions it scores worse
than the captions as written (README, "Stop 36").

A :class:`Phrasings` is stored in the diffusion checkpoint: its texts in ``config.json``
(``phrasings``), their embeddings in ``model.safetensors`` (``phrasings``, float16).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from core.errors import CheckpointError

#: The tensor and the config.json entry a checkpoint keeps them under.
KEY = "phrasings"


@dataclass(frozen=True)
class Phrasings:
    """Training captions and their unit-norm embeddings.

    Attributes:
        texts: ``N`` captions.
        embeddings: ``(N, dim)`` float32, each row L2-normalised (as the text encoders give them).
    """

    texts: tuple[str, ...]
    embeddings: torch.Tensor

    def __post_init__(self):
        if self.embeddings.ndim != 2 or self.embeddings.shape[0] != len(self.texts) or not self.texts:
            raise CheckpointError(f"the phrasings do not fit together: {len(self.texts)} texts and embeddings of "
                                  f"shape {tuple(self.embeddings.shape)}")

    @classmethod
    def build(cls, texts: Sequence[str], embeddings: torch.Tensor) -> "Phrasings":
        """From texts and their embeddings ``(N, dim)`` (normalised here)."""
        e = torch.as_tensor(embeddings, dtype=torch.float32)
        return cls(tuple(texts), e / e.norm(dim=1, keepdim=True).clamp(min=1e-8))

    @property
    def dim(self) -> int:
        return int(self.embeddings.shape[1])

    def nearest(self, text: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Index ``(B,)`` and cosine similarity ``(B,)`` of the nearest phrasing to each embedding ``(B, dim)``."""
        if text.shape[-1] != self.dim:
            raise CheckpointError(f"the phrasings are {self.dim}-D embeddings and the prompts {text.shape[-1]}-D: "
                                  "they come from another text encoder")
        t = text.float()
        sim = (t / t.norm(dim=1, keepdim=True).clamp(min=1e-8)) @ self.embeddings.T  # (B, N)
        best, idx = sim.max(dim=1)
        return idx, best

    def snap(self, text: torch.Tensor) -> torch.Tensor:
        """The nearest phrasing's embedding ``(B, dim)`` in place of each embedding ``(B, dim)``."""
        idx, _ = self.nearest(text)
        return self.embeddings[idx].to(text.dtype)

    def texts_of(self, text: torch.Tensor) -> list[str]:
        """The nearest phrasing's text for each embedding ``(B, dim)``."""
        idx, _ = self.nearest(text)
        return [self.texts[i] for i in idx.tolist()]

    # --- checkpoint ----------------------------------------------------------------
    def tensors(self) -> dict[str, torch.Tensor]:
        return {KEY: self.embeddings.half()}

    @classmethod
    def from_checkpoint(cls, meta: dict, tensors: dict[str, torch.Tensor], folder) -> "Phrasings | None":
        """The phrasings a checkpoint holds (None for one without); ``tensors`` loses the entry."""
        emb = tensors.pop(KEY, None)
        texts = meta.get(KEY)
        if emb is None and texts is None:
            return None
        if emb is None or not isinstance(texts, list) or not all(isinstance(t, str) for t in texts):
            raise CheckpointError(f"{folder} holds half of its phrasings (the texts in config.json and their "
                                  "embeddings in model.safetensors go together); rewrite them with "
                                  "`python -m core phrasings`, or remove both")
        try:
            return cls.build(texts, emb.float())
        except CheckpointError as err:
            raise CheckpointError(f"{folder}: {err}") from None
