"""What every training loop shares: named configs, resume files, the LR schedule."""

from __future__ import annotations

import math
import os
import random
import tempfile

import numpy as np
import torch

from core.errors import CheckpointError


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
