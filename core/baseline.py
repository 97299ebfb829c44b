"""A motion-space diffusion baseline in the mould of MDM (Tevet et al., ICLR 2023), issue 20.

Where the phase diffusion (:mod:`core.denoiser`) denoises the autoencoder's
phase latent, this model denoises the motion itself: the ``(T, D)`` frames of
the dataset's features (:mod:`core.features`), normalised by the dataset's
per-dimension mean and std.  It is what the paper compares against, built
from the same parts so that the comparison is of the representation alone:
the same train split and features, the same frozen text encoder, the same
noise schedules, x0 objective and classifier-free guidance
(:class:`core.diffusion.DiffusionProcess`, which works entry by entry, so on
``(B, T, D)`` frames as on ``(B, 3, M)`` latents), and about the same CPU
time of training (:mod:`core.train.baseline`).

The denoiser (:class:`FrameDenoiser`) is MDM's: a transformer encoder whose
tokens are a text token (an MLP of the sentence embedding, or a learned null
token when the text is dropped), a diffusion-step token and one token per
frame (a linear map of the frame); the frames carry a sinusoidal encoding of
their index, so any length can be asked for at sampling, and a key-padding
mask lets a training batch hold windows of different lengths.  It predicts
the clean frames ``x̂0``.

:class:`MotionDiffusion` holds the denoiser, its EMA copy and the feature
statistics (a checkpoint rebuilds it alone); :class:`BaselineGenerator`
samples it from text through :mod:`core.eval`'s generator protocol.  The
model does not ship in the extension (its weights are for the comparison).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn as nn

from core.checkpoint import config_from_dict, load_checkpoint, load_weights, save_checkpoint
from core.denoiser import EmaCopy, step_embedding
from core.diffusion import SAMPLERS, DiffusionProcess
from core.errors import CheckpointError, ConfigError
from core.schedule import SCHEDULES
from core.text import check_prompt, text_encoder

KIND = "baseline"


@dataclass(frozen=True)
class BaselineConfig:
    """Sizes and inference defaults of the motion-space baseline (its training settings, text
    dropout included, are :class:`core.train.baseline.BaselineTrainConfig`'s).

    Attributes:
        feature_dim: ``D``, the width of a frame of features (257 for the 22-joint rig).
        text_encoder, text_dim: the frozen text encoder by name and its width.
        width, layers, heads, ff_mult, dropout: the transformer.
        max_frames: the longest training window (MDM's 196); sampling takes any length.
        schedule: noise schedule, ``"cosine"`` or ``"linear"`` (:mod:`core.schedule`).
        diffusion_steps: ``N``.
        guidance: default classifier-free guidance scale ``s``.
        sample_steps: default number of DDIM steps.
    """

    feature_dim: int = 257
    text_encoder: str = "minilm"
    text_dim: int = 384
    width: int = 256
    layers: int = 4
    heads: int = 4
    ff_mult: int = 4
    dropout: float = 0.1
    max_frames: int = 196
    schedule: str = "cosine"
    diffusion_steps: int = 1000
    guidance: float = 2.5
    sample_steps: int = 50

    def __post_init__(self):
        if self.schedule not in SCHEDULES:
            raise ConfigError(f"schedule must be one of {', '.join(SCHEDULES)}, not {self.schedule!r}")
        for name in ("feature_dim", "text_dim", "width", "layers", "heads", "ff_mult", "max_frames", "sample_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, not {getattr(self, name)}")
        if self.width % self.heads:
            raise ConfigError(f"heads={self.heads} must divide width={self.width}")
        if self.width % 2:
            raise ConfigError(f"width must be even (the sinusoidal encodings pair sines and cosines), "
                              f"not {self.width}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"dropout must lie in [0, 1), not {self.dropout}")
        if self.diffusion_steps < 2:
            raise ConfigError("diffusion_steps must be at least 2")
        if not (isinstance(self.guidance, (int, float)) and math.isfinite(self.guidance) and self.guidance >= 0):
            raise ConfigError(f"guidance must be a number of 0 or more, not {self.guidance!r}")


#: Named configs (``tiny``: tests; ``default``: the CPU comparison, the sizes of our default
#: denoiser; ``paper``: 8 layers, 512 wide, CLIP text, as our paper config and MDM's).
CONFIGS = {
    "tiny": BaselineConfig(width=32, layers=2, heads=2, ff_mult=2, max_frames=64, diffusion_steps=50,
                           sample_steps=5),
    "default": BaselineConfig(),
    "paper": BaselineConfig(width=512, layers=8, heads=8, text_encoder="clip", text_dim=512),
}


# --- the denoiser ------------------------------------------------------------------

class FrameDenoiser(nn.Module):
    """MDM's denoiser: predicts the clean normalised frames ``x̂0 (B, T, D)``.

    Tokens: ``[text, step, frame_0 .. frame_{T-1}]`` of width ``w``; frame ``t`` is
    ``Linear(D→w)(x_t) + PE(t)`` with the sinusoidal ``PE`` of :func:`core.denoiser.step_embedding`;
    the condition tokens carry a learned embedding of their kind instead.

    The arguments of :meth:`forward` are those :class:`core.diffusion.DiffusionProcess` passes:
        xt: ``(B, T, D)`` noisy normalised frames.
        n: ``(B,)`` step indices.
        text: ``(B, text_dim)`` embeddings; rows with ``text_mask (B,)`` False use the learned null.
        pose, pose_mask, cycle: the phase denoiser's conditions, ignored (MDM has none).
        frame_mask: ``(B, T)`` bool, True on real frames; padded frames are left out of attention
            (their outputs are meaningless).  None: every frame is real.
    """

    def __init__(self, config: BaselineConfig):
        super().__init__()
        self.config = config
        w, D = config.width, config.feature_dim
        self.frame_in = nn.Linear(D, w)
        self.frame_out = nn.Linear(w, D)
        self.text_in = nn.Sequential(nn.Linear(config.text_dim, w), nn.SiLU(), nn.Linear(w, w))
        self.step_in = nn.Sequential(nn.Linear(w, w), nn.SiLU(), nn.Linear(w, w))
        self.null_text = nn.Parameter(torch.zeros(w))
        self.kind = nn.Parameter(torch.randn(2, w) * 0.02)  # the text and step tokens' place
        layer = nn.TransformerEncoderLayer(w, config.heads, config.ff_mult * w, config.dropout,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(w)

    def forward(self, xt: torch.Tensor, n: torch.Tensor, text: torch.Tensor, text_mask: torch.Tensor,
                pose=None, pose_mask=None, cycle=None, frame_mask: torch.Tensor | None = None) -> torch.Tensor:
        B, T, D = xt.shape
        w = self.config.width
        if D != self.config.feature_dim:
            raise ConfigError(f"the baseline denoises {self.config.feature_dim}-D frames, got {D}-D")
        t_tok = torch.where(text_mask[:, None], self.text_in(text), self.null_text[None])  # (B, w)
        n_tok = self.step_in(step_embedding(n, w))  # (B, w)
        cond = torch.stack([t_tok, n_tok], 1) + self.kind[None]  # (B, 2, w)
        position = step_embedding(torch.arange(T, device=xt.device), w).to(xt.dtype)  # (T, w)
        frames = self.frame_in(xt) + position[None]  # (B, T, w)
        h = torch.cat([cond, frames], 1)  # (B, 2 + T, w)
        pad = None
        if frame_mask is not None:
            pad = torch.cat([torch.zeros(B, 2, dtype=torch.bool, device=xt.device), ~frame_mask.bool()], 1)
        h = self.norm(self.transformer(h, src_key_padding_mask=pad))  # (B, 2 + T, w)
        return self.frame_out(h[:, 2:])  # (B, T, D)


class MotionDiffusion(EmaCopy, nn.Module):
    """The baseline's networks and what they work in: the denoiser (with its EMA copy) and the
    feature statistics.  :class:`core.diffusion.DiffusionProcess` trains and samples it.

    Args:
        config: sizes and choices.
        feature_mean, feature_std: ``(D,)`` statistics of the training features (the dataset's
            :class:`core.features.Normalizer`); None: 0 and 1.
        ema_decay: the EMA's decay (0: no EMA copy; the weights are used as trained).
    """

    def __init__(self, config: BaselineConfig, feature_mean=None, feature_std=None, ema_decay: float = 0.0):
        super().__init__()
        self.config = config
        D = config.feature_dim
        mean = torch.zeros(D) if feature_mean is None else torch.as_tensor(np.asarray(feature_mean, np.float32))
        std = torch.ones(D) if feature_std is None else torch.as_tensor(np.asarray(feature_std, np.float32))
        if mean.shape != (D,) or std.shape != (D,):
            raise ConfigError(f"the feature statistics must be ({D},) for feature_dim={D}, got mean "
                              f"{tuple(mean.shape)} and std {tuple(std.shape)}")
        if not (torch.all(torch.isfinite(mean)) and torch.all(torch.isfinite(std)) and torch.all(std > 0)):
            raise ConfigError("the feature statistics must be finite, with a std above 0")
        self.register_buffer("feature_mean", mean.clone())
        self.register_buffer("feature_std", std.clone())
        self.denoiser = FrameDenoiser(config)
        self._make_ema(lambda: FrameDenoiser(config), ema_decay)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., D)`` features → the normalised space the denoiser works in."""
        return (x - self.feature_mean) / self.feature_std

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., D)`` normalised frames → features."""
        return x * self.feature_std + self.feature_mean

        self.denoiser = FrameDenoiser(config)
        self._make_ema(lambda: FrameDenoiser(config), ema_decay)
    # --- checkpoint ----------------------------------------------------------------
    def save(self, folder: str, card: str | None = None, extra: dict | None = None) -> None:
        """Write the sampling weights (the EMA copy when there is one) as the denoiser, and the statistics."""
        state = {f"denoiser.{k}": v for k, v in self.sampling_net.state_dict().items()}
        state["feature_mean"], state["feature_std"] = self.feature_mean, self.feature_std
        save_checkpoint(folder, KIND, {"config": dataclasses.asdict(self.config), **(extra or {})}, state, card)

    @classmethod
    def load(cls, folder: str) -> "MotionDiffusion":
        """The model saved in ``folder`` (in eval mode, no EMA copy: the saved weights are the sampling ones).

        Raises:
            CheckpointError: the folder is missing, incomplete or corrupt, holds another kind of
                model, or its config and weights do not fit each other.
        """
        meta, tensors = load_checkpoint(folder, KIND)
        try:
            config = config_from_dict(BaselineConfig, meta["config"])
            model = cls(config)
        except KeyError as err:
            raise CheckpointError(f"{folder} does not hold a usable motion-diffusion baseline: its config.json "
                                  f"has no {err}") from None
        except (TypeError, ValueError, ConfigError) as err:
            raise CheckpointError(f"{folder} does not hold a usable motion-diffusion baseline ({err})") from None
        load_weights(model, tensors, folder, "motion-diffusion baseline")
        if not (torch.all(torch.isfinite(model.feature_std)) and torch.all(model.feature_std > 0)):
            raise CheckpointError(f"{folder}: its feature_std is not finite and above 0; the checkpoint is corrupt")
        model.meta = meta
        return model.eval()


# --- sampling ----------------------------------------------------------------------

def check_seed(seed) -> int:
    """``seed`` as an int; a seed outside torch's range would wrap onto another seed's noise."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= seed < 2**63:
        raise ConfigError(f"a seed must be a whole number from 0 to 2**63 - 1, got {seed!r}")
    return int(seed)


def check_length(length) -> int:
    """``length`` (frames) as an int of 1 or more."""
    if isinstance(length, bool) or not isinstance(length, numbers.Integral) or length < 1:
        raise ConfigError(f"a motion needs a whole number of frames, 1 or more, got {length!r}")
    return int(length)


class BaselineGenerator:
    """Text → features with a :class:`MotionDiffusion`: the generator of :mod:`core.eval`'s protocol.

    Each sample's start noise ``(length, D)`` is drawn from its own seed, so with DDIM (the
    default) a sample depends only on its prompt, length and seed, whatever else is in the batch.

    Args:
        model: a loaded (or just trained) :class:`MotionDiffusion`.
        text: the text encoder (None: ``text_encoder(model.config.text_encoder)``; give it for one
            that needs a weights file, CLIP).
        guidance, steps: sampling defaults (None: the config's ``guidance`` and ``sample_steps``,
            all ``diffusion_steps`` for DDPM).
        sampler: ``"ddim"`` or ``"ddpm"`` (fresh noise each step, from the batch's first seed).
        name: the row's name in an evaluation.
    """

    def __init__(self, model: MotionDiffusion, text=None, guidance: float | None = None, steps: int | None = None,
                 sampler: str = "ddim", name: str = "MDM baseline"):
        self.model = model.eval()
        cfg = model.config
        self.process = DiffusionProcess.from_config(cfg)  # the config's schedule and N
        self.text = text if text is not None else text_encoder(cfg.text_encoder)
        if self.text.dim != cfg.text_dim:
            raise ConfigError(f"the baseline reads {cfg.text_dim}-D text embeddings but the {self.text.name} "
                              f"encoder gives {self.text.dim}-D")
        if sampler not in SAMPLERS:
            raise ConfigError(f"sampler must be 'ddim' or 'ddpm', not {sampler!r}")
        self.sampler = sampler
        scale = cfg.guidance if guidance is None else guidance
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale < 0:
            raise ConfigError(f"the guidance scale must be a number of 0 or more, got {scale!r}")
        self.guidance = float(scale)
        if steps is None:
            steps = cfg.sample_steps if sampler == "ddim" else cfg.diffusion_steps
        if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 1:
            raise ConfigError(f"the sampler needs a whole number of steps, 1 or more, got {steps!r}")
        self.steps = int(steps)
        self.name = name

    @classmethod
    def load(cls, folder: str, **kw) -> "BaselineGenerator":
        """The generator of the checkpoint in ``folder`` (see :meth:`MotionDiffusion.load`)."""
        return cls(MotionDiffusion.load(folder), **kw)

    @torch.no_grad()
    def sample(self, prompts: Sequence[str], length: int, seeds: Sequence[int], progress=None) -> torch.Tensor:
        """Features ``(B, length, D)`` (unnormalised, float32) of one length for ``B`` prompts and seeds.

        ``progress``: optional callable ``(done, total)`` after each reverse step.
        """
        if len(prompts) != len(seeds):
            raise ConfigError(f"{len(prompts)} prompts but {len(seeds)} seeds")
        length = check_length(length)
        seeds = [check_seed(s) for s in seeds]
        D = self.model.config.feature_dim
        if not prompts:
            return torch.zeros(0, length, D)
        text = self.text.encode([check_prompt(p) for p in prompts])  # (B, text_dim)
        noise = torch.stack([torch.randn(length, D, generator=torch.Generator().manual_seed(s))
                             for s in seeds])  # (B, length, D)
        cycle = torch.ones(len(seeds))  # the phase denoiser's condition; the baseline ignores it
        x = self.process.sample(self.model.sampling_net.eval(), noise, text, cycle, None, self.guidance,
                                self.steps, self.sampler, torch.Generator().manual_seed(seeds[0]), 1.0, progress)
        return self.model.unnormalize(x).float()

    # --- the core.eval generator protocol ---------------------------------------------
    def __call__(self, prompt: str, length: int, seed: int) -> np.ndarray:
        """``(length, D)`` float32 features of one prompt."""
        return self.generate_batch([prompt], [length], [seed])[0]

    def generate_batch(self, prompts: Sequence[str], lengths: Sequence[int], seeds: Sequence[int],
                       chunk: int = 64) -> list[np.ndarray]:
        """``(length, D)`` float32 features per prompt; prompts of one length are sampled together,
        ``chunk`` at a time, and returned in the order given."""
        if not len(prompts) == len(lengths) == len(seeds):
            raise ConfigError(f"{len(prompts)} prompts, {len(lengths)} lengths and {len(seeds)} seeds; "
                              "give one of each per motion")
        lengths = [check_length(n) for n in lengths]
        out: dict[int, np.ndarray] = {}
        for length in sorted(set(lengths)):
            rows = [i for i, n in enumerate(lengths) if n == length]
            for k in range(0, len(rows), chunk):
                part = rows[k:k + chunk]
                feats = self.sample([prompts[i] for i in part], length, [seeds[i] for i in part])
                out.update({i: feats[j].numpy() for j, i in enumerate(part)})
        return [out[i] for i in range(len(prompts))]


__all__ = ["BaselineConfig", "CONFIGS", "FrameDenoiser", "MotionDiffusion", "BaselineGenerator"]
