"""The networks of the phase diffusion (paper §3.3): denoiser, cycle head, their checkpoint.

The diffusion runs on the autoencoder's phase parameters ``X = {a, p, o}``
(``M`` phases), rewritten as the *latent* ``z = [a cos 2πp, a sin 2πp, o]``
of shape ``(B, 3, M)`` (:func:`core.phase.latent_from_phases`).  The two
forms hold the same information, but the phase ``p`` wraps around at 1
(``p = 0.99`` and ``p = 0.01`` are neighbours) and the amplitude of a phase
makes its ``p`` meaningless when it is near zero; Gaussian noise on ``z``
has neither problem, and Eq. 2 is *linear* in ``z``, so the decoded motion
loss passes gradients without an ``atan2``.  ``z`` is standardised per
channel with statistics of the training latents.

The denoiser ``T(j, c, n, X^n)`` is a transformer encoder whose tokens are
four conditions — text embedding ``c``, start pose ``j``, diffusion step
``n`` and cycle length — followed by the latent, ``phases_per_token`` phases
per token (the paper's model is one token per phase, the ``paper`` config;
the shipped CPU model groups 32 phases a token, which is what an hour of
training on two cores buys).  It predicts ``X̂^0`` (the x0 objective of MDM).

**Cycle length.**  The paper takes ``t_s, t_e`` as inference
hyper-parameters.  Here the denoiser is conditioned on the cycle length
(log seconds) and a small head predicts a prompt's typical cycle length from
its text embedding, so a walk plays at walking speed unless the user asks
for another cycle.

The noise schedule, the training loss and the guided sampler are
:mod:`core.diffusion`'s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn as nn

from core.checkpoint import config_from_dict, load_checkpoint, load_weights, save_checkpoint, training_record
from core.errors import CheckpointError, ConfigError
from core.phrasings import KEY as PHRASINGS
from core.phrasings import Phrasings
from core.schedule import SCHEDULES

KIND = "diffusion"


@dataclass(frozen=True)
class DiffusionConfig:
    """Sizes and inference defaults of the phase diffusion (the condition dropout and loss
    weights are :class:`core.train.diffusion.DiffusionTrainConfig`'s).

    Attributes:
        num_phases: ``M`` (must match the autoencoder).
        feature_dim: width of a pose (the start-pose condition).
        text_encoder, text_dim: the frozen text encoder by name and its width.
        width, layers, heads, ff_mult, dropout: the transformer.
        phases_per_token: phases per latent token (1: the paper's layout).
        schedule: noise schedule, ``"cosine"`` (Nichol & Dhariwal) or ``"linear"`` (DDPM).
        diffusion_steps: ``N``.
        guidance: default guidance scale ``s`` (chosen on the val split).
        sample_steps: default number of DDIM steps.
        travel_head: the model carries a :class:`TravelHead` (the turn and travel a prompt means);
            older checkpoints have none.
        once_head: the model carries a :class:`OnceHead` (whether a prompt is an action done once,
            to be played once: a raise of the hand, a bow); older checkpoints have none, and play
            every prompt repeated.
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
    guidance: float = 2.5
    sample_steps: int = 50
    travel_head: bool = False
    once_head: bool = False

    #: Fields of older checkpoints' configs that are training settings now (ignored on load).
    TRAINING_FIELDS: ClassVar[tuple[str, ...]] = ("text_drop", "pose_drop", "motion_weight", "travel_weight")

    def __post_init__(self):
        if self.schedule not in SCHEDULES:
            raise ConfigError(f"schedule must be one of {', '.join(SCHEDULES)}, not {self.schedule!r}")
        if self.num_phases % self.phases_per_token:
            raise ConfigError(f"phases_per_token={self.phases_per_token} must divide num_phases={self.num_phases}")
        if self.width % self.heads:
            raise ConfigError(f"heads={self.heads} must divide width={self.width}")
        if self.diffusion_steps < 2:
            raise ConfigError("diffusion_steps must be at least 2")
        if not (isinstance(self.guidance, (int, float)) and math.isfinite(self.guidance) and self.guidance >= 0):
            raise ConfigError(f"guidance must be a number of 0 or more, not {self.guidance!r}")

    @property
    def latent_tokens(self) -> int:
        return self.num_phases // self.phases_per_token


#: Named model configs (``tiny``: tests; ``default``: ships, trains on 2 CPU cores; ``paper``: §4).
CONFIGS = {
    "tiny": DiffusionConfig(num_phases=8, width=32, layers=2, heads=2, ff_mult=2, phases_per_token=4,
                            diffusion_steps=50, sample_steps=5, travel_head=True),
    "default": DiffusionConfig(travel_head=True, once_head=True),
    "paper": DiffusionConfig(width=512, layers=8, heads=8, phases_per_token=1, text_encoder="clip", text_dim=512,
                             travel_head=True, once_head=True),
}


# --- the denoiser ------------------------------------------------------------------

def step_embedding(n: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding ``(B, dim)`` of step indices ``n (B,)``."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=n.device) / half)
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


class OnceHead(nn.Module):
    """Whether a prompt is an action done once (a raise of the hand, a bow, a stand-up) rather than
    one that repeats (a walk, a wave): text embedding ``(B, text_dim)`` → logit ``(B,)``.  Trained on
    the contents the data shows to be done once (:func:`core.segments.one_off_contents`), it reads
    the words of a prompt, so a phrasing no caption has is judged by its meaning."""

    def __init__(self, text_dim: int, width: int = 128):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(text_dim, width), nn.SiLU(), nn.Linear(width, 1))

    def forward(self, text: torch.Tensor) -> torch.Tensor:
        return self.net(text)[:, 0]


class TravelHead(nn.Module):
    """The turn and travel a prompt means, from its text embedding and that of its mirror image
    (left and right swapped, :func:`core.data.captions.mirror_caption`): ``(B, 4)`` rates of one
    period of the motion over its length, the signed net turn (rad/s, + to the left), the root's
    sideways and forward travel (m/s, in the heading frame at the period's start) and the size of
    the turn whatever its side (rad/s).

    The signed turn and the sideways travel are odd under mirroring, ``(f(t) - f(m(t))) / 2``; the
    forward travel and the size are even, ``(f(t) + f(m(t))) / 2``.  So a prompt that names no side
    ("a person walks forward", "a person turns around") has exactly no signed turn, and one that
    does turns as far left as its mirror turns right.  Phase repetition adds up whatever turn one
    sampled period carries (a straight walk's few degrees become a circle in minutes); the
    synthesizer corrects each period's decoded turn to the head's (``SynthesisOptions.heading``).
    """

    #: Which outputs are odd under mirroring (signed turn, sideways travel).
    ODD = (0, 1)

    def __init__(self, text_dim: int, width: int = 128):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(text_dim, width), nn.SiLU(), nn.Linear(width, width), nn.SiLU(),
                                 nn.Linear(width, 4))
        self.register_buffer("mean", torch.zeros(4))  # 0 for the odd outputs
        self.register_buffer("std", torch.ones(4))
        odd = torch.zeros(4)
        odd[list(self.ODD)] = 1.0
        self.register_buffer("odd", odd, persistent=False)

    def forward(self, text: torch.Tensor, mirrored: torch.Tensor) -> torch.Tensor:
        """Standardised rates ``(B, 4)`` (the training target: ``(rate - mean) / std``) of text
        embeddings ``(B, text_dim)`` and those of their mirror images."""
        a, b = self.net(text), self.net(mirrored)
        return torch.where(self.odd.bool(), 0.5 * (a - b), 0.5 * (a + b))

    def rates(self, text: torch.Tensor, mirrored: torch.Tensor) -> torch.Tensor:
        """``(B, 4)`` signed turn (rad/s), sideways and forward travel (m/s), size of the turn (rad/s)."""
        return self.forward(text, mirrored) * self.std + self.mean


class EmaCopy:
    """An exponential moving average of a module's weights (the copy that is validated and shipped):
    mixed into the models that hold one network ``denoiser`` and its optional ``ema`` copy."""

    denoiser: nn.Module
    ema: nn.Module | None

    def _make_ema(self, factory, decay: float) -> None:
        """Set ``ema_decay`` and ``ema``: a frozen ``factory()`` module holding the denoiser's weights,
        or None for ``decay`` 0 (the weights are used as trained)."""
        self.ema_decay = decay
        self.ema = None
        if decay > 0:
            self.ema = factory()
            self.ema.load_state_dict(self.denoiser.state_dict())
            self.ema.requires_grad_(False)

    @torch.no_grad()
    def update_ema(self) -> None:
        if self.ema is None:
            return
        for e, p in zip(self.ema.parameters(), self.denoiser.parameters()):
            e.mul_(self.ema_decay).add_(p.detach(), alpha=1 - self.ema_decay)

    @property
    def sampling_net(self) -> nn.Module:
        """The network sampled with: the EMA copy where there is one."""
        return self.ema if self.ema is not None else self.denoiser


class PhaseDenoiser(EmaCopy, nn.Module):
    """The networks of the phase diffusion and what they work in: the denoiser (with its EMA
    copy), the cycle head and the latent statistics.  The diffusion process that trains and
    samples them is :class:`core.diffusion.DiffusionProcess`.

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
        self.travel_head = TravelHead(config.text_dim) if config.travel_head else None
        self.once_head = OnceHead(config.text_dim) if config.once_head else None
        self._make_ema(lambda: Denoiser(config), ema_decay)
        #: The captions it trained on (:class:`core.phrasings.Phrasings`), or None.
        self.phrasings = None

    def standardize(self, z: torch.Tensor) -> torch.Tensor:
        return (z - self.latent_mean) / self.latent_std

    def unstandardize(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.latent_std + self.latent_mean

    @torch.no_grad()
    def predict_cycle(self, text: torch.Tensor) -> torch.Tensor:
        """Typical cycle length in seconds ``(B,)`` for text embeddings ``(B, text_dim)``."""
        return torch.exp(self.cycle_head(text))

    @torch.no_grad()
    def predict_travel(self, text: torch.Tensor, mirrored: torch.Tensor) -> torch.Tensor | None:
        """Turn and travel rates ``(B, 4)`` (:meth:`TravelHead.rates`) for text embeddings
        ``(B, text_dim)`` and those of their mirror images; None for a model without the head."""
        return None if self.travel_head is None else self.travel_head.rates(text, mirrored)

    @torch.no_grad()
    def predict_once(self, text: torch.Tensor) -> torch.Tensor | None:
        """Probability ``(B,)`` that each prompt (text embeddings ``(B, text_dim)``) is an action done
        once; None for a model without the head."""
        return None if self.once_head is None else torch.sigmoid(self.once_head(text))

    # --- checkpoint ----------------------------------------------------------------
    def save(self, folder: str, card: str | None = None, extra: dict | None = None) -> None:
        """Write the sampling weights (the EMA copy when there is one) as the denoiser."""
        net = self.sampling_net
        state = {f"denoiser.{k}": v for k, v in net.state_dict().items()}
        state.update({f"cycle_head.{k}": v for k, v in self.cycle_head.state_dict().items()})
        if self.travel_head is not None:
            state.update({f"travel_head.{k}": v for k, v in self.travel_head.state_dict().items()})
        if self.once_head is not None:
            state.update({f"once_head.{k}": v for k, v in self.once_head.state_dict().items()})
        state["latent_mean"], state["latent_std"] = self.latent_mean, self.latent_std
        extra = {k: v for k, v in (extra or {}).items() if k != PHRASINGS}
        if self.phrasings is not None:
            state.update(self.phrasings.tensors())
            extra[PHRASINGS] = list(self.phrasings.texts)
        save_checkpoint(folder, KIND, {"config": dataclasses.asdict(self.config), **extra}, state, card)

    @classmethod
    def load(cls, folder: str) -> "PhaseDenoiser":
        meta, tensors = load_checkpoint(folder, KIND)
        try:
            config = config_from_dict(DiffusionConfig, meta["config"], ignore=DiffusionConfig.TRAINING_FIELDS)
            model = cls(config)
        except KeyError as err:
            raise CheckpointError(f"{folder} does not hold a usable phase diffusion model: its config.json has "
                                  f"no {err}") from None
        except (TypeError, ValueError, ConfigError) as err:
            raise CheckpointError(f"{folder} does not hold a usable phase diffusion model ({err})") from None
        tensors = dict(tensors)
        phrasings = Phrasings.from_checkpoint(meta, tensors, folder)
        if phrasings is not None and phrasings.dim != config.text_dim:
            raise CheckpointError(f"{folder} does not hold a usable phase diffusion model: its phrasings are "
                                  f"{phrasings.dim}-D and its text condition {config.text_dim}-D")
        load_weights(model, tensors, folder, "phase diffusion model")
        model.phrasings = phrasings
        model.meta = {k: v for k, v in meta.items() if k != PHRASINGS}
        return model.eval()


def check_compatible(diffusion: PhaseDenoiser, autoencoder) -> None:
    """Refuse an autoencoder whose latent the diffusion was not trained on.

    A diffusion loaded from a checkpoint must name its autoencoder (``autoencoder_sha256``);
    models built in memory (tests, a training run) carry no record and are checked by size only.
    An autoencoder whose decoder alone was refined after the diffusion trained gives the same
    latents, and lists the checkpoints it shares them with (``training.same_latents_as``).
    """
    meta = getattr(diffusion, "meta", None)
    want = (meta or {}).get("autoencoder_sha256")
    have = getattr(autoencoder, "meta", {}).get("weights_sha256")
    if meta is not None and not want:
        raise CheckpointError("the diffusion checkpoint does not record which autoencoder it was trained on "
                              "(autoencoder_sha256 in its config.json), so it cannot be checked against this "
                              "one; use the pair that shipped together, or retrain")
    if diffusion.config.num_phases != autoencoder.config.num_phases:
        raise CheckpointError(f"the diffusion model predicts {diffusion.config.num_phases} phases but the "
                              f"autoencoder has {autoencoder.config.num_phases}")
    same = training_record(autoencoder).get("same_latents_as") or ()
    if want and have and want != have and want not in same:
        raise CheckpointError("the diffusion model was trained on another autoencoder checkpoint "
                              f"(weights {want[:12]}, this one {have[:12]}); use the pair that shipped together")
