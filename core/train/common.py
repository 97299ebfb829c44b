"""What every training loop shares: named configs, resume files, the LR schedule, the loop (one
process or many: :mod:`core.train.distributed`)."""

from __future__ import annotations

import collections
import contextlib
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
from core.train import distributed
from core.train.distributed import ComputeConfig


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
        keep: ``"best"``, the weights of the best validation (:meth:`Trainer.score`), or ``"last"``,
            those of the last step (still validated and recorded), for a run whose val split lacks
            what it trains for (Dataset-1's clips are all in the train split) or whose val loss is
            led by a noisy term.
        balance_style: balance over (content, style) pairs rather than contents alone, so that a style
            held by a few clips of a content is drawn as often as one held by many (Dataset-1's 15
            styles have one take of each content, Dataset-2's 7 dozens).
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
    balance_style: bool = False
    keep: str = "best"


def selection(summary: dict) -> str:
    """How a run's shipped weights were chosen, for its card: ``"Selected on the val split at step N"``,
    or with ``keep="last"`` ``"The last weights kept (step N; on the val split)"``."""
    step = (summary.get("best") or {}).get("step")
    if (summary.get("train_config") or {}).get("keep") == "last":
        return f"The last weights kept (step {step}; on the val split)"
    return f"Selected on the val split at step {step}"


def sampling_weights(clips, balance: float, by_style: bool = False) -> np.ndarray | None:
    """``(N,)`` probabilities of drawing each clip, ``n_c ** -balance`` for a clip whose rarest action
    is held by ``n_c`` clips, or None for uniform draws (``balance`` 0: the random stream is the one
    it always was).

    A union of corpora holds 2,700 Bandai walks and waves beside 2 cartwheels: balance 0.5 draws a
    content in proportion to the square root of its clips.  A take of several actions in sequence
    (``run+jump+walk``) is drawn as its rarest one: the four jumps of the union are all inside such
    takes, and drawn as runs (258 clips) they were met about once in 3,000 draws, too seldom for
    the autoencoder to learn to leave the ground.

    ``by_style``: the key is (rarest action, style): Dataset-1 holds one take of a walk in each of 15
    styles beside Dataset-2's hundreds of walks in 7, so balanced by content alone each of its styles
    was about 1% of the draws, and the autoencoder reconstructed its clips three times worse (normalised
    feature MSE 0.52 against 0.17, train clips of both).
    """
    if not math.isfinite(balance) or balance < 0:
        raise ConfigError(f"balance must be 0 or more, got {balance}")
    if balance == 0 or not clips:
        return None
    parts = [sorted(set((getattr(c, "content", "") or "").split("+"))) for c in clips]
    counts: dict[str, int] = {}
    for actions in parts:
        for a in actions:
            counts[a] = counts.get(a, 0) + 1
    keys = [min(actions, key=lambda a: (counts[a], a)) for actions in parts]
    if by_style:
        keys = [(k, getattr(c, "style", "") or "") for k, c in zip(keys, clips)]
    per_key: dict = {}
    for k in keys:
        per_key[k] = per_key.get(k, 0) + 1
    w = np.array([per_key[k] ** -float(balance) for k in keys])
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


class _Part(torch.nn.Module):
    """The module DistributedDataParallel wraps: a trainer's model, whose forward is the trainer's
    :meth:`Trainer.part_loss` (so every network the loss calls is inside one DDP forward)."""

    def __init__(self, trainer: "Trainer"):
        super().__init__()
        self.model = trainer.model
        self._trainer = [trainer]  # a list: not registered as a submodule

    def forward(self, batch, rows):
        return self._trainer[0].part_loss(batch, rows)


class _Built(torch.utils.data.Dataset):
    """DataLoader workers' view of a trainer: item ``plan`` is the batch :meth:`Trainer.build` makes of it."""

    def __init__(self, build):
        self.build = build

    def __getitem__(self, plan):
        return self.build(plan)


class _Plans(torch.utils.data.Sampler):
    """The DataLoader's "indices": the plans the training process draws, one a step, in order."""

    def __init__(self, plans):
        self.plans = plans

    def __iter__(self):
        return self.plans


def _as_is(batch):
    return batch


class Trainer:
    """The loop every model shares: AdamW + cosine schedule, validation, best-keeping, resume.

    Subclasses set ``self.model``, ``self.cfg`` (a config with ``steps``, ``batch_size``, ``lr``,
    ``weight_decay``, ``warmup``, ``val_every`` and ``seed``) and ``self.resume_path`` (None: no
    resume file), and implement :meth:`validate` and :meth:`score`, and either
    :meth:`training_loss` alone (one process only) or the three steps it is made of:
    :meth:`draw` (every random number of one batch), :meth:`build` (the batch's tensors) and
    :meth:`part_loss` (the loss of some rows of it, as their part of the batch's).  With those,
    :meth:`run` also trains under ``torchrun``, in micro-batches, with DataLoader workers and on a
    GPU (:class:`core.train.distributed.ComputeConfig`; see :mod:`core.train.distributed`).

    :meth:`run` yields ``(step, steps)``; when it ends, ``self.model`` holds the best validated
    weights on the CPU and :meth:`finish` has run.  Under ``torchrun`` only rank 0 writes the
    resume file (and the CLI the checkpoint); every rank ends with the same model.
    """

    model: torch.nn.Module
    cfg: object
    resume_path: str | None = None
    #: Whether some trainable parameters get no gradient from the loss (DDP then looks for them each step).
    unused_parameters: bool = False

    def __init__(self, dataset=None, model_config=None, train_config=None, resume_path: str | None = None,
                 compute: ComputeConfig | None = None) -> None:
        self.dataset = dataset
        self.mcfg = model_config
        self.cfg = train_config
        if getattr(train_config, "keep", "best") not in ("best", "last"):
            raise ConfigError(f"keep must be 'best' or 'last', not {train_config.keep!r}")
        self.resume_path = resume_path
        self.compute = compute or ComputeConfig()
        self.device = distributed.resolve_device(self.compute)
        self.bf16 = distributed.uses_bf16(self.compute, self.device)
        self.group = distributed.Group()
        self.compute_record: dict | None = None  # where the run trained, when not one process on the CPU
        self.history: list[dict] = []
        self.best: dict | None = None
        self.seconds = 0.0

    # --- what a subclass implements --------------------------------------------------
    def draw(self, rng: np.random.Generator):
        """Every random number one batch takes, drawn from ``rng`` and torch's global generator
        in the order one process always drew them: a picklable plan for :meth:`build`."""
        raise NotImplementedError

    def build(self, plan) -> dict:
        """The batch (CPU tensors) of a plan; no random numbers (it may run in a DataLoader worker)."""
        return plan

    def part_loss(self, batch: dict, rows: np.ndarray | None = None) -> torch.Tensor:
        """The loss of ``rows`` of the batch (on the device) as their part of the batch's loss:
        every mean's denominator counted on the whole batch, so the parts of disjoint rows that
        cover it add up to its loss (and their gradients to its gradient).  None: the whole batch."""
        raise NotImplementedError

    def batch_rows(self, batch: dict) -> int:
        """How many rows :meth:`part_loss` shares out of a batch (the samples)."""
        return self.cfg.batch_size

    def check_layout(self, processes: int, micro: int) -> None:
        """Raise :class:`ConfigError` where the loss cannot be split so (see :meth:`run`)."""

    def training_loss(self, rng: np.random.Generator) -> torch.Tensor:
        """The loss of one batch drawn from ``rng`` (one process, the whole batch at once)."""
        return self.part_loss(self.to_device(self.build(self.draw(rng))))

    def validate(self) -> dict:
        return {}

    def score(self, record: dict) -> float:
        """Lower is better; the default is the val loss, or the mean training loss since the last
        validation when there is none."""
        return record.get("val_loss", record["loss"])

    def summary(self) -> dict:
        """What every model card and ``config.json`` records of a run (subclasses add their counts)."""
        import dataclasses

        out = {"model_config": dataclasses.asdict(self.mcfg), "train_config": dataclasses.asdict(self.cfg),
               "best": self.best, "history": self.history, "seconds": round(self.seconds, 1)}
        if self.compute_record:
            out["compute"] = self.compute_record
        return out

    def after_step(self, step: int) -> None:
        """Called after every optimiser step (``step`` counts from 1), e.g. to update an EMA."""

    def finish(self) -> None:
        """Called once with the best weights loaded."""

    def on_device(self, device: torch.device) -> None:
        """Move what the loss needs beside ``self.model`` (a frozen network, fixed val batches) to ``device``."""

    # --- helpers for subclasses ---------------------------------------------------------
    def to_device(self, batch):
        """``batch``'s tensors on the training device."""
        return distributed.to_device(batch, self.device)

    def amp(self, net):
        """``net`` under bfloat16 autocast where the run uses it, its output back in float32 (the
        losses stay in float32); ``net`` itself otherwise."""
        if not self.bf16:
            return net

        def run(*args, **kwargs):
            with torch.autocast(self.device.type, dtype=torch.bfloat16):
                out = net(*args, **kwargs)
            return out.float()

        return run

    def shards(self, rows: int) -> list[list[np.ndarray]]:
        """Every process's micro-batches of a batch of ``rows`` rows (:func:`distributed.shards`)."""
        return distributed.shards(rows, self.group.world, self.compute.micro_batch_size)

    # --- the loop ------------------------------------------------------------------------
    def _plain(self, group: distributed.Group) -> bool:
        """One process on the CPU, no launcher, the whole batch at once, no workers: the loop as it
        always was (dropout draws from the stream the batches come from, as it always did)."""
        c = self.compute
        return (not group.launched and self.device.type == "cpu" and c.workers == 0
                and not 0 < c.micro_batch_size < self.cfg.batch_size)

    def _check(self, group: distributed.Group) -> None:
        if type(self).draw is Trainer.draw or type(self).part_loss is Trainer.part_loss:
            raise ConfigError(f"{type(self).__name__} trains in one process only: run it without torchrun, "
                              "micro-batches or workers")
        B, W, m = self.cfg.batch_size, group.world, self.compute.micro_batch_size
        if B % W:
            raise ConfigError(f"batch_size {B} does not split evenly over {W} processes; use a multiple of {W} "
                              f"(the batch a step learns from is batch_size whatever the number of processes)")
        share = B // W
        if 0 < m < share and share % m:
            raise ConfigError(f"each of the {W} processes takes {share} samples of a batch of {B}, which do not "
                              f"split into micro-batches of {m}; choose a micro_batch_size that divides {share}")
        self.check_layout(W, m if 0 < m < share else 0)
        if self.compute.workers and "fork" not in torch.multiprocessing.get_all_start_methods():
            raise ConfigError("data-loader workers need the fork start method (Linux); train with workers 0")

    def _record_compute(self, group: distributed.Group) -> None:
        c, share = self.compute, self.cfg.batch_size // group.world
        micro = c.micro_batch_size if 0 < c.micro_batch_size < share else 0
        record = {"processes": group.world, "device": self.device.type,
                  "precision": "bf16" if self.bf16 else "fp32", "micro_batch_size": micro, "workers": c.workers}
        if self.device.type == "cuda":
            record["gpu"] = torch.cuda.get_device_name(self.device)
        default = group.world == 1 and self.device.type == "cpu" and not micro and not c.workers
        self.compute_record = None if default else record

    def _batches(self, rng: np.random.Generator):
        """``(batch on the device, generator states after its draw)`` for step after step."""
        def plans(states):
            while True:
                plan = self.draw(rng)
                states.append((numpy_rng_state(rng), torch.get_rng_state()))
                yield plan

        states: collections.deque = collections.deque()
        if not self.compute.workers:
            for plan in plans(states):
                yield self.to_device(self.build(plan)), states.popleft()
            return
        loader = torch.utils.data.DataLoader(
            _Built(self.build), sampler=_Plans(plans(states)), batch_size=None, collate_fn=_as_is,
            num_workers=self.compute.workers, multiprocessing_context="fork",
            generator=torch.Generator(),  # the workers' seeds: not from the stream the batches come from
            pin_memory=self.device.type == "cuda")
        batches = iter(loader)
        try:
            while True:
                batch = next(batches)
                yield self.to_device(batch), states.popleft()
        finally:
            del batches  # the workers stop with their iterator

    def _step(self, batch: dict, step: int, ddp) -> float:
        """Gradients of one batch: this process's micro-batches, each one's part of the loss."""
        W, rank = self.group.world, self.group.rank
        parts = self.shards(self.batch_rows(batch))[rank]
        forward = ddp if ddp is not None else self.part_loss
        value = 0.0
        for k, rows in enumerate(parts):
            last = k == len(parts) - 1
            sync = ddp.no_sync() if ddp is not None and not last else contextlib.nullcontext()
            with sync, distributed.dropout_stream(self.device, distributed.step_seed(self.cfg.seed, step, rank, k)):
                part = forward(batch, rows)
                (part * W).backward()  # DDP averages the processes' gradients; the parts add up
            value += float(part.detach())
        return value

    def run(self):
        group = distributed.join(self.device)
        self.group = group
        try:
            yield from self._run(group)
        finally:
            distributed.leave(group)

    def _run(self, group: distributed.Group):
        cfg = self.cfg
        plain = self._plain(group)
        if not plain:
            self._check(group)
        self._record_compute(group)
        W, rank = group.world, group.rank
        rng = seed_everything(cfg.seed)
        self.model.to(self.device)
        self.on_device(self.device)
        opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        step, best_state = 0, None
        state = None
        if rank == 0 and self.resume_path is not None and os.path.exists(self.resume_path):
            state = load_resume(self.resume_path)
        state = distributed.broadcast(state, self.device)  # rank 0's file, wherever the others run
        if state is not None:
            self.model.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
            step = state["step"]
            rng = restore_numpy_rng(state["numpy_rng"])
            torch.set_rng_state(state["torch_rng"])
            self.history, self.best, best_state = state["history"], state["best"], state["best_model"]
            self.seconds = state["seconds"]
        self.model.train()
        ddp = distributed.data_parallel(_Part(self), self.device, self.unused_parameters) if W > 1 else None
        t0 = time.perf_counter() - self.seconds
        yield step, cfg.steps
        running: list[float] = []
        batches = None if plain else self._batches(rng)
        stream = None  # the generators' states after the last batch drawn that was trained on
        try:
            while step < cfg.steps:
                for group_ in opt.param_groups:
                    group_["lr"] = cosine_lr(step, cfg.steps, cfg.lr, cfg.warmup)
                if plain:
                    loss = self.training_loss(rng)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    value = loss.item()
                else:
                    batch, stream = next(batches)
                    opt.zero_grad(set_to_none=True)
                    value = self._step(batch, step, ddp)
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
                opt.step()
                running.append(value)
                step += 1
                self.after_step(step)
                if step % cfg.val_every == 0 or step == cfg.steps:
                    val = {}
                    if rank == 0:  # the others wait for its record
                        self.model.eval()
                        with torch.no_grad():
                            val = self.validate()
                        self.model.train()
                    self.seconds = time.perf_counter() - t0
                    mean = distributed.sum_across(float(np.mean(running)), self.device)
                    record = distributed.broadcast({"step": step, "loss": mean, "seconds": round(self.seconds, 1),
                                                    **val}, self.device)
                    running = []
                    self.history.append(record)
                    score = -float(step) if cfg.keep == "last" else self.score(record)
                    if self.best is None or score < self.best["score"]:
                        self.best = {**record, "score": score}
                        best_state = {k: v.clone() for k, v in self.model.state_dict().items()}
                    if self.resume_path is not None and rank == 0:
                        numpy_state, torch_state = stream if stream is not None else \
                            (numpy_rng_state(rng), torch.get_rng_state())
                        save_resume(self.resume_path, {
                            "model": self.model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                            "numpy_rng": numpy_state, "torch_rng": torch_state,
                            "history": self.history, "best": self.best, "best_model": best_state,
                            "seconds": self.seconds})
                yield step, cfg.steps
        finally:
            if batches is not None:
                batches.close()
        if stream is not None:  # workers drew ahead: the stream goes on from the last batch trained on
            torch.set_rng_state(stream[1])
        if best_state is not None:
            self.model.load_state_dict(best_state)
        self.model.eval()
        self.finish()
        self.model.to("cpu")
        self.on_device(torch.device("cpu"))
        self.seconds = time.perf_counter() - t0


LICENCE_NOTE = (
    "**Licence: non-commercial use only.** Trained on the Bandai-Namco-Research-Motiondataset 1 and 2 "
    "(Bandai Namco Research Inc., CC BY-NC 4.0); these weights are derived from it.")


def one_off_lines(summary: dict) -> list[str]:
    """The card's line on the contents encoded whole, as one period (``one_off``), if any."""
    contents = summary.get("one_off_contents")
    if not contents:
        return []
    return [f"- Actions done once, each clip encoded whole as one period (`core.segments.one_off_contents`, "
            f"{len(contents)} contents): {', '.join(contents)}."]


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
    compute = summary.get("compute")
    where = "this machine's 2 CPU cores" if not compute else distributed.describe(compute)
    return [
        "## Training",
        "",
        f"- Command: `{command}` (config `{config_name}`)",
        _data_line(dataset) + f"cache format {dataset.meta.get('format_version')}, {dataset.fps:g} fps; "
        f"{summary['train_clips']} train clips and {summary['val_clips']} val clips (mirrored copies included "
        "where the config mirrors).",
        f"- Training time: {summary['seconds'] / 60:.1f} min on {where} ({tc['steps']} steps of {tc['batch_size']}).",
    ]
