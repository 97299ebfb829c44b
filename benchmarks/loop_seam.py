"""Loop seams of the shipped models: is the wrap of a looped clip an ordinary frame?

For test captions of every content, ``--seconds`` long looped segments
(``loop=True``, repeat mode) are generated at each frame rate and played as
``0, 1, ..., T-1, 0, 1, ...``.  Per clip (root-relative joint positions in the
heading frame, as the decoder gives them):

* **step**: the mean joint displacement across the wrap (frame T-1 to 0)
  against the median step inside the clip;
* **acceleration**: the change of velocity across the wrap against the
  median inside;
* **root**: the change of root velocity (m/s) and turn rate (°/s) across
  the wrap against the median change from one frame to the next.

the **continuation error**: the same segment looped for twice as long (same
cycle), its second half against the first (max abs feature difference; 0
means the frame after the last *is* the first), and the wrap's *rank* among
the clip's own frame steps (0: smaller than
all, 1: larger than all).  An exact loop's wrap is just another step of the
periodic motion: ratios near 1 and ranks spread around 0.5, never a wrap
that stands out at rank 1 by a large ratio.

    .venv/bin/python benchmarks/loop_seam.py [--prompts 12] [--fps 24 30 60]

writes ``benchmarks/results/loop_seam.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.features import layout_for  # noqa: E402
from core.generator import PhaseGenerator  # noqa: E402
from core.metrics import seam_discontinuity  # noqa: E402
from core.synthesis import Segment, Synthesis, SynthesisOptions  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reporting import write_results  # noqa: E402


def wrap_ratio(x: np.ndarray) -> tuple[float, float, float]:
    """``(|x_0 - x_{T-1}|, median |x_{t+1} - x_t|, rank)`` of a per-frame signal ``x (T, C)`` played in a
    loop; ``rank`` is the fraction of the clip's own steps smaller than the wrap's."""
    d = np.linalg.norm(np.diff(x, axis=0), axis=-1)
    wrap = float(np.linalg.norm(x[0] - x[-1]))
    return wrap, float(np.median(d)), float(np.mean(d < wrap))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--prompts", type=int, default=12)
    ap.add_argument("--seconds", type=float, nargs="+", default=[3.0, 5.5, 8.0])
    ap.add_argument("--fps", type=float, nargs="+", default=[24.0, 30.0, 60.0])
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--out", default="benchmarks/results/loop_seam.json")
    args = ap.parse_args()
    dataset = MotionDataset(args.dataset or default_dataset_dir())
    gen = PhaseGenerator.shipped()
    by_content = {}
    for c in dataset.clips("test"):
        by_content.setdefault(c.content, c.captions[0])
    prompts = [by_content[k] for k in sorted(by_content)][: args.prompts]
    lay = layout_for(gen.autoencoder.skeleton)
    report = {"prompts": prompts, "seconds": args.seconds, "fps": {}}
    t0 = time.perf_counter()
    print(f"{'fps':>5}{'clips':>7}{'step ratio':>12}{'(worst)':>9}{'accel ratio':>13}{'(worst)':>9}"
          f"{'root vel ratio':>16}{'turn ratio':>12}{'step rank':>11}{'continuation':>14}")
    for fps in args.fps:
        rows = []
        for i, prompt in enumerate(prompts):
            for seconds in args.seconds:
                run = Synthesis(gen, [Segment(prompt, seconds, loop=True)], SynthesisOptions(fps=fps, seed=i))
                for _ in run.run():
                    pass
                f = run.result.features.astype(np.float64)
                cycle = run.result.segments[0]["cycle_s"]
                twice = Synthesis(gen, [Segment(prompt, 2 * seconds, loop=True, cycle=cycle)],
                                  SynthesisOptions(fps=fps, seed=i))
                for _ in twice.run():
                    pass
                g = twice.result.features.astype(np.float64)
                continuation = float(np.abs(g[len(f): 2 * len(f)] - f).max())
                pos = f[:, lay.slices["positions"]].reshape(len(f), -1, 3)
                seam = seam_discontinuity(pos)
                steps = np.linalg.norm(np.diff(pos, axis=0), axis=-1).mean(-1) * 1000  # mm, as seam's
                step_rank = float(np.mean(steps < seam["step_mm"]))
                vel, vel_typ, vel_rank = wrap_ratio(f[:, lay.slices["root_velocity"]] * fps)
                turn, turn_typ, turn_rank = wrap_ratio(np.degrees(f[:, lay.slices["yaw_velocity"]]) * fps)
                rows.append({"prompt": prompt, "seconds": seconds, "frames": len(f),
                             "cycle_s": cycle, "continuation_max_abs": continuation, **seam,
                             "step_ratio": seam["step_mm"] / max(seam["typical_step_mm"], 1e-9),
                             "accel_ratio": seam["accel_mm"] / max(seam["typical_accel_mm"], 1e-9),
                             "root_velocity_ratio": vel / max(vel_typ, 1e-9),
                             "turn_rate_ratio": turn / max(turn_typ, 1e-9), "step_rank": step_rank,
                             "root_velocity_rank": vel_rank, "turn_rate_rank": turn_rank})
        keys = ("step_ratio", "accel_ratio", "root_velocity_ratio", "turn_rate_ratio", "step_rank",
                "root_velocity_rank", "turn_rate_rank")
        summary = {f"median_{k}": float(np.median([r[k] for r in rows])) for k in keys}
        summary.update({f"worst_{k}": float(np.max([r[k] for r in rows])) for k in keys})
        summary["worst_continuation_max_abs"] = float(np.max([r["continuation_max_abs"] for r in rows]))
        summary["median_step_mm"] = float(np.median([r["step_mm"] for r in rows]))
        summary["median_typical_step_mm"] = float(np.median([r["typical_step_mm"] for r in rows]))
        report["fps"][f"{fps:g}"] = {"summary": summary, "clips": rows}
        print(f"{fps:>5g}{len(rows):>7}{summary['median_step_ratio']:>12.2f}{summary['worst_step_ratio']:>9.2f}"
              f"{summary['median_accel_ratio']:>13.2f}{summary['worst_accel_ratio']:>9.2f}"
              f"{summary['median_root_velocity_ratio']:>16.2f}{summary['median_turn_rate_ratio']:>12.2f}"
              f"{summary['median_step_rank']:>11.2f}{summary['worst_continuation_max_abs']:>14.1e}")
    report["seconds_taken"] = round(time.perf_counter() - t0, 1)
    write_results(report, args.out)
    return 0


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    sys.exit(main())
