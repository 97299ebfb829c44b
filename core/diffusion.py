"""The diffusion process over phase latents (paper §3.3): noising, the training loss, guided sampling.

:class:`DiffusionProcess` is to the networks of :mod:`core.denoiser` what
guided-diffusion's ``GaussianDiffusion`` is to its U-Net: it holds the noise
schedule (:class:`core.schedule.NoiseSchedule`) and takes the network as an
argument.  It works on standardised latents ``z (B, 3, M)``, and as well on the
``(B, T, D)`` normalised frames of the motion-space baseline (:mod:`core.baseline`):
every step is entry-wise, with one step index per batch row.

**Training loss.**  Eq. 9, the MSE of the x0 prediction on the standardised
latent, plus any weighted terms the trainer computes from the prediction
(the decoded-motion and travel terms live with the losses, in
:mod:`core.train.losses`).

**Guidance.**  Suppl. E writes ``T(j, ∅) + s (T(j, c) - T(∅, ∅))``, which at
``s = 1`` is not the conditional prediction.  We drop only the text in the
unconditional branch, ``T' = T(j, ∅) + s (T(j, c) - T(j, ∅))``: the start
pose is what makes transitions smooth, so it stays in both branches, and
``s = 1`` gives ``T(j, c)`` exactly.

**Sampling** is a progressive generator (guided-diffusion's
``p_sample_loop_progressive``): :meth:`DiffusionProcess.sample_progressive`
yields after every reverse step, DDIM (deterministic given the start noise)
or DDPM (fresh noise each step, from the caller's generator).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator

import torch

from core.errors import ConfigError
from core.schedule import NoiseSchedule

SAMPLERS = ("ddim", "ddpm")


@dataclass
class SampleStep:
    """One step of :meth:`DiffusionProcess.sample_progressive`.

    Attributes:
        done, total: reverse steps taken and to take.
        z: ``(B, 3, M)`` standardised latents after this step (``X^prev``; the sample when done).
    """

    done: int
    total: int
    z: torch.Tensor


def masked_mean(values: torch.Tensor, mask: torch.Tensor, count: torch.Tensor | float | None = None) -> torch.Tensor:
    """Mean of ``values (B, ...)`` over the entries whose leading dimensions ``mask`` (bool, e.g.
    ``(B, T)`` frames of a padded batch) marks True; 0 where it marks none.

    ``count``: the denominator, when these rows are part of a batch (:func:`masked_count` of the
    whole batch): their share of its mean, so that the shares of all its rows add up to it.
    """
    m = mask.to(values.dtype).reshape(*mask.shape, *([1] * (values.ndim - mask.ndim))).expand_as(values)
    return (values * m).sum() / (m.sum().clamp(min=1) if count is None else count)


def masked_count(mask: torch.Tensor, width: int = 1) -> torch.Tensor:
    """What :func:`masked_mean` divides by for ``values`` of ``width`` entries per True entry of ``mask``."""
    return (mask.float().sum() * width).clamp(min=1)


def batch_mean(values: torch.Tensor, count: float | None = None) -> torch.Tensor:
    """``values.mean()``, or, for rows that are part of a batch, their sum over ``count``, the
    number of entries of the whole batch (their share of its mean)."""
    return values.mean() if count is None else values.sum() / count


class DiffusionProcess:
    """Gaussian diffusion on standardised latents with a named noise schedule.

    Args:
        schedule: the noise schedule (``ᾱ`` and the DDPM / DDIM closed forms).
    """

    def __init__(self, schedule: NoiseSchedule):
        self.schedule = schedule

    @classmethod
    def from_config(cls, config) -> "DiffusionProcess":
        """The process a :class:`core.denoiser.DiffusionConfig` was trained with."""
        return cls(NoiseSchedule(config.schedule, config.diffusion_steps))

    @property
    def steps(self) -> int:
        return self.schedule.steps

    def q_sample(self, z0: torch.Tensor, n: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """``X^n = √ᾱ_n X^0 + √(1 - ᾱ_n) ε`` for step indices ``n (B,)``."""
        return self.schedule.q_sample(z0, n, noise)

    # --- training -------------------------------------------------------------------
    def training_losses(self, net, z0: torch.Tensor, n: torch.Tensor, noise: torch.Tensor, cond: dict,
                        terms: Callable[[torch.Tensor], dict] | None = None,
                        mask: torch.Tensor | None = None, count: float | None = None) -> dict[str, torch.Tensor]:
        """Eq. 9 plus weighted extra terms on one batch.

        Args:
            net: the denoiser, ``net(zn, n, **cond)`` → ``X̂^0`` shaped like ``z0``.
            z0: ``(B, 3, M)`` standardised clean latents (or any ``(B, ...)`` tensor: the
                motion-space baseline's ``(B, T, D)`` frames); ``n (B,)`` step indices; ``noise`` like ``z0``.
            cond: the denoiser's condition inputs (``text, text_mask, pose, pose_mask, cycle``).
            terms: ``terms(pred)`` → ``{name: (weight, value)}`` added to the loss (e.g. the
                decoded-motion term); the prediction is standardised.
            mask: ``(B, ...)`` bool over the leading dimensions of ``z0`` (``(B, T)`` frames of a padded
                batch): the MSE is the mean over the True entries alone; None: over every entry.
            count: for rows that are part of a batch, the number of entries the MSE is the mean of
                in the whole batch (:func:`masked_count` of its mask, or its ``z0.numel()``), so that
                it is their share; None: these rows are the batch.
        Returns:
            ``{"latent": ..., <term names>..., "loss": weighted sum}``.
        """
        zn = self.q_sample(z0, n, noise)
        pred = net(zn, n, **cond)
        err = (pred - z0) ** 2
        out = {"latent": batch_mean(err, count) if mask is None else masked_mean(err, mask, count)}
        loss = out["latent"]
        for name, (weight, value) in (terms(pred) if terms is not None else {}).items():
            out[name] = value
            loss = loss + weight * value
        out["loss"] = loss
        return out

    # --- sampling -------------------------------------------------------------------
    @staticmethod
    def guided(net, zn: torch.Tensor, n: torch.Tensor, text: torch.Tensor, pose: torch.Tensor,
               pose_mask: torch.Tensor, cycle: torch.Tensor, scale: float, pose_weight: float = 1.0) -> torch.Tensor:
        """``T(j, ∅) + s (T(j, c) - T(j, ∅))`` (``s = 1``: the conditional prediction alone).

        With ``pose_weight`` w below 1, every branch ``T(j, ·)`` is the mix
        ``(1 - w) T(∅_pose, ·) + w T(j, ·)``: the start pose pulls less, so a new prompt can
        leave the previous motion behind (w = 0: as if no pose were given).  All branches go
        through the network as one batch.
        """
        B = zn.shape[0]
        on = torch.ones(B, dtype=torch.bool)
        mixed = pose_weight != 1.0 and bool(torch.any(pose_mask))
        texts = [on] if scale == 1.0 else [on, ~on]
        poses = [pose_mask, torch.zeros_like(pose_mask)] if mixed else [pose_mask]
        combos = [(t, p) for t in texts for p in poses]
        k = len(combos)
        out = net(zn.repeat(k, *([1] * (zn.ndim - 1))), n.repeat(k), text.repeat(k, 1),
                  torch.cat([t for t, _ in combos]), pose.repeat(k, 1), torch.cat([p for _, p in combos]),
                  cycle.repeat(k))
        parts = out.split(B)
        if mixed:
            w = float(pose_weight)
            branch = [w * parts[2 * i] + (1 - w) * parts[2 * i + 1] for i in range(len(texts))]
        else:
            branch = list(parts)
        if scale == 1.0:
            return branch[0]
        cond, uncond = branch
        return uncond + scale * (cond - uncond)

    @torch.no_grad()
    def sample_progressive(self, net, noise: torch.Tensor, text: torch.Tensor, cycle: torch.Tensor,
                           pose: torch.Tensor | None, scale: float, steps: int, sampler: str = "ddim",
                           generator: torch.Generator | None = None,
                           pose_weight: float = 1.0) -> Iterator[SampleStep]:
        """Run the guided reverse process from ``noise``, yielding after every step.

        Args:
            net: the denoiser to sample with (e.g. :attr:`core.denoiser.PhaseDenoiser.sampling_net`).
            noise: ``(B, 3, M)`` start noise ``X^N`` (``(B, T, D)`` frames for the motion-space baseline,
                :mod:`core.baseline`: the closed forms work entry by entry).
            text: ``(B, text_dim)`` prompt embeddings; ``cycle``: ``(B,)`` cycle lengths in seconds.
            pose: ``(B, feature_dim)`` normalised start poses, or None (no pose condition).
            scale: classifier-free guidance scale.
            steps: reverse steps (respaced; at most the schedule's ``N``).
            sampler: ``"ddim"`` (deterministic given ``noise``) or ``"ddpm"`` (fresh noise per step
                from ``generator``, so a sample depends on the whole batch it is drawn in).
            pose_weight: how strongly the pose conditions, 0 to 1 (see :meth:`guided`).
        Yields:
            :class:`SampleStep`; the last one's ``z`` is the standardised sample.
        """
        if not 0.0 <= float(pose_weight) <= 1.0:
            raise ConfigError(f"pose_weight must lie in [0, 1], not {pose_weight}")
        if sampler not in SAMPLERS:
            raise ConfigError(f"sampler must be 'ddim' or 'ddpm', not {sampler!r}")
        eta = 0.0 if sampler == "ddim" else 1.0
        B = noise.shape[0]
        if pose is None:
            pose_mask = torch.zeros(B, dtype=torch.bool)
            pose = torch.zeros(B, max(net.config.feature_dim, 1))
        else:
            pose_mask = torch.ones(B, dtype=torch.bool)
        ts = self.schedule.timesteps(int(steps))
        z = noise.clone()
        for i, n in enumerate(ts):
            prev = ts[i + 1] if i + 1 < len(ts) else -1
            x0 = self.guided(net, z, torch.full((B,), n), text, pose, pose_mask, cycle, float(scale), pose_weight)
            z = self.schedule.step(z, x0, n, prev, eta, generator)
            yield SampleStep(i + 1, len(ts), z)

    def sample(self, net, noise: torch.Tensor, text: torch.Tensor, cycle: torch.Tensor, pose: torch.Tensor | None,
               scale: float, steps: int, sampler: str = "ddim", generator: torch.Generator | None = None,
               pose_weight: float = 1.0, progress: Callable[[int, int], None] | None = None) -> torch.Tensor:
        """The standardised sample ``(B, 3, M)`` of :meth:`sample_progressive` (``progress(done, total)``
        is called after each step)."""
        z = None
        for step in self.sample_progressive(net, noise, text, cycle, pose, scale, steps, sampler, generator,
                                            pose_weight):
            z = step.z
            if progress is not None:
                progress(step.done, step.total)
        return z
