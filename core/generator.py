"""Prompt → motion with the shipped models: diffusion samples ``X``, the frozen decoder plays it.

:class:`PhaseGenerator` is the one object the evaluation, the benchmarks and
the synthesizer (:mod:`core.synthesis`) sample through, and the one place
the sampling defaults (guidance scale, steps) are resolved.  One period of the
sampled phases is ``cycle`` seconds long (the prompt's predicted cycle unless
given); longer motions repeat it by letting ``k`` run past 1 (§3.4,
Repetition mode).
"""

from __future__ import annotations

import copy
import math
import numbers
from typing import Sequence

import numpy as np
import torch

from core.autoencoder import PhaseAutoencoder
from core.denoiser import PhaseDenoiser, check_compatible
from core.diffusion import SAMPLERS, DiffusionProcess
from core.errors import ConfigError
from core.phase import frame_times
from core.text import check_prompt, text_encoder

#: The once head's probability above which a prompt is played once (:meth:`PhaseGenerator.played_once`).
ONCE_THRESHOLD = 0.5


def once_cycle(cycle_s, seconds, once, fps: float) -> np.ndarray:
    """Seconds per period ``(B,)``: a period played once (``once`` True) is cut to the length it plays
    in (``seconds``), so that the action ends within it, unless that length is under 2 frames at
    ``fps`` (the shortest period); the others as given."""
    cycle_s, seconds = np.asarray(cycle_s, np.float64), np.asarray(seconds, np.float64)
    cut = np.asarray(once, bool) & (seconds * fps >= 2)
    return np.where(cut, np.minimum(cycle_s, seconds), cycle_s)


class PhaseGenerator:
    """Sampling with a diffusion model and the autoencoder it was trained on.

    Args:
        denoiser, autoencoder: loaded models (see :meth:`shipped`).
        fps: the frame rate of the features (the dataset's; 20 for the shipped models).
        guidance, steps, sampler: sampling defaults (None: the denoiser config's ``guidance`` and
            ``sample_steps``, and DDIM).
        text_weights: weights file of a text encoder that takes one (``clip``).
        nearest: condition on each prompt's nearest training caption's embedding, not on the
            prompt's own (:meth:`embed`, :mod:`core.phrasings`).
        band_limit: play latents without the phases above the decoder's Nyquist rate (default; see
            :meth:`core.autoencoder.PhaseAutoencoder.periodic_source`): on the test split it leaves R@3
            as it was (0.931) and FID a little lower (0.217 against 0.219), and short cycles lose their
            aliased jitter.
    """

    def __init__(self, denoiser: PhaseDenoiser, autoencoder: PhaseAutoencoder, fps: float = 20.0,
                 guidance: float | None = None, steps: int | None = None, sampler: str = "ddim",
                 text_weights: str | None = None, band_limit: bool = True, nearest: bool = False):
        check_compatible(denoiser, autoencoder)
        self.nearest = bool(nearest)
        self.denoiser = denoiser.eval()
        self.process = DiffusionProcess.from_config(denoiser.config)
        self.autoencoder = autoencoder.eval()
        self.band_limit = bool(band_limit)
        self.text = text_encoder(denoiser.config.text_encoder, text_weights)
        self.fps = float(fps)
        if sampler not in SAMPLERS:
            raise ConfigError(f"sampler must be 'ddim' or 'ddpm', not {sampler!r}")
        self.sampler = sampler
        self.guidance = self.resolve_guidance(guidance)
        if steps is None:
            steps = denoiser.config.sample_steps if sampler == "ddim" else denoiser.config.diffusion_steps
        if int(steps) < 1:
            raise ConfigError(f"the sampler needs at least 1 step, got {steps}")
        self.steps = int(steps)

    def resolve_guidance(self, guidance: float | None) -> float:
        """The guidance scale to sample with: ``guidance``, or the model's default when None."""
        scale = self.denoiser.config.guidance if guidance is None else guidance
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale < 0:
            raise ConfigError(f"the guidance scale must be a number of 0 or more, got {scale!r}")
        return float(scale)

    @classmethod
    def shipped(cls, diffusion: str | None = None, autoencoder: str | None = None, **kw) -> "PhaseGenerator":
        """The generator of the shipped checkpoints (or the folders given)."""
        from core.checkpoint import shipped

        d = PhaseDenoiser.load(diffusion or shipped("diffusion"))
        a = PhaseAutoencoder.load(autoencoder or shipped("autoencoder"))
        fps = float((d.meta.get("dataset") or {}).get("fps") or 20.0)
        return cls(d, a, fps=fps, **kw)

    # --- pieces ---------------------------------------------------------------------
    def embed(self, prompts: Sequence[str]) -> torch.Tensor:
        """Text embeddings ``(B, text_dim)`` the model is conditioned on: each prompt's own, or with
        ``nearest`` (and a model with phrasings) its nearest training caption's (:mod:`core.phrasings`).
        Empty prompts raise :class:`PromptError`."""
        text = self.text.encode([check_prompt(p) for p in prompts])
        bank = self.denoiser.phrasings
        return bank.snap(text) if self.nearest and bank is not None else text

    def reading(self, nearest: bool) -> "PhaseGenerator":
        """This generator reading prompts as their nearest training caption (``nearest``) or as typed:
        itself where it already does, else a copy sharing its models."""
        if bool(nearest) == self.nearest:
            return self
        other = copy.copy(self)
        other.nearest = bool(nearest)
        return other

    @property
    def reads_as(self) -> str:
        """How it reads prompts, for reports: "nearest training caption" or "typed"."""
        return "nearest training caption" if self.nearest and self.denoiser.phrasings is not None else "typed"

    def understood(self, prompts: Sequence[str]) -> list[str | None]:
        """What the model reads each prompt as: its nearest training caption with ``nearest`` (None
        for each otherwise, or for a model without phrasings: the prompt is read as it is)."""
        bank = self.denoiser.phrasings
        if not self.nearest or bank is None:
            return [None] * len(prompts)
        return bank.texts_of(self.text.encode([check_prompt(p) for p in prompts]))

    def predicted_cycle(self, prompts: Sequence[str]) -> np.ndarray:
        """The typical cycle length in seconds ``(B,)`` the model predicts for each prompt."""
        return self.denoiser.predict_cycle(self.embed(prompts)).numpy().astype(np.float64)

    def predicted_once(self, prompts: Sequence[str]) -> np.ndarray | None:
        """Probability ``(B,)`` the model's once head gives each prompt of being an action done once
        (:class:`core.denoiser.OnceHead`); None for a model without the head."""
        if self.denoiser.once_head is None:
            return None
        return self.denoiser.predict_once(self.embed(prompts)).numpy().astype(np.float64)

    def played_once(self, prompts: Sequence[str]) -> np.ndarray:
        """``(B,)`` bools: which prompts the model plays once (once head above :data:`ONCE_THRESHOLD`;
        none for a model without the head)."""
        p = self.predicted_once(prompts)
        return np.zeros(len(prompts), bool) if p is None else p > ONCE_THRESHOLD

    def predicted_travel(self, prompts: Sequence[str]) -> np.ndarray | None:
        """Turn and travel rates ``(B, 4)`` the model's travel head reads in each prompt (signed turn
        rad/s, sideways and forward m/s, size of the turn rad/s: :class:`core.denoiser.TravelHead`);
        None for a model without one."""
        if self.denoiser.travel_head is None:
            return None
        from core.data.captions import mirror_caption

        text = self.embed(prompts)
        rates = self.denoiser.predict_travel(text, self.embed([mirror_caption(p) for p in prompts]))
        return rates.numpy().astype(np.float64)

    @torch.no_grad()
    def latents(self, prompts: Sequence[str], seeds: Sequence[int], cycle: Sequence[float] | None = None,
                pose: torch.Tensor | None = None, guidance: float | None = None,
                progress=None, pose_weight: float = 1.0) -> tuple[torch.Tensor, np.ndarray]:
        """Sample ``z (B, 3, M)`` and return it with the cycle lengths (seconds) it was conditioned on.

        Args:
            prompts, seeds: one per sample.  Each sample's start noise is drawn from its own
                seed, so with DDIM (the default) sample ``i`` depends only on its prompt, seed,
                cycle and pose, whatever else is in the batch; DDPM draws its per-step noise for
                the whole batch from ``seeds[0]``, so there a sample depends on the batch too.
            cycle: seconds per period (default: :meth:`predicted_cycle`).
            pose: ``(B, D)`` unnormalised start poses (features), or None.
            guidance: guidance scale (None: the generator's, :meth:`resolve_guidance`).
            progress: optional callable ``(done, total)`` after each reverse step.
            pose_weight: how strongly the pose conditions (see :meth:`core.diffusion.DiffusionProcess.guided`).
        """
        if len(prompts) != len(seeds):
            raise ConfigError(f"{len(prompts)} prompts but {len(seeds)} seeds")
        for s in seeds:  # a seed outside torch's range would wrap around onto another seed's noise
            if isinstance(s, bool) or not isinstance(s, numbers.Integral) or not 0 <= s < 2**63:
                raise ConfigError(f"a seed must be a whole number from 0 to 2**63 - 1, got {s!r}")
        text = self.embed(prompts)
        cyc = self.denoiser.predict_cycle(text) if cycle is None else torch.as_tensor(
            np.asarray(cycle, np.float64), dtype=torch.float32)
        if torch.any(~torch.isfinite(cyc)) or torch.any(cyc * self.fps < 2):
            raise ConfigError(f"a cycle must last at least 2 frames ({2 / self.fps:.2f} s at {self.fps:g} fps)")
        scale = self.guidance if guidance is None else self.resolve_guidance(guidance)
        M = self.denoiser.config.num_phases
        noise = torch.stack([torch.randn(3, M, generator=torch.Generator().manual_seed(int(s))) for s in seeds])
        norm_pose = None if pose is None else self.autoencoder.normalize(torch.as_tensor(pose, dtype=torch.float32))
        z = self.process.sample(self.denoiser.sampling_net.eval(), noise, text, cyc, norm_pose, scale, self.steps,
                                self.sampler, torch.Generator().manual_seed(int(seeds[0]) if len(seeds) else 0),
                                pose_weight, progress)
        return self.denoiser.unstandardize(z), cyc.numpy().astype(np.float64)

    @torch.no_grad()
    def decode(self, z: torch.Tensor, cycle_seconds: np.ndarray, frames: int, offset: float = 0.0,
               step: float = 1.0, loop: bool = False, once=None) -> torch.Tensor:
        """Features ``(B, frames, D)`` of latents repeated from ``k = offset`` (frame units of ``step``).

        Frame ``n`` is at ``k = (offset + n * step) / cycle_frames``.  The clip begins and ends
        there (the decoder repeats its edge samples), or with ``loop=True`` (for a whole number
        of periods) it pads circularly, so the end flows into the start.  ``once``: ``(B,)`` bools,
        latents played for one period and then held (:meth:`core.autoencoder.PhaseAutoencoder.periodic_source`).
        """
        if frames < 1:
            raise ConfigError(f"need at least 1 frame, got {frames}")
        ae = self.autoencoder
        source = ae.periodic_source(z, np.asarray(cycle_seconds, np.float64) * self.fps, band_limit=self.band_limit,
                                    once=once)
        return ae.play(source, frame_times(frames, step, offset), "circular" if loop else "replicate")

    # --- the core.eval generator protocol ---------------------------------------------
    def __call__(self, prompt: str, length: int, seed: int) -> np.ndarray:
        return self.generate_batch([prompt], [length], [seed])[0]

    def generate_batch(self, prompts: Sequence[str], lengths: Sequence[int], seeds: Sequence[int],
                       chunk: int = 64) -> list[np.ndarray]:
        """``(length, D)`` features per prompt, in batches of ``chunk`` (no start pose).

        A prompt the model plays once (:meth:`played_once`) is played as the synthesizer plays it: one
        period, ending within its length, then held.
        """
        out: list[np.ndarray] = []
        for i in range(0, len(prompts), chunk):
            p, n, s = prompts[i:i + chunk], lengths[i:i + chunk], seeds[i:i + chunk]
            once = self.played_once(p)
            cycle = once_cycle(self.predicted_cycle(p), np.asarray(n, np.float64) / self.fps, once, self.fps)
            z, cyc = self.latents(p, s, cycle=cycle)
            part: dict[int, np.ndarray] = {}
            for length in sorted(set(int(x) for x in n)):  # decode each length whole: the end pads alike
                rows = [j for j in range(len(p)) if int(n[j]) == length]
                feats = self.decode(z[rows], cyc[rows], length, once=once[rows])
                part.update({j: feats[r].numpy() for r, j in enumerate(rows)})
            out += [part[j] for j in range(len(p))]
        return out
