"""What every training loop shares: named configs, resume files, the LR schedule."""

from __future__ import annotations

import math
import os
import random
import re
import tempfile
import time
from dataclasses import dataclass

import numpy as np
import torch

from core.errors import CheckpointError, ConfigError


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings every training loop takes (subclasses add their own).

    Attributes:
        steps: optimiser steps.
        batch_size: samples per step.
        lr, weight_decay, warmup: AdamW and the cosine schedule (:func:`cosine_lr`).
        val_every: validation period in steps; the best validated weights are kept.
        mirror: add mirrored clips to the data.
        seed: everything random in the run.
        balance: how much rare contents are drawn more often (:func:`sampling_weights`): 0 draws
            every clip alike (a content as often as it has clips), 1 every content alike.
    """

    steps: int = 1000
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup: int = 100
    val_every: int = 100
    mirror: bool = True
    seed: int = 0
    balance: float = 0.0


def sampling_weights(clips, balance: float) -> np.ndarray | None:
    """``(N,)`` probabilities of drawing each clip, ``n_c ** -balance`` for a clip of a content with
    ``n_c`` clips (a sequence of actions, ``run+hop+walk``, counts as the content of its first), or
    None for uniform draws (``balance`` 0: the random stream is the one it always was).

    A union of corpora holds 2,700 Bandai walks and waves beside 2 cartwheels: balance 0.5 draws a
    content in proportion to the square root of its clips.
    """
    if not math.isfinite(balance) or balance < 0:
        raise ConfigError(f"balance must be 0 or more, got {balance}")
    if balance == 0 or not clips:
        return None
    keys = [(getattr(c, "content", "") or "").split("+")[0] for c in clips]
    counts: dict[str, int] = {}
    for k in keys:
        counts[k] = counts.get(k, 0) + 1
    w = np.array([counts[k] ** -float(balance) for k in keys])
    return w / w.sum()


def pick_config(kind: str, name: str, model_configs: dict, train_configs: dict):
    """``(model_config, train_config)`` called ``name`` for a model ``kind``."""
    if name not in model_configs:
        raise ConfigError(f"unknown {kind} config {name!r}; choose one of {', '.join(model_configs)}")
    return model_configs[name], train_configs[name]


def card_command(folder: str) -> str | None:
    """The training command a checkpoint's model card records (its ``- Command:`` line), or None."""
    card = os.path.join(folder, "README.md")
    if not os.path.exists(card):
        return None
    with open(card, encoding="utf-8") as fh:
        found = re.search(r"- Command: `([^`]*)`", fh.read())
    return found.group(1) if found else None


def default_work_dir(name: str) -> str:
    """Folder for resume files of run ``name``: ``$DIFFPHASE_CACHE/runs/<name>``."""
    base = os.environ.get("DIFFPHASE_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "diffusionphase")
    return os.path.join(base, "runs", name)


def cosine_lr(step: int, total: int, base: float, warmup: int) -> float:
    """Linear warm-up for ``warmup`` steps, then cosine decay to 5% of ``base``."""
    if step < warmup:
        return base * (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return base * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))


def seed_everything(seed: int) -> np.random.Generator:
    """Seed torch, numpy and random; return the numpy generator the loop draws from."""
    torch.manual_seed(seed)
    random.seed(seed)
    np.random.seed(seed % (2**32))
    return np.random.default_rng(seed)


def save_resume(path: str, state: dict) -> None:
    """Atomically write a resume file (a ``torch.save`` dict of tensors and plain data)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".resume-", dir=os.path.dirname(os.path.abspath(path)))
    os.close(fd)
    try:
        with open(tmp, "wb") as fh:
            torch.save(state, fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def load_resume(path: str) -> dict:
    """A resume file written by :func:`save_resume` (``weights_only=True``)."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError) as err:
        raise CheckpointError(f"resume file {path} cannot be read ({err}); delete it to start over") from None


def numpy_rng_state(rng: np.random.Generator) -> dict:
    return rng.bit_generator.state


def restore_numpy_rng(state: dict) -> np.random.Generator:
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    return rng


class Trainer:
    """The loop every model shares: AdamW + cosine schedule, validation, best-keeping, resume.

    Subclasses set ``self.model``, ``self.cfg`` (a config with ``steps``,
    ``lr``, ``weight_decay``, ``warmup``, ``val_every`` and ``seed``) and
    ``self.resume_path`` (None: no resume file), and implement
    :meth:`training_loss`, :meth:`validate` and :meth:`score`.
    :meth:`run` yields ``(step, steps)``; when it ends, ``self.model`` holds
    the best validated weights and :meth:`finish` has run.
    """

    model: torch.nn.Module
    cfg: object
    resume_path: str | None = None

    def __init__(self, dataset=None, model_config=None, train_config=None, resume_path: str | None = None) -> None:
        self.dataset = dataset
        self.mcfg = model_config
        self.cfg = train_config
        self.resume_path = resume_path
        self.history: list[dict] = []
        self.best: dict | None = None
        self.seconds = 0.0

    def training_loss(self, rng: np.random.Generator) -> torch.Tensor:
        raise NotImplementedError

    def validate(self) -> dict:
        return {}

    def score(self, record: dict) -> float:
        """Lower is better; the default is the val loss, or the mean training loss since the last
        validation when there is none."""
        return record.get("val_loss", record["loss"])

    def summary(self) -> dict:
        """What every model card and ``config.json`` records of a run (subclasses add their counts)."""
        import dataclasses

        return {"model_config": dataclasses.asdict(self.mcfg), "train_config": dataclasses.asdict(self.cfg),
                "best": self.best, "history": self.history, "seconds": round(self.seconds, 1)}

    def after_step(self, step: int) -> None:
        """Called after every optimiser step (``step`` counts from 1), e.g. to update an EMA."""

    def finish(self) -> None:
        """Called once with the best weights loaded."""

    def run(self):
        cfg = self.cfg
        rng = seed_everything(cfg.seed)
        opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        step, best_state = 0, None
        if self.resume_path is not None and os.path.exists(self.resume_path):
            state = load_resume(self.resume_path)
            self.model.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
            step = state["step"]
            rng = restore_numpy_rng(state["numpy_rng"])
            torch.set_rng_state(state["torch_rng"])
            self.history, self.best, best_state = state["history"], state["best"], state["best_model"]
            self.seconds = state["seconds"]
        self.model.train()
        t0 = time.perf_counter() - self.seconds
        yield step, cfg.steps
        running: list[float] = []
        while step < cfg.steps:
            for group in opt.param_groups:
                group["lr"] = cosine_lr(step, cfg.steps, cfg.lr, cfg.warmup)
            loss = self.training_loss(rng)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
            opt.step()
            running.append(loss.item())
            step += 1
            self.after_step(step)
            if step % cfg.val_every == 0 or step == cfg.steps:
                self.model.eval()
                with torch.no_grad():
                    val = self.validate()
                self.model.train()
                self.seconds = time.perf_counter() - t0
                record = {"step": step, "loss": float(np.mean(running)), "seconds": round(self.seconds, 1), **val}
                running = []
                self.history.append(record)
                score = self.score(record)
                if self.best is None or score < self.best["score"]:
                    self.best = {**record, "score": score}
                    best_state = {k: v.clone() for k, v in self.model.state_dict().items()}
                if self.resume_path is not None:
                    save_resume(self.resume_path, {
                        "model": self.model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                        "numpy_rng": numpy_rng_state(rng), "torch_rng": torch.get_rng_state(),
                        "history": self.history, "best": self.best, "best_model": best_state,
                        "seconds": self.seconds})
            yield step, cfg.steps
        if best_state is not None:
            self.model.load_state_dict(best_state)
        self.model.eval()
        self.finish()
        self.seconds = time.perf_counter() - t0


LICENCE_NOTE = (
    "**Licence: non-commercial use only.** Trained on the Bandai-Namco-Research-Motiondataset 1 and 2 "
    "(Bandai Namco Research Inc., CC BY-NC 4.0); these weights are derived from it.")


def licence_note(dataset) -> str:
    """The card's licence paragraph: non-commercial where Bandai data is in the cache, and each
    source the cache was built from with its licence and the credit line it asks for."""
    licences = dataset.meta.get("licences") or []
    credits = dataset.meta.get("credits") or []
    if not licences or (len(licences) == 1 and licences[0].startswith("Bandai")):
        return LICENCE_NOTE
    bandai = any(text.startswith("Bandai") for text in licences)
    head = ("**Licence: non-commercial use only.** These weights are derived from the Bandai-Namco-Research-"
            "Motiondataset (CC BY-NC 4.0), so they are for non-commercial use, whatever the other sources "
            "allow." if bandai else "**Licence:** the weights are derived from the sources below; keep their terms.")
    lines = [head, "", "Trained on (licence; credit):", ""]
    for k, text in enumerate(licences):
        credit = f" Credit: {credits[k]}." if k < len(credits) else ""
        lines.append(f"- {text}.{credit}")
    return "\n".join(lines)


def _data_line(dataset) -> str:
    sources = dataset.meta.get("sources") or [{"path": dataset.meta.get("source"),
                                               "sha256": dataset.meta.get("source_sha256")}]
    what = "; ".join(f"`{os.path.basename(str(s.get('path')))}` sha256 `{s.get('sha256')}`" for s in sources)
    return f"- Data: `python -m core data build` of {what}, "


def card_training_lines(summary: dict, dataset, command: str, config_name: str) -> list[str]:
    """The "Training" section every model card shares: command, data version, time."""
    tc = summary["train_config"]
    return [
        "## Training",
        "",
        f"- Command: `{command}` (config `{config_name}`)",
        _data_line(dataset) + f"cache format {dataset.meta.get('format_version')}, {dataset.fps:g} fps; "
        f"{summary['train_clips']} train clips and {summary['val_clips']} val clips (mirrored copies included "
        "where the config mirrors).",
        f"- Training time: {summary['seconds'] / 60:.1f} min on this machine's 2 CPU cores "
        f"({tc['steps']} steps of {tc['batch_size']}).",
    ]
