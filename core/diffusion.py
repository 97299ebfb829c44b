"""Text- and pose-conditioned diffusion over phase parameters (paper §3.3).

The diffusion runs on the autoencoder's phase parameters ``X = {a, p, o}``
(``M`` phases), rewritten as the *latent* ``z = [a cos 2πp, a sin 2πp, o]``
of shape ``(B, 3, M)``.  The two forms hold the same information, but the
phase ``p`` wraps around at 1 (``p = 0.99`` and ``p = 0.01`` are neighbours)
and the amplitude of a phase makes its ``p`` meaningless when it is near
zero; Gaussian noise on ``z`` has neither problem, and Eq. 2 is *linear* in
``z`` (``a sin(θ + 2πp) + o = c sin θ + s cos θ + o``), so the decoded motion
loss passes gradients without an ``atan2``.  ``z`` is standardised per
channel with statistics of the training latents.

The denoiser ``T(j, c, n, X^n)`` is a transformer encoder whose tokens are
four conditions — text embedding ``c``, start pose ``j``, diffusion step
``n`` and cycle length — followed by the latent, ``phases_per_token`` phases
per token (the paper's model is one token per phase; on a CPU a few wide
tokens are what an hour buys, see ``STACK_FACTS``).  It predicts ``X̂^0``
(the x0 objective of MDM).

**Cycle length.**  The paper takes ``t_s, t_e`` as inference
hyper-parameters.  Here the denoiser is conditioned on the cycle length
(log seconds) and a small head predicts a prompt's typical cycle length from
its text embedding, so a walk plays at walking speed unless the user asks
for another cycle.

**Guidance.**  Suppl. E writes ``T(j, ∅) + s (T(j, c) - T(∅, ∅))``, which at
``s = 1`` is not the conditional prediction.  We drop only the text in the
unconditional branch, ``T' = T(j, ∅) + s (T(j, c) - T(j, ∅))``: the start
pose is what makes transitions smooth, so it stays in both branches, and
``s = 1`` gives ``T(j, c)`` exactly.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
import torch.nn as nn

from core.checkpoint import config_from_dict, load_checkpoint, save_checkpoint
from core.errors import CheckpointError, ConfigError
from core.schedule import SCHEDULES, NoiseSchedule

KIND = "diffusion"


@dataclass(frozen=True)
class DiffusionConfig:
    """Sizes and choices of the phase diffusion.

    Attributes:
        num_phases: ``M`` (must match the autoencoder).
        feature_dim: width of a pose (the start-pose condition).
        text_encoder, text_dim: the frozen text encoder by name and its width.
        width, layers, heads, ff_mult, dropout: the transformer.
        phases_per_token: phases per latent token (1: the paper's layout).
        schedule: noise schedule, ``"cosine"`` (Nichol & Dhariwal) or ``"linear"`` (DDPM).
        diffusion_steps: ``N``.
        text_drop, pose_drop: training probabilities of dropping each condition
            (classifier-free guidance; pose-free generation).
        motion_weight: weight of the decoded-motion term of the loss.
        travel_weight: weight of the travel term: the squared error of the net turn (radians)
            and mean root velocity (m/s) over one whole decoded period.  A walk's yaw
            error adds up period after period, so it must be right to the degree.
        guidance: default guidance scale ``s`` (chosen on the val split).
        sample_steps: default number of DDIM steps.
    """

    num_phases: int = 128
    feature_dim: int = 257
    text_encoder: str = "minilm"
    text_dim: int = 384
    width: int = 256
    layers: int = 4
    heads: int = 4
    ff_mult: int = 4
    dropout: float = 0.1
    phases_per_token: int = 32
    schedule: str = "cosine"
    diffusion_steps: int = 1000
    text_drop: float = 0.1
    pose_drop: float = 0.25
    motion_weight: float = 1.0
    travel_weight: float = 0.0
    guidance: float = 2.5
    sample_steps: int = 50

    def __post_init__(self):
        if self.schedule not in SCHEDULES:
            raise ConfigError(f"schedule must be one of {', '.join(SCHEDULES)}, not {self.schedule!r}")
        if self.num_phases % self.phases_per_token:
            raise ConfigError(f"phases_per_token={self.phases_per_token} must divide num_phases={self.num_phases}")
        if self.width % self.heads:
            raise ConfigError(f"heads={self.heads} must divide width={self.width}")
        if self.diffusion_steps < 2:
            raise ConfigError("diffusion_steps must be at least 2")

    @property
    def latent_tokens(self) -> int:
        return self.num_phases // self.phases_per_token




# --- latent <-> phase parameters ---------------------------------------------

def latent_from_phases(X: dict[str, torch.Tensor]) -> torch.Tensor:
    """``z (B, 3, M) = [a cos 2πp, a sin 2πp, o]`` from ``X = {a, p, o}`` each ``(B, M)``."""
    angle = 2 * math.pi * X["p"]
    return torch.stack([X["a"] * torch.cos(angle), X["a"] * torch.sin(angle), X["o"]], dim=1)


def phases_from_latent(z: torch.Tensor) -> dict[str, torch.Tensor]:
    """Inverse of :func:`latent_from_phases`: ``{a, p, o}`` each ``(B, M)``, ``p`` in ``(-1/2, 1/2]``."""
    c, s, o = z[:, 0], z[:, 1], z[:, 2]
    return {"a": torch.sqrt(c * c + s * s), "p": torch.atan2(s, c) / (2 * math.pi), "o": o}


def latent_signal(z: torch.Tensor, F_: torch.Tensor, k: torch.Tensor, cos: bool = True) -> torch.Tensor:
    """Eq. 2 written in the latent: ``(B, 2M, K)`` ([sin; cos]) at times ``k (B, K)``.

    Equal to :func:`core.phase.periodic_signal` of :func:`phases_from_latent`,
    but linear in ``z`` (no ``atan2``), so gradients are well-behaved.
    """
    cycles = F_[None, :, None].double() * k.double()[:, None, :]  # (B, M, K)
    theta = (2 * math.pi * (cycles - torch.floor(cycles))).to(z.dtype)
    c, s, o = z[:, 0, :, None], z[:, 1, :, None], z[:, 2, :, None]
    sin_t, cos_t = torch.sin(theta), torch.cos(theta)
    parts = [c * sin_t + s * cos_t + o]
    if cos:
        parts.append(c * cos_t - s * sin_t + o)
    return torch.cat(parts, dim=1)


#: Named model configs (``tiny``: tests; ``default``: ships, trains on 2 CPU cores; ``paper``: §4).
CONFIGS = {
    "tiny": DiffusionConfig(num_phases=8, feature_dim=0, width=32, layers=2, heads=2, ff_mult=2,
                            phases_per_token=4, diffusion_steps=50, sample_steps=5, travel_weight=1.0),
    "default": DiffusionConfig(travel_weight=1.0),
    "paper": DiffusionConfig(width=512, layers=8, heads=8, phases_per_token=1, text_encoder="clip", text_dim=512,
                             travel_weight=1.0),
}


# --- the denoiser ------------------------------------------------------------------

def step_embedding(n: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding ``(B, dim)`` of step indices ``n (B,)``."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    ang = n.float()[:, None] * freqs[None]
    return torch.cat([torch.sin(ang), torch.cos(ang)], dim=1)


class Denoiser(nn.Module):
    """``T(j, c, n, X^n)``: predicts the standardised clean latent ``(B, 3, M)``.

    Inputs of :meth:`forward`:
        zn: ``(B, 3, M)`` noisy standardised latent.
        n: ``(B,)`` step indices.
        text: ``(B, text_dim)`` embeddings; rows with ``text_mask`` False use the learned null.
        pose: ``(B, feature_dim)`` normalised start poses; rows with ``pose_mask`` False use the null.
        cycle: ``(B,)`` cycle lengths in seconds.
    """

    def __init__(self, config: DiffusionConfig):
        super().__init__()
        self.config = config
        w, P = config.width, config.phases_per_token
        self.latent_in = nn.Linear(3 * P, w)
        self.latent_out = nn.Linear(w, 3 * P)
        self.text_in = nn.Sequential(nn.Linear(config.text_dim, w), nn.SiLU(), nn.Linear(w, w))
        self.pose_in = nn.Sequential(nn.Linear(max(config.feature_dim, 1), w), nn.SiLU(), nn.Linear(w, w))
        self.step_in = nn.Sequential(nn.Linear(w, w), nn.SiLU(), nn.Linear(w, w))
        self.cycle_in = nn.Sequential(nn.Linear(1, w), nn.SiLU(), nn.Linear(w, w))
        self.null_text = nn.Parameter(torch.zeros(w))
        self.null_pose = nn.Parameter(torch.zeros(w))
        self.position = nn.Parameter(torch.randn(4 + config.latent_tokens, w) * 0.02)
        layer = nn.TransformerEncoderLayer(w, config.heads, config.ff_mult * w, config.dropout,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(w)

    def forward(self, zn, n, text, text_mask, pose, pose_mask, cycle):
        B, cfg = zn.shape[0], self.config
        P, G = cfg.phases_per_token, cfg.latent_tokens
        tokens = zn.reshape(B, 3, G, P).permute(0, 2, 1, 3).reshape(B, G, 3 * P)  # (B, G, 3P)
        t_tok = torch.where(text_mask[:, None], self.text_in(text), self.null_text[None])
        p_tok = torch.where(pose_mask[:, None], self.pose_in(pose), self.null_pose[None])
        n_tok = self.step_in(step_embedding(n, cfg.width))
        c_tok = self.cycle_in(torch.log(cycle.float().clamp(min=1e-3))[:, None])
        h = torch.cat([torch.stack([t_tok, p_tok, n_tok, c_tok], 1), self.latent_in(tokens)], 1)
        h = self.norm(self.transformer(h + self.position[None]))
        out = self.latent_out(h[:, 4:])  # (B, G, 3P)
        return out.reshape(B, G, 3, P).permute(0, 2, 1, 3).reshape(B, 3, cfg.num_phases)


class CycleHead(nn.Module):
    """A prompt's typical cycle length: text embedding ``(B, text_dim)`` → log seconds ``(B,)``."""

    def __init__(self, text_dim: int, width: int = 128):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(text_dim, width), nn.SiLU(), nn.Linear(width, 1))

    def forward(self, text: torch.Tensor) -> torch.Tensor:
        return self.net(text)[:, 0]


class PhaseDiffusion(nn.Module):
    """Denoiser (with its EMA copy), cycle head, latent statistics and schedule.

    Args:
        config: sizes and choices.
        latent_mean, latent_std: ``(3, M)`` statistics of training latents.
        ema_decay: the EMA's decay (0: no EMA copy; the weights are used as trained).
    """

    def __init__(self, config: DiffusionConfig, latent_mean=None, latent_std=None, ema_decay: float = 0.0):
        super().__init__()
        self.config = config
        M = config.num_phases
        mean = torch.zeros(3, M) if latent_mean is None else torch.as_tensor(latent_mean, dtype=torch.float32)
        std = torch.ones(3, M) if latent_std is None else torch.as_tensor(latent_std, dtype=torch.float32)
        self.register_buffer("latent_mean", mean.clone())
        self.register_buffer("latent_std", std.clone())
        self.denoiser = Denoiser(config)
        self.cycle_head = CycleHead(config.text_dim)
        self.ema_decay = ema_decay
        self.ema = None
        if ema_decay > 0:
            self.ema = Denoiser(config)
            self.ema.load_state_dict(self.denoiser.state_dict())
            self.ema.requires_grad_(False)
        self.schedule = NoiseSchedule(config.schedule, config.diffusion_steps)

    def standardize(self, z: torch.Tensor) -> torch.Tensor:
        return (z - self.latent_mean) / self.latent_std

    def unstandardize(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.latent_std + self.latent_mean

    @torch.no_grad()
    def update_ema(self) -> None:
        if self.ema is None:
            return
        for e, p in zip(self.ema.parameters(), self.denoiser.parameters()):
            e.mul_(self.ema_decay).add_(p.detach(), alpha=1 - self.ema_decay)

    @property
    def sampling_net(self) -> Denoiser:
        return self.ema if self.ema is not None else self.denoiser

    def guided(self, net: Denoiser, zn, n, text, pose, pose_mask, cycle, scale: float,
               pose_weight: float = 1.0) -> torch.Tensor:
        """``T(j, ∅) + s (T(j, c) - T(j, ∅))`` (``s = 1``: the conditional prediction alone).

        With ``pose_weight`` w below 1, every branch ``T(j, ·)`` is the mix
        ``(1 - w) T(∅_pose, ·) + w T(j, ·)``: the start pose pulls less, so a new prompt can
        leave the previous motion behind (w = 0: as if no pose were given).
        """
        B = zn.shape[0]
        on = torch.ones(B, dtype=torch.bool)
        mixed = pose_weight != 1.0 and bool(torch.any(pose_mask))
        texts = [on] if scale == 1.0 else [on, ~on]
        poses = [pose_mask, torch.zeros_like(pose_mask)] if mixed else [pose_mask]
        combos = [(t, p) for t in texts for p in poses]
        k = len(combos)
        out = net(zn.repeat(k, 1, 1), n.repeat(k), text.repeat(k, 1), torch.cat([t for t, _ in combos]),
                  pose.repeat(k, 1), torch.cat([p for _, p in combos]), cycle.repeat(k))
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
    def predict_cycle(self, text: torch.Tensor) -> torch.Tensor:
        """Typical cycle length in seconds ``(B,)`` for text embeddings ``(B, text_dim)``."""
        return torch.exp(self.cycle_head(text))

    @torch.no_grad()
    def sample(self, text: torch.Tensor, cycle: torch.Tensor, pose: torch.Tensor | None = None,
               guidance: float | None = None, steps: int | None = None, sampler: str = "ddim",
               generator: torch.Generator | None = None, noise: torch.Tensor | None = None,
               progress=None, pose_weight: float = 1.0) -> torch.Tensor:
        """Sample clean latents ``z (B, 3, M)`` (unstandardised).

        Args:
            text: ``(B, text_dim)`` prompt embeddings.
            cycle: ``(B,)`` cycle lengths in seconds.
            pose: ``(B, feature_dim)`` normalised start poses, or None (no pose condition).
            guidance: classifier-free guidance scale (default: the config's).
            steps: reverse steps (default: the config's ``sample_steps``; DDPM uses all ``N``
                unless given fewer, which it respaces).
            sampler: ``"ddim"`` (deterministic given the start noise) or ``"ddpm"``.
            generator: torch random generator; the same seed gives the same latents.
            noise: ``(B, 3, M)`` start noise ``X^N`` (default: drawn from ``generator``), e.g.
                drawn per sample from its own seed so a batch gives what one-by-one would.
            progress: optional callable ``(i, total)`` called after each step.
            pose_weight: how strongly the pose conditions, from 0 (not at all) to 1 (fully);
                see :meth:`guided`.
        """
        cfg = self.config
        if not 0.0 <= float(pose_weight) <= 1.0:
            raise ConfigError(f"pose_weight must lie in [0, 1], not {pose_weight}")
        if sampler not in ("ddim", "ddpm"):
            raise ConfigError(f"sampler must be 'ddim' or 'ddpm', not {sampler!r}")
        scale = cfg.guidance if guidance is None else float(guidance)
        if sampler == "ddim":
            count = cfg.sample_steps if steps is None else int(steps)
        else:
            count = cfg.diffusion_steps if steps is None else int(steps)
        eta = 0.0 if sampler == "ddim" else 1.0
        B = text.shape[0]
        if pose is None:
            pose_mask = torch.zeros(B, dtype=torch.bool)
            pose = torch.zeros(B, max(cfg.feature_dim, 1))
        else:
            pose_mask = torch.ones(B, dtype=torch.bool)
        net = self.sampling_net.eval()
        ts = self.schedule.timesteps(count)
        z = torch.randn(B, 3, cfg.num_phases, generator=generator) if noise is None else noise.clone()
        for i, n in enumerate(ts):
            prev = ts[i + 1] if i + 1 < len(ts) else -1
            x0 = self.guided(net, z, torch.full((B,), n), text, pose, pose_mask, cycle, scale, pose_weight)
            z = self.schedule.step(z, x0, n, prev, eta, generator)
            if progress is not None:
                progress(i + 1, len(ts))
        return self.unstandardize(z)

    # --- checkpoint ----------------------------------------------------------------
    def save(self, folder: str, card: str | None = None, extra: dict | None = None) -> None:
        """Write the sampling weights (the EMA copy when there is one) as the denoiser."""
        net = self.sampling_net
        state = {f"denoiser.{k}": v for k, v in net.state_dict().items()}
        state.update({f"cycle_head.{k}": v for k, v in self.cycle_head.state_dict().items()})
        state["latent_mean"], state["latent_std"] = self.latent_mean, self.latent_std
        save_checkpoint(folder, KIND, {"config": dataclasses.asdict(self.config), **(extra or {})}, state, card)

    @classmethod
    def load(cls, folder: str) -> "PhaseDiffusion":
        meta, tensors = load_checkpoint(folder, KIND)
        try:
            config = config_from_dict(DiffusionConfig, meta["config"])
            model = cls(config)
            missing, unexpected = model.load_state_dict(tensors, strict=False)
            if missing or unexpected:
                raise RuntimeError(f"missing {missing}, unexpected {unexpected}")
        except (KeyError, TypeError, RuntimeError, ConfigError) as err:
            raise CheckpointError(f"{folder} does not hold a usable phase diffusion model ({err})") from None
        model.meta = meta
        return model.eval()


def check_compatible(diffusion: PhaseDiffusion, autoencoder) -> None:
    """Refuse an autoencoder whose latent the diffusion was not trained on."""
    want = getattr(diffusion, "meta", {}).get("autoencoder_sha256")
    have = getattr(autoencoder, "meta", {}).get("weights_sha256")
    if diffusion.config.num_phases != autoencoder.config.num_phases:
        raise CheckpointError(f"the diffusion model predicts {diffusion.config.num_phases} phases but the "
                              f"autoencoder has {autoencoder.config.num_phases}")
    if want and have and want != have:
        raise CheckpointError("the diffusion model was trained on another autoencoder checkpoint "
                              f"(weights {want[:12]}, this one {have[:12]}); use the pair that shipped together")


def motion_loss_signal(z: torch.Tensor, F_: torch.Tensor, cycle_frames: torch.Tensor, frames: int,
                       cos: bool = True) -> torch.Tensor:
    """Signal ``(B, C, frames)`` of latents ``z`` repeated from ``k = 0`` at ``cycle_frames (B,)`` frames a period."""
    t = torch.arange(frames, dtype=torch.float64)[None, :]
    k = t / cycle_frames.double()[:, None]
    return latent_signal(z, F_, k, cos)


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``(pred - target)²`` over ``mask (B, T)`` frames of ``(B, T, D)`` tensors."""
    m = mask.float()[..., None]
    return (((pred - target) ** 2) * m).sum() / (m.sum() * pred.shape[-1]).clamp(min=1)


__all__ = ["DiffusionConfig", "CONFIGS", "NoiseSchedule", "Denoiser", "PhaseDiffusion", "latent_from_phases",
           "phases_from_latent", "latent_signal", "check_compatible", "motion_loss_signal", "masked_mse"]


def set_default_guidance(folder: str, scale: float, note: dict | None = None) -> None:
    """Rewrite a checkpoint's default guidance scale (its weights are untouched).

    ``note`` (how the scale was chosen) is stored as ``config.json``'s ``guidance_selection``.
    """
    import json
    import os

    from core.checkpoint import CONFIG_FILE

    PhaseDiffusion.load(folder)  # refuse anything that is not a usable checkpoint
    path = os.path.join(folder, CONFIG_FILE)
    with open(path) as fh:
        meta = json.load(fh)
    meta["config"]["guidance"] = float(scale)
    if note is not None:
        meta["guidance_selection"] = note
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(meta, fh, indent=1)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
