"""Training the phase autoencoder (``python -m core train autoencoder --config NAME``).

Each sample is a train clip (or its mirror image) with one of its top-W
primary segments, cropped to at most ``context`` frames of lead-in and
lead-out.  The encoder sees the segment, the decoder reconstructs the whole
crop from the signal (periodic in the segment, linear outside), and the
loss is Eq. 4: masked MSE on normalised features plus ``fk_weight`` times
the MSE of root-relative joint positions (metres) from forward kinematics
of the decoded rotations, plus (our addition) ``velocity_weight`` times the
MSE of their frame-to-frame displacements, which keeps the decoder from
adding jitter the position term hardly notices.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from core.autoencoder import CONFIGS as MODEL_CONFIGS
from core.autoencoder import AutoencoderConfig, PhaseAutoencoder
from core.data.dataset import Clip, MotionDataset
from core.errors import CheckpointError, ConfigError, DatasetError
from core.segments import one_off_contents, played_once
from core.train.common import (TrainConfig, Trainer, card_command, card_training_lines, licence_note, one_off_lines,
                               pick_config, sampling_weights, selection)
from core.train import distributed
from core.train.distributed import ComputeConfig
from core.train.losses import reconstruction_counts, reconstruction_loss


@dataclass(frozen=True)
class AutoencoderTrainConfig(TrainConfig):
    """:class:`TrainConfig` plus the crops and the loss weights.

    Attributes:
        fk_weight: ``λ`` of Eq. 4 (positions in metres).
        velocity_weight: weight of our addition to Eq. 4, the MSE of frame-to-frame joint
            displacements (metres); it penalises decoder jitter, which the position term
            barely sees (0 gives the paper's loss).
        trajectory_weight: weight of a second addition: the MSE of the root trajectory
            integrated from the decoded yaw and root velocities over the crop (radians and
            metres), against the bias that makes a repeated cycle turn (0: off).
        foot_slide_weight: weight of the squared error of planted feet's world steps (m per frame;
            root travel included) on the target's contact frames, against decoded feet that slide
            where the real ones stand (0: off; see :func:`core.train.losses.planted_foot_errors`).
        foot_height_weight: weight of the squared error of their world height (m) there, against
            feet that float or sink (0: off).
        root_height_weight: weight of the squared error of the root's height (m) on every frame
            (0: off).  The position term is root-relative and the foot terms see planted frames
            only, so without it a jump's flight, a sit or a crawl's drop is one feature of 257 in
            the loss, and a decoder trained on mostly upright clips flattens it.
        context: most lead-in / lead-out frames kept around a segment.
        val_clips: how many val clips to validate on (0: all).
        init_from: a checkpoint folder to start from ("": random initialisation).
        train_parts: ``"all"``, or ``"decoder"`` to keep the encoder fixed, so the phase
            space (and any diffusion trained on it) stays valid while the decoder is refined.
        keep_base_stats: with ``init_from``, a checkpoint trained on other data (another cache,
            e.g. a narrower corpus) is accepted and its feature statistics kept (the model
            normalises inside, so its weights still see what they were trained on); off: such
            a checkpoint is refused.
        one_off: encode each clip of an action done once (:func:`core.segments.one_off_contents`:
            a raise of the hand, a bow, a stand-up) whole, as one period, so that the generator can
            play it once; off: every clip by its Eq. 1 segments.
        new_stats: with ``init_from``, a checkpoint trained on other data is accepted and this
            dataset's feature statistics replace its own, so that features the old corpus barely
            varied (a rig's fixed toe roll) do not reach the loss tens of deviations out; the
            weights adapt to the new scaling while fine-tuning (for a wider corpus).
    """

    steps: int = 3500
    weight_decay: float = 1e-5
    warmup: int = 200
    val_every: int = 500
    context: int = 40
    val_clips: int = 0
    init_from: str = ""
    train_parts: str = "all"
    keep_base_stats: bool = False
    new_stats: bool = False
    one_off: bool = False
    fk_weight: float = 50.0
    velocity_weight: float = 1000.0
    trajectory_weight: float = 0.0
    foot_slide_weight: float = 0.0
    foot_height_weight: float = 0.0
    root_height_weight: float = 0.0


TRAIN_CONFIGS = {
    "tiny": AutoencoderTrainConfig(steps=30, batch_size=8, warmup=5, val_every=10, context=10),
    "default": AutoencoderTrainConfig(),
    "paper": AutoencoderTrainConfig(steps=100000, batch_size=128, lr=2e-4, warmup=2000, val_every=5000),
}


def named_config(name: str) -> tuple[AutoencoderConfig, AutoencoderTrainConfig]:
    """Model and training configs called ``name`` (``tiny``, ``default``, ``paper``)."""
    return pick_config("autoencoder", name, MODEL_CONFIGS, TRAIN_CONFIGS)


def crop_around(clip: Clip, segment: tuple[int, int], context: int) -> tuple[np.ndarray, int, int]:
    """``(features, t_s, t_e)`` of the clip cut to ``context`` frames either side of the segment."""
    t_s, t_e = segment
    start = max(0, t_s - context)
    stop = min(len(clip.features), t_e + 1 + context)
    return clip.features[start:stop], t_s - start, t_e - start


def collate(items: list[tuple[np.ndarray, int, int]]):
    """Pad ``(features, t_s, t_e)`` items: ``x (B, T, D)``, ``t_s, t_e, lengths (B,)``, ``mask (B, T)``."""
    lengths = torch.tensor([len(f) for f, _, _ in items])
    T, D = int(lengths.max()), items[0][0].shape[1]
    x = torch.zeros(len(items), T, D)
    for i, (f, _, _) in enumerate(items):
        x[i, : len(f)] = torch.from_numpy(np.array(f, np.float32))
        x[i, len(f):] = x[i, len(f) - 1]  # replicate the last frame into the padding
    t_s = torch.tensor([a for _, a, _ in items])
    t_e = torch.tensor([b for _, _, b in items])
    mask = torch.arange(T)[None, :] < lengths[:, None]
    return x, t_s, t_e, lengths, mask


class AutoencoderTraining(Trainer):
    """One training run; :meth:`run` yields ``(step, steps)``; the best model ends in ``self.model``."""

    def __init__(self, dataset: MotionDataset, model_config: AutoencoderConfig,
                 train_config: AutoencoderTrainConfig, resume_path: str | None = None,
                 compute: ComputeConfig | None = None):
        super().__init__(dataset, model_config, train_config, resume_path, compute)
        self.train_clips = dataset.clips("train", mirror=train_config.mirror)
        self.val_clips = dataset.clips("val", mirror=False)
        if train_config.val_clips:
            self.val_clips = self.val_clips[: train_config.val_clips]
        self.one_off: tuple[str, ...] = ()
        if train_config.one_off:
            self.one_off = one_off_contents(self.train_clips, dataset.fps)
            self.train_clips = played_once(self.train_clips, self.one_off)
            self.val_clips = played_once(self.val_clips, self.one_off)
        if not self.train_clips:
            raise DatasetError(f"{dataset.root} has no train clips")
        self.weights = sampling_weights(self.train_clips, train_config.balance, train_config.balance_style)
        if train_config.train_parts not in ("all", "decoder"):
            raise ConfigError(f"train_parts must be 'all' or 'decoder', not {train_config.train_parts!r}")
        if train_config.train_parts == "decoder" and not train_config.init_from:
            raise ConfigError("train_parts=decoder needs init_from=<autoencoder folder> to take the encoder from")
        torch.manual_seed(train_config.seed)
        self.model = PhaseAutoencoder(model_config, dataset.normalizer.mean, dataset.normalizer.std,
                                      dataset.skeleton)
        self.base: dict | None = None
        if train_config.init_from:
            if train_config.keep_base_stats and train_config.new_stats:
                raise ConfigError("keep_base_stats and new_stats exclude each other: keep the checkpoint's "
                                  "feature statistics or take this dataset's, not both")
            self.base = start_from(self.model, train_config.init_from, keep_stats=train_config.keep_base_stats,
                                   new_stats=train_config.new_stats)
        self._latent_state: dict[str, torch.Tensor] | None = None
        if train_config.train_parts == "decoder":
            self.model.encoder.requires_grad_(False)
            self._latent_state = self.latent_state()

    def latent_state(self) -> dict[str, torch.Tensor]:
        """Copies of what the latents depend on: the encoder's weights and the feature statistics."""
        return {k: v.detach().clone() for k, v in self.model.state_dict().items()
                if k.startswith("encoder.") or k in ("mean", "std")}

    def same_latents_as(self) -> list[str]:
        """The weights sha256 of the checkpoints whose latents this run's model gives exactly (empty
        unless only the decoder trained and the encoder and statistics are still the base's): the base
        and those it shared its latents with.  A diffusion trained on any of them runs on this one
        (:func:`core.denoiser.check_compatible`)."""
        if self._latent_state is None or self.base is None or self.base.get("new_stats"):
            return []
        now = self.latent_state()
        if any(not torch.equal(now[k], v) for k, v in self._latent_state.items()):
            return []
        return [self.base["weights_sha256"], *self.base.get("same_latents_as", [])]

    # --- batches: the draws, then the crops ----------------------------------------------
    def draw(self, rng: np.random.Generator) -> list[tuple[int, tuple[int, int]]]:
        """``(train clip index, segment)`` of each sample of one batch."""
        plan = []
        for i in rng.choice(len(self.train_clips), self.cfg.batch_size, p=self.weights):
            clip = self.train_clips[int(i)]
            plan.append((int(i), clip.segments[int(rng.integers(len(clip.segments)))]))
        return plan

    def build(self, plan: list[tuple[int, tuple[int, int]]]) -> dict:
        """The crops of a plan, padded: ``x (B, T, D)``, ``t_s, t_e, lengths (B,)``, ``mask (B, T)``."""
        x, t_s, t_e, lengths, mask = collate([crop_around(self.train_clips[i], seg, self.cfg.context)
                                              for i, seg in plan])
        return {"x": x, "t_s": t_s, "t_e": t_e, "lengths": lengths, "mask": mask}

    def part_loss(self, batch: dict, rows: np.ndarray | None = None) -> torch.Tensor:
        """Eq. 4 of ``rows`` of a batch, its means' denominators counted on the whole (padded) batch."""
        counts = None
        if rows is not None:
            counts = reconstruction_counts(batch["x"], batch["mask"], self.dataset.layout)
            idx = torch.as_tensor(rows, dtype=torch.long, device=batch["x"].device)
            batch = {k: v[idx] for k, v in batch.items()}
        x, mask = batch["x"], batch["mask"]
        pred = self.amp(self.model)(x, batch["t_s"], batch["t_e"], batch["lengths"])
        return reconstruction_loss(self.model, pred, x, mask, self.dataset.layout, self.cfg, counts)["loss"]

    @torch.no_grad()
    def validate(self) -> dict:
        """Val loss and FK RMSE (mm, root-relative) on each val clip's best segment."""
        totals = {"loss": 0.0, "features": 0.0, "fk": 0.0, "velocity": 0.0, "trajectory": 0.0,
                  "foot_slide": 0.0, "foot_height": 0.0}
        n = 0
        for i in range(0, len(self.val_clips), 64):
            items = [crop_around(c, c.segments[0], self.cfg.context) for c in self.val_clips[i:i + 64]]
            x, t_s, t_e, lengths, mask = distributed.to_device(collate(items), self.model.mean.device)
            pred = self.model(x, t_s, t_e, lengths)
            parts = reconstruction_loss(self.model, pred, x, mask, self.dataset.layout, self.cfg)
            for k in totals:
                if k in parts:
                    totals[k] += float(parts[k]) * len(items)
            n += len(items)
        out = {k: v / max(n, 1) for k, v in totals.items()}
        out["fk_rmse_mm"] = float(np.sqrt(out["fk"]) * 1000.0)
        return {f"val_{k}": v for k, v in out.items()}

    def summary(self) -> dict:
        out = {**super().summary(), "train_clips": len(self.train_clips), "val_clips": len(self.val_clips)}
        if self.one_off:
            out["one_off_contents"] = list(self.one_off)
        if self.base is not None:
            out["init_from"] = self.base
        same = self.same_latents_as()
        if same:
            out["same_latents_as"] = same
        return out


def contact_calibration(dataset: MotionDataset) -> dict:
    """The rig's contact rule (:func:`core.contacts.calibrate`) on the dataset's train clips, as the
    checkpoint's ``"contacts"`` entry: the resting heights the clean-up, the preview and the physics
    benchmark all use."""
    from core.contacts import calibrate

    clips = dataset.clips("train", mirror=False)
    if not clips:
        raise DatasetError(f"{dataset.root} has no train clips to calibrate foot contacts on")
    rule = calibrate([(dataset.motion(c).positions(), dataset.fps) for c in clips], dataset.layout.contact_joints)
    return {**rule.to_dict(), "joints": [dataset.skeleton.names[j] for j in dataset.layout.contact_joints],
            "clips": len(clips)}


def start_from(model: PhaseAutoencoder, folder: str, keep_stats: bool = False, new_stats: bool = False) -> dict:
    """Load the weights of the checkpoint in ``folder`` into ``model`` (same sizes; same data
    statistics, or with ``keep_stats`` the checkpoint's own, which then replace the model's, or
    with ``new_stats`` the model's, which then replace the checkpoint's).

    Returns what the new checkpoint records of it: folder, weights sha256, the command and
    minutes that trained it, and whether its statistics were kept.
    """
    base = PhaseAutoencoder.load(folder)
    if base.feature_dim != model.feature_dim:
        raise CheckpointError(f"{folder} works on {base.feature_dim}-D features, this dataset on "
                              f"{model.feature_dim}-D")
    other = not torch.allclose(base.mean, model.mean) or not torch.allclose(base.std, model.std)
    if other and not (keep_stats or new_stats):
        raise CheckpointError(f"{folder} was trained on other data (its feature statistics differ from this "
                              "dataset's); start from a checkpoint of the same dataset cache, or set "
                              "keep_base_stats to fine-tune it on this one with its own statistics, or new_stats "
                              "with this dataset's")
    state = base.state_dict()
    if new_stats:
        state.update(mean=model.mean.clone(), std=model.std.clone())
    grown = _grows_decoder(base.config, model.config)
    if grown:  # the decoder grows from the base's (see PhaseDecoder.grow_from); the rest loads as it is
        state = {k: v for k, v in state.items() if not k.startswith("decoder.")}
    try:
        missing, unexpected = model.load_state_dict(state, strict=False)
    except RuntimeError as err:
        raise CheckpointError(f"{folder} has other sizes than this config ({str(err).splitlines()[0]})") from None
    if grown:
        missing = [k for k in missing if not k.startswith("decoder.")]
        model.decoder.grow_from(base.decoder)
    if unexpected or missing:
        raise CheckpointError(f"{folder} does not match this config (missing {missing}, unexpected {unexpected})")
    training = base.meta.get("training") or {}
    return {"folder": folder, "weights_sha256": base.meta["weights_sha256"], "command": card_command(folder),
            "seconds": training.get("seconds"), "init_from": training.get("init_from"),
            "base_stats_kept": bool(other) and not new_stats, "new_stats": bool(other) and new_stats,
            "same_latents_as": list(training.get("same_latents_as") or []),
            **({"decoder_grown_from": base.config.decoder_width} if grown else {})}


def _grows_decoder(base: AutoencoderConfig, config: AutoencoderConfig) -> bool:
    """Whether ``config`` is ``base`` with a wider decoder (which then grows from the base's)."""
    return (config.decoder_width > base.decoder_width
            and dataclasses.replace(base, decoder_width=config.decoder_width) == config)


def base_lines(summary: dict) -> list[str]:
    """Card lines on the checkpoint(s) a run started from, oldest last."""
    lines, base = [], summary.get("init_from")
    parts = summary["train_config"].get("train_parts", "all")
    while base:
        minutes = f", {base['seconds'] / 60:.1f} min" if base.get("seconds") is not None else ""
        lines.append(f"- Started from `{base['folder']}` (weights sha256 `{base['weights_sha256'][:12]}…`{minutes}"
                     f"), trained by `{base.get('command')}`" + (", its encoder kept fixed (only the decoder was "
                                                                 "trained)" if parts == "decoder" else "")
                     + ("; its feature statistics kept (it was trained on other data)"
                        if base.get("base_stats_kept") else "")
                     + ("; this dataset's feature statistics put in place of its own (it was trained on other data)"
                        if base.get("new_stats") else "")
                     + (f"; its {base['decoder_grown_from']}-wide decoder grown to this one's width, the new "
                        "channels starting with no effect on the output" if base.get("decoder_grown_from") else "")
                     + ".")
        base, parts = base.get("init_from"), "all"
    return lines


def model_card(summary: dict, dataset: MotionDataset, command: str, config_name: str,
               evaluation: dict | None = None) -> str:
    """The checkpoint's ``README.md``."""
    best = summary.get("best") or {}
    cfg = summary["model_config"]
    lines = [
        "# DiffusionPhase periodic phase autoencoder",
        "",
        f"Encoder E and decoder D of paper §3.2: {cfg['num_phases']} phases at the divisors of "
        f"{cfg['max_frequency']} ({'sin and cos' if cfg['use_cos'] else 'sin only'}, phase model "
        f"`{cfg['phase_model']}`), linear lead-in / lead-out signals, a {cfg['decoder_layers']}-layer, "
        f"{cfg['decoder_width']}-wide 1-D convolutional decoder. See `core/autoencoder.py` and `core/phase.py`.",
        "",
        licence_note(dataset),
        "",
        *card_training_lines(summary, dataset, command, config_name),
        *base_lines(summary),
        *([f"- Gives exactly the latents of the checkpoints with weights sha256 "
           f"{', '.join(f'`{h[:12]}…`' for h in summary['same_latents_as'])} (same encoder and statistics), "
           "so a diffusion trained on any of them runs on this one."] if summary.get("same_latents_as") else []),
        *one_off_lines(summary),
        f"- {selection(summary)}: loss {best.get('val_loss', float('nan')):.4f}, "
        f"FK RMSE {best.get('val_fk_rmse_mm', float('nan')):.1f} mm (root-relative).",
    ]
    if evaluation is not None:
        lines += ["", "## Evaluation (test split)", ""]
        lines += [f"- {k}: {v}" for k, v in evaluation.items()]
    lines += ["", "## Files", "", "`config.json` (sizes, feature statistics, skeleton, training summary) and "
              "`model.safetensors`. Load with `core.autoencoder.PhaseAutoencoder.load(folder)`.", ""]
    return "\n".join(lines)
