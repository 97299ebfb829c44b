"""Path following: how closely the root follows a drawn path, and what it costs the feet.

For a few paths (a 90-degree corner, a square walked on a timetable, a zigzag, a circle) and
locomotion prompts, :func:`core.paths.follow_path` makes the motion (30 fps, clean-up on), and this
reports

* deviation of the root from the path as given (mean and worst, metres; the corners are rounded
  on purpose, so the worst is at a corner);
* foot slide on the path (the physics benchmark's ``skate_m_s``: median horizontal speed of the
  planted foot joints), steered but before the clean-up (what steering and cadence leave for the
  clean-up to take out) and after it, against the same prompt, seed and cycle on a straight path of
  the same length;
* the speed the locomotion reached against the path's (with times; 1 is a match, the rest would
  be sliding, so it is reported, not hidden);
* the corners walked in the prompt's turning variant, and the same path with its corners in the
  straight gait steered round (``straight_corners``: deviation and slide), to compare;

and draws a top view of every path against the root trajectory.

    .venv/bin/python benchmarks/paths.py [--seeds 2]

writes ``benchmarks/results/paths.json`` and ``benchmarks/results/paths.png``, and a filmstrip of
the corner walk, ``benchmarks/results/paths_corner.png``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.checkpoint import shipped  # noqa: E402
from core.features import contact_joints  # noqa: E402
from core.generator import PhaseGenerator  # noqa: E402
from core.metrics import physics  # noqa: E402
from core.paths import RootPath, follow_path  # noqa: E402
from core.synthesis import SynthesisOptions  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reporting import write_results  # noqa: E402


def _square(side: float, speed: float) -> RootPath:
    pts = np.array([[0, 0], [0, side], [side, side], [side, 0], [0, 0]], float)
    times = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]) / speed
    return RootPath(pts, times)


def _circle(radius: float, n: int = 24) -> RootPath:
    a = np.linspace(0, 2 * math.pi, n + 1)
    return RootPath(np.stack([radius * (1 - np.cos(a)), radius * np.sin(a)], 1))


#: (name, prompt, path)
CASES = [
    ("corner 90 deg (8 m, then 6 m to the left)", "a person walks forward", RootPath([[0, 0], [0, 8], [6, 8]])),
    ("corner 90 deg, running", "a person runs forward", RootPath([[0, 0], [0, 12], [10, 12]])),
    ("square 6 m at 1.1 m/s (times)", "a person walks forward", _square(6.0, 1.1)),
    ("zigzag 34 deg", "someone strolls ahead", RootPath([[0, 0], [2, 3], [0, 6], [2, 9], [0, 12]])),
    ("circle 4 m radius (24 points)", "a person walks forward", _circle(4.0)),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--diffusion", default=shipped("diffusion"))
    ap.add_argument("--autoencoder", default=shipped("autoencoder"))
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--out", default="benchmarks/results/paths.json")
    ap.add_argument("--png", default="benchmarks/results/paths.png")
    args = ap.parse_args()
    gen = PhaseGenerator.shipped(args.diffusion, args.autoencoder)
    joints = contact_joints(gen.autoencoder.skeleton)
    rule = gen.autoencoder.contact_rule
    report = {"diffusion_sha256": gen.denoiser.meta.get("weights_sha256"),
              "travel_head": gen.denoiser.travel_head is not None, "fps": 30.0, "cases": []}
    drawn = []
    print(f"{'path':<44}{'seed':>5}{'mean m':>8}{'worst m':>9}{'slide raw':>10}{'straight':>9}{'slide':>7}"
          f"{'straight':>9}{'speed':>7}{'corners':>8}{'plain raw':>10}")
    for name, prompt, path in CASES:
        for seed in range(args.seeds):
            options = SynthesisOptions(fps=30.0, seed=seed)
            res = follow_path(gen, prompt, path, options)
            cycle = res.segments[0]["cycle_s"]
            straight = follow_path(gen, prompt, RootPath([[0, 0], [0, path.length]]), options, cycle=cycle)
            phys = physics(res.motion.positions(), res.motion.fps, joints, rule)
            phys_straight = physics(straight.motion.positions(), straight.motion.fps, joints, rule)
            raw = physics(res.steered.positions(), res.motion.fps, joints, rule)
            raw_straight = physics(straight.steered.positions(), straight.motion.fps, joints, rule)
            ratio = [s["decoded_m_s"] / s["target_m_s"] for s in res.segments]
            # the same, its corners walked in the straight gait steered round (as before the corner gait)
            plain = follow_path(gen, prompt, path, options, corner_gait=False)
            raw_plain = physics(plain.steered.positions(), plain.motion.fps, joints, rule)
            row = {"path": name, "prompt": prompt, "seed": seed, "length_m": path.length,
                   "corners_walked": [p["prompt"] for p in res.pieces if p["corner"]],
                   "straight_corners": {"deviation_m": plain.deviation_m, "skate_m_s_before_cleanup": raw_plain["skate_m_s"],
                                        "skate_m_s": physics(plain.motion.positions(), plain.motion.fps, joints,
                                                             rule)["skate_m_s"]},
                   "times": path.times is not None, "seconds": res.motion.num_frames / res.motion.fps,
                   "segments": res.segments, "deviation_m": res.deviation_m,
                   "skate_m_s": phys["skate_m_s"], "skate_m_s_straight": phys_straight["skate_m_s"],
                   "skate_m_s_before_cleanup": raw["skate_m_s"],
                   "skate_m_s_before_cleanup_straight": raw_straight["skate_m_s"],
                   "speed_ratio": ratio, "physics": phys, "physics_straight": phys_straight}
            report["cases"].append(row)
            print(f"{name:<44}{seed:>5}{res.deviation_m['mean']:>8.3f}{res.deviation_m['worst']:>9.3f}"
                  f"{raw['skate_m_s']:>10.3f}{raw_straight['skate_m_s']:>9.3f}"
                  f"{phys['skate_m_s']:>7.3f}{phys_straight['skate_m_s']:>9.3f}{min(ratio):>7.2f}"
                  f"{len(row['corners_walked']):>8}{raw_plain['skate_m_s']:>10.3f}")
            if seed == 0:
                drawn.append((name, prompt, res))
    write_results(report, args.out)
    _draw(drawn, args.png)
    from core.preview import filmstrip

    name, prompt, res = drawn[0]
    filmstrip(res.motion, os.path.join(os.path.dirname(args.png), "paths_corner.png"), frames=10,
              title=f"{prompt!r} along {name}")
    print(f"wrote {args.out}, {args.png}")
    return 0


def _draw(drawn, png: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(drawn), figsize=(4.2 * len(drawn), 4.6))
    for ax, (name, prompt, res) in zip(np.atleast_1d(axes), drawn):
        p = res.path.points
        ax.plot(p[:, 0], p[:, 1], "o-", color="0.6", lw=3, ms=4, label="path as given")
        ax.plot(res.followed[:, 0], res.followed[:, 1], "--", color="tab:orange", lw=1.2, label="corners rounded")
        root = res.motion.root_positions
        ax.plot(root[:, 0], root[:, 2], color="tab:blue", lw=1.0, label="root")
        feet = res.motion.positions()[:, list(contact_joints(res.motion.skeleton))[::2]]
        for k in range(feet.shape[1]):
            ax.plot(feet[::3, k, 0], feet[::3, k, 2], ".", ms=1.5, color=("tab:red", "tab:green")[k])
        ax.set_aspect("equal")
        ax.set_title(f"{name}\n{prompt!r}: mean {res.deviation_m['mean']:.2f} m, worst {res.deviation_m['worst']:.2f} m",
                     fontsize=8)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    os.makedirs(os.path.dirname(png) or ".", exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    sys.exit(main())
