"""The periodic phase autoencoder (paper §3.2): encoder E, signal, decoder D.

* **Encoder** ``E``: the primary segment ``J^{t_s:t_e}`` (normalised
  features) is resampled to ``segment_frames`` frames, so that input frame
  ``n`` always sits at the same phase ``k = n / (N - 1)`` whatever the
  segment's duration; an input convolution reduces each frame's dimension,
  and an MLP (``encoder_layers`` layers) maps the flattened result, plus the
  log of the segment's duration, to ``X = {a_i, p_i, o_i}``.  Resampling was
  chosen over padding because an MLP on padded input would see the same
  phase at different input positions for segments of different lengths; the
  duration itself is not lost, as it both enters the encoder and sets how
  densely the decoder samples ``k``.  ``a >= 0`` (softplus) and
  ``p = atan2(s, c) / 2π`` in ``[-0.5, 0.5)``, as DeepPhase.
* **Signal** (:mod:`core.phase`): Eq. 2 over the segment, Eq. 3 over the
  lead-in and lead-out.
* **Decoder** ``D``: ``decoder_layers`` 1-D convolutions from the signal
  ``(B, C, T)`` to features ``(B, T, D)``.  Padding is explicit: ``replicate``
  for open clips, ``circular`` for a loop (one period decoded with circular
  padding is exactly seamless).

``phase_model="deepphase"`` is the ablation baseline after Starke et al.
2022: one learned frequency, amplitude, offset and phase per channel (the
encoder predicts the frequency too, positive and continuous), sin only; such
a signal does not repeat at ``k = 1``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from core.checkpoint import config_from_dict, load_checkpoint, load_weights, save_checkpoint
from core.contacts import ContactRule
from core.errors import CheckpointError, ConfigError, MotionError, SkeletonError
from core.features import contact_joints
from core.phase import (band_limited, clip_signal, frame_times, frequency_set, latent_from_phases,
                        periodic_signal)

KIND = "autoencoder"
EDGES = ("continue", "replicate", "circular")
#: A phase signal as a function of float64 frame times ``(K,)``: ``(B, C, K)``.
Signal = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class AutoencoderConfig:
    """Sizes and choices of the phase autoencoder (architecture only; the loss weights are
    :class:`core.train.autoencoder.AutoencoderTrainConfig`'s).

    Attributes:
        num_phases: ``M``.
        max_frequency: ``max(F)``; ``F`` is its divisors.
        use_cos: sin and cos channels (Eq. 2) or sin only.
        phase_model: ``"fixed"`` (ours, the paper's) or ``"deepphase"``.
        segment_frames: the encoder's input length ``N`` after resampling.
        input_channels: per-frame width after the input convolution.
        encoder_width, encoder_layers: the MLP.
        decoder_width, decoder_layers, kernel_size: the convolutional decoder.
    """

    num_phases: int = 128
    max_frequency: int = 30
    use_cos: bool = True
    phase_model: str = "fixed"
    segment_frames: int = 64
    input_channels: int = 32
    encoder_width: int = 512
    encoder_layers: int = 4
    decoder_width: int = 128
    decoder_layers: int = 4
    kernel_size: int = 5
    band_limit: bool = False

    #: Fields of older checkpoints' configs that are training settings now (ignored on load).
    TRAINING_FIELDS: ClassVar[tuple[str, ...]] = ("fk_weight", "velocity_weight", "trajectory_weight")

    def __post_init__(self):
        if self.phase_model not in ("fixed", "deepphase"):
            raise ConfigError(f"phase_model must be 'fixed' or 'deepphase', not {self.phase_model!r}")
        if self.encoder_layers < 2 or self.decoder_layers < 2:
            raise ConfigError("the encoder and decoder need at least 2 layers each")

    @property
    def signal_channels(self) -> int:
        return self.num_phases * (2 if self.use_cos and self.phase_model == "fixed" else 1)


CONFIGS = {
    "tiny": AutoencoderConfig(num_phases=8, max_frequency=6, segment_frames=16, input_channels=4,
                              encoder_width=32, decoder_width=16),
    "default": AutoencoderConfig(band_limit=True),
    "paper": AutoencoderConfig(decoder_width=512, encoder_width=1024, input_channels=64, band_limit=True),
}


def resample_segments(x: torch.Tensor, t_s: torch.Tensor, t_e: torch.Tensor, frames: int) -> torch.Tensor:
    """Linearly resample each ``x[b, t_s[b]:t_e[b] + 1]`` to ``frames`` frames.

    Args:
        x: ``(B, T, D)``.
    Returns:
        ``(B, frames, D)``; output frame ``n`` is at ``t_s + n (t_e - t_s) / (frames - 1)``.
    """
    B, T, D = x.shape
    u = torch.linspace(0, 1, frames, device=x.device)[None, :]  # (1, N)
    pos = t_s.float()[:, None] + u * (t_e - t_s).float()[:, None]  # (B, N)
    lo = pos.floor().long().clamp(0, T - 1)
    hi = (lo + 1).clamp(max=T - 1)
    w = (pos - lo.float())[..., None]  # (B, N, 1)
    take = lambda idx: torch.gather(x, 1, idx[..., None].expand(B, frames, D))  # noqa: E731
    return take(lo) * (1 - w) + take(hi) * w


class PhaseEncoder(nn.Module):
    """``(B, N, D)`` resampled segment + duration ``(B,)`` → ``a, p, o`` each ``(B, M)`` (+ ``f``)."""

    def __init__(self, feature_dim: int, config: AutoencoderConfig):
        super().__init__()
        self.config = config
        c, w, M = config.input_channels, config.encoder_width, config.num_phases
        self.input_conv = nn.Conv1d(feature_dim, c, 3, padding=1)
        layers: list[nn.Module] = []
        width_in = c * config.segment_frames + 1
        for _ in range(config.encoder_layers - 1):
            layers += [nn.Linear(width_in, w), nn.ELU()]
            width_in = w
        self.mlp = nn.Sequential(*layers)
        heads = 5 if config.phase_model == "deepphase" else 4  # a, p_sin, p_cos, o (, f)
        self.head = nn.Linear(w, heads * M)

    def forward(self, seg: torch.Tensor, duration: torch.Tensor) -> dict[str, torch.Tensor]:
        B = seg.shape[0]
        h = F.elu(self.input_conv(seg.transpose(1, 2)))  # (B, c, N)
        h = torch.cat([h.reshape(B, -1), torch.log(duration.float().clamp(min=1))[:, None]], dim=1)
        out = self.head(self.mlp(h)).reshape(B, -1, self.config.num_phases)  # (B, heads, M)
        x = {"a": F.softplus(out[:, 0]), "p": torch.atan2(out[:, 1], out[:, 2]) / (2 * math.pi), "o": out[:, 3]}
        if self.config.phase_model == "deepphase":
            x["f"] = F.softplus(out[:, 4]) * self.config.max_frequency / 4 + 1e-3  # (B, M), cycles per segment
        return x


class PhaseDecoder(nn.Module):
    """Signal ``(B, C, T)`` → normalised features ``(B, T, D)``."""

    def __init__(self, feature_dim: int, config: AutoencoderConfig):
        super().__init__()
        w, k = config.decoder_width, config.kernel_size
        chans = [config.signal_channels] + [w] * (config.decoder_layers - 1) + [feature_dim]
        self.convs = nn.ModuleList(nn.Conv1d(a, b, k) for a, b in zip(chans[:-1], chans[1:]))
        self.pad = k // 2

    @property
    def reach(self) -> int:
        """Signal samples either side that one output frame depends on (layers × half kernel)."""
        return len(self.convs) * self.pad

    @torch.no_grad()
    def grow_from(self, narrow: "PhaseDecoder") -> None:
        """Take a narrower decoder's weights so that this one computes exactly what it does.

        The narrow decoder's channels are this one's first ``w`` hidden channels.  The new channels
        keep their random input weights but start with zero weight into every old channel and into
        the output, so they change nothing until training gives them a use: capacity added without
        losing what the narrow decoder had learnt.  Raises :class:`CheckpointError` where the two
        differ in anything but a wider hidden layer (layers, kernel, signal or feature channels).
        """
        if len(narrow.convs) != len(self.convs) or narrow.pad != self.pad:
            raise CheckpointError(f"a decoder of {len(narrow.convs)} layers with kernel {2 * narrow.pad + 1} "
                                  f"cannot grow into one of {len(self.convs)} layers with kernel {2 * self.pad + 1}")
        for i, (small, big) in enumerate(zip(narrow.convs, self.convs)):
            o, c, _ = small.weight.shape
            O, C, _ = big.weight.shape
            if o > O or c > C or (i == 0 and c != C) or (i == len(self.convs) - 1 and o != O):
                raise CheckpointError(f"decoder layer {i} is {c}→{o} channels in the checkpoint and {C}→{O} "
                                      "here: only the hidden width can grow")
            big.weight[:o, c:] = 0.0  # old channels see only old channels
            big.weight[:o, :c] = small.weight
            big.bias[:o] = small.bias  # (the output layer has no new channels: theirs stay out of it)

    def forward(self, s: torch.Tensor, padding: str = "replicate") -> torch.Tensor:
        h = s
        for i, conv in enumerate(self.convs):
            h = conv(F.pad(h, (self.pad, self.pad), mode=padding))
            if i < len(self.convs) - 1:
                h = F.elu(h)
        return h.transpose(1, 2)


class PhaseAutoencoder(nn.Module):
    """Encoder, signal and decoder, with the feature statistics they work in.

    Args:
        config: sizes and choices.
        mean, std: ``(D,)`` feature statistics (the decoder outputs normalised features).
        skeleton: the rig, for the forward-kinematics term of the loss.
    """

    def __init__(self, config: AutoencoderConfig, mean: np.ndarray, std: np.ndarray, skeleton=None):
        super().__init__()
        self.config = config
        self.feature_dim = int(len(mean))
        self.skeleton = skeleton
        self.register_buffer("mean", torch.tensor(np.asarray(mean, np.float32)))  # a copy, never the caller's
        self.register_buffer("std", torch.tensor(np.asarray(std, np.float32)))  # a copy, never the caller's
        self.register_buffer("F", frequency_set(config.max_frequency, config.num_phases))
        self.encoder = PhaseEncoder(self.feature_dim, config)
        self.decoder = PhaseDecoder(self.feature_dim, config)
        #: Where the rig's feet stand (:class:`core.contacts.ContactRule`, calibrated on its training
        #: data and stored with the checkpoint), or None (older checkpoints).
        self.contact_rule = None
        #: ``(J, 3, 3)`` the leaf frames its data holds hands, toes and head in (None: the rig's rest);
        #: the retargeter turns them back for another rig (:func:`core.skeleton.leaf_rest_of`).
        self.leaf_rest = None

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean

    def encode(self, features: torch.Tensor, t_s: torch.Tensor, t_e: torch.Tensor) -> dict[str, torch.Tensor]:
        """``X`` of the segments ``[t_s, t_e]`` of unnormalised ``features (B, T, D)``."""
        if features.shape[-1] != self.feature_dim:
            raise MotionError(f"the autoencoder works on {self.feature_dim}-D features, got {features.shape[-1]}-D")
        seg = resample_segments(self.normalize(features), t_s, t_e, self.config.segment_frames)
        X = self.encoder(seg, (t_e - t_s).float())
        return {k: v.float() for k, v in X.items()}  # float32 phases, also when the encoder ran under bf16 autocast

    # --- the one way from phases to motion ---------------------------------------------
    def clip_source(self, X: dict[str, torch.Tensor], t_s: torch.Tensor, t_e: torch.Tensor,
                    lengths: torch.Tensor) -> Signal:
        """The signal of whole clips (Eq. 3 lead-in, Eq. 2 segment, Eq. 3 lead-out) of encoder
        output ``X``, as a :data:`Signal` of frame times (see :func:`core.phase.clip_signal`);
        band-limited to each segment's length where the config says so."""
        if self.config.phase_model == "deepphase":
            z, F_, cos = latent_from_phases(X), X["f"], False
        else:
            z, F_, cos = latent_from_phases(X), self.F, self.config.use_cos
            if self.config.band_limit:
                z = band_limited(z, F_, (t_e - t_s).double())
        return lambda t: clip_signal(z, F_, t_s, t_e, lengths, t, cos)

    def periodic_source(self, z: torch.Tensor, cycle_frames, start=0.0, band_limit: bool | None = None,
                        once=None) -> Signal:
        """Phase repetition of latents ``z (B, 3, M)``: ``k = (t - start) / cycle_frames`` at frame
        times ``t``, running past 1 as long as asked (``cycle_frames`` and ``start``: scalars or ``(B,)``).

        ``band_limit``: leave out the phases the decoder cannot represent at this cycle length
        (:func:`core.phase.band_limited`); None: as the model was trained (``config.band_limit``).
        ``once``: a bool or ``(B,)`` bools; those latents play one period only, ``k`` held at 0 before
        it and at 1 after (an action done once, then its pose held: the period ends as it began).
        """
        if band_limit is None:
            band_limit = self.config.band_limit
        if self.config.phase_model != "fixed":
            raise ConfigError("phase repetition needs integer frequencies (phase_model='fixed')")
        cyc = torch.as_tensor(cycle_frames, dtype=torch.float64, device=z.device).reshape(-1, 1)  # (B or 1, 1)
        if band_limit:
            z = band_limited(z, self.F, cyc)
        t0 = torch.as_tensor(start, dtype=torch.float64, device=z.device).reshape(-1, 1)
        B = z.shape[0]
        held = None if once is None else torch.as_tensor(once, dtype=torch.bool, device=z.device).reshape(-1, 1)

        def source(t: torch.Tensor) -> torch.Tensor:
            k = ((t.double()[None, :] - t0) / cyc).expand(B, -1)
            if held is not None:
                k = torch.where(held, k.clamp(0.0, 1.0), k)
            return periodic_signal(z, self.F, k, self.config.use_cos)

        return source

    def play(self, signal: Signal, times: torch.Tensor, edges: str = "continue", normalized: bool = False,
             step: float | None = None) -> torch.Tensor:
        """Features ``(B, K, D)`` of ``signal`` at evenly spaced frame times ``times (K,)``: the one
        way from phases to motion (every decode in the project comes through here).

        Args:
            signal: a callable from float64 frame times ``(K',)`` to a signal ``(B, C, K')``
                (:meth:`clip_source`, :meth:`periodic_source`, or a blend of them).
            edges: what the decoder sees past the first and last time:
                ``"continue"``, the signal's own continuation over the decoder's :attr:`~PhaseDecoder.reach`
                (so no padding touches the result: a frame is the same whatever window it is
                decoded in); ``"replicate"``, the edge samples repeated (a clip that begins and
                ends there, as in training); ``"circular"``, the times are one whole loop.
            normalized: return the decoder's normalised features (the training losses) instead.
            step: the spacing of ``times`` when it has one sample (default 1 frame).
        """
        if edges not in EDGES:
            raise ConfigError(f"edges must be one of {', '.join(EDGES)}, not {edges!r}")
        times = torch.as_tensor(times, dtype=torch.float64)
        if times.ndim != 1 or len(times) < 1:
            raise ConfigError(f"need at least 1 frame time, got shape {tuple(times.shape)}")
        if edges == "continue":
            dt = float(times[1] - times[0]) if len(times) > 1 else (1.0 if step is None else float(step))
        times = times.to(self.mean.device)  # read above where they were given (the CPU: no GPU sync)
        if edges == "continue":
            m = self.decoder.reach
            extra = dt * torch.arange(1, m + 1, dtype=torch.float64, device=times.device)
            wide = torch.cat([times[0] - extra.flip(0), times, times[-1] + extra])  # (K + 2m,)
            out = self.decoder(signal(wide), "replicate")[:, m: m + len(times)]
        else:
            out = self.decoder(signal(times), edges)
        return out if normalized else self.denormalize(out)

    def forward(self, features: torch.Tensor, t_s: torch.Tensor, t_e: torch.Tensor,
                lengths: torch.Tensor) -> torch.Tensor:
        """Reconstruction ``(B, T, D)`` (unnormalised) of clips ``features (B, T, D)``."""
        X = self.encode(features, t_s, t_e)
        return self.play(self.clip_source(X, t_s, t_e, lengths), frame_times(features.shape[1]), "replicate")

    # --- checkpoint --------------------------------------------------------
    def save(self, folder: str, card: str | None = None, extra: dict | None = None) -> None:
        cfg = {"config": dataclasses.asdict(self.config), "feature_dim": self.feature_dim,
               "skeleton": self.skeleton.to_dict() if self.skeleton is not None else None, **(extra or {})}
        state = {k: v for k, v in self.state_dict().items() if k != "F"}
        save_checkpoint(folder, KIND, cfg, state, card)

    @classmethod
    def load(cls, folder: str) -> "PhaseAutoencoder":
        from core.skeleton import Skeleton, leaf_rest_of

        meta, tensors = load_checkpoint(folder, KIND)
        try:
            config = config_from_dict(AutoencoderConfig, meta["config"], ignore=AutoencoderConfig.TRAINING_FIELDS)
            if not meta.get("skeleton"):
                raise CheckpointError(f"{folder} does not hold a usable autoencoder: its config.json has no "
                                      "skeleton (the rig its motion is played on)")
            skel = Skeleton.from_dict(meta["skeleton"])
            feature_dim = meta["feature_dim"]
            if isinstance(feature_dim, bool) or not isinstance(feature_dim, int) or feature_dim < 1:
                raise ConfigError(f"feature_dim must be a whole number above 0, got {feature_dim!r}")
            model = cls(config, np.zeros(feature_dim), np.ones(feature_dim), skel)
            if meta.get("contacts") is not None:
                model.contact_rule = ContactRule.from_dict(meta["contacts"])
                wanted = len(contact_joints(skel))
                if len(model.contact_rule.rest) != wanted:
                    raise ConfigError(f"its contact rule has {len(model.contact_rule.rest)} resting heights, "
                                      f"the rig {wanted} contact joints")
            model.leaf_rest = leaf_rest_of(meta.get("dataset"), skel)
        except KeyError as err:
            raise CheckpointError(f"{folder} does not hold a usable autoencoder: its config.json has no {err}") \
                from None
        except (TypeError, ValueError, ConfigError, MotionError, SkeletonError) as err:
            raise CheckpointError(f"{folder} does not hold a usable autoencoder ({err})") from None
        load_weights(model, tensors, folder, "autoencoder", derived=("F",))
        model.meta = meta
        return model.eval()


@torch.no_grad()
def reconstruct(model: PhaseAutoencoder, features: np.ndarray, t_s: int, t_e: int) -> np.ndarray:
    """``E`` then ``D`` of one whole clip ``features (T, D)`` with primary segment ``[t_s, t_e]``: ``(T, D)``."""
    x = torch.from_numpy(np.array(features, np.float32))[None]  # (1, T, D)
    T = x.shape[1]
    out = model(x, torch.tensor([t_s]), torch.tensor([t_e]), torch.tensor([T]))
    return out[0].numpy()


@torch.no_grad()
def decode_periods(model: PhaseAutoencoder, X: dict[str, torch.Tensor], frames_per_period: int,
                   periods: float = 1.0, loop: bool = False) -> torch.Tensor:
    """Phase repetition: decode ``k`` from 0 to ``periods`` at ``frames_per_period`` frames per period.

    With ``loop=True`` (and a whole number of periods) the decoder pads
    circularly, so the last frame flows into the first.

    Returns:
        ``(B, round(periods * frames_per_period), D)`` unnormalised features.
    """
    frames = int(round(periods * frames_per_period))
    source = model.periodic_source(latent_from_phases(X), float(frames_per_period))
    return model.play(source, frame_times(frames), "circular" if loop else "replicate")
