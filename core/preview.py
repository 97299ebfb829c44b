"""Look at a motion: a filmstrip PNG (or GIF) of the skeleton.

Uses matplotlib's Agg backend, so it works headless and inside Blender's
Python when matplotlib is installed there.  A picture is written to
``<path>.part`` and renamed when complete; a failed or interrupted write
removes the ``.part`` file.
"""

from __future__ import annotations

import os

import numpy as np

from core.motion import Motion
from core.skeleton import joint_side


def _write_atomic(path: str | os.PathLike, write) -> str:
    """``write(tmp)`` to ``<path>.part``, then rename it to ``path`` (parents created); returns ``path``."""
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.part"
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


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
    try:
        return _write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=70, format="png"))
    finally:
        plt.close(fig)


def animation(motion: Motion, path: str | os.PathLike, max_fps: float = 15.0, max_frames: int = 240,
              title: str | None = None) -> str:
    """An animated GIF of the skeleton (3/4 view, following the root); returns its path.

    The motion is played at its own speed with at most ``max_fps`` pictures a
    second and ``max_frames`` pictures in all (longer motions are sampled more sparsely).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    P = motion.positions()  # (T, J, 3)
    T = len(P)
    stride = max(1, int(np.ceil(motion.fps / max_fps)), int(np.ceil(T / max_frames)))
    picks = np.arange(0, T, stride)
    bones = _bones(motion)
    side = [joint_side(n) for n in motion.skeleton.names]
    lo, hi = P[..., 1].min(), P[..., 1].max()
    fig = plt.figure(figsize=(3.2, 3.6), dpi=70)
    ax = fig.add_subplot(1, 1, 1)
    images = []
    for f in picks:
        ax.cla()
        pose = P[f] - [P[f, 0, 0], 0, P[f, 0, 2]]
        for a, b in bones:
            color = {1: "tab:red", -1: "tab:blue", 0: "black"}[side[b]]
            ax.plot([pose[a, 0] + 0.35 * pose[a, 2], pose[b, 0] + 0.35 * pose[b, 2]],
                    [pose[a, 1], pose[b, 1]], color=color, lw=2)
        ax.axhline(0.0, color="0.8", lw=1)
        ax.set_xlim(-0.9, 0.9)
        ax.set_ylim(min(lo, 0.0) - 0.05, hi + 0.1)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{title + '  ' if title else ''}{f / motion.fps:.2f} s", fontsize=7)
        fig.canvas.draw()
        images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3]).convert("P"))
    plt.close(fig)
    duration = max(20, int(round(1000 * stride / motion.fps)))
    return _write_atomic(path, lambda tmp: images[0].save(tmp, format="GIF", save_all=True,
                                                          append_images=images[1:], loop=0, duration=duration))
