"""The periodic phase representation (paper §3.2, Eqs. 2-3).

A motion's primary segment ``[t_s, t_e]`` is described by ``M`` phases
``X = {a_i, p_i, o_i}`` (amplitude, phase shift, offset) at fixed integer
frequencies ``F = {f_i}``.  The time-domain signal is

* periodic part (Eq. 2), ``k = 0`` at ``t_s`` and ``k = 1`` at ``t_e``::

      s_i(k) = [a_i sin(2π(f_i k + p_i)) + o_i,  a_i cos(2π(f_i k + p_i)) + o_i]

* linear parts (Eq. 3) for the lead-in ``[0, t_s]`` (``k = 0`` at the first
  frame, ``1`` at ``t_s``) and the lead-out ``[t_e, T-1]`` (``k = 0`` at the
  last frame, ``1`` at ``t_e``)::

      s_i(k) = [k (a_i sin(2π p_i) + o_i),  k (a_i cos(2π p_i) + o_i)]

  **Where the linear signals' parameters come from:** the same ``a, p, o`` as
  the periodic part, as Eq. 3 is written.  At ``k = 1`` the linear signal
  equals the periodic one at ``k = 0`` (and, because every ``f_i`` is an
  integer, at ``k = 1``), so the signal is continuous at both joins; it
  ramps to zero at the clip's ends, which the decoder learns to read as
  "coming from / going to rest".  A clip is thus ``X`` plus three lengths,
  and nothing else is generated.

Because every frequency is an integer, ``s(k + 1) = s(k)`` exactly: letting
``k`` run past 1 repeats the cycle (phase repetition, §3.4).  Frequencies
are the divisors of ``max(F)``, so ``max(F)`` is a common multiple of all of
them and ``min(F) = 1`` (paper: ``max(F) = 30``, ``M = 128``).

Eq. 2 is written once, in the *latent* form ``z = [a cos 2πp, a sin 2πp, o]``
(:func:`latent_from_phases`), in which it is linear: the autoencoder's
encoder output and the diffusion's samples go through the same function.

Shapes: ``a, p, o`` are ``(B, M)``; a latent ``z`` is ``(B, 3, M)``; a signal
is ``(B, C, K)`` with ``C = 2M`` (sin and cos) or ``M`` (sin only); ``k`` is
``(B, K)``.
"""

from __future__ import annotations

import math

import torch

from core.errors import ConfigError


def frequency_set(max_frequency: int, num_phases: int) -> torch.Tensor:
    """``(M,)`` frequencies: the divisors of ``max_frequency``, each repeated about ``M / n`` times.

    >>> frequency_set(6, 8).tolist()
    [1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 6.0, 6.0]
    """
    if max_frequency < 1 or num_phases < 1:
        raise ConfigError(f"need max_frequency >= 1 and num_phases >= 1, got {max_frequency}, {num_phases}")
    divisors = [d for d in range(1, max_frequency + 1) if max_frequency % d == 0]
    if num_phases < len(divisors):
        raise ConfigError(f"{num_phases} phases cannot hold the {len(divisors)} divisors of {max_frequency}")
    # Phase i gets divisor index floor(i * n / M): contiguous, near-equal groups in ascending order.
    idx = [i * len(divisors) // num_phases for i in range(num_phases)]
    return torch.tensor([float(divisors[j]) for j in idx])


def latent_from_phases(X: dict[str, torch.Tensor]) -> torch.Tensor:
    """``z (B, 3, M) = [a cos 2πp, a sin 2πp, o]`` from ``X = {a, p, o}`` each ``(B, M)``."""
    angle = 2 * math.pi * X["p"]
    return torch.stack([X["a"] * torch.cos(angle), X["a"] * torch.sin(angle), X["o"]], dim=1)


def phases_from_latent(z: torch.Tensor) -> dict[str, torch.Tensor]:
    """Inverse of :func:`latent_from_phases`: ``{a, p, o}`` each ``(B, M)``, ``p`` in ``(-1/2, 1/2]``."""
    c, s, o = z[:, 0], z[:, 1], z[:, 2]
    return {"a": torch.sqrt(c * c + s * s), "p": torch.atan2(s, c) / (2 * math.pi), "o": o}


def periodic_signal(z: torch.Tensor, F: torch.Tensor, k: torch.Tensor, cos: bool = True) -> torch.Tensor:
    """Eq. 2 at times ``k (B, K)`` of latents ``z (B, 3, M)``: ``(B, 2M, K)`` ([sin; cos]) or ``(B, M, K)``.

    With ``c = a cos 2πp`` and ``s = a sin 2πp``, ``a sin(θ + 2πp) + o = c sin θ + s cos θ + o`` and
    ``a cos(θ + 2πp) + o = c cos θ - s sin θ + o`` for ``θ = 2π f k``: the signal is linear in ``z``.
    ``F`` is ``(M,)``, or ``(B, M)`` for per-sample frequencies (the DeepPhase baseline).
    """
    Fb = F[None, :, None] if F.ndim == 1 else F[:, :, None]  # (1 or B, M, 1)
    # The cycle count f k grows without bound in phase repetition: reduce it modulo 1 in float64,
    # so that k and k + n give the same angle to float32 precision however large k gets.
    cycles = Fb.double() * k.double()[:, None, :]  # (B, M, K)
    theta = (2 * math.pi * (cycles - torch.floor(cycles))).to(z.dtype)  # (B, M, K)
    c, s, o = z[:, 0, :, None], z[:, 1, :, None], z[:, 2, :, None]  # (B, M, 1) each
    sin_t, cos_t = torch.sin(theta), torch.cos(theta)
    parts = [c * sin_t + s * cos_t + o]
    if cos:
        parts.append(c * cos_t - s * sin_t + o)
    return torch.cat(parts, dim=1)


def linear_signal(z: torch.Tensor, k: torch.Tensor, cos: bool = True) -> torch.Tensor:
    """Eq. 3 at ramps ``k (B, K)``: ``k`` times the periodic signal at ``θ = 0``, ``(B, 2M, K)`` or ``(B, M, K)``."""
    c, s, o = z[:, 0, :, None], z[:, 1, :, None], z[:, 2, :, None]  # (B, M, 1) each
    parts = [(s + o) * k[:, None, :]]  # a sin 2πp + o
    if cos:
        parts.append((c + o) * k[:, None, :])  # a cos 2πp + o
    return torch.cat(parts, dim=1)


def band_limited(z: torch.Tensor, F: torch.Tensor, cycle_frames: torch.Tensor) -> torch.Tensor:
    """Latents ``z (B, 3, M)`` without the phases the decoder cannot represent at ``cycle_frames``
    (scalar or ``(B,)``) frames a period: those of more than half a cycle per frame (``F / cycle_frames
    > 1/2``, above the Nyquist rate of one sample a frame), which alias into jitter when a cycle is
    short (a 0.9 s cycle at 20 fps is 18 frames, so frequencies above 9 a cycle).  Their offsets ``o`` stay.
    """
    cyc = torch.as_tensor(cycle_frames, dtype=torch.float64, device=z.device).reshape(-1, 1)  # (B or 1, 1)
    keep = (F.double()[None, :] / cyc <= 0.5).to(z.dtype)  # (B or 1, M)
    return torch.cat([z[:, :2] * keep[:, None, :], z[:, 2:]], dim=1)


def clip_time(t_s: torch.Tensor, t_e: torch.Tensor, lengths: torch.Tensor,
              t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Control values of whole clips at frame times ``t (K,)`` (float64 frame units; fractions
    sample between frames, for frame-rate upsampling).

    Args:
        t_s, t_e: ``(B,)`` segment start and end frames, ``t_s < t_e``.
        lengths: ``(B,)`` clip lengths ``T``.
    Returns:
        ``(k_periodic, k_linear, is_periodic)``, each ``(B, K)``; ``k_periodic`` is float64.
    """
    # float64: k grows without bound in phase repetition (see periodic_signal).
    t = t.double()[None, :]  # (1, K)
    ts, te = t_s.double()[:, None], t_e.double()[:, None]
    last = (lengths.double() - 1)[:, None]
    k_per = (t - ts) / (te - ts)
    lead_in = t / ts.clamp(min=1e-6)
    lead_out = (last - t) / (last - te).clamp(min=1e-6)
    k_lin = torch.where(t < ts, lead_in, lead_out).clamp(0.0, 1.0).float()
    is_per = (t >= ts) & (t <= te)
    return k_per, k_lin, is_per


def clip_signal(z: torch.Tensor, F: torch.Tensor, t_s: torch.Tensor, t_e: torch.Tensor, lengths: torch.Tensor,
                t: torch.Tensor, cos: bool = True) -> torch.Tensor:
    """``[S^{0:t_s}, S^{t_s:t_e}, S^{t_e:T}]`` of latents ``z (B, 3, M)`` at frame times ``t (K,)``: ``(B, C, K)``."""
    k_per, k_lin, is_per = clip_time(t_s, t_e, lengths, t)
    periodic = periodic_signal(z, F, k_per, cos)
    linear = linear_signal(z, k_lin, cos)
    return torch.where(is_per[:, None, :], periodic, linear)


def frame_times(frames: int, step: float = 1.0, offset: float = 0.0) -> torch.Tensor:
    """``(frames,)`` float64 times ``offset + n step`` of ``frames`` evenly spaced samples (frame units)."""
    return offset + step * torch.arange(frames, dtype=torch.float64)
