"""Quality, cost and physics against length: ours in repeat and generate mode, and the baseline (issue 20).

The paper's length experiment (Table 1's "3x Default Length" rows, Fig. 4 and suppl. D) on the
Bandai test split, for three rows:

* ``ours-repeat``: one diffusion sample, its period repeated (§3.4, Repetition mode);
* ``ours-generate``: a new sample each period, each from the pose the last one ends in (Generative mode);
* ``baseline``: the motion-space diffusion of :mod:`core.baseline` (MDM's design), generating the
  whole length at once.

Ours is made as the synthesizer makes it (:class:`core.synthesis.Synthesis`: one segment at the
model's 20 fps, the heading as the prompt means, ``cleanup=False``: the decoder's motion, as in the
``generated`` row of ``benchmarks/diffusion_eval.py``; its cleaned-up row is not made here).  The
Real row is the real test windows.

**Quality at length** (Table 1 at 1x and 3x, Fig. 4 at 1x to 5x).  For each row and multiple ``k``
the Table 1 protocol (:func:`core.eval.evaluate`) with every motion asked for ``196 k`` frames and
only its last 196 scored (``EvalConfig(length=196 k, score_last=196)``): R-precision, FID, MM-Dist,
Diversity, Accel, Skate (MultiModality with ``--mm-prompts``: it is slow), and per row the ratios
``FID_kx / FID_1x`` and ``R@3_kx / R@3_1x``.  Note that every generated motion is 196 frames or more
while the real windows are the clips (at most 196 frames; the Bandai clips are 81 frames at the
median), so the 1x rows differ from ``diffusion_eval.py``'s, which asks each real window's length.

``--protocol clip`` runs the same with every motion ``k`` times its own real window's length and its
last window's length scored (``EvalConfig(length_multiple=k)``): the paper's per-sample "3x default
length", whose 1x is ``diffusion_eval.py``'s protocol (results under ``quality_per_clip``).  The two
protocols' 1x rows differ by the length scored, not by the model: compare multiples within one.

**Diagnostics of the scored window**, per row and multiple, means over every generated motion of the
evaluation: the net heading change over the scored window (degrees, absolute; and as a rate, deg/s,
for the real windows are shorter) and over the whole motion, the root's horizontal speed in the
window (m/s); for ours the cycle (s), how many periods precede the window and the fraction of the
window after the first period (in repeat mode that part is repetition; at 1x the window holds the
motion's start); in generate mode the diffusion samples (pieces) in all and those the window
overlaps.  The real windows get the same (``real``).

**Time against length** (suppl. D).  One generation of ``--prompt`` for each of ``--seconds`` of
motion at 20 fps (600 s: 12,000 frames), the same way as above: the median of ``--timing-repeats``
wall times after one warm-up call, all in this process on this machine (the thread count is in the
results), and the ratio baseline / ours.  *Peak memory* is measured on the warm-up call and is the
memory that call allocates beyond what was allocated before it: ``torch_peak_mb``, the peak of live
tensor bytes from torch's CPU allocator (the profiler's memory events, summed in time order; the
attention matrices are here) and ``python_peak_mb``, the peak of ``tracemalloc`` (Python objects
and numpy arrays, which torch's allocator does not see).  Neither is the process's RSS: the models,
loaded before, are not counted, and allocator caching does not hide a second call's peak.  The
baseline's attention grows with ``T²``; before each of its lengths the time and memory are predicted
from the longest length measured (scaled by the square of the length: an upper bound).  A length
predicted to take more than ``--max-baseline-seconds`` a call is not run whole: every reverse step is
the same network call on the same shapes, so its time is ``a + n b`` from timed calls of 1 and 2 steps
(``from_steps`` in the results, marked ``*`` in the table) and its peak memory the 1-step call's.  A
length predicted to need more memory than is available is recorded as skipped with the prediction; an
out-of-memory error is recorded too.
The default config's sizes took 1.5 s a DDIM step and 220 MB at 2,400 frames (120 s) on one busy CPU
thread here; by the square law 600 s (12,000 frames, guidance doubling the batch) is about 40 s a
step, half an hour a call at 50 steps, and 5.5 GB: over the default budget of 300 s, so it is timed by
its steps.  ``--max-baseline-seconds 3600 --timing-repeats 1`` runs it whole (timed once: a call over
the budget is not repeated).

**Physics at length.**  Per content of the test split, the planted-feet benchmark's columns
(``benchmarks/physics.py``: :func:`core.metrics.physics` summarised by its ``summarise``, flagged by
its ``flag`` against the real clips' p5-p95) on the scored window (the last 196 frames) of motions of
``--physics-multiples`` (1x and 3x), ``--physics-captions`` test captions times ``--physics-seeds``
seeds per content, for every row (the decoder's motion, not cleaned up, as above).

The baseline is read from ``--baseline`` (default ``$DIFFPHASE_CACHE/runs/baseline-default/model``,
where ``python -m core train baseline`` writes it); when it is not there the script stops and says
so, unless ``--no-baseline`` leaves its rows out.

**Cost.**  Ours in generate mode makes one diffusion call per period, one request at a time as the
synthesizer does: about 0.15 s a period on one CPU thread, so about 1 s per 196 frames of motion of a
1.5 s cycle; the default quality part (494 test samples, 2 rounds, 1x to 5x) is then hours for that
row alone, against minutes for repeat mode.  ``--rows`` and ``--parts`` run a part of it, and
``--merge`` adds that part to the results file: the rows and parts run replace theirs, the others stay
(``runs`` lists the command lines merged).

``--smoke`` checks the plumbing in about a minute: tiny random models (ours and the baseline, the
MiniLM text encoder), the shipped evaluator on 24 clips of each split, 1 round, 1x and 3x, 10 s and
30 s, written to a temporary folder unless ``--out`` is given.  Its numbers mean nothing.

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/length.py [--multiples 1 2 3 4 5] [--replications 2]
        [--seconds 10 30 60 120 600] [--no-baseline] [--rows ours-repeat ours-generate baseline]
        [--parts quality timing physics] [--merge] [--smoke]

writes ``benchmarks/results/length.json`` and the figure ``benchmarks/results/length.png`` (FID,
R@3 and Diversity against the multiple, Fig. 4; wall time against seconds of motion, log scale).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import json
import os
import platform
import sys
import tempfile
import time
import tracemalloc

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core import metrics  # noqa: E402
from core.checkpoint import shipped  # noqa: E402
from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.errors import CheckpointError  # noqa: E402
from core.eval import EvalConfig, Evaluation, draw_samples, format_table  # noqa: E402
from core.evaluator import Evaluator  # noqa: E402
from core.features import decode  # noqa: E402
from core.generator import PhaseGenerator  # noqa: E402
from core.synthesis import CONTINUE_POSE_WEIGHT, Segment, Synthesis, SynthesisOptions  # noqa: E402
from core.train.common import default_work_dir  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from physics import COLUMNS as PHYSICS_COLUMNS  # noqa: E402
from physics import contact_rule, distinct_captions, flag, summarise  # noqa: E402
from reporting import write_results  # noqa: E402

#: The scored window and the default length (frames at 20 fps), the paper's 196.
WINDOW = 196
ROWS = ("ours-repeat", "ours-generate", "baseline")
PARTS = ("quality", "timing", "physics")
#: Defaults, and what ``--smoke`` uses where an option is not given.
DEFAULTS = {"multiples": [1, 2, 3, 4, 5], "replications": 2, "seconds": [10.0, 30.0, 60.0, 120.0, 600.0],
            "timing_repeats": 3, "clips": 0, "physics_captions": 6, "physics_seeds": 2, "physics_min_clips": 5}
SMOKE = {"multiples": [1, 3], "replications": 1, "seconds": [10.0, 30.0], "timing_repeats": 2, "clips": 24,
         "physics_captions": 1, "physics_seeds": 1, "physics_min_clips": 2}


# --- what the scored window holds ----------------------------------------------------

def window_position(length: int, window: int, cycle_frames: float) -> dict:
    """Where the scored window (the last ``window`` of ``length`` frames) lies against the periods.

    Returns ``periods_before_window``, the periods of ``cycle_frames`` played before the window
    starts, and ``after_first_period``, the fraction of the window's frames past the first period
    (0: the window is all first period; 1: none of it is).
    """
    start = max(length - window, 0)
    scored = length - start
    return {"periods_before_window": start / cycle_frames,
            "after_first_period": float(np.clip((length - max(start, cycle_frames)) / scored, 0.0, 1.0))}


def window_diagnostics(features: np.ndarray, skeleton, fps: float, window: int) -> dict:
    """Heading change (degrees, absolute) over the last ``window`` frames, as a rate (deg/s: the real
    windows are shorter) and over all of ``features (T, D)``, and the root's mean horizontal speed (m/s)
    over the window."""
    m = decode(features, skeleton, fps)
    yaw = np.degrees(np.unwrap(m.heading()))  # (T,)
    w = min(window, len(yaw))
    root = m.root_positions[-w:, [0, 2]]  # (w, 2)
    speed = float(np.linalg.norm(np.diff(root, axis=0), axis=1).mean() * fps) if w > 1 else 0.0
    turn = float(abs(yaw[-1] - yaw[-w]))
    return {"turn_window_deg": turn, "turn_rate_window_deg_s": turn / max((w - 1) / fps, 1e-9),
            "turn_total_deg": float(abs(yaw[-1] - yaw[0])), "speed_window_m_s": speed}


def mean_records(records: list[dict]) -> dict:
    """The mean of each key over ``records`` (keys some records lack: over those that have them)."""
    keys = sorted({k for r in records for k in r})
    return {k: float(np.mean([r[k] for r in records if k in r])) for k in keys} | {"motions": len(records)}


def ratios(results: dict[int, dict], keys=("fid", "r_precision_top3")) -> dict:
    """``{k: {key: value_k / value_ref}}`` for evaluation results by multiple; the reference is the
    1x result (the smallest multiple when there is no 1x)."""
    ref = results[1 if 1 in results else min(results)]["metrics"]
    out = {}
    for k, res in sorted(results.items()):
        out[k] = {key: (res["metrics"][key]["mean"] / ref[key]["mean"] if ref[key]["mean"] else float("nan"))
                  for key in keys}
    return out


# --- the generators --------------------------------------------------------------------

class Recorded:
    """A :mod:`core.eval` generator that keeps the diagnostics of each motion it makes in :attr:`records`."""

    name = "generator"

    def __init__(self, skeleton, fps: float, window: int = WINDOW):
        self.skeleton, self.fps, self.window = skeleton, float(fps), int(window)
        #: The per-clip protocol's multiple (None: a fixed scored window of ``window`` frames).
        self.multiple: int | None = None
        self.records: list[dict] = []

    def scored_frames(self, length: int) -> int:
        """The frames scored of a motion of ``length``: the fixed window, or ``length / multiple``."""
        return self.window if self.multiple is None else max(length // self.multiple, 1)

    def record(self, features: np.ndarray, **extra) -> None:
        w = self.scored_frames(len(features))
        self.records.append(window_diagnostics(features, self.skeleton, self.fps, w) | extra)

    def __call__(self, prompt: str, length: int, seed: int) -> np.ndarray:
        return self.generate_batch([prompt], [length], [seed])[0]


class OursGenerator(Recorded):
    """Ours through the synthesizer in one mode (``"repeat"`` or ``"generate"``): ``(length, D)``
    decoder features at the model's rate per prompt, one request each (the synthesizer's way)."""

    def __init__(self, generator: PhaseGenerator, mode: str, window: int = WINDOW,
                 continue_pose_weight: float = CONTINUE_POSE_WEIGHT):
        super().__init__(generator.autoencoder.skeleton, generator.fps, window)
        self.generator, self.mode = generator, mode
        self.continue_pose_weight = float(continue_pose_weight)
        self.name = f"ours-{mode}"

    def synthesise(self, prompt: str, length: int, seed: int):
        """The :class:`core.synthesis.SynthesisResult` of ``length`` frames of ``prompt``."""
        run = Synthesis(self.generator, [Segment(prompt, length / self.fps, self.mode)],
                        SynthesisOptions(fps=self.fps, seed=int(seed), cleanup=False,
                                         continue_pose_weight=self.continue_pose_weight))
        for _ in run.run():
            pass
        return run.result

    def generate_batch(self, prompts, lengths, seeds) -> list[np.ndarray]:
        out = []
        for prompt, n, seed in zip(prompts, lengths, seeds):
            n = int(n)
            res = self.synthesise(prompt, n, seed)
            feats = res.features[:n]
            cycle = res.segments[0]["cycle_s"] * self.fps  # frames a period
            w = self.scored_frames(n)
            start = n - min(w, n)
            extra = {"cycle_s": res.segments[0]["cycle_s"], **window_position(n, w, cycle)}
            if self.mode == "generate":
                extra["pieces"] = len(res.pieces)
                extra["pieces_in_window"] = sum(1 for p in res.pieces if p.start < n and p.start + p.frames > start)
            self.record(feats, **extra)
            out.append(feats)
        return out


class BaselineRow(Recorded):
    """The baseline generating each whole length at once (batched by length)."""

    name = "baseline"

    def __init__(self, baseline, skeleton, fps: float, window: int = WINDOW):
        super().__init__(skeleton, fps, window)
        self.baseline = baseline

    def generate_batch(self, prompts, lengths, seeds) -> list[np.ndarray]:
        out = self.baseline.generate_batch(list(prompts), [int(n) for n in lengths], [int(s) for s in seeds])
        for f in out:
            self.record(f)
        return out


# --- quality at length ------------------------------------------------------------------

def _run(evaluation: Evaluation) -> dict:
    t0 = time.perf_counter()
    for done, total in evaluation.run():
        print(f"\r{evaluation.name}: {done}/{total}", end="", file=sys.stderr)
    print(f"  {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return evaluation.result


def quality(rows: dict[str, Recorded], evaluator: Evaluator, dataset: MotionDataset, multiples: list[int],
            config: EvalConfig, per_clip: bool = False) -> dict:
    """The protocol at each multiple for each row, with the ratios and the window diagnostics.

    ``per_clip`` False: every motion ``196 k`` frames, its last 196 scored (``EvalConfig(length=196 k,
    score_last=196)``); True: every motion ``k`` times its real window, its last window's length scored
    (``EvalConfig(length_multiple=k)``; at 1x this is ``benchmarks/diffusion_eval.py``'s protocol).
    """
    real = _run(Evaluation(evaluator, dataset, dataclasses.replace(config, mm_prompts=0)))
    rng = [np.random.default_rng([config.seed, r]) for r in range(config.replications)]
    clips = dataset.clips(config.split, mirror=config.mirror)
    real_diag = [window_diagnostics(s.real, dataset.skeleton, dataset.fps, WINDOW)
                 for g in rng for s in draw_samples(clips, config.max_frames, g)]
    out = {"real": real, "rows": {}, "ratios": {}, "diagnostics": {"real": mean_records(real_diag)}}
    for name, gen in rows.items():
        results, diag = {}, {}
        for k in multiples:
            gen.records.clear()
            if per_clip:
                cfg = dataclasses.replace(config, length_multiple=k)
                gen.multiple = k
            else:
                cfg = dataclasses.replace(config, length=WINDOW * k, score_last=WINDOW)
            try:
                results[k] = _run(Evaluation(evaluator, dataset, cfg, gen, f"{name} {k}x"))
            finally:
                gen.multiple = None
            diag[k] = mean_records(gen.records)
        out["rows"][name] = {str(k): r for k, r in results.items()}
        out["ratios"][name] = {str(k): r for k, r in ratios(results).items()}
        out["diagnostics"][name] = {str(k): d for k, d in diag.items()}
    return out


#: The diagnostics table: (key, header, format, width).
DIAGNOSTICS = [("turn_window_deg", "turn win", ".1f", 9), ("turn_rate_window_deg_s", "deg/s", ".1f", 7),
               ("turn_total_deg", "turn all", ".1f", 9), ("speed_window_m_s", "speed", ".2f", 7),
               ("cycle_s", "cycle", ".2f", 7), ("periods_before_window", "periods<", ".1f", 9),
               ("after_first_period", "after 1st", ".2f", 10), ("pieces", "pieces", ".1f", 7),
               ("pieces_in_window", "in win", ".1f", 7)]


def print_quality(q: dict) -> None:
    rows = [q["real"]] + [r for row in q["rows"].values() for r in row.values()]
    print(format_table(rows))

    def cells(d: dict) -> str:
        return "".join(f"{d[key]:>{w}{fmt}}" if key in d else " " * w for key, _, fmt, w in DIAGNOSTICS)

    print(f"\n{'row':<15}{'k':>3}{'FID/1x':>8}{'R@3/1x':>8}" + "".join(f"{h:>{w}}" for _, h, _, w in DIAGNOSTICS))
    print(f"{'real':<15}{'':>19}" + cells(q["diagnostics"]["real"]))
    for name, by_k in q["diagnostics"].items():
        for k, d in by_k.items() if name != "real" else ():
            r = q["ratios"][name][k]
            print(f"{name:<15}{k:>3}{r['fid']:>8.2f}{r['r_precision_top3']:>8.2f}" + cells(d))
    print("turn win, deg/s, turn all: mean |net heading change| (degrees) over the scored window, as a rate, and "
          "over the whole motion; speed: root m/s in the window;\nperiods<: periods before the window; after 1st: "
          "fraction of the window past the first period; pieces, in win: diffusion samples in all and in the window")


# --- time against length ----------------------------------------------------------------

@contextlib.contextmanager
def _quiet_stderr():
    """Hide what C++ libraries print to the stderr file (the profiler's start/stop lines)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def measured_call(fn) -> dict:
    """Call ``fn()`` once, measuring its wall time and peak memory (see the module docstring)."""
    from torch.profiler import ProfilerActivity, profile

    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with _quiet_stderr(), profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
            fn()
    finally:
        seconds = time.perf_counter() - t0
        python_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    torch_peak = None
    try:
        events = sorted((e for e in prof.profiler.kineto_results.events() if e.name() == "[memory]"),
                        key=lambda e: e.start_ns())
        live = peak = 0
        for e in events:
            live += e.nbytes()
            peak = max(peak, live)
        torch_peak = round(peak / 2**20, 1)
    except AttributeError:  # a torch whose profiler keeps its events elsewhere: no torch figure
        pass
    return {"warmup_s": round(seconds, 3), "torch_peak_mb": torch_peak, "python_peak_mb": round(python_peak / 2**20, 1)}


def available_mb() -> float | None:
    """Memory available to a new allocation (``MemAvailable`` of /proc/meminfo), or None."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def predict(done: list[dict], frames: int, key: str) -> float | None:
    """``key`` at ``frames`` from the longest measured entry of ``done``, scaled by the square of the
    length (an upper bound for a cost of ``a T + b T²``)."""
    have = [d for d in done if d.get(key) is not None]
    if not have:
        return None
    last = max(have, key=lambda d: d["frames"])
    return float(last[key]) * (frames / last["frames"]) ** 2


def timed_steps(step_fn, frames: int, steps: int) -> dict:
    """The time of a ``steps``-step sampler call at ``frames``, from calls of 1 and 2 steps.

    Every reverse step is the same network call on the same shapes, so a call of ``n`` steps takes
    ``a + n b``: ``b`` is the 2-step time less the 1-step one, ``a`` (text encoding, noise, the
    un-normalising) the rest of the 1-step time.  The peak memory is the 1-step call's (the same tensors
    live at every step).  Both calls are timed once each, after a profiled warm-up of 1 step.
    """
    entry = measured_call(lambda: step_fn(frames, 1))
    t = []
    for n in (1, 2):
        t0 = time.perf_counter()
        step_fn(frames, n)
        t.append(time.perf_counter() - t0)
    per_step = max(t[1] - t[0], 0.0)
    fixed = max(t[0] - per_step, 0.0)
    return entry | {"median_s": round(fixed + steps * per_step, 4), "times_s": [],
                    "from_steps": {"one_step_s": round(t[0], 4), "two_steps_s": round(t[1], 4),
                                   "per_step_s": round(per_step, 4), "steps": steps},
                    "note": f"the {steps}-step time from timed calls of 1 and 2 steps (a + n b), not a full call"}


def time_row(fn, seconds: list[float], fps: float, repeats: int, budget: float | None = None,
             step_fn=None, steps: int | None = None) -> list[dict]:
    """Wall time (median of ``repeats`` after a measured warm-up) of ``fn(frames)`` per length;
    with a ``budget`` (seconds a call), lengths predicted over it or over the memory available are not
    run whole: with ``step_fn(frames, n)`` (the same generation with ``n`` sampler steps) their time is
    :func:`timed_steps`' for ``steps`` steps, without it they are skipped."""
    out: list[dict] = []
    for s in sorted(seconds):
        frames = int(round(s * fps))
        entry = {"seconds": s, "frames": frames}
        if budget is not None:
            t_pred, m_pred, avail = predict(out, frames, "median_s"), predict(out, frames, "torch_peak_mb"), \
                available_mb()
            entry.update(predicted_s=t_pred, predicted_torch_peak_mb=m_pred)
            if m_pred is not None and avail is not None and m_pred > 0.8 * avail:
                out.append(entry | {"skipped": f"predicted {m_pred:.0f} MB, over 80% of the {avail:.0f} MB available"})
                continue
            if t_pred is not None and t_pred > budget:
                if step_fn is None:
                    out.append(entry | {"skipped": f"predicted {t_pred:.3g} s a call, over the budget of {budget:g} "
                                                   "s (--max-baseline-seconds)"})
                else:
                    try:
                        out.append(entry | timed_steps(step_fn, frames, steps))
                    except MemoryError as err:
                        out.append(entry | {"skipped": f"{type(err).__name__}: {str(err)[:200]}"})
                continue
        try:
            entry.update(measured_call(lambda: fn(frames)))
            if budget is not None and entry["warmup_s"] > budget:
                out.append(entry | {"median_s": entry["warmup_s"], "times_s": [], "note": "the warm-up alone was "
                                    "over the budget: its time (under the profiler) stands for the median"})
                continue
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                fn(frames)
                times.append(time.perf_counter() - t0)
        except (MemoryError, RuntimeError) as err:  # torch's allocator raises RuntimeError when out of memory
            if isinstance(err, RuntimeError) and "memory" not in str(err).lower() and "alloc" not in str(err).lower():
                raise
            out.append(entry | {"skipped": f"{type(err).__name__}: {str(err)[:200]}"})
            continue
        out.append(entry | {"median_s": round(float(np.median(times)), 4), "times_s": [round(t, 4) for t in times]})
    return out


def timing(rows: dict[str, Recorded], prompt: str, seconds: list[float], fps: float, repeats: int,
           budget: float) -> dict:
    """Time against length for each row, and the ratios baseline / ours."""
    out = {"prompt": prompt, "fps": fps, "repeats": repeats, "threads": torch.get_num_threads(),
           "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs visible",
           "max_baseline_seconds": budget, "rows": {}, "ratio": {}}
    for name, gen in rows.items():
        step_fn, steps = None, None
        if isinstance(gen, OursGenerator):
            def fn(frames, gen=gen):
                return gen.synthesise(prompt, frames, 0)
        else:
            def fn(frames, gen=gen):
                return gen.baseline(prompt, frames, 0)

            def step_fn(frames, n, gen=gen):
                fewer = copy.copy(gen.baseline)
                fewer.steps = n
                return fewer(prompt, frames, 0)
            steps = gen.baseline.steps
        print(f"timing {name} ...", file=sys.stderr)
        out["rows"][name] = time_row(fn, seconds, fps, repeats, budget if name == "baseline" else None,
                                     step_fn, steps)
    out["ratio"] = time_ratios(out["rows"])
    return out


def time_ratios(rows: dict[str, list[dict]]) -> dict:
    """``{seconds: {"baseline/ours-MODE": ratio}}`` of the median times, where both were timed."""
    ratio: dict = {}
    base = {e["seconds"]: e.get("median_s") for e in rows.get("baseline", [])}
    for ours in ("ours-repeat", "ours-generate"):
        for e in rows.get(ours, []):
            b = base.get(e["seconds"])
            if b is not None and e.get("median_s"):
                ratio.setdefault(f"{e['seconds']:g}", {})[f"baseline/{ours}"] = b / e["median_s"]
    return ratio


def print_timing(t: dict) -> None:
    names = list(t["rows"])
    print(f"\ntime of one generation ({t['prompt']!r}, {t['fps']:g} fps, median of {t['repeats']}, "
          f"{t['threads']} threads): seconds, peak MB (torch / python)")
    print(f"{'motion':>8}" + "".join(f"{n:>30}" for n in names) + "".join(f"{'base/' + n[5:]:>16}"
                                                                         for n in names if n.startswith("ours")))
    for i, e0 in enumerate(t["rows"][names[0]]):
        line = f"{e0['seconds']:>7g}s"
        for n in names:
            e = t["rows"][n][i]
            if "skipped" in e:
                line += f"{'skipped (pred. %.3g s)' % e['predicted_s'] if e.get('predicted_s') else 'skipped':>30}"
            else:
                mem = f"{e['torch_peak_mb']:.0f}/{e['python_peak_mb']:.0f}MB" if e["torch_peak_mb"] is not None \
                    else f"-/{e['python_peak_mb']:.0f}MB"
                star = "*" if "from_steps" in e else "s"
                line += f"{e['median_s']:>14.3f}{star} {mem:>15}"
        r = t["ratio"].get(f"{e0['seconds']:g}", {})
        for n in names:
            if n.startswith("ours"):
                v = r.get(f"baseline/{n}")
                line += f"{v:>16.1f}" if v is not None else f"{'-':>16}"
        print(line)
    for n in names:
        for e in t["rows"][n]:
            if "skipped" in e:
                print(f"  {n} at {e['seconds']:g} s: {e['skipped']}")
            elif "from_steps" in e:
                f = e["from_steps"]
                print(f"  * {n} at {e['seconds']:g} s: {f['steps']} steps from timed calls of 1 and 2 steps "
                      f"({f['one_step_s']:.1f} s and {f['two_steps_s']:.1f} s: {f['per_step_s']:.2f} s a step)")


# --- physics at length -------------------------------------------------------------------

def physics_at_length(rows: dict[str, Recorded], dataset: MotionDataset, autoencoder, multiples: list[int],
                      captions: int, seeds: int, min_clips: int) -> dict:
    """Per content, the planted-feet columns of the real clips and of each row's scored windows."""
    joints = dataset.layout.contact_joints
    rule, source = contact_rule(autoencoder, dataset)
    test = dataset.clips("test", mirror=False)
    out = {"rule": dataclasses.asdict(rule), "rule_source": source, "captions": captions, "seeds": seeds,
           "multiples": multiples, "window": WINDOW, "contents": {}}
    for content in sorted({c.content for c in test}):
        clips = [c for c in test if c.content == content]
        if len(clips) < min_clips:
            continue
        caps = distinct_captions(clips, captions)
        prompts = [p for p in caps for _ in range(seeds)]
        seed_list = [1000 * i + s for i in range(len(caps)) for s in range(seeds)]
        cells = {"real": summarise([metrics.physics(dataset.motion(c).positions(), dataset.fps, joints, rule)
                                    for c in clips])}
        for name, gen in rows.items():
            for k in multiples:
                kept = list(gen.records)
                feats = gen.generate_batch(prompts, [WINDOW * k] * len(prompts), seed_list)
                gen.records[:] = kept
                cells[f"{name}@{k}x"] = summarise([
                    metrics.physics(decode(f[-WINDOW:], dataset.skeleton, dataset.fps).positions(), dataset.fps,
                                    joints, rule) for f in feats])
        out["contents"][content] = {"real_clips": len(clips), "captions": caps, "rows": cells}
    return out


def physics_summary(p: dict | None) -> dict:
    """Per row and multiple (``ours-repeat@3x``, ``real``): how many of its per-content cells
    :func:`flag` puts outside the real clips' p5-p95, of how many, and the median over contents of
    its skate and jerk; empty without a physics part."""
    if not p or not p.get("contents"):
        return {}
    out: dict = {}
    for entry in p["contents"].values():
        real = entry["rows"]["real"]
        for label, cells in entry["rows"].items():
            row = out.setdefault(label, {"flagged": 0, "cells": 0, "skate": [], "jerk": []})
            for key, _, _ in PHYSICS_COLUMNS:
                row["cells"] += 1
                row["flagged"] += int(label != "real" and flag(cells[key], real[key], key))
            row["skate"].append(cells["skate_m_s"]["median"])
            row["jerk"].append(cells["jerk"]["median"])
    return {label: {"flagged": r["flagged"], "cells": r["cells"], "skate_m_s": float(np.nanmedian(r["skate"])),
                    "jerk": float(np.nanmedian(r["jerk"]))} for label, r in out.items()}


def print_physics(p: dict) -> None:
    print(f"\nphysics of the scored window (last {p['window']} frames; ! outside the real p5-p95), "
          f"contact rule: {p['rule_source']}")
    print(f"{'content':<20}{'row':<22}" + "".join(f"{name:>14}" for _, name, _ in PHYSICS_COLUMNS))
    for content, entry in p["contents"].items():
        real = entry["rows"]["real"]
        for label, cells in entry["rows"].items():
            line = f"{content if label == 'real' else '':<20}{label:<22}"
            for key, _, dec in PHYSICS_COLUMNS:
                m = cells[key]["median"]
                text = f"{m:.{dec}f}" if np.isfinite(m) else "-"
                text += "!" if label != "real" and flag(cells[key], real[key], key) else " "
                line += f"{text:>14}"
            print(line)


# --- the figure ---------------------------------------------------------------------------

def figure(report: dict, path: str) -> None:
    """Fig. 4 (FID, R@3, Diversity against the multiple) and wall time against seconds of motion."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(18, 4.2))
    colours = {name: f"C{i}" for i, name in enumerate(ROWS)}
    protocols = [(report[k], style, tag) for k, style, tag in (("quality", "-", ""), ("quality_per_clip", "--",
                                                                                     " (per clip)")) if k in report]
    for ax, key, label in zip(axes[:3], ("fid", "r_precision_top3", "diversity"), ("FID", "R-precision top-3",
                                                                                    "Diversity")):
        ticks = set()
        for q, style, tag in protocols:
            for name, by_k in q["rows"].items():
                ks = [int(k) for k in by_k]
                ticks |= set(ks)
                m = [by_k[k]["metrics"][key] for k in by_k]
                ax.errorbar(ks, [c["mean"] for c in m], yerr=[c["ci95"] for c in m], marker="o", capsize=3,
                            ls=style, color=colours.get(name), label=name + tag)
            ax.axhline(q["real"]["metrics"][key]["mean"], color="k", ls=":" if not tag else "-.", lw=1,
                       label="real" + tag)
        if protocols:
            ax.set_xticks(sorted(ticks))
            ax.legend(fontsize=7)
        ax.set_xlabel(f"k: {WINDOW} k frames (per clip: k x the real window)", fontsize=8)
        ax.set_title(label)
    ax = axes[3]
    t = report.get("timing")
    if t:
        for name, entries in t["rows"].items():
            ok = [e for e in entries if "median_s" in e]
            line, = ax.plot([e["seconds"] for e in ok], [e["median_s"] for e in ok], marker="o", label=name)
            steps = [e for e in ok if "from_steps" in e]
            if steps:
                ax.plot([e["seconds"] for e in steps], [e["median_s"] for e in steps], marker="o", ls="none",
                        mfc="white", color=line.get_color(), label=f"{name} (from timed steps)")
            skipped = [e for e in entries if "skipped" in e and e.get("predicted_s")]
            if skipped:
                ax.plot([e["seconds"] for e in skipped], [e["predicted_s"] for e in skipped], marker="x", ls="none",
                        color="grey", label=f"{name} (predicted, not run)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    ax.set_xlabel("seconds of motion (20 fps)")
    ax.set_ylabel("wall time of one generation (s)")
    ax.set_title(f"time against length ({t['threads']} threads)" if t else "time against length")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    print(f"figure: {path}")


def summary(report: dict) -> dict:
    """The figures the issue asks for: FID_3x / FID_1x and R@3_3x / R@3_1x per row, and the time ratio
    baseline / ours at the shortest and the longest length timed."""
    out: dict = {"lines": []}
    for part, key, tag in (("quality", "ratios", ""), ("quality_per_clip", "ratios_per_clip", " (per clip)")):
        q = report.get(part)
        if not q:
            continue
        for name, by_k in q["ratios"].items():
            for k in dict.fromkeys(("3", max(by_k, key=int))):
                if k in by_k and k != "1":
                    r = by_k[k]
                    out.setdefault(key, {}).setdefault(name, {})[k] = r
                    out["lines"].append(f"{name}{tag}: FID_{k}x / FID_1x = {r['fid']:.2f}, "
                                        f"R@3_{k}x / R@3_1x = {r['r_precision_top3']:.2f}")
    for label, entry in physics_summary(report.get("physics")).items():
        out.setdefault("physics", {})[label] = entry
        out["lines"].append(f"physics {label}: {entry['flagged']} of {entry['cells']} cells outside the real p5-p95; "
                            f"skate {entry['skate_m_s']:.3f} m/s, jerk {entry['jerk']:.0f} m/s3 (median over contents)")
    t = report.get("timing")
    if t and t["ratio"]:
        done = sorted(t["ratio"], key=float)
        for s in dict.fromkeys([done[0], done[-1]]):
            for key, v in t["ratio"][s].items():
                out.setdefault("time_ratio", {}).setdefault(s, {})[key] = v
                out["lines"].append(f"time {key} at {s} s: {v:.1f}")
    if t and t["rows"].get("baseline"):
        last = max(t["rows"]["baseline"], key=lambda e: e["seconds"])
        if "skipped" in last:
            s = f"{last['seconds']:g}"
            out.setdefault("time_ratio_not_measured", {})[s] = last["skipped"]
            line = f"time at {s} s: the baseline was not run ({last['skipped']})"
            for ours in ("ours-repeat", "ours-generate"):
                e = next((e for e in t["rows"].get(ours, []) if e["seconds"] == last["seconds"]), None)
                if last.get("predicted_s") and e is not None and e.get("median_s"):
                    line += f"; baseline/{ours} predicted at most {last['predicted_s'] / e['median_s']:.0f}"
            out["lines"].append(line)
    return out


# --- models -------------------------------------------------------------------------------

def subsample(dataset: MotionDataset, per_split: int) -> MotionDataset:
    """Keep ``per_split`` clips of each split, evenly spread over the cache's order (in place)."""
    keep = []
    for split in sorted({r["split"] for r in dataset.records}):
        recs = [r for r in dataset.records if r["split"] == split]
        idx = sorted(set(np.linspace(0, len(recs) - 1, min(per_split, len(recs))).round().astype(int)))
        keep += [recs[i] for i in idx]
    dataset.records = keep
    return dataset


def smoke_models(dataset: MotionDataset):
    """Tiny random models of ours and the baseline on the dataset's rig (the plumbing, not quality)."""
    from core.autoencoder import CONFIGS as AE_CONFIGS
    from core.autoencoder import PhaseAutoencoder
    from core.baseline import CONFIGS as BASELINE_CONFIGS
    from core.baseline import BaselineGenerator, MotionDiffusion
    from core.denoiser import CONFIGS as DIFFUSION_CONFIGS
    from core.denoiser import PhaseDenoiser

    torch.manual_seed(0)
    mean, std, D = dataset.normalizer.mean, dataset.normalizer.std, dataset.layout.dim
    ae = PhaseAutoencoder(AE_CONFIGS["tiny"], mean, std, dataset.skeleton).eval()
    denoiser = PhaseDenoiser(dataclasses.replace(DIFFUSION_CONFIGS["tiny"], feature_dim=D)).eval()
    ours = PhaseGenerator(denoiser, ae, fps=dataset.fps)
    baseline = BaselineGenerator(MotionDiffusion(dataclasses.replace(BASELINE_CONFIGS["tiny"], feature_dim=D),
                                                 mean, std).eval())
    return ours, baseline


def deep_merge(old: dict, new: dict) -> dict:
    """``old`` updated by ``new``, dictionaries merged key by key (``new`` wins at the leaves)."""
    out = dict(old)
    for key, value in new.items():
        out[key] = deep_merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) \
            else value
    return out


def merged(old: dict, new: dict) -> dict:
    """A results file with a later run's rows and parts merged in (``--merge``): its rows replace the
    same rows' results, the others are kept; the time ratios are recomputed and the runs listed."""
    out = deep_merge({k: v for k, v in old.items() if k not in ("summary", "runs")},
                     {k: v for k, v in new.items() if k != "runs"})
    out["runs"] = old.get("runs", []) + new["runs"]
    for part in ("quality", "quality_per_clip"):  # against the 1x of the merged rows, not of one run
        if part in out:
            out[part]["ratios"] = {name: {str(k): r for k, r in ratios({int(k): v for k, v in by_k.items()}).items()}
                                   for name, by_k in out[part]["rows"].items()}
    if "timing" in out:
        out["timing"]["ratio"] = time_ratios(out["timing"]["rows"])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--diffusion", default=None, help="diffusion checkpoint folder (default: the shipped one)")
    ap.add_argument("--autoencoder", default=None, help="autoencoder checkpoint folder (default: the shipped one)")
    ap.add_argument("--baseline", default=os.path.join(default_work_dir("baseline-default"), "model"),
                    help="the trained baseline's folder (default: %(default)s)")
    ap.add_argument("--no-baseline", action="store_true", help="leave the baseline's rows out")
    ap.add_argument("--baseline-steps", type=int, default=None,
                    help="the baseline's DDIM steps (default: its config's, 50); fewer make its quality rows "
                         "affordable on a CPU (the steps used are in the results)")
    ap.add_argument("--continue-pose-weight", type=float, default=None, metavar="W",
                    help="ours in generate mode: SynthesisOptions.continue_pose_weight (default: the synthesizer's)")
    ap.add_argument("--evaluator", default=shipped("evaluator"))
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS))
    ap.add_argument("--rows", nargs="+", choices=ROWS, default=list(ROWS),
                    help="the rows to run (ours-generate is the slow one: a diffusion call per period)")
    ap.add_argument("--multiples", type=int, nargs="+", help=f"default {DEFAULTS['multiples']}")
    ap.add_argument("--protocol", nargs="+", choices=("window", "clip"), default=["window"],
                    help="window: 196 k frames, the last 196 scored (default); clip: k times each real window, "
                         "its last window's length scored (the paper's per-sample 3x)")
    ap.add_argument("--replications", type=int, help=f"rounds of the protocol (default {DEFAULTS['replications']})")
    ap.add_argument("--mm-prompts", type=int, default=0, help="MultiModality prompts per round (default 0: off, slow)")
    ap.add_argument("--clips", type=int, help="use this many clips of each split (default 0: all)")
    ap.add_argument("--seconds", type=float, nargs="+", help=f"lengths timed (default {DEFAULTS['seconds']})")
    ap.add_argument("--timing-repeats", type=int, help=f"default {DEFAULTS['timing_repeats']}")
    ap.add_argument("--max-baseline-seconds", type=float, default=300.0,
                    help="skip baseline lengths predicted to take longer than this a call (default %(default)s)")
    ap.add_argument("--prompt", default="a person walks forward", help="the prompt timed")
    ap.add_argument("--physics-multiples", type=int, nargs="+", default=[1, 3])
    ap.add_argument("--physics-captions", type=int, help="test captions per content (default 6)")
    ap.add_argument("--physics-seeds", type=int, help="motions per caption (default 2)")
    ap.add_argument("--physics-min-clips", type=int, help="contents with fewer test clips are skipped (default 5)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--smoke", action="store_true", help="tiny random models on a few clips: the plumbing in a minute")
    ap.add_argument("--out", default=None, help="default benchmarks/results/length.json (--smoke: a temporary folder)")
    ap.add_argument("--png", default=None, help="default: --out with .png")
    ap.add_argument("--merge", action="store_true",
                    help="merge this run's rows and parts into --out (the results of other rows and parts are kept)")
    args = ap.parse_args()
    for key, value in (SMOKE if args.smoke else DEFAULTS).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.out is None:
        args.out = os.path.join(tempfile.mkdtemp(prefix="length-smoke-"), "length.json") if args.smoke \
            else "benchmarks/results/length.json"
    args.png = args.png or os.path.splitext(args.out)[0] + ".png"
    t_start = time.perf_counter()
    torch.set_grad_enabled(False)

    use_baseline = "baseline" in args.rows and not args.no_baseline
    if use_baseline and not args.smoke and not os.path.isfile(os.path.join(args.baseline, "config.json")):
        print(f"no trained baseline at {args.baseline}: train it with `python -m core train baseline` (it writes "
              "there), give its folder with --baseline, or leave its rows out with --no-baseline", file=sys.stderr)
        return 2
    dataset = MotionDataset(args.dataset or default_dataset_dir())
    if args.clips:
        subsample(dataset, args.clips)
    if args.smoke:
        ours, baseline = smoke_models(dataset)
    else:
        from core.baseline import BaselineGenerator

        ours = PhaseGenerator.shipped(args.diffusion, args.autoencoder)
        try:
            baseline = BaselineGenerator.load(args.baseline, steps=args.baseline_steps) if use_baseline else None
        except CheckpointError as err:
            print(f"the baseline could not be loaded: {err}", file=sys.stderr)
            return 2
    baseline = baseline if use_baseline else None
    if not any(r.startswith("ours") for r in args.rows) and baseline is None:
        print("no rows to run: --rows names only the baseline, and --no-baseline leaves it out", file=sys.stderr)
        return 2
    weight = CONTINUE_POSE_WEIGHT if args.continue_pose_weight is None else args.continue_pose_weight
    rows: dict[str, Recorded] = {f"ours-{mode}": OursGenerator(ours, mode, continue_pose_weight=weight)
                                 for mode in ("repeat", "generate")
                                 if f"ours-{mode}" in args.rows}
    if baseline is not None:
        rows["baseline"] = BaselineRow(baseline, dataset.skeleton, dataset.fps)

    report = {"smoke": args.smoke, "window": WINDOW, "fps": dataset.fps, "dataset": dataset.root,
              "clips_per_split": args.clips or None,
              "models": {"diffusion": "tiny random" if args.smoke else (args.diffusion or shipped("diffusion")),
                         "autoencoder": "tiny random" if args.smoke else (args.autoencoder or shipped("autoencoder")),
                         "baseline": None if baseline is None else ("tiny random" if args.smoke else args.baseline),
                         "evaluator": args.evaluator, "guidance": ours.guidance, "steps": ours.steps,
                         "baseline_guidance": None if baseline is None else baseline.guidance,
                         "baseline_steps": None if baseline is None else baseline.steps,
                         "continue_pose_weight": weight},
              "ours": "core.synthesis.Synthesis, one segment at 20 fps, heading='prompt', cleanup=False"}
    if "quality" in args.parts:
        evaluator = Evaluator.load(args.evaluator)
        config = EvalConfig(replications=args.replications, mm_prompts=args.mm_prompts, seed=args.seed)
        # Diversity's 300 pairs need 300 samples; a subsample (--clips) has fewer.
        pairs = min(config.diversity_times, len(dataset.clips(config.split, mirror=config.mirror)))
        config = dataclasses.replace(config, diversity_times=pairs)
        for protocol in args.protocol:
            key = "quality" if protocol == "window" else "quality_per_clip"
            print(f"\n{key}: " + ("every motion 196 k frames, the last 196 scored" if protocol == "window" else
                                  "every motion k times its real window, the last window's length scored"))
            report[key] = quality(rows, evaluator, dataset, args.multiples, config, per_clip=protocol == "clip")
            if baseline is not None:
                report[key]["baseline_steps"] = baseline.steps
            print_quality(report[key])
    if "timing" in args.parts:
        report["timing"] = timing(rows, args.prompt, args.seconds, dataset.fps, args.timing_repeats,
                                  args.max_baseline_seconds)
        print_timing(report["timing"])
    if "physics" in args.parts:
        report["physics"] = physics_at_length(rows, dataset, ours.autoencoder, args.physics_multiples,
                                              args.physics_captions, args.physics_seeds, args.physics_min_clips)
        print_physics(report["physics"])
    report["runs"] = [{"rows": list(rows), "parts": args.parts, "argv": sys.argv[1:],
                       "date": time.strftime("%Y-%m-%d %H:%M")}]
    if args.merge and os.path.exists(args.out):
        with open(args.out) as fh:
            report = merged(json.load(fh), report)
    report["summary"] = summary(report)
    print("\n" + "\n".join(report["summary"]["lines"]))
    report["seconds_taken"] = round(time.perf_counter() - t_start, 1)
    write_results(report, args.out)
    figure(report, args.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
