"""Look at a motion: a filmstrip PNG (or GIF) of the skeleton.

Uses matplotlib's Agg backend, so it works headless and inside Blender's
Python when matplotlib is installed there.
"""

from __future__ import annotations

import os

import numpy as np

from core.motion import Motion
from core.skeleton import joint_side


def _bones(motion: Motion) -> list[tuple[int, int]]:
    return [(p, j) for j, p in enumerate(motion.skeleton.parents) if p >= 0]


def filmstrip(motion: Motion, path: str | os.PathLike, frames: int = 8, title: str | None = None) -> str:
    """Draw ``frames`` evenly spaced poses side by side (front-side view) plus
    a top view of the root trajectory; writes a PNG and returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    P = motion.positions()  # (T, J, 3)
    T = len(P)
    picks = np.unique(np.linspace(0, T - 1, min(frames, T)).round().astype(int))
    bones = _bones(motion)
    side = [joint_side(n) for n in motion.skeleton.names]
    fig = plt.figure(figsize=(2.0 * len(picks) + 3, 3.6))
    lo, hi = P[..., 1].min(), P[..., 1].max()
    for k, f in enumerate(picks):
        ax = fig.add_subplot(1, len(picks) + 1, k + 1)
        pose = P[f] - [P[f, 0, 0], 0, P[f, 0, 2]]  # centred on the root, X across, Y up
        for a, b in bones:
            color = {1: "tab:red", -1: "tab:blue", 0: "black"}[side[b]]  # left red, right blue
            # a 3/4 view: x plus a bit of z across the page
            ax.plot([pose[a, 0] + 0.35 * pose[a, 2], pose[b, 0] + 0.35 * pose[b, 2]],
                    [pose[a, 1], pose[b, 1]], color=color, lw=2)
        ax.set_xlim(-0.9, 0.9)
        ax.set_ylim(lo - 0.05, hi + 0.1)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{f / motion.fps:.2f} s", fontsize=8)
    ax = fig.add_subplot(1, len(picks) + 1, len(picks) + 1)
    ax.plot(P[:, 0, 0], P[:, 0, 2], "k-", lw=1)
    ax.plot(P[picks, 0, 0], P[picks, 0, 2], "ko", ms=3)
    ax.plot(P[0, 0, 0], P[0, 0, 2], "go", ms=6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("root, top view (X, Z)", fontsize=8)
    ax.tick_params(labelsize=6)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=70)
    plt.close(fig)
    return path
