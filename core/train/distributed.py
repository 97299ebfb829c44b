"""Training over several processes (``torchrun``), on a GPU, in micro-batches: what the trainers share.

One optimiser step always works on one *global* batch of ``batch_size`` samples, drawn by every
process alike from the same seeded generators, exactly as one process draws it (the batch indices
and all per-sample randomness: crops, captions, diffusion steps and noise).  Process ``r`` of ``W``
takes the rows ``r, r + W, r + 2W, ...`` of it (a distributed sampler by construction: disjoint
shards that cover the batch), splits them into micro-batches of ``micro_batch_size`` rows, and
computes each micro-batch's *part* of the batch's loss: its rows' share of every mean, the
denominators counted on the whole batch.  The parts add up to the loss of the whole batch, and so
do their gradients; DistributedDataParallel (``gloo`` on CPU, ``nccl`` on CUDA) adds them across
processes.  So W processes in micro-batches end where one process with the whole batch ends, up
to float rounding, and a resume file (weights, optimiser, step, generator states) is the same
whatever the world size: a run stopped on 8 GPUs goes on on 1, on the same batches.

Dropout is the exception: its masks are drawn per process and micro-batch (from a stream seeded
by seed, step, rank and micro-batch, apart from the batch draws), so with dropout the runs of
different layouts are alike in distribution, not equal.

A launcher that sets ``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK`` (``torchrun``) makes a trainer
join the process group; without them nothing here touches ``torch.distributed``.
"""

from __future__ import annotations

import contextlib
import inspect
import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist

from core.errors import ConfigError

DEVICES = ("cpu", "cuda", "auto")
PRECISIONS = ("auto", "fp32", "bf16")


@dataclass(frozen=True)
class ComputeConfig:
    """Where and how a training runs (not what it learns: a resume file goes on under any of these).

    Attributes:
        device: ``"cpu"`` (the default: the CPU run as it always was), ``"cuda"`` (GPU ``LOCAL_RANK``
            under ``torchrun``, else GPU 0) or ``"auto"`` (CUDA where there is a GPU).
        precision: ``"fp32"``; ``"bf16"``, autocast of the networks to bfloat16 (CUDA GPUs that
            have it; the losses stay in float32); ``"auto"``, bf16 where the device has it, else fp32.
        micro_batch_size: rows of a process's share of each batch that go through the model at a
            time, the gradients accumulated over the share (0: the whole share at once).  The
            batch a step learns from stays the config's ``batch_size`` whatever the number of
            processes; ``batch_size / processes`` must divide by it.
        workers: DataLoader worker processes that build the batches over the memory-mapped
            cache (0: in the training process, as always).  The random draws of a batch stay in
            the training process, so the batches are the same whatever this is.
    """

    device: str = "cpu"
    precision: str = "auto"
    micro_batch_size: int = 0
    workers: int = 0

    def __post_init__(self):
        if self.device not in DEVICES:
            raise ConfigError(f"device must be one of {', '.join(DEVICES)}, not {self.device!r}")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}, not {self.precision!r}")
        for name in ("micro_batch_size", "workers"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"{name} must be a whole number, 0 or more, not {value!r}")


@dataclass(frozen=True)
class Group:
    """This process's place in the run.

    Attributes:
        world, rank, local_rank: the number of processes, this one's rank, its rank on its machine.
        launched: started by a launcher (``torchrun``), even as its only process.
        owned: this process group was made here (and is destroyed here).
    """

    world: int = 1
    rank: int = 0
    local_rank: int = 0
    launched: bool = False
    owned: bool = False


def _env_int(name: str) -> int:
    value = os.environ[name]
    try:
        return int(value)
    except ValueError:
        raise ConfigError(f"the launcher set {name}={value!r}, not a whole number") from None


def launch() -> Group:
    """What the launcher's environment says (``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``), or one plain process."""
    if dist.is_available() and dist.is_initialized():
        return Group(dist.get_world_size(), dist.get_rank(),
                     _env_int("LOCAL_RANK") if "LOCAL_RANK" in os.environ else 0, True)
    if "WORLD_SIZE" not in os.environ or "RANK" not in os.environ:
        return Group()
    world, rank = _env_int("WORLD_SIZE"), _env_int("RANK")
    local = _env_int("LOCAL_RANK") if "LOCAL_RANK" in os.environ else rank
    if world < 1 or not 0 <= rank < world:
        raise ConfigError(f"the launcher set WORLD_SIZE={world} and RANK={rank}; need 0 <= RANK < WORLD_SIZE")
    return Group(world, rank, local, True)


def resolve_device(compute: ComputeConfig, local_rank: int | None = None) -> torch.device:
    """The device ``compute`` asks for on this process (CUDA: GPU ``local_rank``)."""
    if local_rank is None:
        local_rank = launch().local_rank
    want = compute.device
    if want == "auto":
        want = "cuda" if torch.cuda.is_available() else "cpu"
    if want == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise ConfigError(f"device cuda was asked for, but this torch ({torch.__version__}) sees no CUDA GPU; "
                          "train with --device cpu (or auto)")
    count = torch.cuda.device_count()
    if local_rank >= count:
        raise ConfigError(f"process {local_rank} on this machine needs GPU {local_rank}, but there are {count}; "
                          f"start at most {count} processes a machine (torchrun --nproc-per-node {count})")
    return torch.device("cuda", local_rank)


def uses_bf16(compute: ComputeConfig, device: torch.device) -> bool:
    """Whether the networks run under bfloat16 autocast."""
    has = device.type == "cuda" and torch.cuda.is_bf16_supported()
    if compute.precision == "bf16" and not has:
        where = "the CPU" if device.type == "cpu" else torch.cuda.get_device_name(device)
        raise ConfigError(f"precision bf16 needs a GPU that has bfloat16; {where} does not "
                          "(use --precision fp32 or auto)")
    return compute.precision != "fp32" and has


def join(device: torch.device) -> Group:
    """Join the launcher's process group (``nccl`` for a CUDA device, else ``gloo``), once.

    Returns the process's :class:`Group`; ``owned`` when the group was made here, for :func:`leave`.
    """
    group = launch()
    if not group.launched or dist.is_initialized():
        return group
    if device.type == "cuda":
        torch.cuda.set_device(device)
    dist.init_process_group("nccl" if device.type == "cuda" else "gloo", init_method="env://",
                            world_size=group.world, rank=group.rank)
    return Group(group.world, group.rank, group.local_rank, True, True)


def leave(group: Group) -> None:
    """Destroy the process group where :func:`join` made it."""
    if group.owned and dist.is_initialized():
        dist.destroy_process_group()


def data_parallel(module: torch.nn.Module, device: torch.device, unused_parameters: bool = False):
    """``module`` in DistributedDataParallel (the process group joined): its gradients averaged over
    the processes in the backward pass.  ``unused_parameters``: some trainable ones get no gradient."""
    from torch.nn.parallel import DistributedDataParallel

    kwargs = {"device_ids": [device.index] if device.type == "cuda" else None,
              "find_unused_parameters": unused_parameters}
    # The buffers (feature statistics) are the same everywhere: no broadcast before every forward.
    if "forward_sync_buffers" in inspect.signature(DistributedDataParallel.__init__).parameters:
        kwargs["forward_sync_buffers"] = False
    else:
        kwargs["broadcast_buffers"] = False
    return DistributedDataParallel(module, **kwargs)


def shards(rows: int, world: int, micro: int = 0) -> list[list[np.ndarray]]:
    """Every process's micro-batches of a batch of ``rows`` rows: ``out[r][k]`` are the row indices
    of process ``r``'s ``k``-th micro-batch (process ``r`` has rows ``r, r + W, ...``, in order,
    cut into pieces of ``micro`` rows; 0: one piece)."""
    out = []
    for r in range(world):
        mine = np.arange(r, rows, world)
        step = micro if 0 < micro < len(mine) else max(len(mine), 1)
        out.append([mine[i:i + step] for i in range(0, max(len(mine), 1), step)])
    return out


def step_seed(seed: int, step: int, rank: int, part: int) -> int:
    """The seed of the dropout stream of one micro-batch (apart from the batch draws)."""
    return int(np.random.SeedSequence([int(seed) % 2**32, step, rank, part, 0xD0]).generate_state(1)[0])


@contextlib.contextmanager
def dropout_stream(device: torch.device, seed: int):
    """Inside, the networks' random numbers (dropout) come from a stream seeded by ``seed``, and
    the generators the batches are drawn from do not move (CPU: forked and restored)."""
    if device.type == "cuda":  # dropout on the GPU draws from the GPU's generator, not the batches'
        torch.cuda.manual_seed(seed)
        yield
        return
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def sum_across(value: float, device: torch.device) -> float:
    """``value`` added up over all processes (itself where there is one)."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return float(t[0])


def broadcast(obj, device: torch.device | None = None):
    """Rank 0's ``obj`` on every process (a picklable object: a record, a resume file's state)."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0, device=device if device is not None and device.type == "cuda" else None)
    return box[0]


class _GatherRows(torch.autograd.Function):
    """Every process's rows of a batch in one tensor; the gradient goes back to each process's own rows."""

    @staticmethod
    def forward(ctx, local, index, counts, rank, total):
        longest = max(counts)
        padded = local.new_zeros((longest, *local.shape[1:]))
        padded[: len(local)] = local
        pieces = [torch.empty_like(padded) for _ in counts]
        dist.all_gather(pieces, padded.contiguous())
        out = local.new_zeros((total, *local.shape[1:]))
        for r, piece in enumerate(pieces):
            out[index[r]] = piece[: counts[r]]
        ctx.own = index[rank]
        return out

    @staticmethod
    def backward(ctx, grad):
        # Every process computed the same loss of the gathered rows: the sum of their gradients
        # (all-reduce) is W times the batch loss's, matched by the 1/W the caller puts on its loss.
        grad = grad.contiguous().clone()
        dist.all_reduce(grad)
        return grad[ctx.own], None, None, None, None


def gather_rows(local: torch.Tensor, rows: list[np.ndarray], rank: int, total: int) -> torch.Tensor:
    """The whole batch ``(total, ...)`` of per-row outputs from every process's ``local (n_r, ...)``
    (process ``r`` holds rows ``rows[r]``), autograd-aware: for a loss that is not a mean over
    rows (the evaluator's contrastive loss ranks every caption against the whole batch).

    Each process then computes the same loss of the whole batch; it should give ``loss / W`` as
    its part (the parts add up to the loss, and their gradients to the loss's gradient).
    """
    index = [torch.as_tensor(r, dtype=torch.long, device=local.device) for r in rows]
    return _GatherRows.apply(local, index, [len(r) for r in rows], rank, total)


def take_rows(batch: dict, rows: np.ndarray, keep=()) -> dict:
    """Rows ``rows`` of every entry of ``batch`` (tensors, wherever they are, and numpy arrays),
    but the entries named in ``keep``, which stay whole."""
    out, index = {}, {}
    for k, v in batch.items():
        if k in keep:
            out[k] = v
        elif isinstance(v, torch.Tensor):
            if v.device not in index:
                index[v.device] = torch.as_tensor(rows, dtype=torch.long, device=v.device)
            out[k] = v[index[v.device]]
        else:
            out[k] = np.asarray(v)[rows]
    return out


def to_device(batch, device: torch.device):
    """``batch`` (tensors in dicts, lists and tuples; anything else kept) on ``device``."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)) and not hasattr(batch, "_fields"):
        return type(batch)(to_device(v, device) for v in batch)
    return batch


def describe(record: dict) -> str:
    """Where a run trained, for the model card: ``"8 processes, cuda (NVIDIA H100), bf16"``."""
    n = record.get("processes", 1)
    where = record.get("device", "cpu")
    if record.get("gpu"):
        where += f" ({record['gpu']})"
    parts = [f"{n} process{'es' if n != 1 else ''}", where, record.get("precision", "fp32")]
    if record.get("micro_batch_size"):
        parts.append(f"micro-batches of {record['micro_batch_size']}")
    return ", ".join(parts)
