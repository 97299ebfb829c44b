"""Noise schedules and the closed forms of Gaussian diffusion built on them (DDPM, DDIM).

A schedule is a plain object: it knows ``ᾱ_n`` and how to noise and denoise,
and takes predictions from whatever model the caller has (guided-diffusion's
split).  A schedule that has shipped is never changed; a new one gets a new
name.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from core.errors import ConfigError


def cosine_schedule(steps: int) -> torch.Tensor:
    """``ᾱ_n`` for ``n = 1..N`` of Nichol & Dhariwal's cosine schedule (``β`` capped at 0.999): ``(N,)``."""
    s = 0.008
    t = torch.arange(steps + 1, dtype=torch.float64) / steps
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    betas = (1 - f[1:] / f[:-1]).clamp(max=0.999)
    return torch.cumprod(1 - betas, 0)


def linear_schedule(steps: int) -> torch.Tensor:
    """``ᾱ_n`` of DDPM's linear ``β`` from 1e-4 to 0.02 (scaled to ``N`` steps as in improved DDPM): ``(N,)``."""
    scale = 1000 / steps
    betas = torch.linspace(scale * 1e-4, min(scale * 0.02, 0.999), steps, dtype=torch.float64)
    return torch.cumprod(1 - betas, 0)


SCHEDULES = {"cosine": cosine_schedule, "linear": linear_schedule}


class NoiseSchedule:
    """``ᾱ`` of a named schedule and the closed forms built on it (float64 tables, float32 outputs).

    Steps are indexed ``0..N-1`` (step ``n`` of the paper is index ``n - 1``).
    """

    def __init__(self, name: str, steps: int):
        if name not in SCHEDULES:
            raise ConfigError(f"unknown noise schedule {name!r}; choose one of {', '.join(SCHEDULES)}")
        self.name, self.steps = name, steps
        self.alpha_bar = SCHEDULES[name](steps)  # (N,) float64, decreasing from ~1 towards 0

    def _at(self, table: torch.Tensor, n: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return table.to(n.device)[n.long()].to(like.dtype).reshape(-1, *([1] * (like.ndim - 1)))

    def q_sample(self, x0: torch.Tensor, n: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """``X^n = √ᾱ_n X^0 + √(1 - ᾱ_n) ε`` for per-sample step indices ``n (B,)``."""
        ab = self._at(self.alpha_bar, n, x0)
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def timesteps(self, count: int) -> list[int]:
        """``count`` step indices from ``N - 1`` down to 0, evenly spaced (respacing)."""
        if count < 1:
            raise ConfigError(f"the sampler needs at least 1 step, got {count}")
        count = min(count, self.steps)
        return sorted({int(round(x)) for x in np.linspace(0, self.steps - 1, count)}, reverse=True)

    def step(self, xn: torch.Tensor, x0: torch.Tensor, n: int, prev: int, eta: float,
             generator: torch.Generator | None) -> torch.Tensor:
        """One reverse step from index ``n`` to ``prev`` (``-1``: the clean end) given ``X̂^0``.

        ``eta = 0`` is DDIM; ``eta = 1`` with ``prev = n - 1`` is DDPM's
        posterior ``q(X^{n-1} | X^n, X̂^0)`` with ``σ² = β̃``.
        """
        if prev < 0:
            return x0
        ab_t = float(self.alpha_bar[n])
        ab_p = float(self.alpha_bar[prev])
        eps = (xn - math.sqrt(ab_t) * x0) / math.sqrt(1 - ab_t)
        sigma = eta * math.sqrt((1 - ab_p) / (1 - ab_t) * (1 - ab_t / ab_p))
        out = math.sqrt(ab_p) * x0 + math.sqrt(max(1 - ab_p - sigma ** 2, 0.0)) * eps
        if sigma > 0:
            out = out + sigma * torch.randn(xn.shape, generator=generator, dtype=xn.dtype)
        return out
