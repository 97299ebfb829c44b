"""How many CPU threads torch uses inside Blender.

torch starts one intra-op thread per core.  Inside Blender those threads share the cores with
Blender's own (drawing, the depsgraph) and with whatever else runs, and torch's OpenMP workers
wait on each other whenever one of them is descheduled.  On this project's shared two-core
machine (load average about 5), Generate & Bake of 10 s with the models loaded took 0.20-12.7 s
(median 3.2 s) with torch's default of two threads and 0.51-0.91 s (median 0.68 s) with one
(``benchmarks/addon_first_press.py``, ``benchmarks/results/addon_first_press.json``).  So the add-on sets torch's threads itself
when it first imports ``core``: the *Threads* preference, or with 0 (the default)
:func:`automatic_threads`.

Results stay deterministic for one thread count; between thread counts the sums run in another
order (README, "Determinism"), so the add-on's motion may differ from the CLI's by a few
micrometres.
"""

from __future__ import annotations

import os

#: The most threads the automatic choice takes: the shipped models are small, more do not help.
MAX_AUTOMATIC = 4

_interop_tried = False


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def automatic_threads(cores: int | None = None) -> int:
    """Half the cores (the other half is Blender's and everyone else's), 1 to :data:`MAX_AUTOMATIC`."""
    cores = available_cores() if cores is None else cores
    return max(1, min(cores // 2, MAX_AUTOMATIC))


def configure_torch(requested: int = 0) -> int:
    """Set torch's intra-op threads to ``requested`` (0 or less: :func:`automatic_threads`) and
    return the number set.

    The inter-op pool is set to the same number the first time only, and only while torch still
    allows it: ``torch.set_num_interop_threads`` raises once any parallel work has started or it
    was called before, and the pool cannot change after that.
    """
    global _interop_tried
    import torch

    n = int(requested) if requested and requested > 0 else automatic_threads()
    torch.set_num_threads(n)
    if not _interop_tried:
        _interop_tried = True
        try:
            torch.set_num_interop_threads(n)
        except RuntimeError:
            pass  # too late (parallel work started, or set elsewhere): torch keeps its pool
    return n


def preference_threads(context=None) -> int:
    """The *Threads* preference (0: automatic; also 0 when the add-on has no preferences, as
    with the ``bpy`` module)."""
    from .prefs import preferences

    prefs = preferences(context)
    return int(getattr(prefs, "threads", 0) or 0)


def apply_preference(context=None) -> int:
    """:func:`configure_torch` with the *Threads* preference; returns the number set."""
    return configure_torch(preference_threads(context))
